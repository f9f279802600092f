# The renamed, rearranged FPEV4 bus (tests/data/fpev4_renamed.dbc): other names and IDs,
# big-endian signals, one torque frame per inverter, acceleration positive backward.
name: fpev4-renamed
dbc: fpev4_renamed.dbc
wheels: [FL, FR, RL, RR]
driven: [FL, FR, RL, RR]
inputs:
  wheels:
    FL:
      position: {message: ENC_FL, signal: POS_LOAD}
      motor_position: {message: ENC_FL, signal: POS_MOTOR}
    FR:
      position: {message: ENC_FR, signal: POS_LOAD}
      motor_position: {message: ENC_FR, signal: POS_MOTOR}
    RL:
      position: {message: ENC_RL, signal: POS_LOAD}
      motor_position: {message: ENC_RL, signal: POS_MOTOR}
    RR:
      position: {message: ENC_RR, signal: POS_LOAD}
      motor_position: {message: ENC_RR, signal: POS_MOTOR}
  accel_x: {message: IMU_DATA, signal: AX_BACK, unit: m/s^2, scale: -1}
  accel_y: {message: IMU_DATA, signal: AY}
  yaw_rate: {message: IMU_DATA, signal: YAW}
  driver_torque: {message: VCU_REQ, signal: TQ_REQ, unit: Nm}
  slip_target: {message: VCU_REQ, signal: SLIP_REQ}
  enable: {message: VCU_REQ, signal: SC_ON}
outputs:
  torque:
    FL: {message: INV_FL_CMD, signal: TRQ}
    FR: {message: INV_FR_CMD, signal: TRQ}
    RL: {message: INV_RL_CMD, signal: TRQ}
    RR: {message: INV_RR_CMD, signal: TRQ}
  mode:
    - {message: INV_FL_CMD, signal: OPMODE}
    - {message: INV_FR_CMD, signal: OPMODE}
    - {message: INV_RL_CMD, signal: OPMODE}
    - {message: INV_RR_CMD, signal: OPMODE}
  speed_estimate: {message: TC_STATUS, signal: VEH_SPD, unit: m/s}
  state: {message: TC_STATUS, signal: STATE}
  faults: {message: TC_STATUS, signal: FLT}
  faults_ext: {message: TC_STATUS, signal: FLT2}
  deadline_misses: {message: TC_STATUS, signal: MISSES}
  slip:
    FL: {message: TC_SLIP, signal: S_FL}
    FR: {message: TC_SLIP, signal: S_FR}
    RL: {message: TC_SLIP, signal: S_RL}
    RR: {message: TC_SLIP, signal: S_RR}
integrity: {checker: crc8_j1850, checksum: CHK, counter: ALIVE}
