"""Cycle benchmark: core.step, the station path and a cantools-based cycle, per cycle."""

from __future__ import annotations

import time
from typing import Any

from fpev_can.bench.machine import MachineLoad
from fpev_can.bench.stats import Samples, frozen_gc, timer_overhead_ns
from fpev_can.bench.stream import Stream, fill_input
from fpev_can.config import WHEELS, Config, with_overrides
from fpev_can.core import ControllerCore, CycleInput
from fpev_can.nodes.setup import Setup


def time_cores(cfgs: list[Config], stream: Stream, passes: int = 1) -> list[Samples]:
    """``core.step`` of each configuration over the recorded inputs, one sample per cycle
    (a fresh core per pass), their passes interleaved (a change of machine load then hits
    all alike: the ratios between them hold)."""
    n = cfgs[0].vehicle.wheels
    clock, cpu = time.perf_counter_ns, time.thread_time_ns
    samples = [Samples(passes * len(stream.inputs)) for _ in cfgs]
    for _ in range(passes):
        for cfg, sm in zip(cfgs, samples, strict=True):
            wall_s, cpu_s, j = sm.wall, sm.cpu, sm.k
            core, inp = ControllerCore(cfg), CycleInput(n)
            forced = [False] * n
            frozen_gc()
            step = core.step
            for rec in stream.inputs:
                fill_input(inp, rec)
                c0 = cpu()
                t0 = clock()
                step(inp, forced_zero=forced, safe_stop=False)
                t1 = clock()
                c1 = cpu()
                wall_s[j], cpu_s[j] = t1 - t0, c1 - c0
                j += 1
            sm.k = j
    return samples


def time_station(setup: Setup, stream: Stream, passes: int = 1) -> Samples:
    """``station.on_frame`` over each cycle's frames (the last one runs the cycle and
    encodes its frames), one sample per cycle; a fresh station per pass."""
    from fpev_can.nodes.station import ControllerStation

    clock, cpu = time.perf_counter_ns, time.thread_time_ns
    sm = Samples(passes * len(stream.cycles))
    wall_s, cpu_s = sm.wall, sm.cpu
    j = 0
    for _ in range(passes):
        st = ControllerStation(setup)
        on_frame = st.on_frame
        frozen_gc()
        for group in stream.cycles:
            c0 = cpu()
            t0 = clock()
            for cid, data in group:
                on_frame(cid, data)
            t1 = clock()
            c1 = cpu()
            wall_s[j], cpu_s[j] = t1 - t0, c1 - c0
            j += 1
    sm.k = j
    return sm


def time_cantools_cycle(setup: Setup, stream: Stream, passes: int = 1) -> Samples:
    """Baseline per cycle: cantools ``decode_message`` of the cycle's frames into a
    :class:`CycleInput`, ``core.step``, cantools ``encode_message`` of TORQUE_CMD. No
    CRC, counter, age or fault checks (the station does those)."""
    cfg, proto = setup.cfg, setup.protocol
    db = proto.codec.db
    decode_message, encode_message = db.decode_message, db.encode_message
    n = proto.n
    wheel_of = {cid: i for i, cid in enumerate(proto.wheel_ids)}
    accel_id, driver_id = proto.accel_message.frame_id, proto.driver_message.frame_id
    tid = proto.torque_message.frame_id
    tq_names = [f"TQ_{w}" for w in WHEELS]
    clock, cpu = time.perf_counter_ns, time.thread_time_ns
    sm = Samples(passes * len(stream.cycles))
    wall_s, cpu_s = sm.wall, sm.cpu
    j = 0
    for _ in range(passes):
        core, inp = ControllerCore(cfg), CycleInput(n)
        counter = 0
        frozen_gc()
        for group in stream.cycles:
            c0 = cpu()
            t0 = clock()
            for cid, data in group:
                d = decode_message(cid, data, decode_choices=False)
                i = wheel_of.get(cid)
                if i is not None:
                    inp.load_counts[i] = d["LOAD_POS"]
                    inp.motor_counts[i] = d["MOTOR_POS"]
                elif cid == accel_id:
                    inp.accel_x = d["ACC_X"]
                elif cid == driver_id:
                    inp.driver_torque = d["TORQUE_DEMAND"]
                    inp.slip_target = d["SLIP_TARGET"]
                    inp.slip_enable = bool(d["ENABLE"])
            o = core.step(inp)
            values = dict.fromkeys(tq_names, 0.0)
            for i in range(n):
                values[tq_names[i]] = o.torque[i]
            values.update(MODE=o.mode, COUNTER=counter, CRC=0)
            encode_message(tid, values)
            counter = (counter + 1) & 0xF
            t1 = clock()
            c1 = cpu()
            wall_s[j], cpu_s[j] = t1 - t0, c1 - c0
            j += 1
    sm.k = j
    return sm


def adaptive_target_cost(
    fixed_cpu: dict[str, Any], adaptive_cpu: dict[str, Any], out: dict[str, Any], cfg: Config
) -> dict[str, Any]:
    """What the adaptive target adds to ``core.step``, per wheel and cycle: the difference
    of the mean thread CPU time (every cycle counts, the 1-in-10 fit updates too; no
    preemption in it) over the wheels, and the wall-clock p50 ratio beside the fixed
    target in the same run."""
    n = cfg.vehicle.wheels
    fixed_wall, adaptive_wall = out["cycle_fixed_target_us"], out["cycle_adaptive_target_us"]
    return {
        "us_per_wheel": round((adaptive_cpu["mean"] - fixed_cpu["mean"]) / n, 3),
        "us_per_wheel_p50": round((adaptive_wall["p50"] - fixed_wall["p50"]) / n, 3),
        "ratio_p50": round(adaptive_wall["p50"] / fixed_wall["p50"], 3),
        "ratio_mean_cpu": round(adaptive_cpu["mean"] / fixed_cpu["mean"], 3),
        "wheels": n,
        "baseline": "core.step with the fixed target, same inputs, passes interleaved",
    }


def bench_cycle(setup: Setup, stream: Stream, passes: int) -> dict[str, Any]:
    """Wall-clock percentiles per cycle (with the count of preempted samples), and the
    same from the thread's CPU clock under ``*_cpu_us`` (what the code costs when the
    machine is shared)."""
    cfg = setup.cfg
    out: dict[str, Any] = {}
    load = MachineLoad()
    modes = {
        m: with_overrides(cfg, {"controller.slip_target_mode": m}) for m in ("fixed", "adaptive")
    }
    fixed, adaptive = time_cores([modes["fixed"], modes["adaptive"]], stream, passes)
    configured = adaptive if cfg.controller.slip_target_mode == "adaptive" else fixed
    for key, sm in (
        ("cycle_compute", configured),
        ("cycle_fixed_target", fixed),
        ("cycle_adaptive_target", adaptive),
        ("cycle_station", time_station(setup, stream, passes)),
        ("cycle_cantools", time_cantools_cycle(setup, stream, passes)),
    ):
        out[f"{key}_us"], out[f"{key}_cpu_us"] = sm.result()
    out["adaptive_target"] = adaptive_target_cost(
        out["cycle_fixed_target_cpu_us"], out["cycle_adaptive_target_cpu_us"], out, cfg
    )
    out["cycle_stream"] = {
        "cycles": len(stream),
        "passes": passes,
        "timer_overhead_ns": round(timer_overhead_ns(), 1),
        "machine": load.result(),
    }
    return out
