"""Wheel-speed PI minor loop with gains by pole placement on eq. 15.

Plant (eq. 15): w / T = 1 / (J_eff s), J_eff = J + r^2 M (1 - lambda), M the mass per corner.
PI C(s) = Kp + Ki / s gives J_eff s^2 + Kp s + Ki = 0; a double pole at s = -wp needs

    Kp = 2 wp J_eff,   Ki = wp^2 J_eff,

recomputed every sample from the current lambda (variable-gain controller). The integrator
holds torque (it integrates Ki e), so a change of gain does not bump the output, and it is
discretized with backward Euler: I[k] = I[k-1] + Ki Ts e[k], u = Kp e[k] + I[k].

Anti-windup by back-calculation: after the limits, :meth:`track` sets the integrator so
that the PI output equals the torque actually applied; :meth:`preload` holds a torque in
the integrator while another source (the driver) is in charge.
"""

from __future__ import annotations

import math


class WheelSpeedPI:
    """One wheel's PI speed loop."""

    __slots__ = ("wp", "ts", "integral", "kp", "error")

    def __init__(self, pole_hz: float, sample_time_s: float) -> None:
        self.wp = math.tau * pole_hz
        self.ts = sample_time_s
        self.integral = 0.0
        self.kp = 0.0
        self.error = 0.0

    def gains(self, inertia_eff: float) -> tuple[float, float]:
        """(Kp, Ki) that put the double pole at -wp for inertia ``inertia_eff``."""
        return 2.0 * self.wp * inertia_eff, self.wp * self.wp * inertia_eff

    def step(self, omega_ref: float, omega: float, inertia_eff: float) -> float:
        """PI output torque for speed error w* - w."""
        kp, ki = self.gains(inertia_eff)
        e = omega_ref - omega
        self.kp, self.error = kp, e
        self.integral += ki * self.ts * e
        return kp * e + self.integral

    def track(self, applied_torque: float) -> None:
        """Back-calculate the integrator so the last output equals ``applied_torque``."""
        self.integral = applied_torque - self.kp * self.error

    def preload(self, torque: float) -> None:
        """Hold ``torque`` in the integrator: the output at zero error is ``torque``."""
        self.integral = torque

    def reset(self, torque: float = 0.0) -> None:
        self.integral, self.kp, self.error = torque, 0.0, 0.0
