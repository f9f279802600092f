"""All the benchmarks in one run, their options and targets."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fpev_can import compiled
from fpev_can.bench.closed_loop import BASELINE_SWITCH_INTERVAL_S, SWITCH_INTERVAL_S, closed_loop
from fpev_can.bench.codec import bench_codec
from fpev_can.bench.cycle import bench_cycle
from fpev_can.bench.machine import loadavg, machine_info, source_state
from fpev_can.bench.replay import bench_replay
from fpev_can.bench.stream import load_stream, stream_log
from fpev_can.bench.two_process import closed_loop_two_process
from fpev_can.nodes.setup import Setup

log = logging.getLogger(__name__)

#: The benchmarks, in the order they run (``fpev-can bench --only``).
BENCHMARKS = ("codec", "cycle", "replay", "closed_loop", "closed_loop_two_process")
#: Those that run the 1 kHz closed loop (``--no-loop`` skips them).
LOOPS = ("closed_loop", "closed_loop_two_process")
#: Those that run over the recorded input stream.
STREAM_BENCHMARKS = ("codec", "cycle", "replay")

#: Targets, by JSON key (see docs/bench.md).
TARGETS = {
    "codec_speedup_vs_cantools": 8.0,  # at least (issue 21)
    "cycle_compute_us.p50": 50.0,  # at most
    "cycle_compute_us.p999": 250.0,  # at most
    "cycle_adaptive_target_us.p50": 50.0,  # at most
    "adaptive_target.us_per_wheel": 5.0,  # at most
    "closed_loop.deadline_misses": 0,  # at most, in 60 s
    "closed_loop_two_process.deadline_misses": 0,  # at most, in 60 s
    "closed_loop_two_process.latency_us.p99": 300.0,  # at most
    "replay_frames_per_s": 600_000.0,  # at least, compiled (issue 21)
}


@dataclass
class BenchOptions:
    """What :func:`run_all` runs, and for how long (``fpev-can bench``'s options)."""

    duration_s: float = 60.0
    quick: bool = False
    stream_s: float = 20.0
    baseline_loop_s: float = 10.0
    switch_interval_s: float = SWITCH_INTERVAL_S
    passes: int = 3
    repeat: int = 5
    use_cache: bool = True
    skip_loop: bool = False
    realtime: bool = False
    only: tuple[str, ...] = ()
    config_path: str | None = None
    #: Where to keep the two-process loop's node files (None: deleted after the run).
    keep_path: str | None = None

    def wants(self, name: str) -> bool:
        """Whether benchmark ``name`` (one of :data:`BENCHMARKS`) runs."""
        if name in LOOPS and self.skip_loop:
            return False
        return not self.only or name in self.only

    @classmethod
    def make(cls, duration_s: float | None, quick: bool, **kw: Any) -> BenchOptions:
        """Defaults (short ones with ``quick``), then every keyword that is not None."""
        if quick:
            o = cls(
                duration_s=duration_s if duration_s is not None else 1.0,
                quick=True,
                stream_s=2.0,
                baseline_loop_s=0.5,
                passes=1,
                repeat=2,
            )
        else:
            o = cls(duration_s=duration_s if duration_s is not None else 60.0)
        for k, v in kw.items():
            if v is not None:
                setattr(o, k, v)
        o.baseline_loop_s = min(o.baseline_loop_s, o.duration_s)
        return o


def run_all(
    setup: Setup, opts: BenchOptions, progress: Callable[[str], None] | None = None
) -> dict[str, Any]:
    """Every benchmark (or those of ``opts.only``), the targets and which were met, as
    one JSON-ready dict.

    ``progress(stage)`` is called as each of :func:`stages` begins (e.g. a progress bar).
    """
    stage = progress or (lambda _name: None)
    t_all = time.perf_counter()
    if not compiled.active:
        log.warning("the per-cycle modules run interpreted (%s): slower figures", compiled.reason)
    result: dict[str, Any] = {
        "machine": machine_info(),
        "source": source_state(),
        "options": {k: getattr(opts, k) for k in opts.__dataclass_fields__},
    }
    if any(opts.wants(b) for b in STREAM_BENCHMARKS):
        _stream_benchmarks(setup, opts, result, stage)
    if opts.wants("closed_loop"):
        prio = setup.cfg.service.rt_priority if opts.realtime else None
        stage("closed loop")
        result["closed_loop"] = closed_loop(
            setup,
            opts.duration_s,
            switch_interval_s=opts.switch_interval_s,
            realtime_priority=prio,
        )
        if opts.baseline_loop_s > 0:
            stage("closed loop baseline")
            result["closed_loop_baseline"] = closed_loop(
                setup,
                opts.baseline_loop_s,
                switch_interval_s=BASELINE_SWITCH_INTERVAL_S,
                label=f"closed loop baseline (switch interval {BASELINE_SWITCH_INTERVAL_S} s)",
                realtime_priority=prio,
            )
    if opts.wants("closed_loop_two_process"):
        stage("closed loop, two processes")
        result["closed_loop_two_process"] = closed_loop_two_process(
            opts.duration_s,
            config=Path(opts.config_path) if opts.config_path else None,
            warmup_s=0.1 if opts.quick else 0.5,
            realtime=opts.realtime,
            pin=opts.realtime,
            keep=Path(opts.keep_path) if opts.keep_path else None,
        )
    result["targets"] = dict(TARGETS)
    result["met"] = targets_met(result)
    result["machine"]["loadavg_after"] = loadavg()
    result["wall_time_s"] = round(time.perf_counter() - t_all, 1)
    return result


def stages(opts: BenchOptions) -> list[str]:
    """The stages :func:`run_all` goes through with ``opts``, in order."""
    names = [b for b in STREAM_BENCHMARKS if opts.wants(b)]
    if names:
        names.insert(0, "input stream")
    if opts.wants("closed_loop"):
        names += ["closed loop"] + (["closed loop baseline"] if opts.baseline_loop_s > 0 else [])
    if opts.wants("closed_loop_two_process"):
        names.append("closed loop, two processes")
    return names


def _stream_benchmarks(
    setup: Setup,
    opts: BenchOptions,
    result: dict[str, Any],
    stage: Callable[[str], None],
) -> None:
    """Codec, cycle and replay, over one recorded input stream (generated or cached)."""
    ts = setup.cfg.estimator.sample_time_s
    stage("input stream")
    log.info("input stream: %.0f s of the lockstep closed loop (%s)", opts.stream_s, setup.cfg.name)
    path, cached = stream_log(setup, int(round(opts.stream_s / ts)), use_cache=opts.use_cache)
    stream = load_stream(path, setup)
    result["stream"] = {
        "path": str(path),
        "cached": cached,
        "cycles": len(stream),
        "frames": stream.frames_in_log,
        "scenario": "launch on ice, 300 Nm per wheel, slip control "
        "from 0.05 s (the config's scenario, extended)",
    }
    if opts.wants("codec"):
        stage("codec")
        log.info("codec")
        result.update(bench_codec(stream, setup.protocol, repeat=opts.repeat))
    if opts.wants("cycle"):
        stage("cycle")
        log.info(
            "cycle: core.step, station, cantools baseline (%d cycles x %d)",
            len(stream),
            opts.passes,
        )
        result.update(bench_cycle(setup, stream, opts.passes))
    if opts.wants("replay"):
        stage("replay")
        log.info("replay throughput over %s", path.name)
        result.update(bench_replay(path, setup, repeat=1 if opts.quick else 2))


def _get(result: dict, dotted: str) -> Any:
    node: Any = result
    for part in dotted.split("."):
        if not isinstance(node, dict) or part not in node:
            return None
        node = node[part]
    return node


def targets_met(result: dict) -> dict[str, bool | None]:
    """Per target key: met, missed, or None when the result lacks the figure."""
    met: dict[str, bool | None] = {}
    for key, target in TARGETS.items():
        v = _get(result, key)
        if v is None:
            met[key] = None
        elif key.endswith(("speedup_vs_cantools", "frames_per_s")):
            met[key] = v >= target
        else:
            met[key] = v <= target
    return met
