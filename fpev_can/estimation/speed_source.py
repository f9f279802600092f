"""Wheel angular velocity and acceleration from wheel-speed samples (any rate).

A car's ABS sends wheel speeds, not positions, and not at the control rate (a RAV4's come
at about 83 Hz, a 1 kHz cycle sees one every 12 cycles, not aligned). The choice here,
"cycle on the frame": each sample steps the same two filter stages as the encoder path
(:class:`~fpev_can.estimation.wheel.WheelMotionEstimator`) once, with coefficients for
the sample's real interval h = k Ts (k control cycles since the last sample), fed the
angle the samples imply, h (w[k] + w[k-1]) / 2 (trapezoid). Between samples the core
holds w and w_dot (zero-order hold), as it does for a lost encoder frame. So the filter
runs at the source's rate and its cutoff must stay below half of it: the protocol checks
that at start-up (:func:`fpev_can.vehicles.protocol.check_protocol`).
"""

from __future__ import annotations

from fpev_can.estimation.differentiator import coefficients


class SpeedSampleEstimator:
    """w = LPF(w_measured), w_dot = s/(1+tau s) w, stepped once per wheel-speed sample."""

    __slots__ = ("ts", "cutoff_hz", "method", "last", "omega", "omega_dot", "_coef")

    def __init__(
        self, sample_time_s: float, cutoff_hz: float, method: str = "backward_euler"
    ) -> None:
        self.ts, self.cutoff_hz, self.method = sample_time_s, cutoff_hz, method
        self.last: float | None = None
        self.omega = 0.0
        self.omega_dot = 0.0
        self._coef: dict[int, tuple[float, float]] = {}

    def restart_unwrap(self) -> None:
        """After a loss: the next sample starts the filter afresh at its value."""
        self.last = None

    def reset(self, omega: float = 0.0, omega_dot: float = 0.0) -> None:
        self.last = None
        self.omega, self.omega_dot = omega, omega_dot

    def step(self, speed_radps: float, samples: int = 1) -> tuple[float, float]:
        """Feed one sample taken ``samples`` control cycles after the previous one;
        return (w, w_dot) in rad/s and rad/s^2. The first sample (and the first after
        :meth:`restart_unwrap`) sets w to its value and w_dot to 0."""
        last, self.last = self.last, speed_radps
        if last is None:
            self.omega, self.omega_dot = speed_radps, 0.0
            return self.omega, 0.0
        coef = self._coef.get(samples)
        if coef is None:
            coef = self._coef[samples] = coefficients(
                samples * self.ts, self.cutoff_hz, self.method
            )
        p, g = coef
        dtheta = 0.5 * samples * self.ts * (speed_radps + last)
        w = self.omega
        w_new = p * w + g * dtheta
        self.omega_dot = p * self.omega_dot + g * (w_new - w)
        self.omega = w_new
        return w_new, self.omega_dot
