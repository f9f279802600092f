"""The embedded default: controller and simulated vehicle in one process, over CAN frames.

Both nodes run on python-can's virtual bus in lockstep with the packaged fpev4_sawyer
configuration: a four-wheel launch on ice, 300 Nm per wheel open loop for 0.05 s, then
slip ratio control at 0.2 (the paper's slip-control scenario). Prints a summary, plots
true against estimated slip ratio, speed and torque, writes DIR/summary.json.

``--scenario brake`` stops the car of the braking study (the packaged braking.yaml unless
``--config``) from 60 km/h at 1 g on ``--surface`` over the bus, brake request,
regenerative limit and friction brake commands as frames, and writes the study's metrics
of that stop beside the in-process study's (DIR/summary.json, DIR/brake.png).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from fpev_can import jsonio
from fpev_can.commands._helpers import add_config_argument, add_vehicle_argument
from fpev_can.commands._outputs import check_output_dir, check_output_file, positive_seconds
from fpev_can.errors import FpevError

NAME = "demo"
HELP = "closed loop over CAN frames on a virtual bus (the embedded default)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--out", type=Path, default=Path("out/demo"), help="output folder (default: %(default)s)"
    )
    p.add_argument(
        "--log",
        type=Path,
        default=None,
        help="also write the traffic; the suffix names the format: .log (candump -L), "
        ".asc, .blf, .trc, .csv, .mf4, .db (+ .gz)",
    )
    add_config_argument(p)
    p.add_argument(
        "--duration",
        type=positive_seconds,
        default=None,
        help="simulated seconds (default: scenario.duration_s)",
    )
    add_vehicle_argument(p)
    p.add_argument(
        "--scenario",
        choices=("launch", "brake"),
        default="launch",
        help="launch: the configuration's scenario (the default); brake: a stop from "
        "60 km/h at 1 g (default: %(default)s)",
    )
    p.add_argument(
        "--surface",
        default="wet",
        help="--scenario brake: the surface of tire.surfaces to stop on (default: %(default)s)",
    )


def run(args: argparse.Namespace) -> int:
    if args.scenario == "brake":
        return _run_brake(args)
    if args.surface != "wet":
        raise FpevError("--surface: only with --scenario brake")
    from fpev_can.commands._helpers import human_number, progress_bar
    from fpev_can.nodes.setup import check_lockstep, load_setup
    from fpev_can.report.plots import plot_slip_control
    from fpev_can.sim.lockstep import run_lockstep_loop

    check_output_dir(args.out, "--out")
    check_output_file(args.log, "--log")
    duration = {} if args.duration is None else {"scenario.duration_s": args.duration}
    setup = load_setup(
        args.config, vehicle=args.vehicle, overrides=duration, overrides_source="--duration"
    )
    cfg, proto = setup.cfg, setup.protocol
    check_lockstep(proto, "demo (lockstep on a virtual bus)")
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    n_cycles = int(round(cfg.scenario.duration_s / cfg.estimator.sample_time_s))
    t0 = time.monotonic()
    with progress_bar(n_cycles, "demo", unit="cycle") as bar:
        res = run_lockstep_loop(
            setup, log_path=args.log, on_vehicle_cycle=lambda _vehicle: bar.update()
        )
    wall = time.monotonic() - t0
    tr, c, v = res.trajectory, res.controller, res.vehicle
    err = tr.slip_true - tr.slip_est
    settled = tr.t >= 0.15
    driven = [w.name for w in proto.wheels if w.driven]
    plotted = proto.wheel_names.index(driven[0])  # the first driven wheel
    summary = {
        "vehicle": proto.profile.name,
        "config": cfg.name,
        "wheels": proto.n,
        "driven": ",".join(driven),
        "cycles": c.cycles,
        "wall_time_s": wall,
        "frames_rx": c.frames_rx,
        "frames_tx": c.frames_tx,
        "crc_errors": c.crc_errors,
        "counter_errors": c.counter_errors,
        "dlc_errors": c.dlc_errors,
        "deadline_misses": c.deadline_misses,
        "lockstep_timeouts": v.lockstep_timeouts,
        "torque_frames_applied": v.torque_frames,
        "latency_us_p50": c.latency_us["p50"],
        "latency_us_p99": c.latency_us["p99"],
        "lambda_rmse": float(np.sqrt(np.mean(err**2))),
        "lambda_true_mean_after_0_15s": (
            float(tr.slip_true[settled].mean()) if settled.any() else None
        ),
        "lambda_target": cfg.controller.slip_target,
        "speed_final_mps": float(tr.speed_true[-1]),
    }
    (out / "summary.json").write_text(jsonio.dumps(summary, indent=2) + "\n")
    plot_slip_control(
        tr,
        cfg.encoders.load_bits,
        f"demo over CAN: {proto.profile.name} ({cfg.name}), driven wheel {driven[0]} "
        f"(driven: {', '.join(driven)}), lockstep on a virtual bus",
        out / "demo.png",
        cfg.controller.slip_target,
        wheel=plotted,
    )
    width = max(len(k) for k in summary)
    for k, val in summary.items():
        print(f"{k:<{width}}  {human_number(val)}")
    print(
        f"wrote {out / 'summary.json'}, {out / 'demo.png'}" + (f", {args.log}" if args.log else "")
    )
    return 0 if c.crc_errors == 0 and v.lockstep_timeouts == 0 else 1


def _run_brake(args: argparse.Namespace) -> int:
    """The stop over CAN and the same stop in process: both sets of metrics, a plot."""
    from fpev_can.commands._helpers import human_number, progress_bar
    from fpev_can.config import BRAKING_CONFIG, load_config
    from fpev_can.studies.braking.plots import plot_can_stop
    from fpev_can.studies.braking.stops import (
        run_stop,
        run_stop_over_can,
        stop_config,
        stop_metrics,
        stop_time_bound,
    )

    check_output_dir(args.out, "--out")
    check_output_file(args.log, "--log")
    if args.duration is not None:
        raise FpevError("--duration: not with --scenario brake (the stop ends at standstill)")
    base = load_config(args.config or BRAKING_CONFIG)
    if args.surface not in base.tire.surfaces:
        raise FpevError(
            f"--surface {args.surface}: not one of tire.surfaces ({', '.join(base.tire.surfaces)})"
        )
    cfg = stop_config(base, args.surface, base.encoders.load_bits)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    bound = int(stop_time_bound(cfg, 9.80665) / cfg.estimator.sample_time_s)
    t0 = time.monotonic()
    with progress_bar(bound, "brake over CAN", unit="cycle") as bar:
        can_tr, res = run_stop_over_can(cfg, args.vehicle, lambda _v: bar.update(), args.log)
    wall = time.monotonic() - t0
    study_tr = run_stop(cfg)
    over_can, in_process = stop_metrics(can_tr, cfg), stop_metrics(study_tr, cfg)
    c, v = res.controller, res.vehicle
    summary = {
        "config": cfg.name,
        "surface": args.surface,
        "wheels": cfg.vehicle.wheels,
        "load_bits": cfg.encoders.load_bits,
        "cycles": c.cycles,
        "wall_time_s": wall,
        "frames_rx": c.frames_rx,
        "frames_tx": c.frames_tx,
        "crc_errors": c.crc_errors,
        "counter_errors": c.counter_errors,
        "lockstep_timeouts": v.lockstep_timeouts,
        "frames_rejected_by_vehicle": v.torque_rejected,
        "over_can": over_can,
        "in_process": in_process,
    }
    (out / "summary.json").write_text(jsonio.dumps(summary, indent=2) + "\n")
    plot_can_stop(
        can_tr,
        study_tr,
        cfg.vehicle.tire_radius_m,
        f"{cfg.name}, {args.surface}",
        out / "brake.png",
    )
    width = max(len(k) for k in over_can)
    print(f"stop from 60 km/h at 1 g on {args.surface}: over CAN | in process")
    for k in over_can:
        print(f"{k:<{width}}  {human_number(over_can[k]):>10} | {human_number(in_process[k])}")
    print(f"{c.cycles} cycles, {c.crc_errors} CRC errors, {v.lockstep_timeouts} lockstep timeouts")
    print(
        f"wrote {out / 'summary.json'}, {out / 'brake.png'}" + (f", {args.log}" if args.log else "")
    )
    return 0 if c.crc_errors == 0 and v.lockstep_timeouts == 0 else 1
