"""Error metrics shared by the paper's figures and the sweep studies."""

from __future__ import annotations

import numpy as np

from fpev_can.sim.closed_loop import Trajectory


def rms(x: np.ndarray) -> float:
    """Root mean square of ``x``; NaN for an empty array."""
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else float("nan")


def abs_max(x: np.ndarray) -> float:
    """Largest ``|x|``; NaN for an empty array."""
    return float(np.abs(x).max()) if len(x) else float("nan")


def settled_metrics(
    tr: Trajectory, target: float, window_s: tuple[float, float], *, with_err_rms: bool = False
) -> dict[str, float]:
    """How well wheel 0's true slip ratio holds ``target`` in ``window_s`` = (lo, hi), inclusive.

    Peak slip over the whole run; mean, peak-to-peak and largest ``|lambda - target|`` in
    the window; the RMS of the estimation error there. ``with_err_rms`` adds the RMS of
    ``lambda - target`` (the sweep's control study reports it, the paper's table does not).
    """
    lo, hi = window_s
    win = (tr.t >= lo) & (tr.t <= hi)
    lam = tr.slip_true[win, 0]
    out = {
        "lambda_target": target,
        "lambda_peak": float(tr.slip_true[:, 0].max()),
        "lambda_mean_settled": float(lam.mean()),
        "lambda_pp_settled": float(np.ptp(lam)),
        "lambda_err_max_settled": float(np.abs(lam - target).max()),
    }
    if with_err_rms:
        out["lambda_err_rms_settled"] = rms(lam - target)
    out["lambda_est_err_rms_settled"] = rms(lam - tr.slip_est[win, 0])
    return out
