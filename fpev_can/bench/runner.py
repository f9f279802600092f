"""All the benchmarks in one run, their options and targets."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Any

from fpev_can.bench.closed_loop import BASELINE_SWITCH_INTERVAL_S, SWITCH_INTERVAL_S, closed_loop
from fpev_can.bench.codec import bench_codec
from fpev_can.bench.cycle import bench_cycle
from fpev_can.bench.machine import loadavg, machine_info, source_state
from fpev_can.bench.replay import bench_replay
from fpev_can.bench.stream import load_stream, stream_log
from fpev_can.config import Config
from fpev_can.nodes.protocol import Protocol

log = logging.getLogger(__name__)

#: Targets, by JSON key (see docs/bench.md).
TARGETS = {
    "codec_speedup_vs_cantools": 5.0,          # at least
    "cycle_compute_us.p50": 50.0,              # at most
    "cycle_compute_us.p999": 250.0,            # at most
    "closed_loop.deadline_misses": 0,          # at most, in 60 s
    "replay_frames_per_s": 300_000.0,          # at least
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

    @classmethod
    def make(cls, duration_s: float | None, quick: bool, **kw: Any) -> BenchOptions:
        """Defaults (short ones with ``quick``), then every keyword that is not None."""
        if quick:
            o = cls(duration_s=duration_s if duration_s is not None else 1.0, quick=True,
                    stream_s=2.0, baseline_loop_s=0.5, passes=1, repeat=2)
        else:
            o = cls(duration_s=duration_s if duration_s is not None else 60.0)
        for k, v in kw.items():
            if v is not None:
                setattr(o, k, v)
        o.baseline_loop_s = min(o.baseline_loop_s, o.duration_s)
        return o


def run_all(cfg: Config, proto: Protocol, opts: BenchOptions) -> dict[str, Any]:
    """Every benchmark, the targets and which were met, as one JSON-ready dict."""
    ts = cfg.estimator.sample_time_s
    t_all = time.perf_counter()
    result: dict[str, Any] = {"machine": machine_info(), "source": source_state(),
                              "options": {k: getattr(opts, k) for k in opts.__dataclass_fields__}}
    log.info("input stream: %.0f s of the lockstep closed loop (%s)", opts.stream_s, cfg.name)
    path, cached = stream_log(cfg, proto, int(round(opts.stream_s / ts)), use_cache=opts.use_cache)
    stream = load_stream(path, cfg, proto)
    result["stream"] = {"path": str(path), "cached": cached, "cycles": len(stream),
                        "frames": stream.frames_in_log,
                        "scenario": "launch on ice, 300 Nm per wheel, slip control "
                                    "from 0.05 s (the config's scenario, extended)"}
    log.info("codec")
    result.update(bench_codec(stream, proto, repeat=opts.repeat))
    log.info("cycle: core.step, station, cantools baseline (%d cycles x %d)", len(stream),
             opts.passes)
    result.update(bench_cycle(cfg, proto, stream, opts.passes))
    log.info("replay throughput over %s", path.name)
    result.update(bench_replay(path, cfg, proto, repeat=1 if opts.quick else 2))
    del stream
    if not opts.skip_loop:
        prio = cfg.service.rt_priority if opts.realtime else None
        result["closed_loop"] = closed_loop(cfg, proto, opts.duration_s,
                                            switch_interval_s=opts.switch_interval_s,
                                            realtime_priority=prio)
        if opts.baseline_loop_s > 0:
            result["closed_loop_baseline"] = closed_loop(
                cfg, proto, opts.baseline_loop_s,
                switch_interval_s=BASELINE_SWITCH_INTERVAL_S,
                label=f"closed loop baseline (switch interval {BASELINE_SWITCH_INTERVAL_S} s)",
                realtime_priority=prio)
    result["targets"] = dict(TARGETS)
    result["met"] = targets_met(result)
    result["machine"]["loadavg_after"] = loadavg()
    result["wall_time_s"] = round(time.perf_counter() - t_all, 1)
    return result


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

