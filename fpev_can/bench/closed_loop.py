"""Closed-loop benchmark: controller node and wall-clock vehicle node, each in a thread of
this process, on python-can's virtual bus at 1 kHz (:func:`fpev_can.sim.lockstep.run_node_pair`),
with notes on every frame sent and read to sort the deadline misses by cause."""

from __future__ import annotations

import array
import gc
import logging
import os
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, cast

import can
import numpy as np

from fpev_can.bench.machine import (
    GcWatch,
    LoadSampler,
    MachineLoad,
    misses_by_load,
    thread_switches,
)
from fpev_can.bench.stats import frozen_gc, jitter, percentiles
from fpev_can.nodes.latency import CycleNotes
from fpev_can.nodes.realtime import apply_realtime
from fpev_can.nodes.setup import Setup

log = logging.getLogger(__name__)

#: The switch interval the closed loop runs with: CPython's default. Measured in this
#: in-process loop, a short interval (the baseline's) hands the GIL over mid-burst and
#: mid-cycle and misses more deadlines (docs/bench.md).
SWITCH_INTERVAL_S = 0.005
#: The baseline loop's switch interval: fast GIL hand-overs.
BASELINE_SWITCH_INTERVAL_S = 0.0002


class _VehicleBus:
    """The vehicle's bus: notes when it sent each frame (``perf_counter``) and, from the
    bus timestamps, when each TORQUE_CMD was sent (``time.time()``, set by the virtual
    bus). Untracked arrays, so the notes add nothing for the garbage collector."""

    def __init__(self, bus: can.BusABC, torque_id: int, first_sensor_id: int) -> None:
        self.bus = bus
        self.torque_id = torque_id
        self.first_id = first_sensor_id
        self.burst_t = array.array("d")  # time.time() of each burst's first wheel frame
        self.torque_t = array.array("d")
        self.sent_t = array.array("d")
        self.sent_id = array.array("l")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        cid = msg.arbitration_id
        if cid == self.first_id:
            self.burst_t.append(time.time())
        self.sent_t.append(time.perf_counter())
        self.sent_id.append(cid)
        self.bus.send(msg, timeout)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        msg = self.bus.recv(timeout)
        if msg is not None and msg.arbitration_id == self.torque_id:
            self.torque_t.append(msg.timestamp)
        return msg


class _ControllerBus:
    """The controller's bus: notes when it read each frame (``perf_counter``)."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.read_t = array.array("d")
        self.read_id = array.array("l")

    def recv(self, timeout: float | None = None) -> can.Message | None:
        msg = self.bus.recv(timeout)
        if msg is not None:
            self.read_t.append(time.perf_counter())
            self.read_id.append(msg.arbitration_id)
        return msg

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.bus.send(msg, timeout)

    def shutdown(self) -> None:
        self.bus.shutdown()


#: Why a counted cycle ran on its deadline (see :func:`classify_misses`).
MISS_KINDS = (
    "no_sensor_frame",
    "vehicle_stalled_mid_burst",
    "controller_starved",
    "next_cycle_frame_first",
)


def classify_misses(
    late_idx: np.ndarray,
    cyc_t: np.ndarray,
    cb: _ControllerBus,
    vb: _VehicleBus,
    sensor_ids: list[int],
    deadline_s: float,
    gc_spans: np.ndarray,
) -> dict[str, Any]:
    """Sort each deadline cycle by what the frame notes show.

    The frames of a cycle are those the controller read after the previous cycle ran:
    ``no_sensor_frame``, none (the vehicle sent nothing for a period plus the deadline);
    ``vehicle_stalled_mid_burst``, a missing frame was sent after the deadline;
    ``controller_starved``, every missing frame was sent in time but not read before the
    deadline (the thread did not get the interpreter or a CPU); ``next_cycle_frame_first``,
    the set was complete (a frame of the next burst came before the set was). ``with_gc``
    counts those during which a garbage collection ran.
    """
    read_t, read_id = (
        np.frombuffer(cb.read_t, dtype=float),
        np.frombuffer(cb.read_id, dtype=np.int64),
    )
    sent_t, sent_id = (
        np.frombuffer(vb.sent_t, dtype=float),
        np.frombuffer(vb.sent_id, dtype=np.int64),
    )
    sensor = set(sensor_ids)
    sent_of: dict[int, np.ndarray] = {fid: sent_t[sent_id == fid] for fid in sensor}
    read_of: dict[int, np.ndarray] = {fid: np.where(read_id == fid)[0] for fid in sensor}
    # the send time of each read frame: the k-th read of an ID is its k-th send
    send_of_read = np.full(len(read_t), np.nan)
    for fid in sensor:
        idx, snd = read_of[fid], sent_of[fid]
        k = min(len(idx), len(snd))
        send_of_read[idx[:k]] = snd[:k]
    delay = (read_t - send_of_read) * 1e6
    delay = delay[np.isfinite(delay)]
    kinds = dict.fromkeys(MISS_KINDS, 0)
    with_gc = 0
    g0, g1 = gc_spans[0::2], gc_spans[1::2]
    for j in late_idx:
        lo = cyc_t[j - 1] if j > 0 else -np.inf
        hi = cyc_t[j]
        a, b = np.searchsorted(read_t, lo, "right"), np.searchsorted(read_t, hi, "right")
        got = [k for k in range(a, b) if int(read_id[k]) in sensor]
        if not got:
            kinds["no_sensor_frame"] += 1
            start = hi - deadline_s
        else:
            start = read_t[got[0]]
            ids = {int(read_id[k]) for k in got}
            missing = sensor - ids
            if not missing:
                kinds["next_cycle_frame_first"] += 1
            else:
                first_sent = send_of_read[got[0]]
                last = 0.0
                for fid in missing:
                    snd = sent_of[fid]
                    k = np.searchsorted(snd, first_sent - 1e-4)
                    last = max(last, snd[k] if k < len(snd) else np.inf)
                kinds[
                    "vehicle_stalled_mid_burst"
                    if last > start + deadline_s
                    else "controller_starved"
                ] += 1
        if len(g0) and bool(((g1 >= start) & (g0 <= hi)).any()):
            with_gc += 1
    out: dict[str, Any] = dict(kinds)
    out["with_gc"] = with_gc
    out["send_to_read_us"] = percentiles(delay) if len(delay) else percentiles([0.0])
    return out


class _ThreadNotes:
    """Per node thread: its scheduling (SCHED_FIFO when asked, restored after), its
    context switches; and when the vehicle began, ended its warm-up and ended."""

    def __init__(self, realtime_priority: int | None, warm_cycles: int) -> None:
        self.priority = realtime_priority
        self.warm = warm_cycles
        self.sched: dict[str, str] = {}
        self.switches: dict[str, list[int]] = {}
        self.marks: dict[str, float] = {}

    @contextmanager
    def scope(self, name: str) -> Iterator[None]:
        """Entered in the node's thread around its run (``run_node_pair``'s thread_scope)."""
        restore = self._set_sched(name)
        r0 = thread_switches()
        if name == "vehicle":
            self.marks["veh_begin"] = time.perf_counter()
        try:
            yield
        finally:
            if name == "vehicle":
                self.marks["end"], self.marks["end_wall"] = time.perf_counter(), time.time()
            self.switches[name] = [b - a for a, b in zip(r0, thread_switches(), strict=True)]
            if restore is not None:
                restore()

    def vehicle_cycle(self, v: Any) -> None:
        if v.cycle == self.warm:
            self.marks["start"], self.marks["start_wall"] = time.perf_counter(), time.time()

    def _set_sched(self, name: str) -> Callable[[], None] | None:
        """SCHED_FIFO for this thread if asked (nodes.realtime.apply_realtime, memory not
        locked); return what puts the old policy back, None if nothing changed."""
        if self.priority is None:
            self.sched[name] = "SCHED_OTHER"
            return None
        try:
            old = os.sched_getscheduler(0), os.sched_getparam(0)
        except (OSError, AttributeError) as exc:
            self.sched[name] = f"SCHED_OTHER (refused: {exc})"
            return None
        refused = apply_realtime(self.priority, None, lock_memory=False)
        if refused:
            self.sched[name] = f"SCHED_OTHER (refused: {'; '.join(refused)})"
            return None
        self.sched[name] = f"SCHED_FIFO {self.priority}"

        def restore() -> None:
            try:
                os.sched_setscheduler(0, *old)
            except OSError as exc:
                log.warning("could not restore the %s thread's scheduling: %s", name, exc)

        return restore


@dataclass
class _LoopRun:
    """Everything one closed-loop run noted, for :func:`_figures`."""

    setup: Setup
    node: Any
    summary: Any
    vstats: Any
    cycles: CycleNotes
    threads: _ThreadNotes
    ctrl_bus: _ControllerBus
    veh_bus: _VehicleBus
    gc_watch: GcWatch
    samples: list
    machine: dict[str, Any]
    switch_interval_s: float
    warmup_s: float
    cpu_fraction: float | None


def closed_loop(
    setup: Setup,
    duration_s: float,
    *,
    switch_interval_s: float | None = SWITCH_INTERVAL_S,
    warmup_s: float = 0.1,
    progress_every_s: float = 10.0,
    label: str = "closed loop",
    realtime_priority: int | None = None,
) -> dict[str, Any]:
    """Controller node and wall-clock vehicle node, each in a thread of this process, on
    python-can's virtual bus for ``duration_s`` (plus ``warmup_s`` not counted).

    ``switch_interval_s`` None keeps the interpreter's switch interval. Counted are the
    controller cycles and deadline cycles between the end of the warm-up and the vehicle's
    last cycle: the timer cycles the node runs while no vehicle is sending (before the
    start, after the end) are reported apart, as ``deadline_cycles_outside_window``.

    ``realtime_priority`` runs both threads SCHED_FIFO at that priority (as the service's
    ``--realtime`` does for its process); refused, the run goes on and says so.
    """
    from fpev_can.nodes.controller import ControllerNode
    from fpev_can.nodes.station import ControllerStation
    from fpev_can.nodes.vehicle import VehicleStation
    from fpev_can.sim.lockstep import virtual_bus_pair

    proto, ts = setup.protocol, setup.cfg.estimator.sample_time_s
    warm = int(round(warmup_s / ts))
    n_cycles = warm + int(round(duration_s / ts))
    station = ControllerStation(setup)
    cycles, threads = CycleNotes(), _ThreadNotes(realtime_priority, warm)
    vehicle = VehicleStation(setup)
    si = switch_interval_s if switch_interval_s is not None else sys.getswitchinterval()
    watch = GcWatch()
    progress = _progress_logger(label, duration_s + warmup_s, station)
    sampler = LoadSampler(progress, progress_every_s=progress_every_s)
    channel = f"fpev-bench-{os.getpid()}-{time.monotonic_ns()}"
    with virtual_bus_pair(channel) as (ctrl_raw, veh_raw):
        veh_bus = _VehicleBus(veh_raw, proto.torque_message.frame_id, proto.wheel_ids[0])
        ctrl_bus = _ControllerBus(ctrl_raw)
        # The two wrappers are duck-typed buses (send/recv/shutdown of the wrapped one).
        node = ControllerNode(
            station,
            cast(can.BusABC, ctrl_bus),
            lockstep=False,
            on_cycle=cycles,
            keep_cycle_latencies=True,
        )
        load = MachineLoad()
        log.info("%s: %.0f s at 1 kHz wall clock, switch interval %g s", label, duration_s, si)
        csum, vs, cpu, wall = _run_pair(
            node, vehicle, veh_bus, n_cycles, threads, sampler, watch, switch_interval_s=si
        )
    return _figures(
        _LoopRun(
            setup,
            node,
            csum,
            vs,
            cycles,
            threads,
            ctrl_bus,
            veh_bus,
            watch,
            sampler.samples,
            load.result(),
            si,
            warmup_s,
            round(cpu / wall, 3) if wall > 0 else None,
        )
    )


def _progress_logger(label: str, total_s: float, station: Any) -> Callable[[float], None]:
    """The load sampler's progress callback: logs the elapsed time and the station's cycle
    and deadline-cycle counts."""

    def progress(elapsed_s: float) -> None:
        log.info(
            "%s: %.0f / %.0f s, %d controller cycles, %d deadline cycles so far",
            label,
            elapsed_s,
            total_s,
            station.stats.cycles,
            station.stats.deadline_cycles,
        )

    return progress


def _run_pair(
    node: Any,
    vehicle: Any,
    veh_bus: _VehicleBus,
    n_cycles: int,
    threads: _ThreadNotes,
    sampler: LoadSampler,
    watch: GcWatch,
    *,
    switch_interval_s: float,
) -> tuple[Any, Any, float, float]:
    """Run the node pair for ``n_cycles`` at the given switch interval, GC frozen and
    watched, the load sampled; the two summaries, the process CPU time and the wall time
    it took. The switch interval and the GC callbacks are restored after."""
    from fpev_can.sim.lockstep import run_node_pair

    old_si = sys.getswitchinterval()
    try:
        sys.setswitchinterval(switch_interval_s)
        frozen_gc()
        gc.callbacks.append(watch)
        cpu0, wall0 = time.process_time(), time.perf_counter()
        sampler.start()
        csum, vs = run_node_pair(
            node,
            vehicle,
            cast(can.BusABC, veh_bus),
            cycles=n_cycles,
            lockstep=False,
            on_vehicle_cycle=threads.vehicle_cycle,
            thread_scope=threads.scope,
        )
        return csum, vs, time.process_time() - cpu0, time.perf_counter() - wall0
    finally:
        sampler.stop()
        if watch in gc.callbacks:
            gc.callbacks.remove(watch)
        sys.setswitchinterval(old_si)


def _figures(run: _LoopRun) -> dict[str, Any]:
    """The closed loop's figures over the counted window (warm-up end to vehicle end)."""
    ts = run.setup.cfg.estimator.sample_time_s
    marks, vs, csum = run.threads.marks, run.vstats, run.summary
    t_a, t_b = marks.get("start", marks["veh_begin"]), marks["end"]
    w_a, w_b = marks.get("start_wall", 0.0), marks["end_wall"]
    t = np.frombuffer(run.cycles.t, dtype=float)
    late = np.frombuffer(run.cycles.late, dtype=float)
    inside = (t >= t_a) & (t <= t_b)
    lat = np.frombuffer(run.node.cycle_latencies, dtype=float)
    m = min(len(lat), len(t))
    lat_in = lat[:m][inside[:m]]
    # TORQUE_CMD send times (bus timestamps, time.time()) inside the window
    tq = np.frombuffer(run.veh_bus.torque_t, dtype=float)
    tq = tq[(tq >= w_a) & (tq <= w_b)]
    period = np.diff(tq) * 1e6 - ts * 1e6 if len(tq) > 2 else np.zeros(1)
    # sensor burst -> the TORQUE_CMD that answers it (the first one sent after it)
    bursts = np.frombuffer(run.veh_bus.burst_t, dtype=float)
    bursts = bursts[(bursts >= w_a) & (bursts <= w_b)]
    bperiod = np.diff(bursts) * 1e6 - ts * 1e6 if len(bursts) > 2 else np.zeros(1)
    s2t = np.zeros(1)
    if len(bursts) and len(tq):
        idx = np.searchsorted(tq, bursts)
        ok = idx < len(tq)
        s2t = (tq[idx[ok]] - bursts[ok]) * 1e6
    late_idx = np.where(inside & (late > 0))[0]
    causes = classify_misses(
        late_idx,
        t,
        run.ctrl_bus,
        run.veh_bus,
        run.setup.protocol.sensor_ids,
        run.node.deadline_s,
        np.frombuffer(run.gc_watch.spans, dtype=float),
    )
    miss_abs = t[late_idx]
    miss_t = miss_abs - t_a
    return {
        "duration_s": round(t_b - t_a, 3),
        "cycles": int(inside.sum()),
        "deadline_misses": int(late[inside].sum()),
        "vehicle_cycles": vs.cycles,
        "latency_us": percentiles(lat_in),
        "sensor_to_torque_us": percentiles(s2t),
        "torque_period_jitter_us": jitter(period),
        "vehicle_overruns": vs.overruns,
        "vehicle_max_lag_us": round(vs.max_lag_s * 1e6, 1),
        "vehicle_burst_period_jitter_us": jitter(bperiod),
        "torque_frames_applied": vs.torque_frames,
        "torque_rejected": vs.torque_rejected,
        "crc_errors": csum.crc_errors,
        "counter_errors": csum.counter_errors,
        "deadline_cycles_outside_window": int(late[~inside].sum()),
        "switch_interval_s": run.switch_interval_s,
        "warmup_s": run.warmup_s,
        "scheduling": run.threads.sched,
        "vehicle_substeps": run.setup.cfg.simulation.substeps,
        "process_cpu_fraction": run.cpu_fraction,
        "gc": run.gc_watch.result(),
        "context_switches": {
            k: {"voluntary": v[0], "involuntary": v[1]} for k, v in run.threads.switches.items()
        },
        "miss_times_s": [round(float(x), 4) for x in miss_t[:200]],
        "miss_seconds_histogram": np.bincount(
            miss_t.astype(int), minlength=int(t_b - t_a) + 1
        ).tolist()
        if len(miss_t)
        else [],
        "machine": run.machine,
        "misses_by_machine_load": misses_by_load(run.samples, miss_abs, t_a, t_b),
        "miss_causes": causes,
    }
