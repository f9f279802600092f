"""studies/metrics.py: the one home of the error metrics of the paper and the sweeps."""

import math

import numpy as np

from fpev_can.sim.closed_loop import Trajectory
from fpev_can.studies.metrics import abs_max, rms, settled_metrics


def test_rms_and_abs_max():
    assert rms(np.array([3.0, -4.0])) == math.sqrt(12.5)
    assert abs_max(np.array([-3.0, 2.0])) == 3.0
    assert math.isnan(rms(np.array([]))) and math.isnan(abs_max(np.array([])))


def _trajectory() -> Trajectory:
    t = np.arange(6) * 0.1  # 0.0 .. 0.5 s
    true = np.array([0.9, 0.25, 0.15, 0.3, 0.2, 0.6])[:, None]
    est = true - np.array([0.0, 0.1, 0.0, -0.1, 0.0, 0.0])[:, None]
    return Trajectory({"t": t, "slip_true": true, "slip_est": est}, [])


def test_settled_metrics_window_is_inclusive_and_keys_in_order():
    m = settled_metrics(_trajectory(), 0.2, (0.1, 0.4))  # rows 1-4: 0.25 0.15 0.3 0.2
    assert list(m) == [
        "lambda_target",
        "lambda_peak",
        "lambda_mean_settled",
        "lambda_pp_settled",
        "lambda_err_max_settled",
        "lambda_est_err_rms_settled",
    ]
    assert m["lambda_peak"] == 0.9  # over the whole run
    assert math.isclose(m["lambda_mean_settled"], 0.225)
    assert math.isclose(m["lambda_pp_settled"], 0.15)
    assert math.isclose(m["lambda_err_max_settled"], 0.1)
    assert math.isclose(m["lambda_est_err_rms_settled"], math.sqrt(0.02 / 4))


def test_settled_metrics_with_err_rms_adds_one_key_before_the_estimate():
    m = settled_metrics(_trajectory(), 0.2, (0.1, 0.4), with_err_rms=True)
    assert list(m)[-2:] == ["lambda_err_rms_settled", "lambda_est_err_rms_settled"]
    assert math.isclose(m["lambda_err_rms_settled"], math.sqrt((0.05**2 + 0.05**2 + 0.1**2) / 4))
    plain = settled_metrics(_trajectory(), 0.2, (0.1, 0.4))
    assert {k: m[k] for k in plain} == plain
