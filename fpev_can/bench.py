"""Benchmarks of the service's hot paths, each measured beside a baseline in the same run.

* codec: one cycle's sensor frames (four wheels and ACCEL) through ``decode_e2e`` and its
  TORQUE_CMD through ``encode_e2e``, against cantools' ``decode_message`` and
  ``encode_message`` on the same frames;
* cycle: :meth:`ControllerCore.step` per cycle on a recorded launch-on-ice input stream
  (the plant ran beforehand, so it is not timed), the station path
  (:meth:`ControllerStation.on_frame` over a whole cycle's frames, encode included), and
  as a baseline cantools decoding plus ``core.step`` plus cantools encoding;
* closed loop: controller node and wall-clock vehicle node in two threads of this process
  on python-can's virtual bus at 1 kHz, with a second, shorter run at the interpreter's
  default GIL switch interval as the baseline;
* replay: ``read_log`` + ``replay_frames(mode="estimate")`` over a recorded four-wheel
  1 kHz log, against python-can's ``LogReader`` plus cantools decoding of every frame.

The input stream of the cycle and codec benchmarks and the replay log are one log of the
lockstep closed loop (:func:`fpev_can.demo.run_lockstep_loop`), written once and cached
under the temporary directory. Times come from ``time.perf_counter_ns`` after
``gc.freeze()``; nothing here is a pass/fail test, the caller compares with the targets.

The machine may be shared: per-cycle figures come with the thread's CPU time
(``*_cpu_us``) and a count of preempted samples, the closed loop with the CPU the other
processes used (from /proc/stat, one sample a second) and its misses split into the
seconds when the machine was quiet and the others.
"""

from __future__ import annotations

import array
import gc
import hashlib
import json
import logging
import os
import platform
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import numpy as np

from fpev_can.config import Config, to_dict
from fpev_can.core import ControllerCore, CycleInput
from fpev_can.nodes.protocol import WHEELS, Protocol

log = logging.getLogger("fpev_can.bench")

#: Targets, by JSON key (see docs/bench.md).
TARGETS = {
    "codec_speedup_vs_cantools": 5.0,          # at least
    "cycle_compute_us.p50": 50.0,              # at most
    "cycle_compute_us.p999": 250.0,            # at most
    "closed_loop.deadline_misses": 0,          # at most, in 60 s
    "replay_frames_per_s": 300_000.0,          # at least
}
#: Frames per second on the four-wheel 1 kHz bus (5 sensor frames per cycle, DRIVER_REQ
#: at 200 Hz, TORQUE_CMD at 1 kHz, CTRL_STATUS and CTRL_SLIP at 100 Hz).
BUS_FRAMES_PER_S = 6400.0
#: The switch interval the closed loop runs with: CPython's default. Measured in this
#: in-process loop, a short interval (the baseline's) hands the GIL over mid-burst and
#: mid-cycle and misses more deadlines (docs/bench.md).
SWITCH_INTERVAL_S = 0.005
#: The baseline loop's switch interval: fast GIL hand-overs.
BASELINE_SWITCH_INTERVAL_S = 0.0002

Frame = tuple[int, bytes]


# ---------------------------------------------------------------------- statistics
def percentiles(values_us: np.ndarray | list[float]) -> dict[str, float]:
    """p50, p99, p99.9 and max (and mean, count) of microsecond samples."""
    a = np.asarray(values_us, dtype=float)
    if not len(a):
        a = np.zeros(1)
    p50, p99, p999 = np.percentile(a, (50, 99, 99.9))
    return {"p50": round(float(p50), 2), "p99": round(float(p99), 2),
            "p999": round(float(p999), 2), "max": round(float(a.max()), 2),
            "mean": round(float(a.mean()), 2), "n": int(len(a))}


def _frozen_gc() -> None:
    gc.collect()
    gc.freeze()


def timer_overhead_ns(samples: int = 20000) -> float:
    """Median cost of one ``perf_counter_ns`` pair (what every per-cycle sample includes)."""
    clock = time.perf_counter_ns
    d = np.empty(samples)
    for k in range(samples):
        t0 = clock()
        d[k] = clock() - t0
    return float(np.median(d))


def machine_info() -> dict[str, Any]:
    info: dict[str, Any] = {
        "python": platform.python_version(), "implementation": platform.python_implementation(),
        "platform": platform.platform(), "cpus": os.cpu_count(),
        "python_can": can.__version__,
    }
    try:
        import cantools
        info["cantools"] = cantools.__version__
    except (ImportError, AttributeError):
        pass
    try:
        info["loadavg"] = [round(x, 2) for x in os.getloadavg()]
    except OSError:
        pass
    return info


class MachineLoad:
    """CPU use of the whole machine and of this process between creation and ``result``
    (from /proc/stat). ``others_cpus`` is what anything but this process took, the
    hypervisor's steal included; ``steal_cpus`` is the steal alone."""

    def __init__(self) -> None:
        self.t0, self.own0, self.stat0 = time.perf_counter(), time.process_time(), _proc_stat()

    def result(self) -> dict[str, Any]:
        wall = time.perf_counter() - self.t0
        own = time.process_time() - self.own0
        stat = _proc_stat()
        out: dict[str, Any] = {"wall_s": round(wall, 2), "own_cpus": round(own / wall, 2)
                               if wall > 0 else None, "loadavg": loadavg()}
        if stat and self.stat0:
            hz = os.sysconf("SC_CLK_TCK")
            d = [b - a for a, b in zip(self.stat0, stat)]
            busy = (sum(d[:3]) + sum(d[5:8])) / hz   # user nice system, irq softirq steal
            out["machine_busy_cpus"] = round(busy / wall, 2)
            out["others_cpus"] = round(max(0.0, busy - own) / wall, 2)
            out["steal_cpus"] = round(d[7] / hz / wall, 3) if len(d) > 7 else None
        return out


def _proc_stat() -> list[int] | None:
    try:
        with open("/proc/stat") as f:
            return [int(x) for x in f.readline().split()[1:]]
    except (OSError, ValueError):
        return None


def source_state() -> dict[str, Any]:
    """The git commit of the package and which of its files differ from it (the figures
    belong to the working tree, not necessarily to the commit)."""
    import subprocess
    root = Path(__file__).resolve().parents[1]
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root,
                                capture_output=True, text=True, timeout=5).stdout.strip()
        status = subprocess.run(["git", "status", "--porcelain", "--", "fpev_can"], cwd=root,
                                capture_output=True, text=True, timeout=5).stdout
    except (OSError, subprocess.SubprocessError):
        return {}
    return {"commit": commit or None,
            "modified": sorted(line[3:] for line in status.splitlines() if line[3:])}


def loadavg() -> list[float]:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return []


# ---------------------------------------------------------------------- the input stream
def stream_log(cfg: Config, proto: Protocol, cycles: int, *, cache_dir: Path | None = None,
               use_cache: bool = True) -> tuple[Path, bool]:
    """A candump -L log of ``cycles`` lockstep closed-loop cycles; (path, taken from cache).

    The log is the controller's view of the virtual bus (sensor and driver frames in,
    torque and status frames out), written by :func:`run_lockstep_loop`. It is cached
    under ``cache_dir`` (default: ``$TMPDIR/fpev-can-bench``) by a hash of configuration,
    DBC and cycle count.
    """
    from fpev_can import __version__
    from fpev_can.sim.lockstep import run_lockstep_loop

    cache_dir = cache_dir or Path(tempfile.gettempdir()) / "fpev-can-bench"
    cache_dir.mkdir(parents=True, exist_ok=True)
    h = hashlib.sha256()
    h.update(json.dumps(to_dict(cfg), sort_keys=True, default=str).encode())
    h.update(repr(sorted((m.frame_id, m.name, tuple(m.signal_names)) for m in proto.codec))
             .encode())
    h.update(f"{cycles}:{__version__}".encode())
    path = cache_dir / f"stream-{cfg.name}-{cycles}-{h.hexdigest()[:12]}.log"
    if use_cache and path.exists() and path.stat().st_size > 0:
        return path, True
    tmp = path.with_suffix(f".tmp{os.getpid()}")
    t0 = time.perf_counter()
    res = run_lockstep_loop(cfg, proto, cycles=cycles, log_path=tmp)
    if res.vehicle.lockstep_timeouts:
        log.warning("stream log: %d lockstep timeouts", res.vehicle.lockstep_timeouts)
    os.replace(tmp, path)
    log.info("wrote the input stream %s (%d cycles) in %.1f s", path, cycles,
             time.perf_counter() - t0)
    return path, False


@dataclass
class Stream:
    """A recorded run cut into controller cycles."""

    cycles: list[list[Frame]]              #: received frames of each cycle, in order
    torque: list[bytes]                    #: the TORQUE_CMD payload sent after each cycle
    inputs: list[tuple] = field(default_factory=list)  #: the core's input of each cycle
    frames_in_log: int = 0

    def __len__(self) -> int:
        return len(self.cycles)


def load_stream(path: Path, cfg: Config, proto: Protocol) -> Stream:
    """Cut the log into cycles (rx frames up to each TORQUE_CMD) and record the core's
    inputs by running a station over them once."""
    from fpev_can.logio import read_log
    from fpev_can.nodes.station import ControllerStation

    frames, _report = read_log(path)
    rx_ids, torque_id = set(proto.rx_ids), proto.torque.frame_id
    cycles: list[list[Frame]] = []
    torque: list[bytes] = []
    cur: list[Frame] = []
    for _t, cid, data in frames.iter_frames():
        if cid in rx_ids:
            cur.append((cid, data))
        elif cid == torque_id and cur:
            cycles.append(cur)
            torque.append(data)
            cur = []
    stream = Stream(cycles, torque, frames_in_log=len(frames))
    st = ControllerStation(cfg, proto)
    inp = st.inp
    for k, group in enumerate(cycles):
        ran = 0
        for cid, data in group:
            ran += sum(1 for fid, _ in st.on_frame(cid, data) if fid == torque_id)
        if ran != 1:
            raise RuntimeError(f"stream cycle {k}: {ran} cycles ran instead of 1")
        stream.inputs.append((list(inp.load_counts), list(inp.motor_counts),
                              list(inp.wheel_fresh), list(inp.load_valid), inp.accel_x,
                              inp.accel_valid, inp.driver_torque, inp.slip_target,
                              inp.slip_enable, inp.driver_valid))
    return stream


# ---------------------------------------------------------------------- codec
def bench_codec(stream: Stream, proto: Protocol, *, repeat: int = 5, block: int = 500,
                max_cycles: int | None = None) -> dict[str, Any]:
    """Per cycle: decode four wheel frames and ACCEL, encode TORQUE_CMD; ours vs cantools.

    The stream is cut into blocks of ``block`` cycles; the three variants run block by
    block, interleaved, ``repeat`` times. Per variant the figure is the median over blocks
    of the block's best time, so a preemption by another process spoils one sample of one
    block, not the figure.
    """
    from fpev_can.canbus.e2e import e2e_crc

    db = proto.codec.db
    by_id = proto.codec.by_id
    sensor_ids = set(proto.sensor_ids)
    tq = proto.torque
    tid = tq.frame_id
    i_ctr = tq.signal_index("COUNTER")
    cycles = stream.cycles[:max_cycles] if max_cycles else stream.cycles
    ours_in, theirs_in = [], []
    for k, group in enumerate(cycles):
        sensors = [(cid, data) for cid, data in group if cid in sensor_ids]
        dec = tq.decode(stream.torque[k])
        payload = [dec[tq.signal_index(n)] for n in tq.payload_names]
        ours_in.append((sensors, payload, dec[i_ctr]))
        theirs_in.append((sensors, db.decode_message(tid, stream.torque[k],
                                                      decode_choices=False)))

    def ours(cycles_in: list) -> None:
        for sensors, payload, counter in cycles_in:
            for cid, data in sensors:
                if by_id[cid].decode_e2e(data) is None:
                    raise AssertionError("CRC")
            tq.encode_e2e(payload, counter)

    decode_message, encode_message = db.decode_message, db.encode_message

    def cantools_plain(cycles_in: list) -> None:
        for sensors, values in cycles_in:
            for cid, data in sensors:
                decode_message(cid, data, decode_choices=False)
            encode_message(tid, values)

    def cantools_e2e(cycles_in: list) -> None:  # the same job as ours: CRC checked and filled
        for sensors, values in cycles_in:
            for cid, data in sensors:
                decode_message(cid, data, decode_choices=False)
                if data[0] != e2e_crc(cid, data[1:]):
                    raise AssertionError("CRC")
            data = bytearray(encode_message(tid, values))
            data[0] = e2e_crc(tid, bytes(data[1:]))

    variants = (("ours", ours, ours_in), ("cantools", cantools_plain, theirs_in),
                ("cantools_e2e", cantools_e2e, theirs_in))
    starts = list(range(0, len(cycles), block))
    best = {name: [float("inf")] * len(starts) for name, _, _ in variants}
    clock = time.perf_counter_ns
    _frozen_gc()
    for _ in range(max(1, repeat)):
        for b, s0 in enumerate(starts):
            for name, fn, data in variants:
                chunk = data[s0:s0 + block]
                t0 = clock()
                fn(chunk)
                best[name][b] = min(best[name][b], (clock() - t0) / 1e3 / len(chunk))
    res = {name: float(np.median(v)) for name, v in best.items()}
    return {
        "codec_us_per_cycle": round(res["ours"], 3),
        "cantools_us_per_cycle": round(res["cantools"], 3),
        "codec_speedup_vs_cantools": round(res["cantools"] / res["ours"], 2),
        "cantools_e2e_us_per_cycle": round(res["cantools_e2e"], 3),
        "codec_speedup_vs_cantools_e2e": round(res["cantools_e2e"] / res["ours"], 2),
        "codec_cycles": len(cycles), "codec_block_cycles": block, "codec_repeat": repeat,
    }


# ---------------------------------------------------------------------- one cycle
def _fill(inp: CycleInput, rec: tuple) -> None:
    (inp.load_counts, inp.motor_counts, inp.wheel_fresh, inp.load_valid, inp.accel_x,
     inp.accel_valid, inp.driver_torque, inp.slip_target, inp.slip_enable,
     inp.driver_valid) = rec


class Samples:
    """Per-cycle wall (``perf_counter_ns``) and thread CPU (``thread_time_ns``) times.

    The CPU clock is read outside the wall clock's pair, so the wall figure does not pay
    for it. A sample whose wall time exceeds its CPU time by more than ``PREEMPT_US`` was
    off the CPU for part of the cycle: another thread or process ran.
    """

    PREEMPT_US = 20.0

    def __init__(self, n: int) -> None:
        self.wall = np.empty(n)
        self.cpu = np.empty(n)
        self.k = 0

    def result(self) -> tuple[dict[str, Any], dict[str, Any]]:
        wall, cpu = self.wall[:self.k] / 1e3, self.cpu[:self.k] / 1e3
        off = wall - cpu
        w = percentiles(wall)
        w["preempted"] = int((off > self.PREEMPT_US).sum())
        return w, percentiles(cpu)


def time_core(cfg: Config, stream: Stream, passes: int = 1) -> Samples:
    """``core.step`` over the recorded inputs, one sample per cycle (a fresh core per pass)."""
    n = cfg.vehicle.wheels
    clock, cpu = time.perf_counter_ns, time.thread_time_ns
    sm = Samples(passes * len(stream.inputs))
    wall_s, cpu_s = sm.wall, sm.cpu
    j = 0
    for _ in range(passes):
        core, inp = ControllerCore(cfg), CycleInput(n)
        forced = [False] * n
        _frozen_gc()
        step = core.step
        for rec in stream.inputs:
            _fill(inp, rec)
            c0 = cpu()
            t0 = clock()
            step(inp, forced_zero=forced, safe_stop=False)
            t1 = clock()
            c1 = cpu()
            wall_s[j], cpu_s[j] = t1 - t0, c1 - c0
            j += 1
    sm.k = j
    return sm


def time_station(cfg: Config, proto: Protocol, stream: Stream, passes: int = 1) -> Samples:
    """``station.on_frame`` over each cycle's frames (the last one runs the cycle and
    encodes its frames), one sample per cycle; a fresh station per pass."""
    from fpev_can.nodes.station import ControllerStation

    clock, cpu = time.perf_counter_ns, time.thread_time_ns
    sm = Samples(passes * len(stream.cycles))
    wall_s, cpu_s = sm.wall, sm.cpu
    j = 0
    for _ in range(passes):
        st = ControllerStation(cfg, proto)
        on_frame = st.on_frame
        _frozen_gc()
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


def time_cantools_cycle(cfg: Config, proto: Protocol, stream: Stream,
                        passes: int = 1) -> Samples:
    """Baseline per cycle: cantools ``decode_message`` of the cycle's frames into a
    :class:`CycleInput`, ``core.step``, cantools ``encode_message`` of TORQUE_CMD. No
    CRC, counter, age or fault checks (the station does those)."""
    db = proto.codec.db
    decode_message, encode_message = db.decode_message, db.encode_message
    n = proto.n
    wheel_of = {cid: i for i, cid in enumerate(proto.wheel_ids)}
    accel_id, driver_id, tid = proto.accel.frame_id, proto.driver.frame_id, proto.torque.frame_id
    tq_names = [f"TQ_{w}" for w in WHEELS]
    clock, cpu = time.perf_counter_ns, time.thread_time_ns
    sm = Samples(passes * len(stream.cycles))
    wall_s, cpu_s = sm.wall, sm.cpu
    j = 0
    for _ in range(passes):
        core, inp = ControllerCore(cfg), CycleInput(n)
        counter = 0
        _frozen_gc()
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
            values = {name: 0.0 for name in tq_names}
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


def bench_cycle(cfg: Config, proto: Protocol, stream: Stream, passes: int) -> dict[str, Any]:
    """Wall-clock percentiles per cycle (with the count of preempted samples), and the
    same from the thread's CPU clock under ``*_cpu_us`` (what the code costs when the
    machine is shared)."""
    out: dict[str, Any] = {}
    load = MachineLoad()
    for key, sm in (("cycle_compute", time_core(cfg, stream, passes)),
                    ("cycle_station", time_station(cfg, proto, stream, passes)),
                    ("cycle_cantools", time_cantools_cycle(cfg, proto, stream, passes))):
        out[f"{key}_us"], out[f"{key}_cpu_us"] = sm.result()
    out["cycle_stream"] = {"cycles": len(stream), "passes": passes,
                           "timer_overhead_ns": round(timer_overhead_ns(), 1),
                           "machine": load.result()}
    return out


# ---------------------------------------------------------------------- closed loop
class _VehicleBus:
    """The vehicle's bus: notes when it sent each frame (``perf_counter``) and, from the
    bus timestamps, when each TORQUE_CMD was sent (``time.time()``, set by the virtual
    bus). Untracked arrays, so the notes add nothing for the garbage collector."""

    def __init__(self, bus: can.BusABC, torque_id: int, first_sensor_id: int) -> None:
        self.bus = bus
        self.torque_id = torque_id
        self.first_id = first_sensor_id
        self.burst_t = array.array("d")    # time.time() of each burst's first wheel frame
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


class _GcWatch:
    """Collections per generation, their longest pause and when they ran (``gc.callbacks``)."""

    def __init__(self) -> None:
        self.count = [0, 0, 0]
        self.max_us = [0.0, 0.0, 0.0]
        self.spans = array.array("d")  # start, end, start, end, ...
        self._t0 = 0.0

    def __call__(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._t0 = time.perf_counter()
        else:
            t1 = time.perf_counter()
            g = info.get("generation", 0)
            self.count[g] += 1
            self.max_us[g] = max(self.max_us[g], (t1 - self._t0) * 1e6)
            self.spans.append(self._t0)
            self.spans.append(t1)

    def result(self) -> dict[str, Any]:
        return {"collections": list(self.count), "max_pause_us": [round(x, 1)
                                                                   for x in self.max_us]}


#: Why a counted cycle ran on its deadline (see :func:`_classify_misses`).
MISS_KINDS = ("no_sensor_frame", "vehicle_stalled_mid_burst", "controller_starved",
              "next_cycle_frame_first")


def _classify_misses(late_idx: np.ndarray, cyc_t: np.ndarray, cb: _ControllerBus,
                     vb: _VehicleBus, sensor_ids: list[int], deadline_s: float,
                     gc_spans: np.ndarray) -> dict[str, Any]:
    """Sort each deadline cycle by what the frame notes show.

    The frames of a cycle are those the controller read after the previous cycle ran:
    ``no_sensor_frame``, none (the vehicle sent nothing for a period plus the deadline);
    ``vehicle_stalled_mid_burst``, a missing frame was sent after the deadline;
    ``controller_starved``, every missing frame was sent in time but not read before the
    deadline (the thread did not get the interpreter or a CPU); ``next_cycle_frame_first``,
    the set was complete (a frame of the next burst came before the set was). ``with_gc``
    counts those during which a garbage collection ran.
    """
    read_t, read_id = np.frombuffer(cb.read_t, dtype=float), np.frombuffer(cb.read_id,
                                                                          dtype=np.int64)
    sent_t, sent_id = np.frombuffer(vb.sent_t, dtype=float), np.frombuffer(vb.sent_id,
                                                                          dtype=np.int64)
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
                kinds["vehicle_stalled_mid_burst" if last > start + deadline_s
                      else "controller_starved"] += 1
        if len(g0) and bool(((g1 >= start) & (g0 <= hi)).any()):
            with_gc += 1
    out: dict[str, Any] = dict(kinds)
    out["with_gc"] = with_gc
    out["send_to_read_us"] = percentiles(delay) if len(delay) else percentiles([0.0])
    return out


def _misses_by_load(samples: list, miss_abs: np.ndarray, t_a: float, t_b: float,
                    quiet: float = 0.25) -> dict[str, Any]:
    """Deadline misses in the seconds when other processes and the hypervisor (steal)
    took less than ``quiet`` CPUs together, and in the others; one /proc/stat sample a
    second."""
    hz = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
    quiet_s = loaded_s = 0.0
    quiet_m = loaded_m = 0
    others = []
    for (t0, s0, c0), (t1, s1, c1) in zip(samples, samples[1:]):
        lo, hi = max(t0, t_a), min(t1, t_b)
        if hi <= lo or not s0 or not s1:
            continue
        d = [b - a for a, b in zip(s0, s1)]
        busy = (sum(d[:3]) + sum(d[5:8])) / hz   # steal (d[7]) included
        o = max(0.0, busy - (c1 - c0)) / (t1 - t0)
        others.append(round(o, 2))
        m = int(((miss_abs >= t0) & (miss_abs < t1)).sum())
        if o < quiet:
            quiet_s += hi - lo
            quiet_m += m
        else:
            loaded_s += hi - lo
            loaded_m += m
    return {"quiet_threshold_cpus": quiet, "quiet_s": round(quiet_s, 1), "quiet_misses": quiet_m,
            "loaded_s": round(loaded_s, 1), "loaded_misses": loaded_m,
            "others_cpus_per_s": others}


def _thread_switches() -> tuple[int, int]:
    """(voluntary, involuntary) context switches of the calling thread so far."""
    try:
        import resource
        ru = resource.getrusage(resource.RUSAGE_THREAD)
        return ru.ru_nvcsw, ru.ru_nivcsw
    except (ImportError, AttributeError, OSError):
        return 0, 0


def closed_loop(cfg: Config, proto: Protocol, duration_s: float, *,
                switch_interval_s: float | None = SWITCH_INTERVAL_S, warmup_s: float = 0.1,
                progress_every_s: float = 10.0, label: str = "closed loop",
                realtime_priority: int | None = None) -> dict[str, Any]:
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
    from fpev_can.nodes.vehicle import VehicleStation, run_vehicle

    ts = cfg.estimator.sample_time_s
    warm = int(round(warmup_s / ts))
    n_cycles = warm + int(round(duration_s / ts))
    channel = f"fpev-bench-{os.getpid()}-{time.monotonic_ns()}"
    ctrl_bus = can.Bus(interface="virtual", channel=channel)
    veh_raw = can.Bus(interface="virtual", channel=channel)
    veh_bus = _VehicleBus(veh_raw, proto.torque.frame_id, proto.wheel_ids[0])
    station = ControllerStation(cfg, proto)
    cyc_t = array.array("d")     # perf_counter at the end of each controller cycle
    cyc_late = array.array("d")  # 1.0 where the cycle was a deadline cycle
    last_late = 0

    def on_cycle(st: ControllerStation) -> None:  # after node.latency got this cycle's entry
        nonlocal last_late
        cyc_t.append(time.perf_counter())
        d = st.stats.deadline_cycles
        cyc_late.append(1.0 if d != last_late else 0.0)
        last_late = d

    ctrl_notes = _ControllerBus(ctrl_bus)
    node = ControllerNode(station, ctrl_notes, lockstep=False, on_cycle=on_cycle)
    vehicle = VehicleStation(cfg, proto)
    marks: dict[str, float] = {}

    def vehicle_cycle(v: VehicleStation) -> None:
        if v.cycle == warm:
            marks["start"], marks["start_wall"] = time.perf_counter(), time.time()

    summaries: list = []
    vstats: list = []
    errors: list[BaseException] = []

    switches: dict[str, list[int]] = {}
    sched: dict[str, str] = {}

    def set_sched(name: str) -> None:
        if realtime_priority is None:
            sched[name] = "SCHED_OTHER"
            return
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(realtime_priority))
            sched[name] = f"SCHED_FIFO {realtime_priority}"
        except (OSError, AttributeError) as exc:
            sched[name] = f"SCHED_OTHER (SCHED_FIFO refused: {exc})"

    def run_ctrl() -> None:
        set_sched("controller")
        r0 = _thread_switches()
        try:
            summaries.append(node.run())
        except BaseException as exc:  # noqa: BLE001 - reported by the caller
            errors.append(exc)
        finally:
            switches["controller"] = [b - a for a, b in zip(r0, _thread_switches())]

    def run_veh() -> None:
        set_sched("vehicle")
        r0 = _thread_switches()
        try:
            marks["veh_begin"] = time.perf_counter()
            vstats.append(run_vehicle(vehicle, veh_bus, cycles=n_cycles, lockstep=False,
                                      on_cycle=vehicle_cycle))
        except BaseException as exc:  # noqa: BLE001
            errors.append(exc)
        finally:
            marks["end"], marks["end_wall"] = time.perf_counter(), time.time()
            switches["vehicle"] = [b - a for a, b in zip(r0, _thread_switches())]

    old_si = sys.getswitchinterval()
    si = switch_interval_s if switch_interval_s is not None else old_si
    watch = _GcWatch()
    ctrl = threading.Thread(target=run_ctrl, name="bench-controller", daemon=True)
    veh = threading.Thread(target=run_veh, name="bench-vehicle", daemon=True)
    load = MachineLoad()
    try:
        sys.setswitchinterval(si)
        _frozen_gc()
        gc.callbacks.append(watch)
        cpu0, wall0 = time.process_time(), time.perf_counter()
        ctrl.start()
        time.sleep(0.02)  # the node is in its receive loop before the first frame
        veh.start()
        log.info("%s: %.0f s at 1 kHz wall clock, switch interval %g s", label, duration_s, si)
        t_start = time.monotonic()
        samples = [(time.perf_counter(), _proc_stat(), time.process_time())]
        next_log = t_start + progress_every_s
        while veh.is_alive():
            veh.join(timeout=1.0)  # one machine-load sample a second
            samples.append((time.perf_counter(), _proc_stat(), time.process_time()))
            if veh.is_alive() and time.monotonic() >= next_log:
                next_log += progress_every_s
                log.info("%s: %.0f / %.0f s, %d controller cycles, %d deadline cycles so far",
                         label, time.monotonic() - t_start, duration_s + warmup_s,
                         station.stats.cycles, station.stats.deadline_cycles)
        node.stop.set()
        ctrl.join(timeout=10)
        cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    finally:
        node.stop.set()
        if watch in gc.callbacks:
            gc.callbacks.remove(watch)
        sys.setswitchinterval(old_si)
        ctrl_bus.shutdown()
        veh_raw.shutdown()
    if errors:
        raise errors[0]
    csum, vs = summaries[0], vstats[0]
    t_a, t_b = marks.get("start", marks["veh_begin"]), marks["end"]
    w_a, w_b = marks.get("start_wall", 0.0), marks["end_wall"]
    t = np.frombuffer(cyc_t, dtype=float)
    late = np.frombuffer(cyc_late, dtype=float)
    inside = (t >= t_a) & (t <= t_b)
    lat = np.frombuffer(node.latency, dtype=float)
    m = min(len(lat), len(t))
    lat_in = lat[:m][inside[:m]]
    # TORQUE_CMD send times (bus timestamps, time.time()) inside the window
    tq = np.frombuffer(veh_bus.torque_t, dtype=float)
    tq = tq[(tq >= w_a) & (tq <= w_b)]
    period = np.diff(tq) * 1e6 - ts * 1e6 if len(tq) > 2 else np.zeros(1)
    # sensor burst -> the TORQUE_CMD that answers it (the first one sent after it)
    bursts = np.frombuffer(veh_bus.burst_t, dtype=float)
    bursts = bursts[(bursts >= w_a) & (bursts <= w_b)]
    bperiod = np.diff(bursts) * 1e6 - ts * 1e6 if len(bursts) > 2 else np.zeros(1)
    s2t = np.zeros(1)
    if len(bursts) and len(tq):
        idx = np.searchsorted(tq, bursts)
        ok = idx < len(tq)
        s2t = (tq[idx[ok]] - bursts[ok]) * 1e6
    counted = int(inside.sum())
    late_idx = np.where(inside & (late > 0))[0]
    causes = _classify_misses(late_idx, t, ctrl_notes, veh_bus, proto.sensor_ids,
                              node.deadline_s, np.frombuffer(watch.spans, dtype=float))
    miss_abs = t[late_idx]
    miss_t = miss_abs - t_a
    by_load = _misses_by_load(samples, miss_abs, t_a, t_b)
    lat_p = percentiles(lat_in)
    return {
        "duration_s": round(t_b - t_a, 3), "cycles": counted,
        "deadline_misses": int(late[inside].sum()),
        "vehicle_cycles": vs.cycles,
        "latency_us": lat_p,
        "sensor_to_torque_us": percentiles(s2t),
        "torque_period_jitter_us": {
            "std": round(float(np.std(period)), 2),
            "p99_abs": round(float(np.percentile(np.abs(period), 99)), 2),
            "max_abs": round(float(np.max(np.abs(period))), 2), "n": int(len(period))},
        "vehicle_overruns": vs.overruns,
        "vehicle_max_lag_us": round(vs.max_lag_s * 1e6, 1),
        "vehicle_burst_period_jitter_us": {
            "std": round(float(np.std(bperiod)), 2),
            "p99_abs": round(float(np.percentile(np.abs(bperiod), 99)), 2),
            "max_abs": round(float(np.max(np.abs(bperiod))), 2), "n": int(len(bperiod))},
        "torque_frames_applied": vs.torque_frames, "torque_rejected": vs.torque_rejected,
        "crc_errors": csum.crc_errors, "counter_errors": csum.counter_errors,
        "deadline_cycles_outside_window": int(late[~inside].sum()),
        "switch_interval_s": si, "warmup_s": warmup_s, "scheduling": sched,
        "vehicle_substeps": cfg.simulation.substeps,
        "process_cpu_fraction": round(cpu / wall, 3) if wall > 0 else None,
        "gc": watch.result(),
        "context_switches": {k: {"voluntary": v[0], "involuntary": v[1]}
                             for k, v in switches.items()},
        "miss_times_s": [round(float(x), 4) for x in miss_t[:200]],
        "miss_seconds_histogram": np.bincount(miss_t.astype(int),
                                              minlength=int(t_b - t_a) + 1).tolist()
        if len(miss_t) else [],
        "machine": load.result(),
        "misses_by_machine_load": by_load,
        "miss_causes": causes,
    }


# ---------------------------------------------------------------------- replay
def bench_replay(path: Path, cfg: Config, proto: Protocol, *, repeat: int = 2) -> dict[str, Any]:
    """read_log + replay_frames (estimate) against python-can LogReader + cantools."""
    from fpev_can.logio import read_log
    from fpev_can.replay import replay_frames

    best_read = best_replay = best_total = float("inf")
    frames = report = None
    clock = time.perf_counter
    for _ in range(max(1, repeat)):
        _frozen_gc()
        t0 = clock()
        frames, report = read_log(path)
        t1 = clock()
        res = replay_frames(frames, report, cfg, proto, mode="estimate")
        t2 = clock()
        best_read, best_replay = min(best_read, t1 - t0), min(best_replay, t2 - t1)
        best_total = min(best_total, t2 - t0)
        del res
    n = len(frames)
    db = proto.codec.db
    decode_message = db.decode_message
    _frozen_gc()
    t0 = clock()
    count = 0
    for msg in can.LogReader(path):
        try:
            decode_message(msg.arbitration_id, msg.data, decode_choices=False)
        except KeyError:
            pass
        count += 1
    t_base = clock() - t0
    per_s = n / best_total
    base = count / t_base
    return {
        "replay_frames_per_s": round(per_s),
        "replay_core_frames_per_s": round(n / best_replay),
        "read_log_frames_per_s": round(n / best_read),
        "replay_baseline_frames_per_s": round(base),
        "replay_speedup_vs_baseline": round(per_s / base, 2),
        "replay_realtime_factor": round(per_s / BUS_FRAMES_PER_S, 1),
        "replay_log": {"path": str(path), "frames": n, "baseline_frames": count,
                       "repeat": repeat},
    }


# ---------------------------------------------------------------------- all of it
@dataclass
class BenchOptions:
    duration_s: float = 60.0
    quick: bool = False
    stream_s: float = 20.0
    baseline_loop_s: float = 10.0
    switch_interval_s: float = SWITCH_INTERVAL_S
    passes: int = 3
    repeat: int = 5
    use_cache: bool = True
    skip_loop: bool = False
    realtime: bool = False

    @classmethod
    def make(cls, duration_s: float | None, quick: bool, **kw: Any) -> BenchOptions:
        if quick:
            o = cls(duration_s=duration_s if duration_s is not None else 1.0, quick=True,
                    stream_s=2.0, baseline_loop_s=0.5, passes=1, repeat=2)
        else:
            o = cls(duration_s=duration_s if duration_s is not None else 60.0)
        for k, v in kw.items():
            if v is not None:
                setattr(o, k, v)
        o.baseline_loop_s = min(o.baseline_loop_s, o.duration_s)
        return o


def run_all(cfg: Config, proto: Protocol, opts: BenchOptions) -> dict[str, Any]:
    ts = cfg.estimator.sample_time_s
    t_all = time.perf_counter()
    result: dict[str, Any] = {"machine": machine_info(), "source": source_state(),
                              "options": {k: getattr(opts, k) for k in opts.__dataclass_fields__}}
    log.info("input stream: %.0f s of the lockstep closed loop (%s)", opts.stream_s, cfg.name)
    path, cached = stream_log(cfg, proto, int(round(opts.stream_s / ts)), use_cache=opts.use_cache)
    stream = load_stream(path, cfg, proto)
    result["stream"] = {"path": str(path), "cached": cached, "cycles": len(stream),
                        "frames": stream.frames_in_log,
                        "scenario": "launch on ice, 300 Nm per wheel, slip control "
                                    "from 0.05 s (the config's scenario, extended)"}
    log.info("codec")
    result.update(bench_codec(stream, proto, repeat=opts.repeat))
    log.info("cycle: core.step, station, cantools baseline (%d cycles x %d)", len(stream),
             opts.passes)
    result.update(bench_cycle(cfg, proto, stream, opts.passes))
    log.info("replay throughput over %s", path.name)
    result.update(bench_replay(path, cfg, proto, repeat=1 if opts.quick else 2))
    del stream
    if not opts.skip_loop:
        prio = cfg.service.rt_priority if opts.realtime else None
        result["closed_loop"] = closed_loop(cfg, proto, opts.duration_s,
                                            switch_interval_s=opts.switch_interval_s,
                                            realtime_priority=prio)
        if opts.baseline_loop_s > 0:
            result["closed_loop_baseline"] = closed_loop(
                cfg, proto, opts.baseline_loop_s,
                switch_interval_s=BASELINE_SWITCH_INTERVAL_S,
                label=f"closed loop baseline (switch interval {BASELINE_SWITCH_INTERVAL_S} s)",
                realtime_priority=prio)
    result["targets"] = dict(TARGETS)
    result["met"] = targets_met(result)
    result["machine"]["loadavg_after"] = loadavg()
    result["wall_time_s"] = round(time.perf_counter() - t_all, 1)
    return result


def _get(result: dict, dotted: str) -> Any:
    node: Any = result
    for part in dotted.split("."):
        if not isinstance(node, dict) or part not in node:
            return None
        node = node[part]
    return node


def targets_met(result: dict) -> dict[str, bool | None]:
    met: dict[str, bool | None] = {}
    for key, target in TARGETS.items():
        v = _get(result, key)
        if v is None:
            met[key] = None
        elif key.endswith(("speedup_vs_cantools", "frames_per_s")):
            met[key] = v >= target
        else:
            met[key] = v <= target
    return met


# ---------------------------------------------------------------------- the table
def table_rows(r: dict) -> list[tuple[str, str, str, str, str, str]]:
    """(figure, target, measured, baseline, ratio, met) rows for the report."""
    def yes(key: str) -> str:
        v = r.get("met", {}).get(key)
        return "-" if v is None else "yes" if v else "NO"

    def f(x: Any, fmt: str = "{:,.1f}") -> str:
        return "-" if x is None else fmt.format(x)

    rows = []
    rows.append(("codec, us per cycle (5 decode_e2e + 1 encode_e2e)", ">= 5x faster",
                 f(r.get("codec_us_per_cycle"), "{:.2f}"),
                 f(r.get("cantools_us_per_cycle"), "{:.2f}") + " (cantools, no CRC)",
                 f(r.get("codec_speedup_vs_cantools"), "{:.1f}x"),
                 yes("codec_speedup_vs_cantools")))
    rows.append(("codec vs cantools + CRC, us per cycle", "-",
                 f(r.get("codec_us_per_cycle"), "{:.2f}"),
                 f(r.get("cantools_e2e_us_per_cycle"), "{:.2f}") + " (cantools + e2e_crc)",
                 f(r.get("codec_speedup_vs_cantools_e2e"), "{:.1f}x"), "-"))
    cc, cs, cb = (r.get(k, {}) for k in ("cycle_compute_us", "cycle_station_us",
                                         "cycle_cantools_us"))
    for q, tgt, key in (("p50", "<= 50", "cycle_compute_us.p50"), ("p99", "-", None),
                        ("p999", "<= 250", "cycle_compute_us.p999"), ("max", "-", None)):
        rows.append((f"core.step, 4 wheels, us {q}", tgt, f(cc.get(q)),
                     f(cb.get(q)) + " (cantools + step)",
                     f(cb[q] / cc[q] if cc.get(q) and cb.get(q) else None, "{:.1f}x"),
                     yes(key) if key else "-"))
    for q in ("p50", "p99", "p999", "max"):
        rows.append((f"station cycle (on_frame x frames, encode), us {q}", "-", f(cs.get(q)),
                     f(cb.get(q)) + " (cantools + step)",
                     f(cb[q] / cs[q] if cs.get(q) and cb.get(q) else None, "{:.1f}x"), "-"))
    def quad(d: dict) -> str:
        return " / ".join(f(d.get(q)) for q in ("p50", "p99", "p999", "max")) if d else "-"

    bcpu = r.get("cycle_cantools_cpu_us", {})
    for name, key in (("core.step", "cycle_compute"), ("station cycle", "cycle_station")):
        rows.append((f"{name}, thread CPU time, us p50 / p99 / p999 / max", "-",
                     quad(r.get(f"{key}_cpu_us", {})), quad(bcpu) + " (cantools + step)",
                     "-", "-"))
    rows.append(("cycle samples preempted (wall - CPU > 20 us): core / station", "-",
                 f"{cc.get('preempted', '-')} / {cs.get('preempted', '-')} of {cc.get('n', '-')}",
                 f"{cb.get('preempted', '-')} of {cb.get('n', '-')}", "-", "-"))
    cl, cb2 = r.get("closed_loop"), r.get("closed_loop_baseline")
    if cl:
        b = cb2 or {}
        si = (f"switch interval {b.get('switch_interval_s', 0.005):g} s, "
              f"{b.get('duration_s', 0):.3g} s")
        fifo = "SCHED_FIFO" in str(cl.get("scheduling", {}).get("controller", ""))
        rows.append((f"closed loop {cl['duration_s']:.3g} s, switch interval "
                     f"{cl['switch_interval_s']:g} s{', SCHED_FIFO' if fifo else ''}: "
                     f"deadline misses (of {cl['cycles']:,} cycles)", "0",
                     f"{cl['deadline_misses']}", f"{b.get('deadline_misses', '-')} "
                     f"(of {b.get('cycles', 0):,}; {si})", "-",
                     yes("closed_loop.deadline_misses")))
        for q in ("p50", "p99", "p999", "max"):
            rows.append((f"closed loop: node latency, us {q}", "-", f(cl["latency_us"][q]),
                         f(b.get("latency_us", {}).get(q)), "-", "-"))
        for q in ("p50", "p99", "max"):
            rows.append((f"closed loop: sensor burst -> TORQUE_CMD, us {q}", "-",
                         f(cl["sensor_to_torque_us"][q]),
                         f(b.get("sensor_to_torque_us", {}).get(q)), "-", "-"))
        j, bj = cl["torque_period_jitter_us"], b.get("torque_period_jitter_us", {})
        rows.append(("closed loop: TORQUE_CMD period jitter, us std / p99 / max",
                     "-", f"{j['std']:.1f} / {j['p99_abs']:.1f} / {j['max_abs']:.1f}",
                     (f"{bj['std']:.1f} / {bj['p99_abs']:.1f} / {bj['max_abs']:.1f}"
                      if bj else "-"), "-", "-"))
        vj, vbj = cl["vehicle_burst_period_jitter_us"], b.get("vehicle_burst_period_jitter_us")
        rows.append(("closed loop: vehicle sensor-burst period jitter, us std / p99 / max", "-",
                     f"{vj['std']:.1f} / {vj['p99_abs']:.1f} / {vj['max_abs']:.1f}",
                     (f"{vbj['std']:.1f} / {vbj['p99_abs']:.1f} / {vbj['max_abs']:.1f}"
                      if vbj else "-"), "-", "-"))
        rows.append(("closed loop: vehicle overruns / max lag us (warm-up included)", "-",
                     f"{cl['vehicle_overruns']} / {cl['vehicle_max_lag_us']:,.0f}",
                     (f"{b['vehicle_overruns']} / {b['vehicle_max_lag_us']:,.0f}" if b else "-"),
                     "-", "-"))
    if cl:
        def mach(d: dict) -> str:
            m = d.get("machine", {}) if d else {}
            cs_ = d.get("context_switches", {}) if d else {}
            if not m:
                return "-"
            return (f"{m.get('others_cpus', '-')} others, {m.get('steal_cpus', '-')} steal, "
                    f"{m.get('own_cpus', '-')} own; invol. switches ctrl "
                    f"{cs_.get('controller', {}).get('involuntary', '-')}, veh "
                    f"{cs_.get('vehicle', {}).get('involuntary', '-')}")
        rows.append(("closed loop: CPUs taken by others (incl. steal) / steal / this process", "-",
                     mach(cl), mach(cb2 or {}), "-", "-"))

        def split(d: dict) -> str:
            m = (d or {}).get("misses_by_machine_load")
            if not m:
                return "-"
            return (f"{m['quiet_misses']} in {m['quiet_s']:g} s quiet, "
                    f"{m['loaded_misses']} in {m['loaded_s']:g} s loaded")
        rows.append(("closed loop: misses when others + steal < 0.25 CPU (quiet) / more", "-",
                     split(cl), split(cb2 or {}), "-", "-"))

        def causes(d: dict) -> str:
            c = (d or {}).get("miss_causes")
            if not c:
                return "-"
            return (f"{c['no_sensor_frame']} / {c['vehicle_stalled_mid_burst']} / "
                    f"{c['controller_starved']} / {c['next_cycle_frame_first']} "
                    f"({c['with_gc']} with GC)")
        rows.append(("closed loop: misses by cause: no frame / vehicle stalled mid-burst / "
                     "controller starved / next burst first", "-", causes(cl), causes(cb2 or {}),
                     "-", "-"))

        def gcs(d: dict) -> str:
            g = (d or {}).get("gc")
            if not g:
                return "-"
            c, m = g["collections"], g["max_pause_us"]
            return f"{c[0]}/{c[1]}/{c[2]}, max {m[0]:,.0f}/{m[1]:,.0f}/{m[2]:,.0f} us"
        rows.append(("closed loop: GC collections gen 0/1/2, longest pause", "-", gcs(cl),
                     gcs(cb2 or {}), "-", "-"))
        for q in ("p50", "p99", "max"):
            rows.append((f"closed loop: frame sent -> read by the controller, us {q}", "-",
                         f(cl.get("miss_causes", {}).get("send_to_read_us", {}).get(q)),
                         f(b.get("miss_causes", {}).get("send_to_read_us", {}).get(q)),
                         "-", "-"))
    rows.append(("replay, frames/s (read_log + replay_frames)", ">= 300,000",
                 f(r.get("replay_frames_per_s"), "{:,.0f}"),
                 f(r.get("replay_baseline_frames_per_s"), "{:,.0f}") + " (LogReader + cantools)",
                 f(r.get("replay_speedup_vs_baseline"), "{:.1f}x"), yes("replay_frames_per_s")))
    rows.append(("replay_frames alone, frames/s", "-",
                 f(r.get("replay_core_frames_per_s"), "{:,.0f}"),
                 f(r.get("replay_baseline_frames_per_s"), "{:,.0f}"),
                 f(r["replay_core_frames_per_s"] / r["replay_baseline_frames_per_s"]
                   if r.get("replay_baseline_frames_per_s") else None, "{:.1f}x"), "-"))
    rows.append(("read_log alone, frames/s", "-", f(r.get("read_log_frames_per_s"), "{:,.0f}"),
                 "-", "-", "-"))
    return rows


def format_table(r: dict, markdown: bool = False) -> str:
    header = ("figure", "target", "measured", "baseline", "ratio", "met?")
    rows = table_rows(r)
    if markdown:
        lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        lines += ["| " + " | ".join(row) + " |" for row in rows]
        return "\n".join(lines)
    widths = [max(len(str(x[i])) for x in [header, *rows]) for i in range(len(header))]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    lines = [fmt.format(*header), fmt.format(*("-" * w for w in widths))]
    lines += [fmt.format(*row) for row in rows]
    return "\n".join(lines)


__all__ = ["BenchOptions", "TARGETS", "bench_codec", "bench_cycle", "bench_replay",
           "closed_loop", "format_table", "load_stream", "percentiles", "run_all",
           "stream_log", "targets_met"]
