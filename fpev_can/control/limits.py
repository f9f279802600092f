"""Output limits that hold whatever comes in: magnitude, rate, finiteness."""

from __future__ import annotations

import math


class TorqueLimiter:
    """|T| <= T_max, T >= T_min while traction, |dT/dt| <= rate; NaN/inf give the safe 0."""

    __slots__ = ("t_max", "t_min", "step_max", "last")

    def __init__(self, torque_max_nm: float, torque_min_nm: float, rate_nm_per_s: float,
                 sample_time_s: float) -> None:
        self.t_max = torque_max_nm
        self.t_min = torque_min_nm
        self.step_max = rate_nm_per_s * sample_time_s
        self.last = 0.0

    def step(self, request: float, driver_torque: float) -> float:
        """Limit ``request``; never above the driver's request when the driver pushes."""
        if not math.isfinite(request):
            request = 0.0
        if not math.isfinite(driver_torque):
            request = 0.0
        elif driver_torque >= 0.0:
            request = max(min(request, driver_torque), self.t_min)
        else:
            request = min(request, 0.0)
        request = min(self.t_max, max(-self.t_max, request))
        last = self.last
        request = min(last + self.step_max, max(last - self.step_max, request))
        self.last = request
        return request

    def reset(self) -> None:
        self.last = 0.0
