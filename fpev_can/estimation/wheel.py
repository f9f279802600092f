"""Wheel angular velocity and acceleration from an n-bit encoder (eq. 2)."""

from __future__ import annotations

from fpev_can.estimation.differentiator import PseudoDifferentiator
from fpev_can.physics.encoder import Unwrapper


class WheelMotionEstimator:
    """w = s/(1+tau s) theta and w_dot = (s/(1+tau s))^2 theta, from raw counts.

    ``scale`` maps the encoder's angle to the wheel's: 1 for the load-side encoder,
    1 / N for a motor-side encoder behind a gear of ratio N.
    """

    __slots__ = ("unwrap", "d1", "d2", "scale", "omega", "omega_dot", "angle")

    def __init__(self, bits: int, sample_time_s: float, cutoff_hz: float,
                 method: str = "backward_euler", scale: float = 1.0) -> None:
        self.unwrap = Unwrapper(bits)
        self.d1 = PseudoDifferentiator(sample_time_s, cutoff_hz, method)
        self.d2 = PseudoDifferentiator(sample_time_s, cutoff_hz, method)
        self.scale = scale
        self.omega = 0.0
        self.omega_dot = 0.0
        self.angle = 0.0

    def reset(self, omega: float = 0.0) -> None:
        """Forget the last reading; the next one restarts the unwrapping at ``omega``."""
        self.unwrap.reset()
        self.d1.reset(omega)
        self.d2.reset(0.0)
        self.omega, self.omega_dot = omega, 0.0

    def step(self, reading: int, samples: int = 1) -> tuple[float, float]:
        """Feed one raw reading; return (w, w_dot) in rad/s and rad/s^2.

        ``samples`` > 1 means the readings of ``samples - 1`` cycles were lost: the
        increment is spread evenly over them (linear interpolation of the angle).
        """
        dtheta = self.unwrap.step(reading) * self.scale
        self.angle += dtheta
        if samples > 1:
            dtheta /= samples
            for _ in range(samples - 1):
                w = self.d1.step(dtheta)
                self.omega_dot = self.d2.step(w - self.omega)
                self.omega = w
        w = self.d1.step(dtheta)
        self.omega_dot = self.d2.step(w - self.omega)
        self.omega = w
        return w, self.omega_dot
