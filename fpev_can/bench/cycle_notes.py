"""Per-cycle notes of a controller run (``fpev-can run --cycle-notes``): when each cycle
ended, whether it ran on its deadline, its latency; read back by the benchmarks."""

from __future__ import annotations

import array
import time
from pathlib import Path
from typing import Any

import numpy as np


class CycleNotes:
    """The controller's ``on_cycle``: when each cycle ended and whether it was a deadline
    cycle (called after ``node.cycle_latencies`` got the cycle's entry)."""

    def __init__(self) -> None:
        self.t = array.array("d")  # perf_counter at the end of each controller cycle
        self.late = array.array("d")  # 1.0 where the cycle was a deadline cycle
        self._last = 0

    def __call__(self, st: Any) -> None:
        self.t.append(time.perf_counter())
        d = st.stats.deadline_cycles
        self.late.append(1.0 if d != self._last else 0.0)
        self._last = d

    def save(self, path: Path, latency_us: array.array) -> None:
        """Write the notes and the node's per-cycle latencies as ``.npz`` (arrays
        ``cycle_end_s``, ``late``, ``latency_us``; read back by :meth:`load`)."""
        with open(path, "wb") as f:
            np.savez(
                f,
                cycle_end_s=np.frombuffer(self.t, dtype=float),
                late=np.frombuffer(self.late, dtype=float),
                latency_us=np.frombuffer(latency_us, dtype=float),
            )

    @staticmethod
    def load(path: Path) -> dict[str, np.ndarray]:
        """The arrays :meth:`save` wrote."""
        with np.load(path) as z:
            return {k: z[k] for k in ("cycle_end_s", "late", "latency_us")}
