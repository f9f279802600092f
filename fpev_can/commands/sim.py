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
import time
from pathlib import Path

from fpev_can import jsonio
from fpev_can.commands._helpers import (
    add_bus_arguments,
    add_node_arguments,
    bus_options,
)
from fpev_can.commands._outputs import check_output_dir, positive_seconds
from fpev_can.errors import FpevError

NAME = "sim"
HELP = "run the simulated vehicle on a CAN bus"
log = logging.getLogger("fpev_can.sim")


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_bus_arguments(p)
    add_node_arguments(p)
    p.add_argument(
        "--duration",
        type=positive_seconds,
        default=None,
        help="seconds of simulated time (default: scenario.duration_s)",
    )
    p.add_argument(
        "--out", type=Path, default=None, help="folder for trajectory.csv and vehicle_summary.json"
    )
    p.add_argument(
        "--start-delay",
        type=float,
        default=0.0,
        help="wait S seconds before the first cycle (lets the controller start)",
    )
    p.add_argument(
        "--realtime",
        action="store_true",
        help="SCHED_FIFO at service.rt_priority and locked memory, so the "
        "simulated vehicle keeps its 1 kHz on a busy machine as hardware "
        "would (warns if not permitted)",
    )


def run(args: argparse.Namespace) -> int:
    from fpev_can.nodes.setup import bus_factory, bus_settings, check_lockstep, load_setup
    from fpev_can.nodes.vehicle import VehicleStation, run_vehicle

    if args.log:
        raise FpevError(
            "sim: --log is not written by the simulated vehicle; record the "
            "traffic with `fpev-can run --log FILE` or `candump -L`"
        )
    check_output_dir(args.out, "--out")
    setup = load_setup(args.config, vehicle=args.vehicle, dbc=args.dbc)
    cfg, proto = setup.cfg, setup.protocol
    if args.lockstep:
        check_lockstep(proto, "sim --lockstep")
    station = VehicleStation(setup)
    settings = bus_settings(cfg, bus_options(args))
    bus = bus_factory(cfg, [proto.torque_message.frame_id], settings=settings)()
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    duration = args.duration if args.duration is not None else cfg.scenario.duration_s
    cycles = int(round(duration / cfg.estimator.sample_time_s))
    if args.start_delay:
        stop.wait(args.start_delay)
    from fpev_can.nodes.realtime import apply_realtime, freeze_gc

    if args.realtime:
        apply_realtime(cfg.service.rt_priority, None)
    freeze_gc()  # as the controller does: no collection walks the start-up objects
    log.info(
        "vehicle up: %d wheels, %d cycles, %s",
        proto.n,
        cycles,
        "lockstep" if args.lockstep else "wall clock",
    )
    started = time.perf_counter()
    try:
        stats = run_vehicle(station, bus, cycles=cycles, lockstep=args.lockstep, stop=stop)
    finally:
        bus.shutdown()
    driven = [w.name for w in proto.wheels if w.driven]
    summary = {"vehicle": proto.profile.name, "driven": ",".join(driven), **stats.__dict__}
    # when the cycles ran, on CLOCK_MONOTONIC (time.perf_counter on Linux), which every
    # process of the machine shares: fpev-can bench lines them up with the controller's
    summary["started_s"], summary["ended_s"] = started, time.perf_counter()
    log.info("vehicle stopped: %s", json.dumps(summary))
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        station.truth.write_csv(args.out / "trajectory.csv")
        (args.out / "vehicle_summary.json").write_text(jsonio.dumps(summary, indent=2) + "\n")
    return 0 if stats.lockstep_timeouts == 0 or not args.lockstep else 1
