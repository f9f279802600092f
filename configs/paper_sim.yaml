# The paper's simulation (Table II): one driven corner (quarter car) of a 1300 kg vehicle.
# Scenario: Fig. 10/11 - low mu throughout, 300 Nm open loop for 0.05 s, then slip ratio
# control at lambda* = 0.2 with the minor loop's poles at 5 Hz. `fpev-can paper` derives
# the other figures' scenarios from this file.
name: paper_sim
vehicle:
  mass_kg: 1300              # Table II
  wheel_inertia_kgm2: 2.25   # Table I
  # Table I lists "tire radius 0.574 m": for the i-MiEV's 175/55R15 tyre that is the
  # diameter (573.5 mm). The radius is 0.287 m. `fpev-can paper` also reports 0.574.
  tire_radius_m: 0.287
  wheels: 1                  # each corner carries M/4: one corner is the quarter car
  rolling_resistance: 0.01
  drag_area_m2: 0.7
drivetrain:
  gear_ratio: 7.0
  motor_inertia_kgm2: 0.002  # 0.098 kgm2 at the wheel, part of the 2.25 of Table I
  stiffness_nm_per_rad: 2.0e5
  damping_nms_per_rad: 200.0
  backlash_rad: 0.0005
encoders:
  load_bits: 20
  motor_bits: 16
accelerometer:
  offset_mps2: 0.0
  noise_std_mps2: 0.02
  resolution_mps2: 0.001
tire:
  slip_speed_floor_mps: 0.1
estimator:
  sample_time_s: 0.001       # 1 kHz (Table II)
  cutoff_hz: 240             # 20 bit: 240 Hz, 12 bit: 12 Hz (section V-A)
  discretization: backward_euler
  resistance_cutoff_hz: 2.0
  min_wheel_speed_radps: 0.5
  sre_form: eq10             # eq. 10 as the paper writes it
controller:
  slip_target: 0.2
  pole_hz: 5.0
  torque_max_nm: 300.0       # the paper's input torque range
  torque_min_nm: -300.0      # the paper's SRC is not floored at zero: the motor may brake
  torque_rate_max_nm_per_s: 50000.0
simulation:
  substeps: 10               # RK4 at 0.1 ms
  seed: 1
scenario:
  duration_s: 0.3
  road:
    - {surface: ice, from_s: 0.0}
  driver:
    - {from_s: 0.0, torque_nm: 300.0, slip_control: false}
    - {from_s: 0.05, torque_nm: 300.0, slip_control: true}
