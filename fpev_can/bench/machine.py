"""What the machine did during a run: load and steal (/proc/stat), GC, context switches,
and its own wake-up latency measured beside a benchmark (:class:`StallProbe`)."""

from __future__ import annotations

import array
import contextlib
import itertools
import logging
import os
import platform
import subprocess
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import numpy as np

from fpev_can import compiled
from fpev_can.bench.stats import percentiles
from fpev_can.nodes.realtime import RateKeeper

log = logging.getLogger(__name__)


def machine_info() -> dict[str, Any]:
    """Interpreter, platform, CPUs, library versions and load average of this machine."""
    info: dict[str, Any] = {
        "python": platform.python_version(),
        "implementation": platform.python_implementation(),
        "platform": platform.platform(),
        "cpus": os.cpu_count(),
        "python_can": can.__version__,
        # the per-cycle modules compiled with mypyc, or why they run interpreted
        "compiled": compiled.active,
        "compiled_reason": compiled.reason,
    }
    try:
        import cantools

        info["cantools"] = cantools.__version__
    except (ImportError, AttributeError):
        pass
    with contextlib.suppress(OSError):
        info["loadavg"] = [round(x, 2) for x in os.getloadavg()]
    return info


class MachineLoad:
    """CPU use of the whole machine and of this process between creation and ``result``
    (from /proc/stat). ``others_cpus`` is what anything but this process took, the
    hypervisor's steal included; ``steal_cpus`` is the steal alone."""

    def __init__(self) -> None:
        self.t0, self.own0, self.stat0 = time.perf_counter(), time.process_time(), proc_stat()

    def result(self) -> dict[str, Any]:
        wall = time.perf_counter() - self.t0
        own = time.process_time() - self.own0
        stat = proc_stat()
        out: dict[str, Any] = {
            "wall_s": round(wall, 2),
            "own_cpus": round(own / wall, 2) if wall > 0 else None,
            "loadavg": loadavg(),
        }
        if stat and self.stat0:
            hz = os.sysconf("SC_CLK_TCK")
            d = [b - a for a, b in zip(self.stat0, stat, strict=True)]
            busy = (sum(d[:3]) + sum(d[5:8])) / hz  # user nice system, irq softirq steal
            out["machine_busy_cpus"] = round(busy / wall, 2)
            out["others_cpus"] = round(max(0.0, busy - own) / wall, 2)
            out["steal_cpus"] = round(d[7] / hz / wall, 3) if len(d) > 7 else None
        return out


def proc_stat() -> list[int] | None:
    """The machine's CPU time counters (first line of /proc/stat), None where unreadable."""
    try:
        with open("/proc/stat") as f:
            return [int(x) for x in f.readline().split()[1:]]
    except (OSError, ValueError):
        return None


class LoadSampler:
    """Machine load during a run: ``(perf_counter, /proc/stat counters, process_time)``
    in :attr:`samples` once a second from a thread of its own (the first at
    :meth:`start`, the last at :meth:`stop`), and ``progress(elapsed_s)`` called every
    ``progress_every_s``."""

    def __init__(
        self,
        progress: Callable[[float], None] | None = None,
        *,
        progress_every_s: float = 10.0,
        period_s: float = 1.0,
    ) -> None:
        self.samples: list[tuple[float, list[int] | None, float]] = []
        self._progress = progress
        self._progress_every_s = progress_every_s
        self._period_s = period_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="bench-load-sampler", daemon=True)

    @staticmethod
    def sample() -> tuple[float, list[int] | None, float]:
        return time.perf_counter(), proc_stat(), time.process_time()

    def start(self) -> None:
        self.samples.append(self.sample())
        self._thread.start()

    def stop(self) -> None:
        """Stop the thread and take the last sample (once; a sampler never started takes
        none)."""
        if self._stop.is_set() or self._thread.ident is None:
            self._stop.set()
            return
        self._stop.set()
        self._thread.join(timeout=5)
        self.samples.append(self.sample())

    def _run(self) -> None:
        t0 = time.perf_counter()
        tick = RateKeeper(self._period_s, sleep=self._stop.wait)
        report = RateKeeper(self._progress_every_s)
        while True:
            tick.keep_time()
            if self._stop.is_set():
                return
            self.samples.append(self.sample())
            if self._progress is not None and report.remaining() <= 0:
                report.monitor_time()
                self._progress(time.perf_counter() - t0)


def source_state() -> dict[str, Any]:
    """The git commit of the package and which of its files differ from it (the figures
    belong to the working tree, not necessarily to the commit)."""
    root = Path(__file__).resolve().parents[2]

    def git(*args: str) -> str:
        run = subprocess.run(
            ["git", *args], cwd=root, check=False, capture_output=True, text=True, timeout=5
        )
        return run.stdout

    try:
        commit = git("rev-parse", "--short", "HEAD").strip()
        status = git("status", "--porcelain", "--", "fpev_can")
    except (OSError, subprocess.SubprocessError):
        return {}
    return {
        "commit": commit or None,
        "modified": sorted(line[3:] for line in status.splitlines() if line[3:]),
    }


def loadavg() -> list[float]:
    """The 1, 5 and 15 minute load averages ([] where the system has none)."""
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return []


class GcWatch:
    """Collections per generation, their longest pause and when they ran (``gc.callbacks``)."""

    def __init__(self) -> None:
        self.count = [0, 0, 0]
        self.max_us = [0.0, 0.0, 0.0]
        self.spans = array.array("d")  # start, end, start, end, ...
        self._t0 = 0.0

    def __call__(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._t0 = time.perf_counter()
        else:
            t1 = time.perf_counter()
            g = info.get("generation", 0)
            self.count[g] += 1
            self.max_us[g] = max(self.max_us[g], (t1 - self._t0) * 1e6)
            self.spans.append(self._t0)
            self.spans.append(t1)

    def result(self) -> dict[str, Any]:
        return {"collections": list(self.count), "max_pause_us": [round(x, 1) for x in self.max_us]}


def misses_by_load(
    samples: list, miss_abs: np.ndarray, t_a: float, t_b: float, quiet: float = 0.25
) -> dict[str, Any]:
    """Deadline misses in the seconds when other processes and the hypervisor (steal)
    took less than ``quiet`` CPUs together, and in the others; one /proc/stat sample a
    second."""
    hz = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
    quiet_s = loaded_s = 0.0
    quiet_m = loaded_m = 0
    others = []
    for (t0, s0, c0), (t1, s1, c1) in itertools.pairwise(samples):
        lo, hi = max(t0, t_a), min(t1, t_b)
        if hi <= lo or not s0 or not s1:
            continue
        d = [b - a for a, b in zip(s0, s1, strict=True)]
        busy = (sum(d[:3]) + sum(d[5:8])) / hz  # steal (d[7]) included
        o = max(0.0, busy - (c1 - c0)) / (t1 - t0)
        others.append(round(o, 2))
        m = int(((miss_abs >= t0) & (miss_abs < t1)).sum())
        if o < quiet:
            quiet_s += hi - lo
            quiet_m += m
        else:
            loaded_s += hi - lo
            loaded_m += m
    return {
        "quiet_threshold_cpus": quiet,
        "quiet_s": round(quiet_s, 1),
        "quiet_misses": quiet_m,
        "loaded_s": round(loaded_s, 1),
        "loaded_misses": loaded_m,
        "others_cpus_per_s": others,
    }


def thread_switches() -> tuple[int, int]:
    """(voluntary, involuntary) context switches of the calling thread so far."""
    try:
        import resource

        ru = resource.getrusage(resource.RUSAGE_THREAD)
        return ru.ru_nvcsw, ru.ru_nivcsw
    except (ImportError, AttributeError, OSError):
        return 0, 0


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

    def save(self, path: Path) -> None:
        """Write each CPU's wake-ups (``due_<cpu>``: when it was due, CLOCK_MONOTONIC;
        ``late_us_<cpu>``: how late it woke) as ``.npz``."""
        arrays: dict[str, np.ndarray] = {}
        for cpu, late in self.late.items():
            lw = np.frombuffer(late, dtype=float)
            arrays[f"late_us_{cpu}"] = lw
            arrays[f"due_{cpu}"] = np.frombuffer(self.at[cpu], dtype=float)[: len(lw)]
        with open(path, "wb") as f:
            np.savez(f, **arrays)  # type: ignore[arg-type]  # (numpy: as allow_pickle)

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
