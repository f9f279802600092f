"""Run the simulated vehicle on a CAN bus: sends the sensor frames, applies TORQUE_CMD.

Wall-clock mode runs at the configured rate (1 kHz); --lockstep computes cycle k+1 only
after the torque command of cycle k arrived, so the loop is deterministic on any CPU.
Writes its true trajectory (trajectory.csv) and a summary to --out.
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import threading
from pathlib import Path

from fpev_can.commands._helpers import add_bus_arguments, default_config
from fpev_can.commands._outputs import check_output_dir, positive_seconds

NAME = "sim"
HELP = "run the simulated vehicle on a CAN bus"
log = logging.getLogger("fpev_can.sim")


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_bus_arguments(p)
    p.add_argument("--duration", type=positive_seconds, default=None,
                   help="seconds of simulated time (default: scenario.duration_s)")
    p.add_argument("--out", type=Path, default=None,
                   help="folder for trajectory.csv and vehicle_summary.json")
    p.add_argument("--start-delay", type=float, default=0.0,
                   help="wait S seconds before the first cycle (lets the controller start)")


def run(args: argparse.Namespace) -> int:
    from fpev_can.nodes.setup import bus_factory, load_protocol
    from fpev_can.nodes.vehicle import VehicleStation, run_vehicle

    check_output_dir(args.out, "--out")
    cfg = default_config(args.config)
    proto = load_protocol(cfg, args.dbc)
    station = VehicleStation(cfg, proto)
    bus = bus_factory(cfg, [proto.torque.frame_id], interface=args.interface,
                      channel=args.channel)()
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    duration = args.duration if args.duration is not None else cfg.scenario.duration_s
    cycles = int(round(duration / cfg.estimator.sample_time_s))
    if args.start_delay:
        stop.wait(args.start_delay)
    log.info("vehicle up: %d wheels, %d cycles, %s", proto.n, cycles,
             "lockstep" if args.lockstep else "wall clock")
    try:
        stats = run_vehicle(station, bus, cycles=cycles, lockstep=args.lockstep, stop=stop)
    finally:
        bus.shutdown()
    summary = dict(stats.__dict__)
    log.info("vehicle stopped: %s", json.dumps(summary))
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        station.truth.write_csv(args.out / "trajectory.csv")
        (args.out / "vehicle_summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return 0 if stats.lockstep_timeouts == 0 or not args.lockstep else 1
