"""Percentiles of microsecond samples and per-cycle wall and CPU time samples."""

from __future__ import annotations

import gc
import time
from typing import Any

import numpy as np


def percentiles(values_us: np.ndarray | list[float]) -> dict[str, float]:
    """p50, p99, p99.9 and max (and mean, count) of microsecond samples."""
    a = np.asarray(values_us, dtype=float)
    if not len(a):
        a = np.zeros(1)
    p50, p99, p999 = np.percentile(a, (50, 99, 99.9))
    return {
        "p50": round(float(p50), 2),
        "p99": round(float(p99), 2),
        "p999": round(float(p999), 2),
        "max": round(float(a.max()), 2),
        "mean": round(float(a.mean()), 2),
        "n": int(len(a)),
    }


def jitter(period_us: np.ndarray) -> dict[str, Any]:
    """A period's deviation from nominal (``period_us``: each period less the nominal, in
    microseconds): its standard deviation, 99th percentile and maximum of the absolute
    value, and how many periods."""
    a = np.abs(period_us)
    return {
        "std": round(float(np.std(period_us)), 2),
        "p99_abs": round(float(np.percentile(a, 99)), 2),
        "max_abs": round(float(np.max(a)), 2),
        "n": int(len(period_us)),
    }


def frozen_gc() -> None:
    gc.collect()
    gc.freeze()


def timer_overhead_ns(samples: int = 20000) -> float:
    """Median cost of one ``perf_counter_ns`` pair (what every per-cycle sample includes)."""
    clock = time.perf_counter_ns
    d = np.empty(samples)
    for k in range(samples):
        t0 = clock()
        d[k] = clock() - t0
    return float(np.median(d))


class Samples:
    """Per-cycle wall (``perf_counter_ns``) and thread CPU (``thread_time_ns``) times.

    The CPU clock is read outside the wall clock's pair, so the wall figure does not pay
    for it. A sample whose wall time exceeds its CPU time by more than ``PREEMPT_US`` was
    off the CPU for part of the cycle: another thread or process ran.
    """

    PREEMPT_US = 20.0

    def __init__(self, n: int) -> None:
        self.wall = np.empty(n)
        self.cpu = np.empty(n)
        self.k = 0

    def result(self) -> tuple[dict[str, Any], dict[str, Any]]:
        wall, cpu = self.wall[: self.k] / 1e3, self.cpu[: self.k] / 1e3
        off = wall - cpu
        w = percentiles(wall)
        w["preempted"] = int((off > self.PREEMPT_US).sum())
        return w, percentiles(cpu)
