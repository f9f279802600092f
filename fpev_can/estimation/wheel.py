"""Wheel angular velocity and acceleration from an n-bit encoder (eq. 2)."""

from __future__ import annotations

import math

from fpev_can.estimation.differentiator import coefficients


class WheelMotionEstimator:
    """w = s/(1+tau s) theta and w_dot = (s/(1+tau s))^2 theta, from raw counts.

    ``scale`` maps the encoder's angle to the wheel's: 1 for the load-side encoder,
    1 / N for a motor-side encoder behind a gear of ratio N. The readings are unwrapped
    (modulo 2^bits, |step| < 2^(bits-1)) and both pseudo-differentiator stages of
    :mod:`fpev_can.estimation.differentiator` run inline: this is the 1 kHz hot path.
    """

    __slots__ = (
        "half",
        "mask",
        "rad_per_count",
        "last",
        "p",
        "g",
        "scale",
        "omega",
        "omega_dot",
        "angle",
    )

    def __init__(
        self,
        bits: int,
        sample_time_s: float,
        cutoff_hz: float,
        method: str = "backward_euler",
        scale: float = 1.0,
    ) -> None:
        self.half = 1 << (bits - 1)
        self.mask = (1 << bits) - 1
        self.rad_per_count = math.tau / (1 << bits)
        self.last: int | None = None
        self.p, self.g = coefficients(sample_time_s, cutoff_hz, method)
        self.scale = scale
        self.omega = 0.0
        self.omega_dot = 0.0
        self.angle = 0.0

    def restart_unwrap(self) -> None:
        """Take the next reading as a new start: no increment from the previous one, and
        w, w_dot held through that reading (not decayed by a zero increment)."""
        self.last = None

    def reset(self, omega: float = 0.0, omega_dot: float = 0.0) -> None:
        """Re-synchronise: the next reading restarts the unwrapping at (w, w_dot)."""
        self.last = None
        self.omega, self.omega_dot = omega, omega_dot

    def step(self, reading: int, samples: int = 1) -> tuple[float, float]:
        """Feed one raw reading; return (w, w_dot) in rad/s and rad/s^2.

        ``samples`` > 1 means the readings of ``samples - 1`` cycles were lost: the
        increment is spread evenly over them (linear interpolation of the angle). The
        first reading after a restart only sets the reference: w and w_dot are held.
        """
        last, self.last = self.last, reading
        if last is None:
            return self.omega, self.omega_dot
        half = self.half
        dtheta = (((reading - last + half) & self.mask) - half) * self.rad_per_count * self.scale
        self.angle += dtheta
        p, g = self.p, self.g
        w, wd = self.omega, self.omega_dot
        if samples > 1:
            dtheta /= samples
            for _ in range(samples - 1):
                w_new = p * w + g * dtheta
                wd = p * wd + g * (w_new - w)
                w = w_new
        w_new = p * w + g * dtheta
        wd = p * wd + g * (w_new - w)
        self.omega, self.omega_dot = w_new, wd
        return w_new, wd
