"""The machine's own wake-up latency, measured beside a benchmark in the same run (see
:class:`StallProbe`)."""

from __future__ import annotations

import array
import logging
import os
import threading
import time
from typing import Any

import numpy as np

from fpev_can.bench.stats import percentiles

log = logging.getLogger(__name__)


class StallProbe:
    """The machine's own wake-up latency, in the same run: per CPU a thread of this
    (otherwise idle) process pinned to it sleeps to a 1 ms absolute schedule and notes how
    late it woke (SCHED_FIFO with ``realtime``). A late wake-up of a thread that has
    nothing to do but wake is the floor under any deadline on that CPU: the hypervisor
    or another task held the CPU."""

    def __init__(self, realtime: bool, period_s: float = 0.001) -> None:
        self.period_s = period_s
        self.realtime = realtime
        self._stop = threading.Event()
        cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else [None]
        self.late: dict[Any, array.array] = {c: array.array("d") for c in cpus}
        self.at: dict[Any, array.array] = {c: array.array("d") for c in cpus}
        self._threads = [
            threading.Thread(
                target=self._run, args=(c,), daemon=True, name=f"bench-stall-probe-{c}"
            )
            for c in cpus
        ]

    def start(self) -> None:
        for t in self._threads:
            t.start()

    def stop(self) -> None:
        """Stop the threads (any number of times; a probe never started has none)."""
        self._stop.set()
        for t in self._threads:
            if t.ident is not None:
                t.join(timeout=5)

    def _run(self, cpu: int | None) -> None:
        try:
            if cpu is not None:
                os.sched_setaffinity(0, {cpu})  # 0: the calling thread
            if self.realtime:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
        except (OSError, AttributeError) as exc:
            log.debug("stall probe on CPU %s: %s", cpu, exc)
        late, at, clock, period = self.late[cpu], self.at[cpu], time.perf_counter, self.period_s
        due = clock()
        while not self._stop.is_set():
            due += period
            left = due - clock()
            if left > 0:
                time.sleep(left)
            now = clock()
            if now - due > 10 * period:  # far behind (suspended): start again from now
                due = now
            late.append((now - due) * 1e6)
            at.append(due)

    def result(
        self, t_a: float, t_b: float, miss_abs: np.ndarray, stall_us: float
    ) -> dict[str, Any]:
        """Wake-up lateness per CPU in the window [t_a, t_b], the stalls longer than
        ``stall_us`` and how many of the misses had one (on any CPU) in the cycle
        before them."""
        out: dict[str, Any] = {
            "period_s": self.period_s,
            "stall_threshold_us": stall_us,
            "per_cpu": {},
        }
        for cpu in self.late:
            late = np.frombuffer(self.late[cpu], dtype=float)
            at = np.frombuffer(self.at[cpu], dtype=float)[: len(late)]
            lw = late[(at >= t_a) & (at <= t_b)]
            out["per_cpu"][str(cpu)] = {
                "wake_late_us": percentiles(lw),
                "stalls": int((lw > stall_us).sum()),
            }
        out["misses_with_a_stall"] = int(self.stalled(miss_abs, stall_us).sum())
        return out

    def stalled(self, miss_abs: np.ndarray, stall_us: float) -> np.ndarray:
        """Per miss (when its cycle ended, CLOCK_MONOTONIC): whether a wake-up later than
        ``stall_us`` on any CPU overlapped the 2 ms before it."""
        starts, ends = [], []
        for cpu in self.late:
            late = np.frombuffer(self.late[cpu], dtype=float)
            at = np.frombuffer(self.at[cpu], dtype=float)[: len(late)]
            big = late > stall_us
            starts.append(at[big])
            ends.append(at[big] + late[big] * 1e-6)
        s0, s1 = np.concatenate(starts), np.concatenate(ends)
        return np.array(
            [bool(((s0 <= m) & (s1 >= m - 2 * self.period_s)).any()) for m in miss_abs], dtype=bool
        )
