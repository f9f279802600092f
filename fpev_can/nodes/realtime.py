"""Real-time options for the controller process (each warns and carries on if refused),
and the one rate keeper the nodes and the benchmark pace their loops with."""

from __future__ import annotations

import gc
import logging
import math
import os
import time
from collections.abc import Callable

log = logging.getLogger("fpev_can.realtime")

MCL_CURRENT, MCL_FUTURE = 1, 2


def apply_realtime(priority: int, cpu: int | None, *, lock_memory: bool = True) -> list[str]:
    """SCHED_FIFO at ``priority`` for the calling thread, CPU affinity, locked memory
    (process-wide, skipped with ``lock_memory`` False); return what was refused."""
    refused = []
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        log.info("SCHED_FIFO priority %d", priority)
    except (PermissionError, OSError, AttributeError) as exc:
        refused.append(f"SCHED_FIFO {priority}: {exc}")
    if cpu is not None:
        try:
            os.sched_setaffinity(0, {cpu})
            log.info("pinned to CPU %d", cpu)
        except (OSError, ValueError, AttributeError) as exc:
            refused.append(f"CPU affinity {cpu}: {exc}")
    if lock_memory:
        refused += _lock_memory()
    for item in refused:
        log.warning("real-time option not applied, running on without it: %s", item)
    return refused


def _lock_memory() -> list[str]:
    """mlockall(MCL_CURRENT | MCL_FUTURE); return what was refused."""
    refused = []
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
            refused.append(f"mlockall: {os.strerror(ctypes.get_errno())}")
        else:
            log.info("memory locked")
    except (OSError, AttributeError) as exc:
        refused.append(f"mlockall: {exc}")
    return refused


def freeze_gc() -> None:
    """Move everything allocated at start-up out of the collector's sight (gc.freeze)."""
    gc.collect()
    gc.freeze()


class RateKeeper:
    """An absolute schedule at a fixed period, after openpilot's ``Ratekeeper``
    (common/realtime.py): deadlines at ``start + k * period``, so a late frame counts a
    miss but does not push the frames after it (no drift). More than ``resync_after_s``
    behind, the schedule restarts from now instead of bursting to catch up.

    ``clock`` and ``sleep`` are injectable (``time.perf_counter`` and ``time.sleep`` by
    default), so the arithmetic is testable with a fake clock. Methods that take ``now``
    use it instead of reading the clock (a loop that has just read it passes it on).
    """

    def __init__(
        self,
        period_s: float,
        *,
        start_s: float | None = None,
        resync_after_s: float = math.inf,
        clock: Callable[[], float] = time.perf_counter,
        sleep: Callable[[float], object] = time.sleep,
    ) -> None:
        if not period_s > 0:
            raise ValueError(f"rate keeper period {period_s!r} s: must be positive")
        self.period_s = period_s
        self.resync_after_s = resync_after_s
        self._clock = clock
        self._sleep = sleep
        #: When the current frame should end.
        self.next_deadline = (clock() if start_s is None else start_s) + period_s
        self.frame = 0  #: frames closed so far
        self.missed = 0  #: frames closed after their deadline
        self.resyncs = 0  #: times the schedule restarted from now
        self.max_lag_s = 0.0  #: the latest any frame closed

    def remaining(self, now: float | None = None) -> float:
        """Seconds until the current deadline (negative when it has passed)."""
        return self.next_deadline - (self._clock() if now is None else now)

    def reset(self, start_s: float | None = None) -> None:
        """Restart the schedule: the current frame ends one period after ``start_s``."""
        self.next_deadline = (self._clock() if start_s is None else start_s) + self.period_s

    def monitor_time(self, now: float | None = None) -> bool:
        """Close the current frame without sleeping: count a miss if its deadline has
        passed, move the deadline one period on (or restart from ``now`` when more than
        ``resync_after_s`` behind). True when the frame was late."""
        now = self._clock() if now is None else now
        remaining = self.next_deadline - now
        self.frame += 1
        late = remaining < 0
        if late:
            self.missed += 1
            self.max_lag_s = max(self.max_lag_s, -remaining)
            if -remaining > self.resync_after_s:
                self.resyncs += 1
                self.next_deadline = now + self.period_s
                return True
        self.next_deadline += self.period_s
        return late

    def keep_time(self) -> bool:
        """Close the current frame (:meth:`monitor_time`) and, when it is early, sleep
        until its deadline. True when it was late."""
        deadline = self.next_deadline
        late = self.monitor_time()
        if not late:
            left = deadline - self._clock()
            if left > 0:
                self._sleep(left)
        return late
