"""A node's clocks on simulated time, for tests that drive ``fpev_can.nodes.controller``
with ``monkeypatch.setattr(controller, "time", SimulatedTime())``."""

from __future__ import annotations


class SimulatedTime:
    """The node's clocks (``perf_counter``, ``monotonic``, ``time``) on a simulated time
    that only the test's bus moves, so a run is the same on every machine."""

    EPOCH = 1_766_000_000.0

    def __init__(self) -> None:
        self.t = 50.0

    def perf_counter(self) -> float:
        return self.t

    monotonic = perf_counter

    def time(self) -> float:
        return self.EPOCH + self.t

    def sleep(self, seconds: float) -> None:
        self.t += seconds
