# Slip ratio control (Fig. 10/11, section V-B) across road surfaces and minor-loop pole
# frequencies: the paper's scenario (300 Nm for 0.05 s open loop, then slip ratio control
# at lambda* = 0.2, 20 bit, 240 Hz) on each surface of tire.surfaces. Where 300 Nm stays
# below the road's adhesion (dry, wet) the wheel never reaches the target and the
# controller has nothing to do; the plot shows that as settled slip far below lambda*.
# 4 roads x 4 poles x 3 seeds = 48 points of 0.3 s: a few seconds.
#
#   fpev-can sweep configs/sweeps/control_roads.yaml --out out/sweep/control_roads
name: slip control across roads
study:
  name: control
  settled_s: [0.15, 0.3]
objective: lambda_err_max_settled
grid:
  scenario.road: [dry, wet, snow, ice]     # presets: one surface from 0 s; also e.g. dry/ice@0.15
  controller.pole_hz: [2.5, 5.0, 10.0, 20.0]
  simulation.seed: [1, 2, 3]               # accelerometer noise; the plots average over it
