"""Driver demand over time, from the scenario's torque steps."""

from __future__ import annotations

import bisect

from fpev_can.config import TorqueStep


class DriverProfile:
    """Piecewise-constant driver torque per wheel and slip-control enable over time."""

    def __init__(self, steps: tuple[TorqueStep, ...]) -> None:
        self._starts = [s.from_s for s in steps]
        self._steps = steps

    def at(self, time_s: float) -> TorqueStep:
        """The step in force at ``time_s`` (the first one before it starts)."""
        return self._steps[max(0, bisect.bisect_right(self._starts, time_s + 1e-12) - 1)]
