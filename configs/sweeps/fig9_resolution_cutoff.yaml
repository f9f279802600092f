# Fig. 9 widened (section V-A): slip ratio estimation error against encoder resolution and
# pseudo-differentiator cutoff. Scenario of the estimation study: 6 s of 300 Nm without
# slip control, dry road, the base config's low-mu surface (ice) from 2 to 4 s, dry again
# from 4 s; metrics: rms / max of lambda - lambda_est in the slip phase [2, 4) s and in the
# adhesion phase after it [4, 6) s, where the paper's 12-bit estimate does not converge.
#
# Size: each point simulates 6 s of the closed loop, ~1.3 s of CPU. 9 resolutions x 10
# cutoffs = 90 points, ~2 CPU-minutes: about a minute on 2 idle cores (2.6 min measured on
# a busy 2-core machine). Refine around an optimum with a second, narrower spec rather than
# making this grid dense: 17 x 41 points would take ~8 minutes on 2 idle cores.
#
#   fpev-can sweep configs/sweeps/fig9_resolution_cutoff.yaml --out out/sweep/fig9
name: Fig. 9 resolution x cutoff
study:
  name: estimation
  slip_s: [2.0, 4.0]
  adhesion_s: [4.0, null]          # null: to the end of the run
objective: lambda_err_rms_adhesion
grid:
  encoders.load_bits: {range: [8, 24, 2]}          # 8, 10, ..., 24
  estimator.cutoff_hz: {logspace: [5, 480, 10]}    # < 500 Hz, Nyquist at Ts = 1 ms
