"""The controller's cycle times: a fixed-size latency histogram, and per-cycle notes.

:class:`LatencyHistogram` keeps constant memory however long the service runs:
log-spaced bins of 2 % from 0.1 us to 100 s (about 1,050 counters); a percentile is read
to within 2 %, the maximum exactly. ``add`` is one ``log`` and one increment, so it
costs no more per cycle than appending to a list did, and nothing grows (under
``--realtime`` the process's memory is locked: a growing list was locked memory too).

:class:`CycleNotes` (``fpev-can run --cycle-notes``) records when each cycle ended, the
thread's CPU time and run-queue wait by then (``/proc/thread-self/schedstat``: the time
it was ready to run but had no CPU; one read of about 6 us a cycle), the frames the
receive checks rejected so far, whether it ran on its deadline and the frame set it ran
on (the number of its first frame among those the station was given, and its size:
the station's own sets, for the benchmarks to lay beside the frames), and every garbage
collection (its start, end and generation, from
``gc.callbacks``), for the benchmarks to read back and attribute each late cycle.
"""

from __future__ import annotations

import array
import gc
import math
import os
import time
from pathlib import Path
from typing import Any

import numpy as np


class LatencyHistogram:
    """Counts of latencies (microseconds) in log-spaced bins; percentiles and max."""

    __slots__ = ("lo", "ratio", "_log_lo", "_log_ratio", "counts", "n", "max")

    def __init__(self, lo_us: float = 0.1, hi_us: float = 1e8, ratio: float = 1.02) -> None:
        self.lo, self.ratio = lo_us, ratio
        self._log_lo, self._log_ratio = math.log(lo_us), math.log(ratio)
        bins = int(math.ceil((math.log(hi_us) - self._log_lo) / self._log_ratio)) + 1
        self.counts = np.zeros(bins, dtype=np.int64)
        self.n = 0
        self.max = 0.0

    def add(self, us: float) -> None:
        """Count one latency (below ``lo_us`` in the first bin, above ``hi_us`` the last)."""
        k = int((math.log(us) - self._log_lo) / self._log_ratio) + 1 if us > self.lo else 0
        counts = self.counts
        counts[k if k < len(counts) else -1] += 1
        self.n += 1
        if us > self.max:
            self.max = us

    def __len__(self) -> int:
        return self.n

    def percentile(self, q: float) -> float:
        """The ``q`` th percentile (0..100): the upper edge of its bin (at most ``max``)."""
        if not self.n:
            return 0.0
        rank = max(1, math.ceil(q / 100.0 * self.n))
        k = int(np.searchsorted(np.cumsum(self.counts), rank))
        return min(self.max, self.lo * self.ratio**k)

    def summary(self) -> dict[str, float]:
        """p50, p99, p99.9 and max, as the controller's summary reports them."""
        pct = {f"p{q:g}".replace(".", ""): self.percentile(q) for q in (50, 99, 99.9)}
        pct["max"] = self.max
        return pct


class CycleNotes:
    """The controller's ``on_cycle``: when each cycle ended, the thread's CPU time then
    and whether it was a deadline cycle (called after ``node.cycle_latencies`` got the
    cycle's entry); and, from :meth:`start_gc_notes` on, each garbage collection's span."""

    def __init__(self) -> None:
        self.t = array.array("d")  # perf_counter at the end of each controller cycle
        self.cpu = array.array("d")  # time.thread_time then
        self.wait = array.array("d")  # the thread's run-queue wait so far, s (0: unknown)
        self.rejected = array.array("d")  # frames the receive checks rejected so far
        self.late = array.array("d")  # 1.0 where the cycle was a deadline cycle
        self.set_began = array.array("d")  # its set's first frame: stats.frames_rx then
        self.set_size = array.array("d")  # the frames of its set (0: it ran on none)
        self.gc_start = array.array("d")  # perf_counter when each collection began
        self.gc_end = array.array("d")  # ... and ended
        self.gc_generation = array.array("d")
        self._last = 0
        self._gc_began = 0.0
        self._schedstat: int | None = None  # fd of the cycle thread's schedstat
        self._schedstat_tried = False

    def __call__(self, st: Any) -> None:
        self.t.append(time.perf_counter())
        self.cpu.append(time.thread_time())
        self.wait.append(self._run_queue_wait())
        self.rejected.append(float(_rejected(st)))
        d = st.stats.deadline_cycles
        self.late.append(1.0 if d != self._last else 0.0)
        self._last = d
        self.set_began.append(float(st.ran_set_began))
        self.set_size.append(float(st.ran_set_size))

    def _run_queue_wait(self) -> float:
        """Seconds this thread has waited for a CPU while ready to run (0.0 where the
        kernel does not say: no schedstat)."""
        if not self._schedstat_tried:  # opened by the thread that runs the cycles
            self._schedstat_tried = True
            try:
                self._schedstat = os.open("/proc/thread-self/schedstat", os.O_RDONLY)
            except OSError:
                self._schedstat = None
        if self._schedstat is None:
            return 0.0
        try:
            return int(os.pread(self._schedstat, 64, 0).split()[1]) / 1e9
        except (OSError, IndexError, ValueError):
            return 0.0

    def start_gc_notes(self) -> None:
        """Note every collection from now on (``gc.callbacks``), until :meth:`save`."""
        if self._on_gc not in gc.callbacks:
            gc.callbacks.append(self._on_gc)

    def _on_gc(self, phase: str, info: dict[str, int]) -> None:
        if phase == "start":
            self._gc_began = time.perf_counter()
        else:
            self.gc_start.append(self._gc_began)
            self.gc_end.append(time.perf_counter())
            self.gc_generation.append(float(info["generation"]))

    def save(self, path: Path, latency_us: array.array) -> None:
        """Write the notes and the node's per-cycle latencies as ``.npz`` (read back by
        :meth:`load`); the collections are no longer noted after it."""
        if self._on_gc in gc.callbacks:
            gc.callbacks.remove(self._on_gc)
        if self._schedstat is not None:
            os.close(self._schedstat)
            self._schedstat = None
        with open(path, "wb") as f:
            np.savez(
                f,
                cycle_end_s=np.frombuffer(self.t, dtype=float),
                cycle_cpu_s=np.frombuffer(self.cpu, dtype=float),
                cycle_wait_s=np.frombuffer(self.wait, dtype=float),
                rejected=np.frombuffer(self.rejected, dtype=float),
                late=np.frombuffer(self.late, dtype=float),
                set_began=np.frombuffer(self.set_began, dtype=float),
                set_size=np.frombuffer(self.set_size, dtype=float),
                latency_us=np.frombuffer(latency_us, dtype=float),
                gc_start_s=np.frombuffer(self.gc_start, dtype=float),
                gc_end_s=np.frombuffer(self.gc_end, dtype=float),
                gc_generation=np.frombuffer(self.gc_generation, dtype=float),
            )

    #: The arrays :meth:`save` writes.
    KEYS = (
        "cycle_end_s",
        "cycle_cpu_s",
        "cycle_wait_s",
        "rejected",
        "late",
        "set_began",
        "set_size",
        "latency_us",
        "gc_start_s",
        "gc_end_s",
        "gc_generation",
    )

    @staticmethod
    def load(path: Path) -> dict[str, np.ndarray]:
        """The arrays :meth:`save` wrote."""
        with np.load(path) as z:
            return {k: z[k] for k in CycleNotes.KEYS}


#: The receive checks' counts of rejected frames (:class:`fpev_can.canbus.rx.RxStats`):
#: a frame counted here never reached the cycle.
REJECTIONS = (
    "dlc_errors",
    "crc_errors",
    "counter_repeated",
    "counter_wrong",
    "range_errors",
    "stale_frames",
)


def _rejected(st: Any) -> int:
    """Frames the station's receive checks rejected so far (0 without checks)."""
    checks = getattr(st, "checks", None) or {}
    return sum(getattr(c.stats, k) for c in checks.values() for k in REJECTIONS)
