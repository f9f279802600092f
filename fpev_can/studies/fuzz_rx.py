"""Fuzz campaign over the controller's receive path: frames in, limits on every output.

    .venv/bin/python tools/fuzz_rx.py [--frames 1000000] [--seed 1] [--config FILE]

(the command; this module is its engine, :func:`campaign`, and its :func:`main`).

A :class:`~fpev_can.nodes.station.ControllerStation` is fed a random stream mixing

* plausible sensor cycles (wheels turning at random-walk speeds, load and motor side
  consistent, in-sequence counters) and driver requests, so that cycles run with torque
  and the slip controller is active, with random mutations: frames dropped, repeated,
  counters jumped, a byte flipped (fails the CRC), truncated or extended (DLC), the load
  side stuck or offset (encoder plausibility), implausible ACC_X / TORQUE_DEMAND /
  SLIP_TARGET values with a valid CRC, wheel frames in sequence with a valid CRC but a
  physically impossible position (random LOAD_POS, MOTOR_POS or both), and stale replays
  (a copy of the frame 11-16 cycles old, which the 4-bit counter cannot all catch);
* frames with a valid CRC but random counter and random values on every received ID
  (random bytes almost never pass the CRC, so most of the value space is reached only
  this way), and random bytes with the CRC byte fixed up;
* random IDs (unknown ones and the controller's own transmit IDs) with random DLC and
  payload;
* timing: deadline calls at random, silences of up to 30 cycles, bus faults
  (:meth:`~fpev_can.nodes.station.ControllerStation.inputs_lost`).

Every TORQUE_CMD the station emits is decoded and checked against the output rule
(:func:`fpev_can.safety.output_rule_violation`, with one torque scale step of tolerance
for the rounding), and so is the core's unrounded torque of every cycle (no tolerance);
a SAFE_STOP frame must carry zero on every wheel; CTRL_STATUS and CTRL_SLIP must pass
their own CRC. Estimator poisoning
(:class:`PoisonOracle`): in every cycle, a wheel the
station uses without any fault latched must have a speed estimate within 3 rad/s (+5 %)
of the model's true wheel speed (after the estimators' settling time), and every slip
estimate must be finite; each stretch where that fails counts as one poisoned state.
Prints frames/s and the counts by outcome. Exit code 1 if any exception escaped or any
output broke the rule, else 0.
"""

from __future__ import annotations

import argparse
import math
import random
import time
import traceback
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from fpev_can.canbus.e2e import e2e_crc
from fpev_can.core import MODE_SAFE_STOP
from fpev_can.nodes.setup import Setup, load_setup
from fpev_can.nodes.station import ControllerStation
from fpev_can.safety import SENSOR_IMPLAUSIBLE, output_rule_violation
from fpev_can.vehicles.protocol import Protocol
from fpev_can.vehicles.vehicle_frames import VehicleFrames

TWO_PI = 2.0 * math.pi


@dataclass
class FuzzResult:
    frames: int = 0
    seconds: float = 0.0
    injected: Counter = field(default_factory=Counter)
    outcomes: dict = field(default_factory=dict)
    cycles: dict = field(default_factory=dict)
    torque_frames: int = 0
    max_abs_torque: float = 0.0
    #: Torque frames of cycles the station ran braking (D < 0); friction frames checked.
    braking_frames: int = 0
    friction_frames: int = 0
    exceptions: list = field(default_factory=list)
    violations: list = field(default_factory=list)
    poisoned: int = 0

    @property
    def ok(self) -> bool:
        return not self.exceptions and not self.violations and not self.poisoned

    def report(self) -> str:
        rate = self.frames / self.seconds if self.seconds else float("nan")
        lines = [
            f"frames: {self.frames}  in {self.seconds:.1f} s  ({rate:,.0f} frames/s)",
            "injected: " + ", ".join(f"{k} {v}" for k, v in sorted(self.injected.items())),
            "receive outcome: " + ", ".join(f"{k} {v}" for k, v in self.outcomes.items()),
            "cycles: " + ", ".join(f"{k} {v}" for k, v in self.cycles.items()),
            (
                f"torque frames checked: {self.torque_frames} ({self.braking_frames} braking), "
                f"max |T| {self.max_abs_torque:g} Nm; friction frames checked: "
                f"{self.friction_frames}"
            ),
            (
                f"exceptions: {len(self.exceptions)}, rule violations: "
                f"{len(self.violations)}, estimator states poisoned: {self.poisoned}"
            ),
        ]
        for what in (self.exceptions[:3], self.violations[:10]):
            lines += [f"  {w}" for w in what]
        return "\n".join(lines)


class SensorModel:
    """Plausible sensor traffic of one vehicle, with in-sequence counters per message."""

    def __init__(self, setup: Setup, rng: random.Random, braking: bool = True) -> None:
        cfg, proto = setup.cfg, setup.protocol
        self.p, self.rng, self.n = proto, rng, proto.n
        #: The frames of the vehicle's nodes on the protocol.
        self.vehicle_frames = VehicleFrames(proto)
        self.ts = cfg.estimator.sample_time_s
        self.gear = cfg.drivetrain.gear_ratio
        self.lb, self.mb = cfg.encoders.load_bits, cfg.encoders.motor_bits
        self.tmax = cfg.controller.torque_max_nm
        self.angle = [rng.uniform(0, 100) for _ in range(self.n)]
        self.speed = [rng.uniform(0, 30) for _ in range(self.n)]
        self.counters: Counter[int] = Counter()
        self.load_offset = [0] * self.n  # load side off by this many counts
        self.stuck: list[int | None] = [None] * self.n
        self.cycle = 0
        self.demand = 200.0
        #: Braking phases: the brake request (m/s^2 or N m per wheel) and its target.
        self.brake, self.brake_target = 0.0, 0.0
        #: Cycles between brake requests, regenerative limits (0: none sent).
        brake, regen = proto.inputs.brake_message, proto.inputs.regen_limit
        self.brake_every = proto.periods[brake.frame_id] if braking and brake else 0
        self.regen_every = proto.periods[regen.mc.frame_id] if braking and regen else 0
        self.history: dict[int, list[bytes]] = {fid: [] for fid in proto.wheel_ids}

    def _counter(self, frame_id: int) -> int:
        c = self.counters[frame_id]
        self.counters[frame_id] = (c + 1) & 0xF
        return c

    def advance(self) -> None:
        rng = self.rng
        for i in range(self.n):
            s = self.speed[i] + rng.gauss(0.0, 0.1)  # about 100 rad/s^2: a real wheel
            self.speed[i] = min(120.0, max(-5.0, s))
            self.angle[i] += self.speed[i] * self.ts
            if rng.random() < 0.0005:  # a load-side glitch: offset from here on
                self.load_offset[i] = rng.randrange(1 << self.lb)
            if self.stuck[i] is None:
                if rng.random() < 0.0005:  # a load-side stall, about 50 cycles long
                    self.stuck[i] = int(self.angle[i] * (1 << self.lb) / TWO_PI)
            elif rng.random() < 0.02:
                self.stuck[i] = None
        self.cycle += 1

    def wheel(self, i: int) -> tuple[int, bytes]:
        a = self.angle[i]
        stuck = self.stuck[i]
        load = (
            stuck
            if stuck is not None
            else math.floor(a * (1 << self.lb) / TWO_PI) + self.load_offset[i]
        )
        motor = math.floor(a * self.gear * (1 << self.mb) / TWO_PI)
        load &= (1 << self.lb) - 1
        motor &= (1 << self.mb) - 1
        fid = self.p.wheel_ids[i]
        data = self.vehicle_frames.encode_wheel(i, load, motor, self._counter(fid))
        past = self.history[fid]
        past.append(data)
        if len(past) > 17:
            del past[0]
        return fid, data

    def impossible_wheel(self, i: int) -> tuple[int, bytes]:
        """Wheel i's frame of this cycle, in sequence with a valid CRC, but a random
        LOAD_POS (motor side genuine), a random MOTOR_POS, or both."""
        fid, data = self.wheel(i)
        mc, p, rng = self.p.wheel_messages[i], self.p, self.rng
        guard = p.guards[mc.name]
        v = guard.decode(data)
        pos, mot, i_counter = p.wheels[i].position, p.wheels[i].motor_position, guard.i_counter
        assert v is not None and pos is not None and mot is not None and i_counter is not None
        load, motor = int(v[pos.index]), int(v[mot.index])
        kind = rng.random()
        if kind < 0.6 or kind >= 0.8:
            load = rng.randrange(1 << self.lb)
        if kind >= 0.6:
            motor = rng.randrange(1 << self.mb)
        return fid, self.vehicle_frames.encode_wheel(i, load, motor, int(v[i_counter]))

    def stale_copy(self, i: int) -> tuple[int, bytes] | None:
        """A copy of wheel i's frame of 11-16 cycles ago (None if there is none yet)."""
        fid = self.p.wheel_ids[i]
        past = self.history[fid]
        old = self.rng.randint(11, 16)
        return (fid, past[-old]) if len(past) >= old else None

    def accel(self, implausible: bool = False) -> tuple[int, bytes]:
        rng = self.rng
        ax = rng.uniform(-32.0, 32.0) if implausible else rng.gauss(0.0, 2.0)
        fid = self.p.accel_message.frame_id
        return fid, self.vehicle_frames.encode_accel(
            ax, rng.gauss(0, 1), rng.gauss(0, 0.1), self._counter(fid)
        )

    def driver(self, implausible: bool = False) -> tuple[int, bytes]:
        rng = self.rng
        if rng.random() < 0.05:
            self.demand = rng.choice((0.0, self.tmax, rng.uniform(-self.tmax, self.tmax)))
        demand, target = self.demand, rng.choice((0.2, 0.2, 0.1, 0.5, 0.9))
        if implausible:
            if rng.random() < 0.5:
                demand = rng.choice((-1.0, 1.0)) * rng.uniform(self.tmax, 700.0)
            else:
                target = rng.choice((0.0, 0.95, 1.0, rng.uniform(0.9, 1.0)))
        fid = self.p.driver_message.frame_id
        return fid, self.vehicle_frames.encode_driver(
            demand, target, rng.random() < 0.8, self._counter(fid)
        )

    def brake_request(self, implausible: bool = False) -> tuple[int, bytes]:
        """The brake request: braking phases of a random length (a 1 g stop, a light or a
        random one, a requested braking target or none), released in between."""
        rng, p = self.rng, self.p
        assert p.inputs.brake_message is not None
        if rng.random() < 0.03:
            self.brake = rng.choice((0.0, 0.0, 9.81, 3.0, rng.uniform(0.0, 15.0)))
            self.brake_target = rng.choice((0.0, 0.0, -0.15, -0.1, -0.3))
        decel, target = self.brake, self.brake_target
        if implausible:
            decel, target = rng.choice(((25.0, target), (decel, -0.95), (-1.0, target)))
        torque = decel * 100.0  # where the profile binds the request as a torque
        return p.inputs.brake_message.frame_id, self.vehicle_frames.encode_brake(
            decel, torque, target, self._counter(p.inputs.brake_message.frame_id)
        )

    def regen_limit(self) -> tuple[int, bytes]:
        """The battery's limit: none (top of the range), full, low or 0."""
        p = self.p
        assert p.inputs.regen_limit is not None
        limit = self.rng.choice((math.inf, 300.0, 50.0, 0.0))
        return p.inputs.regen_limit.mc.frame_id, self.vehicle_frames.encode_regen(
            limit, self._counter(p.inputs.regen_limit.mc.frame_id)
        )

    def cycle_frames(self, hostile: bool, injected: Counter) -> list[tuple[int, bytes]]:
        frames = []
        rng = self.rng
        if self.cycle % 5 == 0:
            frames.append(self.driver(hostile and rng.random() < 0.03))
        if self.brake_every and self.cycle % self.brake_every == 0:
            frames.append(self.brake_request(hostile and rng.random() < 0.03))
        if self.regen_every and self.cycle % self.regen_every == 0:
            frames.append(self.regen_limit())
        for i in range(self.n):
            r = rng.random() if hostile else 1.0
            if r < 0.004:
                injected["impossible_value"] += 1
                frames.append(self.impossible_wheel(i))
                continue
            frames.append(self.wheel(i))
            if r < 0.008:
                stale = self.stale_copy(i)
                if stale is not None:
                    injected["stale_replay"] += 1
                    frames.append(stale)
        frames.append(self.accel(hostile and rng.random() < 0.01))
        return frames


def random_e2e_frame(
    proto: Protocol, rng: random.Random, braking: bool = True
) -> tuple[int, bytes]:
    """A frame on a received ID with a valid CRC, random counter and random values (on
    the brake request's and regenerative limit's IDs too if ``braking``)."""
    regen = proto.inputs.regen_limit
    extra = [
        mc
        for mc in (proto.inputs.brake_message, regen.mc if regen is not None else None)
        if mc is not None and braking
    ]
    mc = rng.choice([*proto.wheel_messages, proto.accel_message, proto.driver_message, *extra])
    if rng.random() < 0.5:
        values = []
        for name in mc.payload_names:
            lo, hi = mc.limits[mc.signal_index(name)]
            values.append(rng.choice((lo, hi, 0)) if rng.random() < 0.2 else rng.uniform(lo, hi))
        return mc.frame_id, mc.encode_e2e(values, rng.randrange(16))
    body = bytes(rng.randrange(256) for _ in range(mc.length - 1))
    data = bytes((e2e_crc(mc.frame_id, body),)) + body  # fpev4: the CRC is byte 0
    return mc.frame_id, data


def mutate(
    frame: tuple[int, bytes], rng: random.Random, injected: Counter, rate: float
) -> tuple[int, bytes] | None:
    """The frame, or a mutation of it (``rate`` 1: 6 % of the frames), or None (dropped)."""
    r = rng.random() / rate
    cid, data = frame
    if r < 0.03:
        injected["dropped"] += 1
        return None
    if r < 0.05:
        injected["byte_flipped"] += 1
        k = rng.randrange(len(data))
        return cid, data[:k] + bytes((data[k] ^ (1 << rng.randrange(8)),)) + data[k + 1 :]
    if r < 0.06:
        injected["dlc_changed"] += 1
        return cid, data[: rng.randrange(len(data))] if rng.random() < 0.5 else data + bytes(
            rng.randrange(256) for _ in range(rng.randint(1, 8 - len(data)))
        )
    injected["valid"] += 1
    return frame


def _sensor_cycle(
    model: SensorModel,
    rng: random.Random,
    inj: Counter,
    hostile: bool,
    feed: Callable[[int, bytes], None],
    deadline: Callable[[], None],
) -> None:
    """One cycle of sensor frames, each perhaps mutated or sent twice, then the simulated
    time advances and the node's deadline perhaps fires."""
    inj["sensor_cycles"] += 1
    for frame in model.cycle_frames(hostile, inj):
        f = mutate(frame, rng, inj, 1.0 if hostile else 0.02)
        if f is not None:
            feed(*f)
            if rng.random() < 0.01:
                inj["repeated"] += 1
                feed(*f)
    model.advance()
    if rng.random() < (0.3 if hostile else 0.01):  # the node's deadline
        deadline()


def campaign(
    frames: int = 100_000,
    seed: int = 1,
    setup: Setup | None = None,
    max_violations: int = 50,
    braking: bool = True,
) -> FuzzResult:
    """Run the campaign for at least ``frames`` frames on ``setup`` (default: the packaged
    configuration and vehicle, :func:`~fpev_can.nodes.setup.load_setup`); see the module
    docstring. ``braking`` False: no brake request or regenerative limit is sent (driving
    only)."""
    setup = setup or load_setup()
    rng = random.Random(seed)
    st = ControllerStation(setup)
    model = SensorModel(setup, rng, braking)
    res = FuzzResult()
    checker = OutputChecker(st, max_violations)
    oracle = PoisonOracle(st, model)
    res.violations = checker.violations

    def check(out: list[tuple[int, bytes]]) -> None:
        checker.check(out, f"frame {res.frames}")
        oracle.after()

    def feed(cid: int, data: bytes) -> None:
        res.frames += 1
        try:
            check(st.on_frame(cid, data))
        except Exception:  # noqa: BLE001 - the campaign's point: nothing may escape
            res.exceptions.append(
                f"on_frame(0x{cid:X}, {data.hex()}): " + traceback.format_exc(limit=3)
            )

    def deadline() -> None:
        try:
            check(st.on_deadline())
        except Exception:  # noqa: BLE001
            res.exceptions.append("on_deadline(): " + traceback.format_exc(limit=3))

    t0 = time.perf_counter()
    _run_episodes(frames, st, model, rng, res, feed, deadline)
    res.seconds = time.perf_counter() - t0
    _tally(st, checker, oracle, res)
    return res


def _run_episodes(
    frames: int,
    st: ControllerStation,
    model: SensorModel,
    rng: random.Random,
    res: FuzzResult,
    feed: Callable[[int, bytes], None],
    deadline: Callable[[], None],
) -> None:
    """Calm and hostile episodes of random input until ``frames`` frames were fed (or ten
    exceptions escaped); counts each kind of injection in ``res.injected``."""
    proto = st.proto
    inj = res.injected
    rx_ids = list(proto.rx_ids)
    tx_ids = list(proto.tx_ids)
    episode_left, hostile = 0, False
    while res.frames < frames and len(res.exceptions) < 10:
        if episode_left == 0:  # calm stretches (clean traffic, rare faults) and hostile ones
            episode_left, hostile = rng.randint(100, 2000), rng.random() < 0.5
            inj["episodes_hostile" if hostile else "episodes_calm"] += 1
        episode_left -= 1
        r = rng.random() if hostile else 0.6 * rng.random()
        if r < 0.62:
            _sensor_cycle(model, rng, inj, hostile, feed, deadline)
        elif r < 0.72:
            inj["random_e2e"] += 1
            feed(*random_e2e_frame(proto, rng, model.brake_every > 0))
        elif r < 0.80:
            inj["random_id"] += 1
            cid = rng.choice((rng.randrange(0x800), rng.choice(rx_ids)))
            feed(cid, bytes(rng.randrange(256) for _ in range(rng.randint(0, 8))))
        elif r < 0.81:
            inj["tx_id"] += 1
            feed(rng.choice(tx_ids), bytes(rng.randrange(256) for _ in range(8)))
        elif r < 0.86:
            inj["driver"] += 1
            feed(*model.driver(rng.random() < 0.2))
        elif r < 0.94:
            inj["deadline"] += 1
            deadline()
        elif r < 0.95:
            inj["silence"] += 1
            for _ in range(rng.randint(1, 30)):
                deadline()
                model.advance()
        elif r < 0.952:
            inj["bus_fault"] += 1
            st.inputs_lost()
        else:
            inj["counter_jump"] += 1
            fid = rng.choice(rx_ids)
            model.counters[fid] = (model.counters[fid] + rng.randint(2, 15)) & 0xF


def _tally(
    st: ControllerStation, checker: OutputChecker, oracle: PoisonOracle, res: FuzzResult
) -> None:
    """Fill ``res`` with the station's receive outcomes, cycle counts and poisoned
    estimator states, and flag outcomes that do not add up to the frames fed."""
    err = st.error_counts()
    total = sum(c.stats.frames for c in st.checks.values())
    accepted = sum(c.stats.accepted for c in st.checks.values())
    res.outcomes = {
        "accepted": accepted,
        "dlc_error": err["dlc_errors"],
        "crc_error": err["crc_errors"],
        "counter_repeated": err["counter_repeated"],
        "range_error": err["range_errors"],
        "unknown_id": st.stats.unknown_frames,
        "tx_id_conflict": st.stats.tx_id_conflicts,
        "counter_jumps (taken)": err["counter_jumps"],
        "checked_total": total,
    }
    if total + st.stats.unknown_frames + st.stats.tx_id_conflicts != res.frames:
        res.violations.append("receive outcomes do not add up to the frames fed")
    res.torque_frames, res.max_abs_torque = checker.torque_frames, checker.max_abs_torque
    res.braking_frames, res.friction_frames = checker.braking_frames, checker.friction_frames
    res.poisoned = oracle.count
    res.violations += [f"poisoned: {e}" for e in oracle.examples]
    s = st.stats
    res.cycles = {
        "total": s.cycles,
        "late": s.deadline_cycles,
        "safe_stop": s.safe_stop_cycles,
        "degraded": s.degraded_cycles,
        "normal": s.cycles - s.safe_stop_cycles - s.degraded_cycles,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=1_000_000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument(
        "--config",
        type=Path,
        default=None,
        help="configuration (default: the packaged fpev4_sawyer.yaml)",
    )
    ap.add_argument(
        "--no-braking",
        action="store_true",
        help="drive only: no brake requests or regenerative limits among the frames",
    )
    args = ap.parse_args(argv)
    res = campaign(args.frames, args.seed, load_setup(args.config), braking=not args.no_braking)
    print(res.report())
    return 0 if res.ok else 1


class OutputChecker:
    """Checks what a station emits against the output rule, cycle by cycle.

    Call :meth:`check` with the frames of every ``on_frame`` / ``on_deadline`` call: one
    call runs at most one cycle (the sensor set has at least two frames), so the station's
    ``inp``, ``core.out`` and ``mode`` are that cycle's when the frames come back.
    """

    def __init__(self, station: ControllerStation, max_violations: int = 50) -> None:
        self.st = station
        self.p = p = station.proto
        self.vehicle_frames = VehicleFrames(p)  #: reads the torque frames as the inverters do
        cfg = station.cfg
        self.n = p.n
        self.tmax = cfg.controller.torque_max_nm
        self.step = cfg.controller.torque_rate_max_nm_per_s * cfg.estimator.sample_time_s
        self.respin = cfg.controller.respin_torque_max_nm
        self.q = abs(p.torque_message.message.get_signal_by_name("TQ_FL").scale)
        self.ids = (p.torque_message.frame_id,)
        #: Every other message the station sends (status, slip, targets, friction brake).
        self.others = {fid: tx.mc for fid, tx in p.tx.items() if fid != self.ids[0]}
        self.friction_check = station.friction_check
        self.prev_core = [0.0] * self.n
        self.prev_frame = [0.0] * self.n
        self.last_counter: int | None = None
        self.cycles_seen = station.stats.cycles
        self.torque_frames = 0
        self.braking_frames = 0  # torque frames of cycles run with D < 0
        self.friction_frames = 0
        self.friction_ids = frozenset(mc.frame_id for mc in p.outputs.friction_messages)
        self.max_abs_torque = 0.0
        self.max_violations = max_violations
        self.violations: list[str] = []

    def _bad(self, where: str, msg: str) -> None:
        if len(self.violations) < self.max_violations:
            self.violations.append(f"{where}, cycle {self.st.stats.cycles}: {msg}")

    def check(self, frames: list[tuple[int, bytes]], where: str = "") -> None:
        st = self.st
        cycles = st.stats.cycles - self.cycles_seen
        self.cycles_seen = st.stats.cycles
        n_tq = sum(1 for cid, _ in frames if cid == self.ids[0])
        if n_tq != cycles:
            self._bad(where, f"{cycles} cycles ran but {n_tq} TORQUE_CMD frames came out")
        # D as the station ran with it: negative while the driver brakes
        driver = st.core.out.driver_request
        for cid, data in frames:
            if cid != self.ids[0]:
                mc = self.others.get(cid)
                if mc is None or not mc.check_e2e(data):
                    self._bad(where, f"bad output frame 0x{cid:X} {data.hex()}")
                if cid in self.friction_ids:
                    self.friction_frames += 1
                    bad = self.friction_check.check([(cid, data)], driver)
                    if bad:
                        self._bad(where, bad)
                continue
            self.torque_frames += 1
            self.braking_frames += driver < 0.0
            dec = self.vehicle_frames.decode_torque(cid, data)
            if dec is None:
                self._bad(where, f"TORQUE_CMD fails its own CRC: {data.hex()}")
                continue
            carried, mode, counter = dec
            torques = [carried.get(i, 0.0) for i in range(self.n)]
            if self.last_counter is not None and counter != (self.last_counter + 1) & 0xF:
                self._bad(where, f"TORQUE_CMD counter {self.last_counter} -> {counter}")
            self.last_counter = counter
            core_t = st.core.out.torque
            for i in range(self.n):
                bad = output_rule_violation(
                    self.prev_core[i], core_t[i], driver, self.tmax, self.step, 0.0, self.respin
                )
                if bad:
                    self._bad(where, f"core wheel {i}: {bad}")
                bad = output_rule_violation(
                    self.prev_frame[i],
                    torques[i],
                    driver,
                    self.tmax,
                    self.step,
                    self.q,
                    self.respin,
                )
                if bad:
                    self._bad(where, f"frame wheel {i}: {bad}")
                if mode == MODE_SAFE_STOP and (torques[i] != 0.0 or core_t[i] != 0.0):
                    self._bad(where, f"SAFE_STOP with {torques[i]} Nm on wheel {i}")
                a = abs(torques[i])
                if a > self.max_abs_torque:
                    self.max_abs_torque = a
            self.prev_core[:] = core_t[: self.n]
            self.prev_frame[:] = torques[: self.n]


class PoisonOracle:
    """Counts estimator states poisoned: stretches of cycles in which a wheel the station
    uses with no fault latched has a speed estimate off the model's true wheel speed (by
    more than 3 rad/s + 5 %) for longer than the estimators settle after a (re)start,
    or any slip estimate is not finite."""

    def __init__(self, station: ControllerStation, model: SensorModel) -> None:
        self.st, self.model = station, model
        self.n = station.n
        self.bad = [False] * self.n
        self.off = [0] * self.n  # consecutive cycles off
        est = station.cfg.estimator
        #: The estimators' settling (start, restart after a loss): 5 time constants.
        self.settle = math.ceil(5.0 / (2.0 * math.pi * est.cutoff_hz * est.sample_time_s)) + 5
        self.count = 0
        self.examples: list[str] = []
        self.cycles_seen = station.stats.cycles

    def after(self) -> None:
        st = self.st
        if st.stats.cycles == self.cycles_seen:
            return
        self.cycles_seen = st.stats.cycles
        word, out = st.fault_word, st.core.out
        for i in range(self.n):
            used = (
                not (st.wheels[i].faulted(word) or word >> SENSOR_IMPLAUSIBLE & 1)
                and st.mode != MODE_SAFE_STOP
            )
            true = self.model.speed[i]
            off = used and abs(out.omega[i] - true) > 3.0 + 0.05 * abs(true)
            lam = out.slip[i]
            self.off[i] = self.off[i] + 1 if off else 0
            off = self.off[i] > self.settle or not -math.inf < lam < math.inf
            if off and not self.bad[i]:
                self.count += 1
                if len(self.examples) < 5:
                    self.examples.append(
                        f"cycle {st.stats.cycles}, wheel {i}: estimate "
                        f"{out.omega[i]:.3g} rad/s, true {true:.3g}, "
                        f"slip {lam:.3g}"
                    )
            self.bad[i] = off
