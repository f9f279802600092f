"""Safety: fault injection matrix, output limits under any input, bus faults, start-up checks.

Times are in control cycles (1 ms). Nt = service.timeout_cycles, Nr = recovery_cycles,
Nc = encoder_confirm_cycles.
"""

from __future__ import annotations

import math
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import can
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as hs

from fpev_can.canbus.e2e import e2e_crc
from fpev_can.cli import main
from fpev_can.config import with_overrides
from fpev_can.control.limits import TorqueLimiter
from fpev_can.core import MODE_DEGRADED, MODE_SAFE_STOP, ControllerCore, CycleInput
from fpev_can.errors import ConfigError
from fpev_can.nodes.controller import ControllerNode
from fpev_can.nodes.setup import Setup, load_protocol
from fpev_can.nodes.station import ControllerStation
from fpev_can.nodes.vehicle import VehicleStation
from fpev_can.safety import (
    ACCEL_LOST,
    BUS_ERROR,
    COUNTER_ERROR,
    CRC_ERROR,
    DEADLINE_MISS,
    DLC_ERROR,
    DRIVER_LOST,
    LOAD_ENC,
    RANGE_ERROR,
    TX_ID_CONFLICT,
    WHEEL_LOST,
    EncoderCheck,
    FaultMonitor,
    encoder_tolerance_rad,
    fault_names,
    output_rule_violation,
)
from fpev_can.vehicles.vehicle_frames import VehicleFrames
from vehicle_side import torque_command

FL, FR, RL, RR = range(4)
K0 = 100  # first faulty cycle of every injection


@pytest.fixture(scope="module")
def drive_cfg(sawyer_cfg):
    """Four wheels at 10 m/s on dry tarmac, 300 Nm each, slip control on (it passes the
    driver's torque: the slip stays below target), so every wheel carries 300 Nm."""
    return with_overrides(
        sawyer_cfg,
        {
            "scenario.initial_speed_mps": 10.0,
            "scenario.road": [{"surface": "dry", "from_s": 0.0}],
            "scenario.driver": [{"from_s": 0.0, "torque_nm": 300.0, "slip_control": True}],
        },
    )


# --------------------------------------------------------------------------- harness


@dataclass
class Rec:
    fault: int
    mode: int
    torque: list[float]
    load_valid: list[bool]
    accel_valid: bool
    resistance: float
    omega_est: list[float]
    omega_true: list[float]


Inject = Callable[["Harness", int, list], list]


class Harness:
    """Controller station and simulated vehicle in lockstep, frames between them."""

    def __init__(self, cfg) -> None:
        self.cfg = cfg
        self.p = load_protocol(cfg)
        self.st = ControllerStation(Setup(self.p))
        self.vs = VehicleStation(Setup(self.p))
        self.recs: list[Rec] = []
        self.prev: dict[int, bytes] = {}
        self.state: dict = {}

    def run(
        self, cycles: int, inject: Inject | None = None, k0: int = K0, until: int | None = None
    ) -> Harness:
        p, st, vs = self.p, self.st, self.vs
        tq_id = p.torque_message.frame_id
        for k in range(cycles):
            frames = vs.sensor_frames()
            original = dict(frames)
            if inject is not None and k >= k0 and (until is None or k < until):
                frames = inject(self, k, frames)
            out = []
            for cid, data in frames:
                out += st.on_frame(cid, data)
            if not any(cid == tq_id for cid, _ in out):  # the node's deadline
                out += st.on_deadline()
            tq = [d for cid, d in out if cid == tq_id]
            assert len(tq) == 1, f"cycle {k}: {len(tq)} torque frames"
            for cid, data in out:
                vs.on_frame(cid, data)
            torques, mode, _ = torque_command(p, tq[0])
            assert mode == st.mode
            true = vs.plant.true_state()
            self.recs.append(
                Rec(
                    st.fault_word,
                    mode,
                    torques,
                    list(st.inp.load_valid),
                    st.inp.accel_valid,
                    st.core.out.resistance_est,
                    list(st.core.out.omega),
                    list(true.wheel_speed_radps),
                )
            )
            self.prev.update(original)
            vs.advance()
        return self

    def set_cycles(self, bit: int) -> list[int]:
        return [k for k, r in enumerate(self.recs) if r.fault >> bit & 1]


def reencode(mc, data: bytes, **changes) -> bytes:
    """``data`` with some signals changed, a valid CRC and the same counter."""
    vals = dict(zip(mc.signal_names, mc.decode(data), strict=True))
    vals.update(changes)
    return mc.encode_e2e([vals[n] for n in mc.payload_names], vals["COUNTER"])


# injections: (harness, cycle, frames) -> frames
def drop(*ids_of):
    def inject(h, k, frames):
        ids = {f(h.p) for f in ids_of}
        return [f for f in frames if f[0] not in ids]

    return inject


def wheel_id(i):
    return lambda p: p.wheel_ids[i]


def accel_id(p):
    return p.accel_message.frame_id


def driver_id(p):
    return p.driver_message.frame_id


def all_sensors(h, k, frames):
    sensors = set(h.p.sensor_ids)
    return [f for f in frames if f[0] not in sensors]


def corrupt_crc(i):
    def inject(h, k, frames):
        wid = h.p.wheel_ids[i]
        return [
            (cid, bytes((d[0] ^ 0x5A,)) + d[1:]) if cid == wid else (cid, d) for cid, d in frames
        ]

    return inject


def truncate(i):
    def inject(h, k, frames):
        wid = h.p.wheel_ids[i]
        return [(cid, d[:-1]) if cid == wid else (cid, d) for cid, d in frames]

    return inject


def load_stuck(i):
    def inject(h, k, frames):
        mc = h.p.wheel_messages[i]
        out = []
        for cid, d in frames:
            if cid == mc.frame_id:
                stuck = h.state.setdefault("stuck", mc.decode(d)[mc.signal_index("LOAD_POS")])
                out.append((cid, reencode(mc, d, LOAD_POS=stuck)))
            else:
                out.append((cid, d))
        return out

    return inject


def load_offset(i, counts):
    def inject(h, k, frames):
        mc = h.p.wheel_messages[i]
        out = []
        for cid, d in frames:
            if cid == mc.frame_id:
                load = mc.decode(d)[mc.signal_index("LOAD_POS")]
                out.append((cid, reencode(mc, d, LOAD_POS=(load + counts) % (1 << 20))))
            else:
                out.append((cid, d))
        return out

    return inject


def repeat_last(i):
    """A stuck sender: wheel i's frame of cycle K0 - 1 over and over (same counter)."""

    def inject(h, k, frames):
        wid = h.p.wheel_ids[i]
        stale = h.state.setdefault("stale", h.prev[wid])
        return [(cid, stale if cid == wid else d) for cid, d in frames]

    return inject


def signal(msg_of, **changes):
    def inject(h, k, frames):
        mc = msg_of(h.p)
        return [(cid, reencode(mc, d, **changes) if cid == mc.frame_id else d) for cid, d in frames]

    return inject


def tx_conflict(h, k, frames):
    return [(h.p.torque_message.frame_id, bytes(8)), *frames]


def bus_error(h, k, frames):
    """What ControllerNode._bus_fault does to its station, then the bus works again."""
    h.st.raised |= 1 << BUS_ERROR
    h.st.inputs_lost()
    return frames


# reactions: (harness, first set cycle per bit, clear cycle per bit) -> None
def wheel_ramps_out(w):
    def check(h, first, clear):
        start, end = first[WHEEL_LOST + w], clear[WHEEL_LOST + w]
        step = h.cfg.controller.torque_rate_max_nm_per_s * h.cfg.estimator.sample_time_s
        t0 = h.recs[start - 1].torque[w]
        ramp = math.ceil(t0 / step)
        for k in range(start, end):
            r = h.recs[k]
            assert r.mode == MODE_DEGRADED
            assert r.torque[w] <= max(0.0, t0 - (k - start + 1) * step) + 0.125
            if k >= start + ramp - 1:
                assert r.torque[w] == 0.0, (k, r.torque)  # zero until the fault clears
            assert all(r.torque[j] > 200 for j in range(4) if j != w)  # the others drive on
        assert h.recs[end + 8].torque[w] > 200  # back after recovery

    return check


def runs_on_motor_side(w):
    def check(h, first, clear):
        start, end = first[LOAD_ENC + w], clear[LOAD_ENC + w]
        for k in range(start, end):
            r = h.recs[k]
            assert not r.load_valid[w] and r.mode == MODE_DEGRADED
            assert r.torque[w] > 200  # torque carries on
            assert abs(r.omega_est[w] - r.omega_true[w]) < 0.03 * r.omega_true[w]
        assert h.recs[end].load_valid[w] and h.recs[end].mode != MODE_DEGRADED

    return check


def accel_held(hold_cycles):
    def check(h, first, clear):
        start, end = first[ACCEL_LOST], clear[ACCEL_LOST]
        held = h.recs[start - 1].resistance
        for k in range(start, end):
            r = h.recs[k]
            assert not r.accel_valid and r.resistance == held and r.mode == MODE_DEGRADED
            if k < start + hold_cycles:
                assert min(r.torque) > 200  # slip control on held Fdr
            elif k >= start + hold_cycles + 7:
                assert max(r.torque) == 0.0  # held too long: ramped out
        assert h.recs[end].accel_valid
        assert min(h.recs[end + 8].torque) > 200

    return check


def safe_stop(bit):
    def check(h, first, clear):
        start, end = first[bit], clear[bit]
        for k in range(start, end):
            assert h.recs[k].mode == MODE_SAFE_STOP and h.recs[k].torque == [0.0] * 4, k
        assert h.recs[start - 1].torque != [0.0] * 4  # cut at once, no ramp
        assert min(h.recs[end + 8].torque) > 200

    return check


def info_only(h, first, clear):
    for r in h.recs[K0:]:
        assert r.mode not in (MODE_SAFE_STOP, MODE_DEGRADED) and min(r.torque) > 200


@dataclass
class Fault:
    name: str
    inject: Inject
    until: int | None  # last faulty cycle + 1 (None: from K0 on, for good)
    detect: dict[int, int]  # bit -> set no later than K0 + this
    clear: dict[int, tuple[int, int]]  # bit -> clears at ref + lo .. ref + hi
    react: Callable
    ref: str = "until"  # the cycle clear windows count from: "until" or "k0"
    overrides: dict = field(default_factory=dict)


R, NT, NC = 50, 5, 3
WINDOW = (R - 1, R - 1)
FAULTS = [
    Fault(
        "wheel RL lost",
        drop(wheel_id(RL)),
        K0 + 20,
        {WHEEL_LOST + RL: NT, LOAD_ENC + RL: NT, DEADLINE_MISS: 0},
        {WHEEL_LOST + RL: WINDOW, LOAD_ENC + RL: WINDOW, DEADLINE_MISS: WINDOW},
        wheel_ramps_out(RL),
    ),
    Fault(
        "wheel FL stuck counter (repeated frame)",
        repeat_last(FL),
        K0 + 20,
        {COUNTER_ERROR: 0, WHEEL_LOST + FL: NT},
        {COUNTER_ERROR: WINDOW, WHEEL_LOST + FL: WINDOW},
        wheel_ramps_out(FL),
    ),
    Fault(
        "load encoder RL stuck",
        load_stuck(RL),
        K0 + 30,
        {LOAD_ENC + RL: NC + 1},
        {LOAD_ENC + RL: (R - 1, R + NC + 1)},
        runs_on_motor_side(RL),
    ),
    # a jump no wheel can make: the plausibility gate drops it in its own cycle (+0)
    Fault(
        "load encoder FR offset (glitch)",
        load_offset(FR, 1 << 17),
        None,
        {LOAD_ENC + FR: 0},
        {LOAD_ENC + FR: (R, R)},
        runs_on_motor_side(FR),
        ref="k0",
    ),
    Fault(
        "accelerometer lost",
        drop(accel_id),
        K0 + 60,
        {ACCEL_LOST: NT},
        {ACCEL_LOST: WINDOW},
        accel_held(30),
        overrides={"service.accel_hold_max_s": 0.03},
    ),
    Fault(
        "ACC_X implausible (valid CRC)",
        signal(lambda p: p.accel_message, ACC_X=25.0),
        K0 + 20,
        {RANGE_ERROR: 0, ACCEL_LOST: NT},
        {RANGE_ERROR: WINDOW, ACCEL_LOST: WINDOW},
        accel_held(500),
    ),
    Fault(
        "all sensors lost",
        all_sensors,
        K0 + 20,
        {**{WHEEL_LOST + i: NT for i in range(4)}, ACCEL_LOST: NT},
        {**{WHEEL_LOST + i: WINDOW for i in range(4)}, ACCEL_LOST: WINDOW},
        safe_stop(ACCEL_LOST),
    ),
    Fault(
        "driver request lost",
        drop(driver_id),
        K0 + 40,
        {DRIVER_LOST: 5},
        {DRIVER_LOST: WINDOW},
        safe_stop(DRIVER_LOST),
    ),
    Fault(
        "TORQUE_DEMAND above torque_max",
        signal(lambda p: p.driver_message, TORQUE_DEMAND=520.0),
        K0 + 40,
        {RANGE_ERROR: 0, DRIVER_LOST: 5},
        {RANGE_ERROR: (R - 5, R - 5), DRIVER_LOST: WINDOW},
        safe_stop(DRIVER_LOST),
    ),
    Fault(
        "SLIP_TARGET 0.95",
        signal(lambda p: p.driver_message, SLIP_TARGET=0.95),
        K0 + 40,
        {RANGE_ERROR: 0, DRIVER_LOST: 5},
        {DRIVER_LOST: WINDOW},
        safe_stop(DRIVER_LOST),
    ),
    Fault(
        "SLIP_TARGET 1.0",  # 0 is no request (the core's own target), not a fault
        signal(lambda p: p.driver_message, SLIP_TARGET=1.0),
        K0 + 40,
        {RANGE_ERROR: 0, DRIVER_LOST: 5},
        {DRIVER_LOST: WINDOW},
        safe_stop(DRIVER_LOST),
    ),
    Fault(
        "CRC errors on FL, 3 cycles",
        corrupt_crc(FL),
        K0 + 3,
        {CRC_ERROR: 0, DEADLINE_MISS: 0},
        {CRC_ERROR: WINDOW, DEADLINE_MISS: WINDOW},
        info_only,
    ),
    Fault(
        "DLC errors on RR, 2 cycles",
        truncate(RR),
        K0 + 2,
        {DLC_ERROR: 0},
        {DLC_ERROR: WINDOW},
        info_only,
    ),
    Fault(
        "counter jump on FR (2 frames lost)",
        drop(wheel_id(FR)),
        K0 + 2,
        {COUNTER_ERROR: 2, DEADLINE_MISS: 0},
        {COUNTER_ERROR: (R, R), DEADLINE_MISS: WINDOW},
        info_only,
    ),
    Fault(
        "frame on our TX ID",
        tx_conflict,
        K0 + 1,
        {TX_ID_CONFLICT: 0},
        {TX_ID_CONFLICT: WINDOW},
        safe_stop(TX_ID_CONFLICT),
    ),
    Fault(
        "bus error (reopened at once)",
        bus_error,
        K0 + 1,
        {BUS_ERROR: 0},
        {BUS_ERROR: WINDOW},
        safe_stop(BUS_ERROR),
    ),
]


@pytest.mark.parametrize("fault", FAULTS, ids=[f.name for f in FAULTS])
def test_fault_reaction_and_recovery(fault, drive_cfg):
    cfg = with_overrides(drive_cfg, fault.overrides) if fault.overrides else drive_cfg
    assert cfg.service.recovery_cycles == R and cfg.service.timeout_cycles == NT
    end = (fault.until or K0 + 1) + R + 40
    h = Harness(cfg).run(end, fault.inject, K0, fault.until)
    assert all(r.fault == 0 for r in h.recs[:K0]), "fault-free start"
    ref = fault.until if fault.ref == "until" else K0
    first, clear = {}, {}
    for bit, bound in fault.detect.items():
        ks = h.set_cycles(bit)
        assert ks, f"{fault_names(1 << bit)} never set"
        first[bit], clear[bit] = ks[0], ks[-1] + 1
        assert ks[0] - K0 <= bound, f"{fault_names(1 << bit)} set at +{ks[0] - K0}"
        assert ks == list(range(ks[0], ks[-1] + 1)), "latched without gaps"
        lo, hi = fault.clear.get(bit, (0, 10**6))
        assert lo <= clear[bit] - ref <= hi, (
            f"{fault_names(1 << bit)} cleared at ref+{clear[bit] - ref}, expected {lo}..{hi}"
        )
    assert h.recs[-1].fault == 0, fault_names(h.recs[-1].fault)
    fault.react(h, first, clear)


def test_safe_stops_cut_within_10_ms(drive_cfg):
    """All sensors lost, or the driver request lost: zero on every wheel within 10 ms of
    the last valid frame."""
    h = Harness(drive_cfg).run(K0 + 20, all_sensors, K0)
    stop = next(k for k, r in enumerate(h.recs) if r.mode == MODE_SAFE_STOP)
    assert stop - (K0 - 1) <= 10 and h.recs[stop].torque == [0.0] * 4
    h = Harness(drive_cfg).run(K0 + 20, drop(driver_id), K0)
    last_driver = (K0 - 1) // 5 * 5
    stop = next(k for k, r in enumerate(h.recs) if r.mode == MODE_SAFE_STOP)
    assert stop - last_driver <= 10 and h.recs[stop].torque == [0.0] * 4


def test_loss_reactions_at_the_documented_cycle(drive_cfg):
    """docs/safety.md: all sensors lost -> zero torque in the (Nt + 1)th cycle after the
    last frames' cycle; driver request lost -> in the (ceil(driver_timeout_s / Ts) + 1)th
    cycle after the last valid request's (6 and 9 with the defaults)."""
    h = Harness(drive_cfg).run(K0 + 20, all_sensors, K0)
    stop = next(k for k, r in enumerate(h.recs) if r.mode == MODE_SAFE_STOP)
    assert stop - (K0 - 1) == NT + 1 == 6
    h = Harness(drive_cfg).run(K0 + 20, drop(driver_id), K0)
    last_driver = (K0 - 1) // 5 * 5
    stop = next(k for k, r in enumerate(h.recs) if r.mode == MODE_SAFE_STOP)
    assert stop - last_driver == round(drive_cfg.service.driver_timeout_s / 0.001) + 1 == 9


def test_a_fault_that_returns_restarts_its_recovery(drive_cfg):
    """Recovery needs Nr clean cycles in a row: a second loss in between starts it over."""

    def twice(h, k, frames):
        return drop(wheel_id(RL))(h, k, frames) if k < K0 + 10 or K0 + 40 <= k < K0 + 50 else frames

    h = Harness(drive_cfg).run(K0 + 50 + R + 20, twice, K0)
    ks = h.set_cycles(WHEEL_LOST + RL)
    assert ks[-1] + 1 == K0 + 50 - 1 + R and ks == list(range(ks[0], ks[-1] + 1))


# --------------------------------------------------------------------------- encoders


def _scan(cfg):
    """Peak |load - motor/N| change and alarms of EncoderCheck over a closed-loop run."""
    from fpev_can.physics.vehicle import VehiclePlant
    from fpev_can.sim.scenario import DriverProfile

    ts = cfg.estimator.sample_time_s
    plant, core = VehiclePlant(cfg), ControllerCore(cfg)
    driver, inp = DriverProfile(cfg.scenario.driver), CycleInput(cfg.vehicle.wheels)
    d, svc = cfg.drivetrain, cfg.service
    tol = encoder_tolerance_rad(
        d.backlash_rad, cfg.controller.torque_max_nm, d.stiffness_nm_per_rad, svc.encoder_margin_rad
    )
    checks = [
        EncoderCheck(
            cfg.encoders.load_bits,
            cfg.encoders.motor_bits,
            d.gear_ratio,
            tol,
            svc.encoder_confirm_cycles,
        )
        for _ in range(cfg.vehicle.wheels)
    ]
    alarms = 0
    for k in range(int(round(cfg.scenario.duration_s / ts))):
        sens, step = plant.sensors(), driver.at(k * ts)
        inp.load_counts, inp.motor_counts = sens.load_counts, sens.motor_counts
        inp.accel_x = sens.accel_x_mps2
        inp.driver_torque, inp.slip_enable = step.torque_nm, step.slip_control
        for i, c in enumerate(checks):
            alarms += c.step(sens.load_counts[i], sens.motor_counts[i])
        plant.step(core.step(inp).torque)
    return max(c.peak for c in checks) / checks[0].tol, alarms


def _paper_scenarios(paper_cfg, sawyer_cfg):
    from fpev_can.studies import paper

    yield "demo", sawyer_cfg
    for bits in (12, 16, 20):
        yield f"fig10 {bits} bit", paper.fig10_config(paper_cfg, bits)
    yield "fig9 20 bit", paper.fig9_config(paper_cfg, 20)
    yield (
        "500 Nm dry/ice/dry",
        with_overrides(
            sawyer_cfg,
            {
                "scenario.duration_s": 1.5,
                "scenario.road": [
                    {"surface": "dry", "from_s": 0.0},
                    {"surface": "ice", "from_s": 0.5},
                    {"surface": "dry", "from_s": 1.0},
                ],
                "scenario.driver": [{"from_s": 0.0, "torque_nm": 500.0, "slip_control": False}],
            },
        ),
    )


def test_encoder_check_has_no_false_alarms_in_the_scenarios(paper_cfg, sawyer_cfg):
    """The demo and the paper's scenarios (12-20 bit load side, 16-bit motor side behind
    the 7:1 gear, wheel spin on ice, grip regained on dry): no alarm, and the bound is at
    least 1.7 times the largest difference seen."""
    for name, cfg in _paper_scenarios(paper_cfg, sawyer_cfg):
        ratio, alarms = _scan(cfg)
        assert alarms == 0 and ratio < 0.6, (name, ratio)


def test_encoder_check_units():
    tol = encoder_tolerance_rad(0.0005, 500.0, 2.0e5, 0.001)
    assert tol == pytest.approx(0.0065)
    c = EncoderCheck(20, 16, 7.0, tol, 3)
    rad_l, rad_m = 2 * math.pi / 2**20, 2 * math.pi / (2**16 * 7)
    angle = 0.0
    for _ in range(50):  # 30 rad/s, both sides consistent, wrapping many times
        angle += 0.03
        assert not c.step(math.floor(angle / rad_l) % 2**20, math.floor(angle / rad_m) % 2**16)
    stuck = math.floor(angle / rad_l) % 2**20
    hits = []
    for _k in range(10):  # load side stuck: 0.03 rad per cycle > tol -> 3 cycles to confirm
        angle += 0.03
        hits.append(c.step(stuck, math.floor(angle / rad_m) % 2**16))
    assert hits[:3] == [False, False, True] and hits[3:6] == [False, False, True]
    c.reset()
    assert not c.step(0, 0) and not c.step(1000, 1000 * 2**16 * 7 // 2**20)


# --------------------------------------------------------------------------- units


def test_fault_monitor_latches_for_recovery_cycles():
    fm = FaultMonitor(3)
    assert fm.update(0) == 0
    assert fm.update(1 << 4 | 1 << 16) == 1 << 4 | 1 << 16
    assert fm.update(0) and fm.update(1 << 16) and fm.update(0)
    assert fm.active == 1 << 16 and fm.update(0) == 1 << 16 and fm.update(0) == 0


def test_limiter_command_rule():
    lim = TorqueLimiter(500.0, 0.0, 50000.0, 0.001)
    for _ in range(10):
        t = lim.command(1000.0, 1000.0)
    assert t == 500.0
    assert lim.command(1000.0, 120.0) == 120.0  # driver lowered: cut to it at once
    assert lim.command(1000.0, 500.0) == 170.0  # up again only at the rate
    assert lim.command(math.nan, math.nan) == 0.0  # no valid request: cut to zero
    assert lim.command(-400.0, -400.0) == -50.0  # braking request: ramps
    assert lim.cut() == 0.0 and lim.last == 0.0


def test_output_rule_checker():
    assert output_rule_violation(0.0, 50.0, 300.0, 500.0, 50.0) is None
    assert "rate" in output_rule_violation(0.0, 60.0, 300.0, 500.0, 50.0)
    assert output_rule_violation(300.0, 0.0, 300.0, 500.0, 50.0) is None  # cut
    assert output_rule_violation(300.0, 100.0, 100.0, 500.0, 50.0) is None  # cut to D
    assert "neither" in output_rule_violation(300.0, 120.0, 200.0, 500.0, 50.0)
    assert "above the driver" in output_rule_violation(0.0, 10.0, math.nan, 500.0, 50.0)
    assert "finite" in output_rule_violation(0.0, math.inf, 0.0, 500.0, 50.0)
    assert "torque_max" in output_rule_violation(500.0, -501.0, 0.0, 500.0, 1e9)


# --------------------------------------------------------------------------- properties

WILD = hs.one_of(
    hs.floats(allow_nan=True, allow_infinity=True),
    hs.sampled_from([0.0, 300.0, 500.0, 1e308, -1e308, 5e3, -5e3]),
    hs.floats(-700, 700),
)
CYCLE = hs.fixed_dictionaries(
    {
        "driver": WILD,
        "driver_valid": hs.booleans(),
        "accel": WILD,
        "accel_valid": hs.booleans(),
        "target": hs.one_of(WILD, hs.floats(0, 1)),
        "enable": hs.booleans(),
        "fresh": hs.lists(hs.booleans(), min_size=4, max_size=4),
        "load_valid": hs.lists(hs.booleans(), min_size=4, max_size=4),
        "forced": hs.lists(hs.sampled_from([False] * 5 + [True]), min_size=4, max_size=4),
        "safe_stop": hs.sampled_from([False] * 9 + [True]),
        "dload": hs.lists(hs.integers(-(2**21), 2**21), min_size=4, max_size=4),
        "dmotor": hs.lists(hs.integers(-(2**17), 2**17), min_size=4, max_size=4),
        "repeat": hs.integers(1, 20),
    }
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(cycles=hs.lists(CYCLE, min_size=1, max_size=40), which=hs.sampled_from(["saw", "paper"]))
def test_core_output_rule_under_any_input(cycles, which, sawyer_cfg, paper_cfg):
    """NaN, inf, huge and random values, validity flags, losses: the core's torque obeys
    the rule of fpev_can.safety exactly, cycle by cycle."""
    cfg = sawyer_cfg if which == "saw" else paper_cfg
    core = ControllerCore(cfg)
    n = core.n
    inp = CycleInput(n)
    ctl = cfg.controller
    step = ctl.torque_rate_max_nm_per_s * cfg.estimator.sample_time_s
    prev = [0.0] * n
    load, motor = [0] * n, [0] * n
    for c in cycles:
        for _ in range(c["repeat"]):  # hold each input pattern for a while
            inp.driver_torque, inp.driver_valid = c["driver"], c["driver_valid"]
            inp.accel_x, inp.accel_valid = c["accel"], c["accel_valid"]
            inp.slip_target, inp.slip_enable = c["target"], c["enable"]
            for i in range(n):
                load[i] = (load[i] + c["dload"][i] // c["repeat"]) % 2**20
                motor[i] = (motor[i] + c["dmotor"][i] // c["repeat"]) % 2**16
                inp.wheel_fresh[i], inp.load_valid[i] = c["fresh"][i], c["load_valid"][i]
            inp.load_counts, inp.motor_counts = list(load), list(motor)
            out = core.step(inp, forced_zero=c["forced"][:n], safe_stop=c["safe_stop"])
            d = c["driver"] if c["driver_valid"] and math.isfinite(c["driver"]) else 0.0
            for i in range(n):
                bad = output_rule_violation(prev[i], out.torque[i], d, ctl.torque_max_nm, step)
                assert bad is None, (i, bad, c)
                if c["safe_stop"]:
                    assert out.torque[i] == 0.0
            prev = list(out.torque)


EVENT = hs.one_of(
    hs.tuples(
        hs.just("cycle"),
        hs.lists(hs.floats(-20, 150), min_size=4, max_size=4),
        hs.integers(0, 31),
        hs.floats(-40, 40),
        hs.integers(-1, 3),
    ),
    hs.tuples(
        hs.just("driver"),
        hs.one_of(
            hs.floats(-700, 700), hs.sampled_from([500.0, 500.02, -500.0, 655.34, -655.36, 0.0])
        ),
        hs.one_of(hs.floats(-0.1, 1.1), hs.sampled_from([0.0, 0.004, 0.9, 0.904, 1.0])),
        hs.booleans(),
    ),
    hs.tuples(hs.just("raw"), hs.integers(0, 0x7FF), hs.binary(max_size=8)),
    hs.tuples(hs.just("e2e"), hs.integers(0, 5), hs.binary(min_size=7, max_size=7)),
    hs.tuples(hs.just("counter"), hs.integers(0, 5), hs.integers(0, 15)),
    hs.tuples(hs.just("silence"), hs.integers(1, 12)),
    hs.just(("deadline",)),
    hs.just(("bus",)),
    hs.just(("tx",)),
)


@pytest.fixture(scope="module")
def fuzz_tool():
    from fpev_can.studies import fuzz_rx

    return fuzz_rx


@pytest.fixture(scope="module")
def saw_proto(sawyer_cfg):
    return load_protocol(sawyer_cfg)


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(events=hs.lists(EVENT, min_size=1, max_size=120))
def test_station_frames_obey_output_rule(events, sawyer_cfg, saw_proto, fuzz_tool):
    """Random frame streams (valid-CRC frames with random counters and values, garbage,
    losses, deadlines, bus faults): every decoded TORQUE_CMD obeys the rule."""
    p = saw_proto
    st = ControllerStation(Setup(p))
    chk = fuzz_tool.OutputChecker(st)
    msgs = [*p.wheel_messages, p.accel_message, p.driver_message]
    counters = [0] * 6
    angle, cycle = [0.0] * 4, 0
    demand = (300.0, 0.2, True)
    two_pi = 2 * math.pi

    def feed(cid, data):
        chk.check(st.on_frame(cid, data))

    def next_counter(j):
        counters[j] = (counters[j] + 1) & 0xF
        return counters[j]

    for ev in events:
        kind = ev[0]
        if kind == "cycle":
            _, speeds, lost, ax, bad_wheel = ev
            if cycle % 5 == 0:
                feed(
                    p.driver_message.frame_id,
                    VehicleFrames(p).encode_driver(*demand, next_counter(5)),
                )
            for i in range(4):
                angle[i] += speeds[i] * 0.001
                load = math.floor(angle[i] * 2**20 / two_pi) + (12345 if i == bad_wheel else 0)
                motor = math.floor(angle[i] * 7 * 2**16 / two_pi)
                data = VehicleFrames(p).encode_wheel(
                    i, load % 2**20, motor % 2**16, next_counter(i)
                )
                if not lost >> i & 1:
                    feed(p.wheel_ids[i], data)
            if not lost >> 4 & 1:
                feed(
                    p.accel_message.frame_id,
                    VehicleFrames(p).encode_accel(ax, 0.0, 0.0, next_counter(4)),
                )
            cycle += 1
        elif kind == "driver":
            demand = ev[1:]
            feed(
                p.driver_message.frame_id, VehicleFrames(p).encode_driver(*demand, next_counter(5))
            )
        elif kind == "raw":
            feed(ev[1], ev[2])
        elif kind == "e2e":  # random values with a valid CRC and a random counter
            mc = msgs[ev[1]]
            body = ev[2][: mc.length - 1]
            feed(mc.frame_id, bytes((e2e_crc(mc.frame_id, body),)) + body)
        elif kind == "counter":
            counters[ev[1]] = ev[2]
        elif kind == "silence":
            for _ in range(ev[1]):
                chk.check(st.on_deadline())
        elif kind == "deadline":
            chk.check(st.on_deadline())
        elif kind == "bus":
            st.inputs_lost()
        else:
            feed(p.torque_message.frame_id, bytes(8))
    assert not chk.violations, chk.violations


# --------------------------------------------------------------------------- bus faults


class FakeBus(can.BusABC):
    """A bus whose recv/send raise CanOperationError on demand; frames come from a queue."""

    def __init__(self, rx: queue.Queue, sent: list, fail: dict, **kwargs) -> None:
        self.rx, self.sent, self.fail = rx, sent, fail
        self.recv_calls = 0
        super().__init__(channel="fake", **kwargs)

    def _recv_internal(self, timeout):
        self.recv_calls += 1
        self.fail["recv_calls"] = self.fail.get("recv_calls", 0) + 1
        if self.fail.get("recv"):
            raise can.CanOperationError("interface down")
        try:
            return self.rx.get(timeout=timeout if timeout is not None else 1.0), False
        except queue.Empty:
            return None, False

    def send(self, msg, timeout=None):
        if self.fail.get("send", 0) > 0:
            self.fail["send"] -= 1
            raise can.CanOperationError("send failed: no buffer space")
        self.sent.append(msg)


class Rig:
    """A controller node on fake buses, driven in lockstep by a simulated vehicle."""

    def __init__(self, cfg, factory_failures: int = 0, with_factory: bool = True) -> None:
        self.cfg = cfg
        self.p = load_protocol(cfg)
        self.rx: queue.Queue = queue.Queue()
        self.sent: list = []
        self.fail: dict = {}
        self.factory_calls: list[float] = []
        self.failures_left = factory_failures
        self.bus = FakeBus(self.rx, self.sent, self.fail)
        self.buses = [self.bus]
        self.node = ControllerNode(
            ControllerStation(Setup(self.p)),
            self.bus,
            lockstep=True,
            bus_factory=self.factory if with_factory else None,
        )
        self.vs = VehicleStation(Setup(self.p))
        self.seen = 0  # frames of self.sent looked at
        self.log: list[tuple[list[float], int, int]] = []  # torques, mode, last FAULTS
        self.faults = 0
        self.thread = threading.Thread(target=self.node.run, daemon=True)
        self.thread.start()

    def factory(self):
        self.factory_calls.append(time.monotonic())
        if self.failures_left > 0:
            self.failures_left -= 1
            raise can.CanOperationError("no such device")
        self.fail["recv"] = False
        bus = FakeBus(self.rx, self.sent, self.fail)
        self.buses.append(bus)
        return bus

    def _torque_frame(self, timeout: float):
        end = time.monotonic() + timeout
        status = self.p.outputs.status["state"].mc
        while time.monotonic() < end:
            while self.seen < len(self.sent):
                msg = self.sent[self.seen]
                self.seen += 1
                if msg.arbitration_id == status.frame_id:
                    self.faults = status.decode_dict(bytes(msg.data))["FAULTS"]
                if msg.arbitration_id == self.p.torque_message.frame_id:
                    return msg
            time.sleep(0.0005)
        return None

    def drive(self, cycles: int, drop: frozenset = frozenset()) -> None:
        for _ in range(cycles):
            for cid, data in self.vs.sensor_frames():
                if cid not in drop:
                    self.rx.put(can.Message(arbitration_id=cid, data=data, is_extended_id=False))
            msg = self._torque_frame(5.0)
            assert msg is not None, "no torque command"
            self.vs.on_frame(msg.arbitration_id, bytes(msg.data))
            torques, mode, _ = torque_command(self.p, bytes(msg.data))
            self.log.append((torques, mode, self.faults))
            self.vs.advance()

    def close(self) -> None:
        self.node.stop.set()
        self.thread.join(5)
        assert not self.thread.is_alive()
        for bus in self.buses:
            bus.shutdown()


@pytest.fixture
def rig_cfg(drive_cfg):
    return with_overrides(drive_cfg, {"service.lockstep_deadline_s": 0.005})


def test_interface_down_reconnects_with_backoff_and_restarts_from_zero(rig_cfg):
    rig = Rig(rig_cfg, factory_failures=3)
    try:
        rig.drive(60)
        assert min(rig.log[-1][0]) > 200 and rig.log[-1][2] == 0
        n_sent = len(rig.sent)
        calls_before = rig.fail["recv_calls"]
        rig.fail["recv"] = True  # the interface goes down
        t_fault = time.monotonic()
        deadline = t_fault + 10
        while rig.node.reconnects == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert rig.node.reconnects == 1
        # back-off: waits 0.05, 0.1, 0.2, 0.4 s before the attempts (3 fail, the 4th opens)
        calls = rig.factory_calls
        assert len(calls) == 4
        assert rig.node.backoff_waits == pytest.approx([0.05, 0.1, 0.2, 0.4])
        gaps = [b - a for a, b in zip([t_fault, *calls], calls, strict=False)]
        for gap, want in zip(gaps, (0.05, 0.1, 0.2, 0.4), strict=False):
            assert gap >= want * 0.9, gaps  # it really waited (a lower bound)
        assert rig.fail["recv_calls"] - calls_before <= 2  # no busy loop while down
        assert [ok for _, ok in rig.node.reopen_attempts] == [False, False, False, True]
        # a best-effort zero torque went out as the fault was seen
        zero = [m for m in rig.sent[n_sent:] if m.arbitration_id == rig.p.torque_message.frame_id]
        assert zero and torque_command(rig.p, bytes(zero[0].data))[:2] == (
            [0.0] * 4,
            MODE_SAFE_STOP,
        )
        # after the reopen: the accelerometer is still silent for 10 cycles -> zero torque
        start = len(rig.log)
        rig.drive(10, drop=frozenset({rig.p.accel_message.frame_id}))
        rig.drive(R + 15)
        after = rig.log[start:]
        zero_cycles = next(k for k, (t, _, _) in enumerate(after) if min(t) > 0)
        assert zero_cycles >= 10 + R  # sensors valid for Nr cycles first
        assert zero_cycles <= 10 + R + 2
        for t, mode, _ in after[:zero_cycles]:
            assert t == [0.0] * 4 and mode == MODE_SAFE_STOP
        assert any(f >> BUS_ERROR & 1 for _, _, f in after[:zero_cycles])
        assert min(after[-1][0]) > 200  # driving again
        s = rig.node.summary()
        assert s.bus_errors == 1 and s.reconnects == 1
    finally:
        rig.close()


def test_send_failure_and_repeated_faults_keep_the_backoff(rig_cfg):
    rig = Rig(rig_cfg)
    try:
        rig.drive(20)
        t0 = time.monotonic()
        rig.fail["send"] = 1  # one send fails: fault, reopen
        for cid, data in rig.vs.sensor_frames():
            rig.rx.put(can.Message(arbitration_id=cid, data=data, is_extended_id=False))
        rig.vs.advance()
        while rig.node.reconnects < 1 and time.monotonic() < t0 + 5:
            time.sleep(0.005)
        first = rig.factory_calls[-1] - t0
        rig.fail["send"] = 1  # at once again: the wait doubles
        t1 = time.monotonic()
        for cid, data in rig.vs.sensor_frames():
            rig.rx.put(can.Message(arbitration_id=cid, data=data, is_extended_id=False))
        rig.vs.advance()
        while rig.node.reconnects < 2 and time.monotonic() < t1 + 5:
            time.sleep(0.005)
        second = rig.factory_calls[-1] - t1
        assert rig.node.backoff_waits == pytest.approx([0.05, 0.1])  # doubled
        assert first >= 0.045 and second >= 0.09  # it really waited (lower bounds)
        rig.drive(R + 30)  # every input back, the 20 ms brake request too, then Nr cycles
        assert min(rig.log[-1][0]) > 200
    finally:
        rig.close()


def test_error_frames_and_bus_off(rig_cfg):
    rig = Rig(rig_cfg)
    try:
        rig.drive(20)
        rig.rx.put(can.Message(arbitration_id=0x004, is_error_frame=True, data=bytes(8)))
        rig.drive(R + 10)
        modes = [m for _, m, _ in rig.log[20:]]
        assert modes[:R] == [MODE_SAFE_STOP] * R and modes[-1] != MODE_SAFE_STOP
        assert rig.node.error_frames == 1 and rig.node.reconnects == 0
        rig.rx.put(can.Message(arbitration_id=0x040, is_error_frame=True, data=bytes(8)))
        t0 = time.monotonic()
        while rig.node.reconnects < 1 and time.monotonic() < t0 + 5:
            time.sleep(0.005)
        assert rig.node.reconnects == 1  # bus-off: reopened
        rig.drive(R + 10)
        assert min(rig.log[-1][0]) > 200
    finally:
        rig.close()


def test_no_factory_backs_off_without_busy_loop(rig_cfg):
    rig = Rig(rig_cfg, with_factory=False)
    try:
        time.sleep(0.1)
        before = rig.fail["recv_calls"]
        rig.fail["recv"] = True
        time.sleep(1.0)
        calls = rig.fail["recv_calls"] - before  # at 0, 0.05, 0.15, 0.35, 0.75 s
        assert 4 <= calls <= 6, calls  # waits 0.05, 0.1, 0.2, 0.4, 0.8 s
        assert calls - 1 <= rig.node.bus_errors <= calls
    finally:
        rig.close()


# --------------------------------------------------------------------------- start-up


@pytest.fixture
def keep_logging():
    """main() points the root logger at this test's captured stderr: put it back after."""
    import logging

    root = logging.getLogger()
    handlers, level = root.handlers[:], root.level
    yield
    root.handlers[:] = handlers
    root.setLevel(level)


def _bad_dbc(tmp_path, old: str, new: str):
    from fpev_can.canbus import DEFAULT_DBC

    text = DEFAULT_DBC.read_text()
    assert old in text
    path = tmp_path / "bad.dbc"
    path.write_text(text.replace(old, new))
    return path


BAD_DBCS = [
    (
        "SG_ TQ_FL : 12|12@1- (0.25,0) [-512|511.75]",
        "SG_ TQ_FL : 12|12@1- (0.1,0) [-204.8|204.7]",
        "TORQUE_CMD.TQ_FL covers -204.8 to 204.7 Nm, but controller.torque_max_nm is 500",
    ),
    (
        "SG_ SLIP_TARGET : 28|8@1+ (0.004,0) [0|1]",
        "SG_ SLIP_TARGET : 28|8@1+ (0.02,0) [0|5.1]",
        "DRIVER_REQ.SLIP_TARGET scale 0.02 is coarser than 0.01",
    ),
    (
        "SG_ SLIP_FL : 12|12@1- (0.001,0) [-2.048|2.047]",
        "SG_ SLIP_FL : 12|12@1- (0.0001,0) [-0.2048|0.2047]",
        "CTRL_SLIP.SLIP_FL covers",
    ),
    (
        "SG_ TORQUE_DEMAND : 12|16@1- (0.02,0) [-655.36|655.34]",
        "SG_ TORQUE_DEMAND : 12|16@1- (0.002,0) [-65.536|65.534]",
        "DRIVER_REQ.TORQUE_DEMAND covers",
    ),
    (
        'SG_ MOTOR_POS : 32|16@1+ (1,0) [0|65535] "count" FPEV_CTRL\n\nBO_ 17',
        'SG_ MOTOR_POS : 32|16@1- (1,0) [-32768|32767] "count" FPEV_CTRL\n\nBO_ 17',
        "WHEEL_FL_ENC.MOTOR_POS must be raw unsigned counts",
    ),
    (
        "SG_ ACC_X : 12|16@1- (0.001,0) [-32.768|32.767]",
        "SG_ ACC_X : 12|16@1- (0.0001,0) [-3.2768|3.2767]",
        "ACCEL.ACC_X covers",
    ),
    (
        'BA_ "GenMsgCycleTime" BO_ 64 5;',
        'BA_ "GenMsgCycleTime" BO_ 64 10;',
        "DRIVER_REQ is sent every 10 ms",
    ),
    ("SG_ FAULTS : 29|16@1+", "SG_ FAULTS : 29|12@1+", "CTRL_STATUS.FAULTS has 12 bits"),
    (
        (
            'SG_ LOAD_POS : 12|20@1+ (1,0) [0|1048575] "count" FPEV_CTRL\n SG_ MOTOR_POS : '
            '32|16@1+ (1,0) [0|65535] "count" FPEV_CTRL\n\nBO_ 19'
        ),
        (
            'SG_ LOAD_POS : 12|18@1+ (1,0) [0|262143] "count" FPEV_CTRL\n SG_ MOTOR_POS : 32|16@1+ '
            '(1,0) [0|65535] "count" FPEV_CTRL\n\nBO_ 19'
        ),
        "WHEEL_RL_ENC.LOAD_POS has 18 bits but the configuration's encoders.load_bits is 20",
    ),
]


@pytest.mark.parametrize(
    ("old", "new", "message"), BAD_DBCS, ids=[m.split()[0] for *_, m in BAD_DBCS]
)
def test_run_with_bad_dbc_exits_2_naming_file_and_signal(
    old, new, message, tmp_path, capsys, keep_logging
):
    path = _bad_dbc(tmp_path, old, new)
    assert main(["-q", "run", "--dbc", str(path), "--duration", "0.01"]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and message in err, err


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("reconnect_min_s", 5.0, "service.reconnect_min_s: 5.0 s is above"),
        ("encoder_confirm_cycles", 50, "service.encoder_confirm_cycles: 50 must be below"),
        ("accel_max_mps2", -1, "service.accel_max_mps2: must be > 0"),
        ("encoder_check", "yes", "service.encoder_check: must be true or false"),
    ],
)
def test_run_with_bad_config_exits_2_naming_file_and_key(
    key, value, message, tmp_path, capsys, repo, keep_logging
):
    import yaml

    data = yaml.safe_load((repo / "configs" / "fpev4_sawyer.yaml").read_text())
    data["service"][key] = value
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data))
    assert main(["-q", "run", "--config", str(path), "--duration", "0.01"]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and message in err, err


def test_torque_min_below_minus_max_is_a_config_error(sawyer_cfg):
    with pytest.raises(ConfigError, match=r"controller\.torque_min_nm"):
        with_overrides(sawyer_cfg, {"controller.torque_min_nm": -600.0})


def test_fault_bits_above_15_never_garble_faults(saw_proto):
    """RANGE_ERROR (bit 16) is masked out of the 16-bit FAULTS and sent in FAULTS_EXT."""
    word = 1 << RANGE_ERROR | 1 << (LOAD_ENC + 3)
    got = saw_proto.outputs.status["state"].mc.decode_dict(
        saw_proto.report_frames(math.nan, 3, word, 300, [0.0] * 4, 0)[0][1]
    )
    assert (got["FAULTS"], got["FAULTS_EXT"], got["DEADLINE_MISSES"]) == (8, 1, 255)
    assert got["SPEED_EST"] == 0.0  # NaN speed sent as 0
