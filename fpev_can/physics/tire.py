"""Magic Formula tyre and the slip ratio of eq. 3."""

from __future__ import annotations

import math

from fpev_can.config import SurfaceConfig


def magic_formula(slip: float, s: SurfaceConfig) -> float:
    """Friction coefficient Fx/Fz = D sin(C atan(B k - E (B k - atan(B k))))."""
    bk = s.B * slip
    return s.D * math.sin(s.C * math.atan(bk - s.E * (bk - math.atan(bk))))


def peak(s: SurfaceConfig, lo: float = 0.0, hi: float = 1.0) -> tuple[float, float]:
    """(slip, mu) of the Magic Formula's maximum on [lo, hi] by golden-section search."""
    g = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = lo, hi
    for _ in range(100):
        c, d = b - g * (b - a), a + g * (b - a)
        if magic_formula(c, s) > magic_formula(d, s):
            b = d
        else:
            a = c
    k = 0.5 * (a + b)
    return k, magic_formula(k, s)


def slip_ratio(wheel_speed_mps: float, vehicle_speed_mps: float, floor_mps: float) -> float:
    """Eq. 3: (r w - V) / max(r w, V, eps); eq. 4 when accelerating above eps."""
    return (wheel_speed_mps - vehicle_speed_mps) / max(
        abs(wheel_speed_mps), abs(vehicle_speed_mps), floor_mps
    )
