"""Re-anchoring the speed estimate on wheels whose slip is known to be small.

The paper's estimator (eq. 6-10) has no speed sensor: the body speed it keeps is the
integral of the acceleration estimate, so any accelerometer bias accumulates (over a
minute of real driving, metres per second). Production traction controllers correct
that drift whenever some wheel's slip is known to be small, and so does this option
(``estimator.reanchor_tau_s`` > 0; off by default):

* the **anchor wheels** are the wheels that are not driven, where the car has them in use
  (they carry no torque, so only rolling slip); on a car whose wheels are all driven,
  all wheels, and only while every driven wheel's |torque| (the one sent last cycle) is at
  most ``estimator.reanchor_torque_max_nm``;
* they must **agree**: max - min of their surface speeds r w within
  ``estimator.reanchor_spread`` of the fastest (floor ``tire.slip_speed_floor_mps``); a
  wheel that spins or locks, or a tight turn, stops the anchoring;
* then the estimate V is blended toward their mean surface speed V_a with the time
  constant tau: V += (1 - exp(-Ts / tau)) (V_a - V) per cycle, a first-order
  complementary filter (below 1/(2 pi tau) V follows the wheels, above it the integrated
  acceleration).

While the conditions do not hold the estimator runs as the paper's, from the last anchored
speed. :class:`SpeedAnchor` only decides and computes V_a and the blend gain;
:meth:`fpev_can.estimation.slip.SlipRatioEstimator.anchor` applies it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence


class SpeedAnchor:
    """Which wheels anchor the speed estimate, when, and how strongly (one cycle's gain)."""

    __slots__ = ("r", "gain", "anchors", "gated", "torque_max", "spread", "floor")

    def __init__(
        self,
        radius_m: float,
        sample_time_s: float,
        tau_s: float,
        driven: Sequence[bool],
        torque_max_nm: float,
        spread: float,
        speed_floor_mps: float,
    ) -> None:
        if tau_s <= 0.0:
            raise ValueError(f"re-anchoring needs tau_s > 0, got {tau_s}")
        self.r = radius_m
        self.gain = -math.expm1(-sample_time_s / tau_s)
        undriven = [i for i, d in enumerate(driven) if not d]
        #: Wheels whose speed is the anchor: the undriven ones, else all (torque-gated).
        self.anchors = undriven or list(range(len(driven)))
        self.gated = [i for i, d in enumerate(driven) if d] if not undriven else []
        self.torque_max = torque_max_nm
        self.spread = spread
        self.floor = speed_floor_mps

    def reference(self, omegas: Sequence[float], torques: Sequence[float]) -> float | None:
        """The anchor wheels' mean surface speed in m/s when their slip is known to be
        small this cycle (``torques``: each wheel's last command), else None."""
        tmax = self.torque_max
        for i in self.gated:
            if not -tmax <= torques[i] <= tmax:
                return None
        r = self.r
        speeds = [r * omegas[i] for i in self.anchors]
        mean = sum(speeds) / len(speeds)
        if not -math.inf < mean < math.inf:  # a reading that is not a number: never
            return None
        hi, lo = max(speeds), min(speeds)
        if hi - lo > self.spread * max(hi, self.floor):
            return None
        return mean
