"""Replay benchmark: read_log + replay_frames against python-can's LogReader + cantools."""

from __future__ import annotations

import contextlib
import time
from pathlib import Path
from typing import Any

import can

from fpev_can.bench.stats import frozen_gc
from fpev_can.nodes.setup import Setup

#: Frames per second on the four-wheel 1 kHz bus (5 sensor frames per cycle, DRIVER_REQ
#: at 200 Hz, TORQUE_CMD at 1 kHz, CTRL_STATUS and CTRL_SLIP at 100 Hz).
BUS_FRAMES_PER_S = 6400.0


def bench_replay(path: Path, setup: Setup, *, repeat: int = 2) -> dict[str, Any]:
    """read_log + replay_frames (estimate) against python-can LogReader + cantools."""
    from fpev_can.logio import read_log
    from fpev_can.replay import replay_frames

    best_read = best_replay = best_total = float("inf")
    frames = report = None
    clock = time.perf_counter
    for _ in range(max(1, repeat)):
        frozen_gc()
        t0 = clock()
        frames, report = read_log(path)
        t1 = clock()
        res = replay_frames(frames, report, setup, mode="estimate")
        t2 = clock()
        best_read, best_replay = min(best_read, t1 - t0), min(best_replay, t2 - t1)
        best_total = min(best_total, t2 - t0)
        del res
    assert frames is not None  # the loop ran at least once
    n = len(frames)
    db = setup.protocol.codec.db
    decode_message = db.decode_message
    frozen_gc()
    t0 = clock()
    count = 0
    for msg in can.LogReader(path):
        with contextlib.suppress(KeyError):
            decode_message(msg.arbitration_id, msg.data, decode_choices=False)
        count += 1
    t_base = clock() - t0
    per_s = n / best_total
    base = count / t_base
    return {
        "replay_frames_per_s": round(per_s),
        "replay_core_frames_per_s": round(n / best_replay),
        "read_log_frames_per_s": round(n / best_read),
        "replay_baseline_frames_per_s": round(base),
        "replay_speedup_vs_baseline": round(per_s / base, 2),
        "replay_realtime_factor": round(per_s / BUS_FRAMES_PER_S, 1),
        "replay_log": {"path": str(path), "frames": n, "baseline_frames": count, "repeat": repeat},
    }
