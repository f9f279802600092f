"""Driving resistance observer (eq. 9).

The driving force of eq. 6, Fd = (T - J w_dot) / r, is computed inline in
:meth:`fpev_can.core.ControllerCore.step` (the 1 kHz hot path), where its sum feeds this
observer.
"""

from __future__ import annotations

from fpev_can.estimation.differentiator import LowPass


class DrivingResistanceObserver:
    """Eq. 9 with a low-pass: Fdr = LPF(sum Fd - M a), the accelerometer giving a.

    The low-pass (``cutoff_hz``) keeps accelerometer noise out; with ``hold`` (accelerometer
    lost) the last estimate is kept.
    """

    __slots__ = ("mass_kg", "lpf")

    def __init__(self, mass_kg: float, sample_time_s: float, cutoff_hz: float) -> None:
        self.mass_kg = mass_kg
        self.lpf = LowPass(sample_time_s, cutoff_hz)

    @property
    def value(self) -> float:
        return self.lpf.y

    def step(self, force_sum_n: float, accel_mps2: float, hold: bool = False) -> float:
        if hold:
            return self.lpf.y
        return self.lpf.step(force_sum_n - self.mass_kg * accel_mps2)
