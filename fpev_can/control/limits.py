"""Output limits that hold whatever comes in: magnitude, rate, finiteness, the driver's cap.

:meth:`TorqueLimiter.command` is the output rule the controller sends under (see
:mod:`fpev_can.safety`): per cycle the torque T is finite, |T| <= T_max, T <= max(D, 0)
with D the driver's request (0 when not finite), while the driver brakes (D < 0)
D <= T <= the re-spin cap (0 unless configured), and |T - T_prev| <= rate * Ts, except a
cut -- a step towards zero that does not cross it -- which is always allowed: when the
driver lowers the request (or the braking request) faster than the rate limit, the torque
follows at once, and :meth:`TorqueLimiter.cut` (the safe stop) sets 0 at once.
"""

from __future__ import annotations

import math
from typing import Final

_INF: Final = math.inf


class TorqueLimiter:
    """|T| <= T_max, T >= T_min while traction, |dT/dt| <= rate; NaN/inf give the safe 0."""

    __slots__ = ("t_max", "t_min", "step_max", "respin", "last")

    def __init__(
        self,
        torque_max_nm: float,
        torque_min_nm: float,
        rate_nm_per_s: float,
        sample_time_s: float,
        respin_max_nm: float = 0.0,
    ) -> None:
        self.t_max = torque_max_nm
        self.t_min = torque_min_nm
        self.step_max = rate_nm_per_s * sample_time_s
        #: Largest positive torque while the driver brakes (re-spinning a locking wheel).
        self.respin = respin_max_nm
        self.last = 0.0

    def command(self, request: float, driver_torque: float) -> float:
        """Limit ``request`` under the output rule; the torque to send.

        In order: a request that is not finite becomes 0, a driver request D that is not
        finite counts as none (D = 0); traction never above D (and not below T_min); while
        D < 0 (the driver brakes) never below D nor above the re-spin cap; |T| <= T_max;
        |T - T_prev| <= rate * Ts; then, when the driver lowered D (or the braking request)
        faster than the rate allows, the torque is cut to max(D, 0) (to D, to the cap) at
        once. Written out inline: this runs for every wheel every cycle.
        """
        if not -_INF < driver_torque < _INF:
            driver_torque = 0.0
        if not -_INF < request < _INF:
            request = 0.0
        if driver_torque >= 0.0:
            if request > driver_torque:
                request = driver_torque
            if request < self.t_min:
                request = self.t_min
        elif request < driver_torque:  # the driver brakes: never beyond the request
            request = driver_torque
        elif request > self.respin:  # nor any traction beyond the re-spin cap
            request = self.respin
        t_max = self.t_max
        if request > t_max:
            request = t_max
        elif request < -t_max:
            request = -t_max
        last, step = self.last, self.step_max
        if request > last + step:
            request = last + step
        elif request < last - step:
            request = last - step
        cap = driver_torque if driver_torque >= 0.0 else self.respin
        if request > cap and request > 0.0:  # the driver lowered the request:
            request = cap if cap > 0.0 else 0.0  # cut towards zero
        elif request < driver_torque < 0.0:  # ... or the braking request: cut to it
            request = driver_torque
        self.last = request
        return request

    def cut(self) -> float:
        """Zero at once (the safe stop): a cut of torque is always allowed."""
        self.last = 0.0
        return 0.0

    def reset(self) -> None:
        self.last = 0.0
