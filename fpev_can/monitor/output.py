"""The monitor for scripts and CI: figures as JSON lines, or one snapshot of the screen."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO

from textual.pilot import Pilot

from fpev_can import jsonio
from fpev_can.monitor.app import MonitorApp
from fpev_can.monitor.model import MonitorModel
from fpev_can.monitor.sources import BusListener, LogPlayer

#: Terminal size of a snapshot (columns, rows).
SNAPSHOT_SIZE = (160, 50)
POLL_S = 0.05


def run_json(
    source: LogPlayer | BusListener,
    model: MonitorModel,
    out: IO[str],
    *,
    duration_s: float | None = None,
    stop: Callable[[], bool] = lambda: False,
) -> int:
    """Print the figures as one JSON object per second of input, until the log ends,
    ``duration_s`` seconds of input have passed or ``stop()`` is true."""
    is_log = isinstance(source, LogPlayer)
    start = time.monotonic()
    last, next_emit, emitted_at = start, 1.0, None

    def emit(now: float | None, elapsed: float) -> None:
        nonlocal emitted_at
        out.write(jsonio.dumps(model.figures(now).as_dict()) + "\n")
        out.flush()
        emitted_at = elapsed

    while not stop():
        t = time.monotonic()
        for f in source.poll(t - last):
            model.feed(f.t, f.can_id, f.data, f.is_extended, f.is_fd)
        last = t
        if isinstance(source, LogPlayer):
            elapsed, now = source.elapsed, source.position
        else:
            elapsed, now = t - start, time.time()
        if duration_s is not None and elapsed >= duration_s:
            emit(now, elapsed)
            return 0
        if elapsed >= next_emit:
            emit(now, elapsed)
            next_emit = int(elapsed) + 1.0
        if is_log and source.finished:
            if emitted_at != elapsed:  # the last, partial second
                emit(now, elapsed)
            return 0
        time.sleep(POLL_S)
    return 0


def run_snapshot(app: MonitorApp, after_s: float, out: IO[str], svg: Path | None = None) -> int:
    """Run ``app`` headless, take ``after_s`` seconds of input, print the screen as text
    (and write it as SVG to ``svg``), exit 0."""
    result: dict[str, str] = {}

    async def pilot_script(pilot: Pilot) -> None:
        if isinstance(app.source, LogPlayer):
            app.ticking = False  # the log jumps to after_s; no wall-clock playing
            app.play_to(after_s)
        else:
            await asyncio.sleep(after_s)
            app.ticking = False
            app.refresh_figures()
        await pilot.pause()
        await asyncio.sleep(0.1)  # let the plot widget draw at its size
        await pilot.pause()
        result["text"] = app.screen_text()
        if svg is not None:
            result["svg"] = app.export_screenshot(title="fpev-can monitor")
        app.exit()

    app.run(headless=True, size=SNAPSHOT_SIZE, auto_pilot=pilot_script)
    if "text" not in result:
        raise RuntimeError("the monitor exited before its snapshot was taken")
    out.write(result["text"] + "\n")
    if svg is not None:
        svg.parent.mkdir(parents=True, exist_ok=True)
        svg.write_text(result["svg"], encoding="utf-8")
    return 0
