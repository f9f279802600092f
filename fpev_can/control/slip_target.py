"""Each wheel's slip target and where it comes from, while driving and while braking.

Per wheel and cycle the target lambda* is the first of:

1. the driver's (or VCU's) request, when the cycle carries one in range: (0,
   ``SLIP_TARGET_MAX``] while driving, [-SLIP_TARGET_MAX, 0) while braking
   (:data:`TARGET_REQUESTED`);
2. with ``controller.slip_target_mode: adaptive``, the wheel's estimate of the slip of its
   peak friction (:mod:`fpev_can.estimation.peak_slip`) while the estimate is trusted,
   with the manoeuvre's sign (:data:`TARGET_ADAPTIVE`);
3. the manoeuvre's fixed target, ``controller.slip_target`` or
   ``controller.brake_slip_target`` (:data:`TARGET_FIXED`).

The estimator works on magnitudes (braking sees the driving curve mirrored), so one per
wheel serves both directions; it learns while a request wins too. When the driver starts
or stops braking it starts afresh, the new manoeuvre's fixed target its fallback: a real
car's braking curve is not its driving one (the load moves to the front axle, a tyre's
braking and driving peaks differ), and a fit of one direction says nothing of the other
until the slip controller has worked in it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Final

from fpev_can.config import SLIP_TARGET_MAX, Config
from fpev_can.estimation.peak_slip import adaptive_targets

# Where a wheel's slip target comes from (CycleOutput.target_source).
TARGET_FIXED: Final = 0
TARGET_ADAPTIVE: Final = 1
TARGET_REQUESTED: Final = 2
#: A requested target that is no request (both directions): the core's own target is used.
NO_SLIP_TARGET: Final = 0.0


class SlipTargets:
    """The slip targets of ``len(cutoffs_hz)`` wheels (each wheel's differentiator cutoff,
    for its estimator). :meth:`step` writes wheel i's target, its source and the
    estimated peak slip and friction (magnitudes, 0: none) at index i of the lists given
    (the core's output)."""

    def __init__(
        self,
        cfg: Config,
        cutoffs_hz: Sequence[float],
        target: list[float],
        source: list[int],
        peak_slip: list[float],
        peak_mu: list[float],
    ) -> None:
        ctl = cfg.controller
        self.fixed_driving = ctl.slip_target
        self.fixed_braking = ctl.brake_slip_target
        #: Per wheel, the adaptive target's estimator (None: slip_target_mode fixed).
        self.peak = adaptive_targets(cfg, cutoffs_hz)
        self.braking = False
        self.target, self.source = target, source
        self.peak_slip, self.peak_mu = peak_slip, peak_mu

    def set_braking(self, braking: bool) -> None:
        """The driver starts (True) or stops braking: each estimate starts afresh, the new
        manoeuvre's fixed target its fallback."""
        self.braking = braking
        peak = self.peak
        if peak is not None:
            fixed = -self.fixed_braking if braking else self.fixed_driving
            for est in peak:
                est.restart(fixed)

    def step(
        self,
        i: int,
        request: float,
        slip: float,
        torque_nm: float,
        omega_dot: float,
        valid: bool,
        in_control: bool,
    ) -> float:
        """Wheel i's target this cycle (negative while braking) from the cycle's
        ``request`` (out of range: none) and, for its estimator, the wheel's slip
        estimate, the torque acting on it last cycle (motor less friction brake), its
        acceleration estimate, whether its inputs are valid (False resets the estimate)
        and whether the slip controller is in control."""
        braking = self.braking
        if braking:
            requested = -SLIP_TARGET_MAX <= request < 0.0
            target = request if requested else self.fixed_braking
        else:
            requested = 0.0 < request <= SLIP_TARGET_MAX
            target = request if requested else self.fixed_driving
        peak = self.peak
        if peak is None:
            self.source[i] = TARGET_REQUESTED if requested else TARGET_FIXED
            self.target[i] = target
            return target
        est = peak[i]
        estimate = est.step(slip, torque_nm, omega_dot, valid, in_control)
        self.peak_slip[i], self.peak_mu[i] = est.peak_slip, est.peak_mu
        if requested:
            self.source[i] = TARGET_REQUESTED
        else:
            self.source[i] = TARGET_ADAPTIVE if est.trusted else TARGET_FIXED
            target = -estimate if braking else estimate
        self.target[i] = target
        return target
