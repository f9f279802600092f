"""Replay CAN logs through the estimator (and, in shadow mode, the controller).

One log: reads candump -L and default candump text, and every format python-can's
LogReader reads (.asc, .blf, .trc, .csv, .mf4), in chunks; writes DIR/summary.json,
DIR/cycles.parquet, DIR/replay.csv (``--no-csv`` to skip) and DIR/replay.png. Many logs
(several paths, a folder, a glob): each is replayed on its own, on a local process pool
or a Dask cluster, into DIR/<log name>/, with the table DIR/fleet.parquet (and .csv) and
the per-cycle results in DIR/cycles/log=<log name>/ (docs/fleet.md: how-to and schema).
Only data frames of one channel (``--channel`` when a log has several) in the DBC's frame
format are replayed; error, remote, 29-bit and CAN FD copies are counted. A pipe or FIFO
(``/dev/stdin``) is read as a stream of candump text. Exit status: 0 done; 1 nothing
usable in a log (no frame of the DBC's messages), a log failed, or in shadow mode a
torque frame differed from the recording; 2 bad input.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from fpev_can.commands._helpers import (
    add_config_argument,
    add_dbc_argument,
    add_vehicle_argument,
)

NAME = "replay"
HELP = "replay CAN logs offline: estimation, resolution emulation, process replay, fleets"
log = logging.getLogger("fpev_can.replay")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "logs",
        nargs="+",
        metavar="LOG",
        help="log files (candump -L, candump, .asc, .blf, .trc, ...), folders "
        "or glob patterns; more than one log replays a fleet",
    )
    add_config_argument(p)
    add_dbc_argument(p)
    add_vehicle_argument(p)
    p.add_argument(
        "--mode",
        choices=("estimate", "shadow"),
        default="estimate",
        help="estimate: estimator only; shadow: controller too, its torque "
        "frames compared with the recorded ones (default: %(default)s)",
    )
    p.add_argument(
        "--emulate-bits",
        type=int,
        default=None,
        metavar="N",
        help="also run on the load-side encoder reduced to N bits, side by side",
    )
    p.add_argument(
        "--emulate-cutoff",
        type=float,
        default=None,
        metavar="HZ",
        help="cutoff for the emulated resolution (default: the paper's for 12 bit, "
        "else scaled as 2^(n/2))",
    )
    p.add_argument(
        "--channel",
        default=None,
        metavar="NAME",
        help="replay the frames of this channel (e.g. can0) only; needed when a "
        "log holds more than one",
    )
    p.add_argument(
        "--format",
        dest="fmt",
        default=None,
        help="force the log format (default: from suffix and content)",
    )
    p.add_argument(
        "--out", type=Path, default=Path("out/replay"), help="output folder (default: %(default)s)"
    )
    p.add_argument(
        "--csv",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="write replay.csv beside cycles.parquet (default: yes for one log, no for a fleet)",
    )
    p.add_argument(
        "--plot",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="write replay.png (default: yes)",
    )
    _add_fleet_arguments(p)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _add_fleet_arguments(p: argparse.ArgumentParser) -> None:
    """Where a fleet runs and how long a log may take."""
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="N",
        help="fleet: local worker processes (default: CPU count; 1: this process)",
    )
    p.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDR",
        help="fleet: a Dask scheduler address, e.g. tcp://host:8786",
    )
    p.add_argument(
        "--log-timeout",
        type=float,
        default=None,
        metavar="S",
        help="fleet: a log that takes longer than S seconds (a FIFO nobody writes to) "
        "fails, the others go on (default: 600; 0: no limit)",
    )


def run(args: argparse.Namespace) -> int:
    import math

    from fpev_can.errors import FpevError
    from fpev_can.nodes.setup import load_setup
    from fpev_can.replay import ReplayOptions
    from fpev_can.replay.fleet import find_logs
    from fpev_can.replay.job import check_options, check_output_dir

    setup = load_setup(
        args.config,
        vehicle=args.vehicle,
        dbc=args.dbc,
        emulate_bits=args.emulate_bits,
        emulate_cutoff_hz=args.emulate_cutoff,
    )
    if args.workers is not None and args.workers < 1:
        raise FpevError(f"--workers {args.workers}: must be at least 1")
    if args.log_timeout is not None and not (
        math.isfinite(args.log_timeout) and args.log_timeout >= 0
    ):
        raise FpevError(f"--log-timeout {args.log_timeout:g}: must be 0 (no limit) or more")
    logs, single = find_logs(args.logs, args.out)
    check_output_dir(args.out, "--out")
    opts = ReplayOptions(
        mode=args.mode,
        emulate_bits=setup.emulate_bits,
        emulate_cutoff_hz=setup.emulate_cutoff_hz,
        fmt=args.fmt,
        channel=args.channel,
        csv=single if args.csv is None else args.csv,
        plot=args.plot,
    )
    check_options(setup, opts)  # once, before any work: exit 2
    show = not args.no_progress and sys.stderr.isatty()
    if single:
        return _one(logs[0], setup, args, opts, show)
    return _fleet(logs, setup, args, opts, show)


def _one(path: Path, setup, args: argparse.Namespace, opts, show: bool) -> int:
    from tqdm import tqdm

    from fpev_can.replay import replay_log

    with tqdm(
        total=None, unit="B", unit_scale=True, desc="replay", disable=not show, leave=False
    ) as bar:

        def on_read(done: int, total: int) -> None:
            bar.total = total
            bar.update(done - bar.n)

        s = replay_log(path, setup, args.out, opts, read_progress=on_read)
    for b in s["bad_lines"][:10]:
        log.warning("%s:%d: %s: %r", path, b["line"], b["reason"], b["text"])
    if s["bad_line_count"] > 10:
        log.warning("%s: %d more bad lines (see summary.json)", path, s["bad_line_count"] - 10)
    print(
        f"{path}: {s['frames_read']} frames read, {s['frames_used']} used, "
        f"{s['cycles']} cycles, {s['bad_line_count']} bad lines, "
        f"{len(s['unknown_ids'])} unknown IDs, {s['crc_errors']} CRC errors, "
        f"{s['counter_errors']} counter errors, {s['gap_count']} gaps, "
        f"{s['duration_s']:.3f} s"
    )
    _warn_input(path, s)
    _warn_accel(path, setup.protocol, args.channel)
    if s["frames_used"] == 0:
        wrong = s["ignored_frames"].get("wrong_format", 0)
        if wrong:
            print(
                f"{path}: {wrong} frames carry the DBC's IDs in another frame format "
                f"(29-bit or CAN FD, not the DBC's); none was replayed",
                file=sys.stderr,
            )
        seen = ", ".join(f"{k} ({v})" for k, v in list(s["unknown_ids"].items())[:8])
        print(
            f"{path}: nothing usable: none of the DBC's messages "
            f"({', '.join(f'0x{i:03X}' for i in setup.protocol.rx_ids)}) is in the log; "
            f"IDs seen: {seen}{' ...' if len(s['unknown_ids']) > 8 else ''}",
            file=sys.stderr,
        )
        return 1
    print(f"wrote {', '.join(s['outputs'])}, {args.out / 'summary.json'}")
    if args.mode == "shadow":
        pr = s["process_replay"]
        print(
            f"process replay: {pr['matched']}/{pr['recorded']} torque frames match"
            + ("" if pr["all_matched"] else f"; first mismatch: {pr['first_mismatch']}")
        )
        return 0 if pr["all_matched"] else 1
    return 0


def _warn_accel(path: Path, proto, channel: str | None) -> None:
    """The acceleration signal against the wheels' own acceleration (a wheel-speed profile,
    a log file): a wrong sign or scale of ``inputs.accel_x`` is a warning naming the key.
    The file is read once more for it (:func:`fpev_can.nodes.log_check.accel_fit`)."""
    if not path.is_file() or any(w.speed is None for w in proto.wheels):
        return
    import numpy as np

    from fpev_can.logio.reader import read_log
    from fpev_can.nodes.log_check import accel_findings, accel_fit

    frames, _ = read_log(path)
    if channel is not None and channel in frames.channel_names:
        frames = frames.take(np.flatnonzero(frames.channel == frames.channel_names.index(channel)))
    for f in accel_findings(proto, accel_fit(proto, frames)):
        log.warning("%s: %s: %s (%s)", path, f.key, f.message, f.fix)


def _warn_input(path: Path, s: dict) -> None:
    """Say what the replay left out or could not read."""
    if s.get("read_error"):
        log.warning("%s: %s (the replay covers the frames before)", path, s["read_error"])
    ignored = s["ignored_frames"]
    if ignored:
        log.warning(
            "%s: frames not replayed: %s",
            path,
            ", ".join(f"{n} {kind.replace('_', ' ')}" for kind, n in ignored.items()),
        )
    if s["out_of_order"]:
        log.warning(
            "%s: %d timestamps go backwards (frames replayed in file order)",
            path,
            s["out_of_order"],
        )
    if s["foreign_torque_frames"]:
        log.warning(
            "%s: %d TORQUE_CMD frames the controller did not send (bad CRC or "
            "counter): replayed as another node's frames",
            path,
            s["foreign_torque_frames"],
        )


def _fleet(logs: list[Path], setup, args: argparse.Namespace, opts, show: bool) -> int:
    from fpev_can.replay.fleet import LOG_TIMEOUT_S, run_fleet

    limit = LOG_TIMEOUT_S if args.log_timeout is None else args.log_timeout or None
    res = run_fleet(
        logs,
        setup,
        args.out,
        opts,
        dbc=args.dbc,
        vehicle=args.vehicle,
        workers=args.workers,
        scheduler=args.scheduler,
        progress=show,
        log_timeout_s=limit,
    )
    removed = f", outputs of {len(res.removed)} logs no longer here removed" if res.removed else ""
    print(
        f"{len(logs)} logs: {res.ran} replayed, {res.skipped} already done, "
        f"{len(res.failed)} failed{removed}; wrote {', '.join(str(f) for f in res.files)}"
    )
    for name, err in res.failed[:10]:
        print(f"{name}: failed: {err}", file=sys.stderr)
    code = 0 if not res.failed else 1
    if args.mode == "shadow":
        for line in res.shadow_failures():
            print(line, file=sys.stderr)
            code = 1
    for name in res.unusable():
        print(f"{name}: nothing usable: none of the DBC's messages is in the log", file=sys.stderr)
        code = 1
    return code
