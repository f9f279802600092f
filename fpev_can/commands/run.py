"""Run the controller service on a CAN bus (the vehicle PC's job).

Each cycle it collects the wheel encoder and accelerometer frames, estimates the slip
ratio, runs slip ratio control and sends TORQUE_CMD; CTRL_STATUS and CTRL_SLIP at 100 Hz.
SIGINT or SIGTERM sends a zero-torque command and exits 0.
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
from pathlib import Path

from fpev_can.commands._helpers import add_bus_arguments, default_config
from fpev_can.commands._outputs import check_output_file, positive_seconds

NAME = "run"
HELP = "run the controller service on a CAN bus"
log = logging.getLogger("fpev_can.run")


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_bus_arguments(p)
    p.add_argument("--duration", type=positive_seconds, default=None,
                   help="stop after S seconds")
    p.add_argument("--realtime", action="store_true",
                   help="SCHED_FIFO, CPU affinity, locked memory (warns if not permitted)")
    p.add_argument("--summary", type=Path, default=None, help="write the exit summary as JSON")


def run(args: argparse.Namespace) -> int:
    from fpev_can.logio.writer import CandumpWriter
    from fpev_can.nodes.controller import ControllerNode
    from fpev_can.nodes.realtime import apply_realtime, freeze_gc
    from fpev_can.nodes.setup import bus_factory, load_protocol
    from fpev_can.nodes.station import ControllerStation

    check_output_file(args.log, "--log")
    check_output_file(args.summary, "--summary")
    cfg = default_config(args.config)
    proto = load_protocol(cfg, args.dbc)
    station = ControllerStation(cfg, proto)
    factory = bus_factory(cfg, proto.rx_ids + proto.tx_ids, interface=args.interface,
                          channel=args.channel)
    bus = factory()
    channel = args.channel or cfg.bus.channel
    writer = CandumpWriter(args.log, channel=channel) if args.log else None
    node = ControllerNode(station, bus, lockstep=args.lockstep, bus_factory=factory,
                          log_writer=writer, channel_name=channel)

    def _stop(signum, _frame):
        log.info("signal %d: stopping", signum)
        node.stop.set()

    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    if args.realtime or cfg.service.realtime:
        apply_realtime(cfg.service.rt_priority, cfg.service.cpu)
    freeze_gc()
    log.info("controller up: %d wheels, %s %s, %s", proto.n, args.interface or cfg.bus.interface,
             channel, "lockstep" if args.lockstep else "wall clock")
    try:
        summary = node.run(args.duration)
    finally:
        if writer is not None:
            writer.close()
        node.bus.shutdown()
    d = summary.as_dict()
    log.info("controller stopped: %s", json.dumps(d))
    if args.summary:
        args.summary.write_text(json.dumps(d, indent=2) + "\n")
    return 0
