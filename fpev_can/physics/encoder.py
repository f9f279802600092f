"""Absolute encoders: position as n-bit counts modulo 2^n.

The receiver's unwrapping lives in :class:`fpev_can.estimation.wheel.WheelMotionEstimator`
(inline, on the 1 kHz hot path)."""

from __future__ import annotations

import math


def counts(angle_rad: float, bits: int) -> int:
    """Encoder reading of ``angle_rad``: floor(angle * 2^n / 2 pi) modulo 2^n."""
    return math.floor(angle_rad * (1 << bits) / math.tau) % (1 << bits)


def counts_per_sample(
    speed_mps: float, bits: int, sample_time_s: float, tire_radius_m: float
) -> int:
    """Eq. 1: counts per sample at vehicle speed V, Nc = floor(2^(n-1) V Ts / (pi r))."""
    half_range: int = 2 ** (bits - 1)
    return math.floor(half_range * speed_mps * sample_time_s / (math.pi * tire_radius_m))
