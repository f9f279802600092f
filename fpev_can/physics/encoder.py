"""Absolute encoders: position as n-bit counts modulo 2^n, and their unwrapping."""

from __future__ import annotations

import math

TWO_PI = 2.0 * math.pi


def counts(angle_rad: float, bits: int) -> int:
    """Encoder reading of ``angle_rad``: floor(angle * 2^n / 2 pi) modulo 2^n."""
    return math.floor(angle_rad * (1 << bits) / TWO_PI) % (1 << bits)


def counts_per_sample(speed_mps: float, bits: int, sample_time_s: float,
                      tire_radius_m: float) -> int:
    """Eq. 1: counts per sample at vehicle speed V, Nc = floor(2^(n-1) V Ts / (pi r))."""
    return math.floor(2 ** (bits - 1) * speed_mps * sample_time_s / (math.pi * tire_radius_m))


def wrapped_delta(previous: int, current: int, bits: int) -> int:
    """Signed count increment between two readings, assuming |delta| < 2^(n-1)."""
    half = 1 << (bits - 1)
    return ((current - previous + half) & ((1 << bits) - 1)) - half


class Unwrapper:
    """Turns successive modulo-2^n readings into increments of angle in radians."""

    def __init__(self, bits: int) -> None:
        self.bits = bits
        self.rad_per_count = TWO_PI / (1 << bits)
        self._half = 1 << (bits - 1)
        self._mask = (1 << bits) - 1
        self._last: int | None = None

    def reset(self) -> None:
        self._last = None

    def step(self, reading: int) -> float:
        """Angle increment since the previous reading (0.0 for the first one)."""
        last, self._last = self._last, reading
        if last is None:
            return 0.0
        return (((reading - last + self._half) & self._mask) - self._half) * self.rad_per_count
