"""One log replayed to files: the job the CLI runs for a log and a fleet worker runs per log.

Outputs in ``out``: ``summary.json``, ``cycles.parquet`` (``cycles_<N>bit.parquet`` for
an emulated resolution), ``replay.csv`` when asked (``replay_<N>bit.csv``), ``replay.png``
(downsampled to :data:`~fpev_can.replay.output.PLOT_POINTS` cycles). The log is read,
replayed and written in chunks: memory stays flat with the log's length.
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from fpev_can import jsonio
from fpev_can.logio.candump import CHUNK_BYTES
from fpev_can.nodes.setup import Setup
from fpev_can.replay.engine import LogReplay
from fpev_can.replay.output import CsvSink, Downsampled, ParquetSink, Tee
from fpev_can.replay.source import LogChunks
from fpev_can.vehicles.protocol import Protocol

SUMMARY_FILE = "summary.json"


@dataclass
class ReplayOptions:
    """What to replay and what to write; plain data, so a worker process can take it."""

    mode: str = "estimate"
    #: The emulated encoder a fleet worker builds its setup with
    #: (:func:`~fpev_can.nodes.setup.load_setup`); a replay itself takes the setup's.
    emulate_bits: int | None = None
    emulate_cutoff_hz: float | None = None
    fmt: str | None = None
    csv: bool = True
    plot: bool = True
    #: Per-cycle Parquet of the full-resolution lane; default ``out/cycles.parquet``.
    cycles_path: str | None = None
    #: The one channel to replay (needed for a log with several).
    channel: str | None = None


def output_names(setup: Setup) -> list[str]:
    """File name suffixes of the lanes' outputs (full resolution first)."""
    bits = setup.emulate_bits
    return [""] + ([f"_{bits}bit"] if bits is not None else [])


def check_output_dir(out: str | Path, what: str) -> None:
    """Make sure ``out`` is, or can be made, a writable folder: before any work.

    Raises :class:`~fpev_can.errors.FpevError` naming ``what`` (the option) and the reason.
    """
    from fpev_can.errors import FpevError

    out = Path(out)
    if out.exists() and not out.is_dir():
        raise FpevError(f"{what} {out}: exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=out):
            pass
    except OSError as exc:
        raise FpevError(f"{what} {out}: cannot write there: {exc.strerror or exc}") from exc


def check_options(setup: Setup, opts: ReplayOptions) -> None:
    """Refuse options the profile cannot take (shadow mode on an observe-only profile,
    an emulated resolution it has no encoder for, ...), before any log is read: the
    replay's own set-up, on no log. Raises :class:`~fpev_can.errors.ConfigError`."""
    from fpev_can.replay.output import Series

    n = setup.protocol.n
    LogReplay(setup, mode=opts.mode, sinks=[Series("", n), Series("", n)], channel=opts.channel)


def replay_log(
    path: str | Path,
    setup: Setup,
    out: str | Path,
    opts: ReplayOptions | None = None,
    *,
    read_progress: Callable[[int, int], None] | None = None,
    frame_progress: Callable[[int], None] | None = None,
    annotate: dict | None = None,
    chunk_bytes: int = CHUNK_BYTES,
    flush_cycles: int = 1 << 13,
    time_limit_s: float | None = None,
) -> dict:
    """Replay the log at ``path`` into ``out``; returns the summary (also in summary.json),
    with the entries of ``annotate`` added. The log is read ``chunk_bytes`` at a time
    (text formats; others 65536 frames) and results written every ``flush_cycles`` cycles.

    Raises :class:`~fpev_can.errors.FpevError` for a log that cannot be read at all, and
    :class:`~fpev_can.replay.source.LogTimeout` once the replay has run ``time_limit_s``
    seconds (a pipe or FIFO that sends nothing included).
    """
    from fpev_can.errors import FpevError

    opts = opts or ReplayOptions()
    out = Path(out)
    check_output_dir(out, "output folder")
    deadline = None if time_limit_s is None else time.monotonic() + time_limit_s
    chunks = LogChunks(
        path, fmt=opts.fmt, progress=read_progress, chunk_bytes=chunk_bytes, deadline=deadline
    )
    if chunks.missing:
        raise FpevError(f"{path}: {chunks.report.error}")
    n = setup.protocol.n
    sinks, plots, files = _open_sinks(opts, output_names(setup), out, n)
    replay = LogReplay(
        setup,
        mode=opts.mode,
        sinks=sinks,
        flush_cycles=flush_cycles,
        progress=frame_progress,
        channel=opts.channel,
    )
    for frames in chunks:
        replay.feed(frames)
    report = chunks.report
    if report.error and not report.frames:
        raise FpevError(f"{path}: {report.error}")
    summary = replay.finish(report)
    summary["read_error"] = report.error
    summary["notes"] = list(report.notes)
    for tee in sinks:
        tee.close(n)
    summary["outputs"] = [str(f) for f in files]
    if opts.plot and summary["frames_used"]:
        for plot, lane in zip(plots, replay.lanes, strict=False):
            if plot is not None:
                plot.label = lane.label
        png = out / "replay.png"
        _plot(
            plots,
            png,
            setup.protocol,
            summary,
            f"replay of {Path(path).name} ({opts.mode})",
            setup.cfg.estimator.sample_time_s,
        )
        summary["outputs"].append(str(png))
    summary.update(annotate or {})
    (out / SUMMARY_FILE).write_text(jsonio.dumps(summary, indent=2) + "\n")
    return summary


def _open_sinks(
    opts: ReplayOptions, names: list[str], out: Path, n: int
) -> tuple[list[Tee], list[Downsampled | None], list[Path]]:
    """One output per replay lane (see :func:`output_names`): its Parquet table, its CSV
    and its plot buffer when asked for; also the files written, in order."""
    files: list[Path] = []
    sinks: list[Tee] = []
    plots: list[Downsampled | None] = []
    for i, suffix in enumerate(names):
        parquet = (
            Path(opts.cycles_path)
            if (i == 0 and opts.cycles_path)
            else out / f"cycles{suffix}.parquet"
        )
        csv = CsvSink(out / f"replay{suffix}.csv") if opts.csv else None
        plot = Downsampled("", n) if opts.plot else None
        sinks.append(Tee(ParquetSink(parquet), csv, plot))
        plots.append(plot)
        files += [parquet] + ([csv.path] if csv else [])
    return sinks, plots, files


def _plot(
    plots: list, png: Path, proto: Protocol, summary: dict, title: str, sample_time_s: float
) -> None:
    """replay.png: against the car's own speed where the profile binds it, else the
    wheel's estimates of every lane."""
    from fpev_can.report.plots import plot_replay, plot_speed_reference

    if proto.inputs.reference_speed is not None and plots[0] is not None:
        rmse = summary.get("speed_ref_rmse_mps")
        plot_speed_reference(
            plots[0],
            png,
            proto.wheel_names,
            title + (f", speed rmse {rmse:.3f} m/s" if rmse is not None else ""),
            ref_label=f"{summary['speed_ref_signal']} x {summary['speed_ref_scale']:g}",
        )
    else:
        plot_replay(plots, png, title=title, sample_time_s=sample_time_s)
