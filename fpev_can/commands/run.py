"""Run the controller service on a CAN bus (the vehicle PC's job).

Each cycle it collects the wheel encoder and accelerometer frames, estimates the slip
ratio, runs slip ratio control and sends TORQUE_CMD; CTRL_STATUS and CTRL_SLIP at 100 Hz.
SIGINT or SIGTERM sends a zero-torque command and exits 0; a run that never received a
valid frame exits 1. Every state change and fault is logged once, with wheel and reason.
Under systemd (Type=notify) it sends READY=1 once the bus is open and pets the watchdog
from its cycle (tools/fpev-can.service).
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from fpev_can import jsonio
from fpev_can.commands._helpers import (
    add_bus_arguments,
    add_node_arguments,
    bus_options,
)
from fpev_can.commands._outputs import check_output_file, positive_seconds
from fpev_can.errors import FpevError

if TYPE_CHECKING:
    from fpev_can.logio.writer import TrafficLog
    from fpev_can.nodes.controller import ControllerNode, ControllerSummary
    from fpev_can.nodes.events import ServiceReport
    from fpev_can.nodes.latency import CycleNotes
    from fpev_can.nodes.station import ControllerStation

NAME = "run"
HELP = "run the controller service on a CAN bus"
log = logging.getLogger("fpev_can.run")


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_bus_arguments(p)
    add_node_arguments(p)
    p.add_argument("--duration", type=positive_seconds, default=None, help="stop after S seconds")
    p.add_argument(
        "--realtime",
        action="store_true",
        help="SCHED_FIFO, CPU affinity, locked memory (warns if not permitted)",
    )
    p.add_argument(
        "--log-append",
        action="store_true",
        help="append to an existing --log file (.log, .blf, .csv, .txt, .db); without "
        "it an existing file is kept and the log goes to a numbered sibling (run.1.log)",
    )
    p.add_argument(
        "--log-max-bytes",
        type=int,
        default=0,
        metavar="N",
        help="rotate the --log file when it reaches N bytes (python-can's "
        "SizedRotatingLogger: .log, .asc, .blf, .csv, .txt); rotated files are named "
        "<name>_<time>_#<n><suffix>",
    )
    p.add_argument("--summary", type=Path, default=None, help="write the exit summary as JSON")
    p.add_argument(
        "--cycle-notes",
        type=Path,
        default=None,
        metavar="FILE",
        help="on exit, write when each cycle ended, its latency, whether it ran on its "
        "deadline, the thread's CPU time and run-queue wait, and every garbage collection "
        "(.npz, for fpev-can bench)",
    )


def run(args: argparse.Namespace) -> int:
    from fpev_can.nodes.controller import ControllerNode
    from fpev_can.nodes.events import ServiceReport
    from fpev_can.nodes.notify import SystemdNotifier
    from fpev_can.nodes.realtime import apply_realtime, freeze_gc
    from fpev_can.nodes.setup import bus_factory, bus_settings, check_lockstep, load_setup
    from fpev_can.nodes.station import ControllerStation

    check_output_file(args.log, "--log")
    check_output_file(args.summary, "--summary")
    setup = load_setup(args.config, vehicle=args.vehicle, dbc=args.dbc)
    cfg, proto = setup.cfg, setup.protocol
    if args.lockstep:
        check_lockstep(proto, "run --lockstep")
    station = ControllerStation(setup)
    settings = bus_settings(cfg, bus_options(args))
    factory = bus_factory(cfg, proto.rx_ids + proto.tx_ids, settings=settings)
    channel = str(settings["channel"] or settings["interface"])  # names the log's lines
    writer = _traffic_log(args, channel)
    bus = factory()
    notifier = SystemdNotifier()
    report = ServiceReport(
        station,
        status=sys.stdout if sys.stdout.isatty() else None,
        watchdog=notifier.watchdog if notifier.watchdog_every_s else None,
        watchdog_every_s=notifier.watchdog_every_s or 1.0,
    )
    on_cycle, notes = _cycle_hook(report, bool(args.cycle_notes))
    node = ControllerNode(
        station,
        bus,
        lockstep=args.lockstep,
        bus_factory=factory,
        log_writer=writer,
        on_cycle=on_cycle,
        on_idle=report.idle,
        keep_cycle_latencies=notes is not None,
    )

    def _stop(signum, _frame):
        log.info("signal %d: stopping", signum)
        node.stop.set()

    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    if args.realtime or cfg.service.realtime:
        apply_realtime(cfg.service.rt_priority, cfg.service.cpu)
    freeze_gc()
    if notes is not None:
        notes.start_gc_notes()  # the collections of the run, not the start-up's
    log.info(
        "controller up: %d wheels, %s %s, %s",
        proto.n,
        settings["interface"],
        channel,
        "lockstep" if args.lockstep else "wall clock",
    )
    notifier.ready(f"controller on {settings['interface']} {channel}")
    try:
        summary = node.run(args.duration)
    finally:
        notifier.stopping()
        report.close()
        if writer is not None:
            writer.close()
        node.bus.shutdown()
    return _report_exit(args, summary, node, notes)


def _traffic_log(args: argparse.Namespace, channel: str) -> TrafficLog | None:
    """The ``--log`` writer (None without ``--log``); an existing file is kept."""
    from fpev_can.logio.writer import TrafficLog

    if not args.log:
        if args.log_append or args.log_max_bytes:
            raise FpevError("--log-append and --log-max-bytes need --log FILE")
        return None
    writer = TrafficLog(
        args.log,
        channel=channel,
        existing="append" if args.log_append else "sibling",
        max_bytes=args.log_max_bytes,
    )
    if writer.moved:
        log.warning("--log %s exists (kept): writing the traffic log to %s", args.log, writer.path)
    else:
        log.info(
            "traffic log: %s%s%s",
            writer.path,
            " (appended)" if args.log_append else "",
            f" (rotated at {args.log_max_bytes} bytes)" if args.log_max_bytes else "",
        )
    return writer


def _cycle_hook(
    report: ServiceReport, with_notes: bool
) -> tuple[Callable[[ControllerStation], None], CycleNotes | None]:
    """What the node calls after each cycle: the service report, and the cycle notes of
    ``--cycle-notes`` (returned too, to be saved on exit) when asked for."""
    if not with_notes:
        return report.cycle, None
    from fpev_can.nodes.latency import CycleNotes

    notes = CycleNotes()

    def cycle_with_notes(st: ControllerStation) -> None:
        report.cycle(st)
        notes(st)

    return cycle_with_notes, notes


def _report_exit(
    args: argparse.Namespace,
    summary: ControllerSummary,
    node: ControllerNode,
    notes: CycleNotes | None,
) -> int:
    """Log and write the exit summary, save the cycle notes; the exit code (1: no valid
    frame during the whole run)."""
    d = summary.as_dict()
    log.info("controller stopped: %s", human_summary(d))
    if args.summary:
        args.summary.write_text(jsonio.dumps(d, indent=2) + "\n")
    if notes is not None:
        assert node.cycle_latencies is not None  # kept for the notes
        notes.save(args.cycle_notes, node.cycle_latencies)
    if summary.frames_valid == 0:
        log.error("no valid frame received during the whole run")
        return 1
    return 0


def human_summary(d: dict) -> str:
    """The exit summary for a person: counts with separators, latency in whole us."""
    from fpev_can.safety import fault_names

    lat = d["latency_us"]
    return (
        f"{d['cycles']:,} cycles, {d['frames_rx']:,} frames received "
        f"({d['frames_valid']:,} valid), {d['frames_tx']:,} sent, "
        f"{d['deadline_misses']:,} deadline misses, {d['crc_errors']:,} CRC and "
        f"{d['counter_errors']:,} counter errors, {d['bus_errors']:,} bus errors, "
        f"latency p50 {lat['p50']:.0f} us p99 {lat['p99']:.0f} us max {lat['max']:.0f} us, "
        f"faults at exit: {', '.join(fault_names(d['fault_word'])) or 'none'}"
    )
