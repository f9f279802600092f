# Toyota RAV4 (2017-18), observe only: the car of the real log in
# ../shared/data/comma2k19-rav4/ (comma2k19). The service does not drive this car (no
# torque outputs, no driver request): it estimates speed and slip from the car's own
# sensors and reports them; `fpev-can replay LOG --vehicle configs/vehicles/rav4_2018.yaml`.
name: rav4_2018
dbc: toyota_2017.dbc          # opendbc's (MIT, see README.md beside it); signals overlap
dbc_strict: false
wheels: [FL, FR, RL, RR]
driven: [FL, FR]              # front-wheel drive: the rear wheels roll free (re-anchoring)
inputs:
  wheels:                     # the ABS's wheel speeds, 0.01 km/h steps at about 83 Hz
    FL: {speed: {message: WHEEL_SPEEDS, signal: WHEEL_SPEED_FL, unit: km/h}, cutoff_hz: 10}
    FR: {speed: {message: WHEEL_SPEEDS, signal: WHEEL_SPEED_FR, unit: km/h}, cutoff_hz: 10}
    RL: {speed: {message: WHEEL_SPEEDS, signal: WHEEL_SPEED_RL, unit: km/h}, cutoff_hz: 10}
    RR: {speed: {message: WHEEL_SPEEDS, signal: WHEEL_SPEED_RR, unit: km/h}, cutoff_hz: 10}
  # ACCEL_X counts the other way: a least-squares fit of the wheel speeds' 1 s change
  # against it gives a slope of -0.98 on the log
  accel_x: {message: KINEMATICS, signal: ACCEL_X, scale: -1}
  # the car's own speed, for comparison only; its speedometer reads 2 % above the mean
  # wheel speed (1.0213, least squares on the log; speedometers may read high, never
  # low): scale 1/1.0213 compares like with like
  reference_speed: {message: SPEED, signal: SPEED, unit: km/h, scale: 0.9791}
messages:
  SPEED: {checker: toyota, checksum: CHECKSUM}       # Toyota's byte sum (opendbc)
  WHEEL_SPEEDS: {rate_hz: 83.3}                      # no checksum or counter in the DBC
  KINEMATICS: {rate_hz: 83.3}
config:
  vehicle.mass_kg: 1600             # curb weight with a driver
  vehicle.tire_radius_m: 0.362      # 225/65 R17
  service.accel_max_mps2: 15.0      # ACCEL_X spans +-18.4 m/s^2 in the DBC
  estimator.reanchor_tau_s: 0.5     # re-anchor on the free-rolling rear wheels
