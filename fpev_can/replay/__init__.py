"""Offline replay of recorded CAN traffic through the same station code as live.

* :mod:`~fpev_can.replay.engine`: the state machine (modes, exit command), fed chunk by
  chunk;
* :mod:`~fpev_can.replay.shadow`: process replay, recorded against replayed torque frames;
* :mod:`~fpev_can.replay.reference`: the car's own speed signal against the estimate;
* :mod:`~fpev_can.replay.source`: a log read in chunks, its report built as it goes;
* :mod:`~fpev_can.replay.output`: per-cycle results to Parquet, CSV, memory, plots;
* :mod:`~fpev_can.replay.job`: one log to files (what the CLI and a fleet worker run);
* :mod:`~fpev_can.replay.fleet`: many logs on a process pool or a Dask cluster.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from fpev_can.logio.frames import Frames, ReadReport
from fpev_can.nodes.setup import Setup
from fpev_can.replay.engine import MODES, LogReplay
from fpev_can.replay.job import ReplayOptions, replay_log
from fpev_can.replay.output import Series, write_csv

__all__ = [
    "MODES",
    "LogReplay",
    "ReplayOptions",
    "ReplayResult",
    "Series",
    "replay_frames",
    "replay_log",
    "write_csv",
]


@dataclass
class ReplayResult:
    summary: dict
    series: list[Series]


def replay_frames(
    frames: Frames,
    report: ReadReport,
    setup: Setup,
    *,
    mode: str = "estimate",
    progress: Callable[[int], None] | None = None,
    channel: str | None = None,
) -> ReplayResult:
    """Replay frames already in memory (file order) with ``setup`` (two lanes when it
    emulates a coarser encoder); per-cycle results kept in memory."""
    n = setup.protocol.n
    series = [Series("", n), Series("", n)]
    replay = LogReplay(
        setup,
        mode=mode,
        sinks=series,
        progress=progress,
        channel=channel,
    )
    replay.feed(frames)
    summary = replay.finish(report)
    lanes = replay.lanes
    for s, lane in zip(series, lanes, strict=False):
        s.label = lane.label
    return ReplayResult(summary, series[: len(lanes)])
