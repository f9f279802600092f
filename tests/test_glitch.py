"""Item 1 of issue 12: a physically impossible encoder sample never reaches an estimator.

The demo scenario (lockstep launch on ice, configs/fpev4_sawyer.yaml) with WHEEL_*_ENC
frames whose LOAD_POS is random (valid CRC and counter, motor side genuine) ends with the
same slip tracking as the clean run, and the status frame reports the dropped sample.
"""

import random
from pathlib import Path

import numpy as np
import pytest

from fpev_can.config import load_config
from fpev_can.estimation.plausibility import GATE_LOAD, GATE_MOTOR, GATE_OK, WheelSampleGate
from fpev_can.logio.reader import read_log
from fpev_can.nodes.setup import Setup, load_protocol
from fpev_can.safety import LOAD_ENC, SENSOR_IMPLAUSIBLE
from fpev_can.sim.lockstep import run_lockstep_loop
from fpev_can.vehicles.vehicle_frames import VehicleFrames

ROOT = Path(__file__).resolve().parents[1]
GLITCH_CYCLE = 800


@pytest.fixture(scope="module")
def setup():
    cfg = load_config(ROOT / "configs" / "fpev4_sawyer.yaml")
    return cfg, load_protocol(cfg)


def random_load_pos(proto, wheels, cycles, seed=7):
    """A tamper that replaces LOAD_POS of ``wheels`` in ``cycles`` by a random count."""
    rng = random.Random(seed)
    ids = {proto.wheel_ids[w]: w for w in wheels}

    def tamper(cycle, frames):
        if cycle not in cycles:
            return frames
        out = []
        for can_id, data in frames:
            if can_id in ids:
                i = ids[can_id]
                v = proto.wheel_messages[i].decode_e2e(data)
                guard = proto.guards[proto.wheel_messages[i].name]
                out.append(
                    (
                        can_id,
                        VehicleFrames(proto).encode_wheel(
                            i,
                            rng.randrange(1 << 20),
                            v[proto.wheels[i].motor_position.index],
                            v[guard.i_counter],
                        ),
                    )
                )
                continue
            out.append((can_id, data))
        return out

    return tamper


def tracking_error(res) -> float:
    tr = res.trajectory
    late = tr.t >= 1.5
    return float(np.abs(tr.slip_true[late] - 0.2).mean())


@pytest.fixture(scope="module")
def clean(setup):
    _, proto = setup
    return tracking_error(run_lockstep_loop(Setup(proto)))


@pytest.mark.parametrize(
    ("wheels", "cycles"),
    [
        ([0], {GLITCH_CYCLE}),
        ([0], {GLITCH_CYCLE, GLITCH_CYCLE + 1, GLITCH_CYCLE + 2}),
        ([0, 1, 2, 3], {GLITCH_CYCLE}),
    ],
    ids=["one frame", "three frames", "four wheels"],
)
def test_glitch_frames_leave_slip_tracking_intact(setup, clean, tmp_path, wheels, cycles):
    _, proto = setup
    log = tmp_path / "run.log"
    res = run_lockstep_loop(
        Setup(proto), tamper=random_load_pos(proto, wheels, cycles), log_path=log
    )
    assert clean < 0.05  # the clean run tracks the target
    assert abs(tracking_error(res) - clean) < 0.01
    # the status frames report the dropped samples and the wheels on their motor side
    frames, _ = read_log(log)
    status = proto.outputs.status["state"].mc
    faults = []
    for can_id, data, dlc in zip(frames.can_id, frames.data, frames.dlc, strict=True):
        if can_id == status.frame_id:
            v = status.decode_dict(bytes(data[:dlc]))
            faults.append(int(v["FAULTS"]) | int(v["FAULTS_EXT"]) << 16)
    seen = 0
    for word in faults:
        seen |= word
    assert seen >> SENSOR_IMPLAUSIBLE & 1
    for w in wheels:
        assert seen >> (LOAD_ENC + w) & 1
    assert faults[-1] == 0  # and they clear


def gate(**kw):
    args = {
        "load_bits": 20,
        "motor_bits": 16,
        "gear_ratio": 7.0,
        "sample_time_s": 0.001,
        "speed_max_radps": 300.0,
        "accel_max_radps2": 2000.0,
        "mismatch_max_rad": 0.0065,
    }
    args.update(kw)
    return WheelSampleGate(**args)


def wheel_counts(speed_radps, n, start=1000.0):
    """(load, motor) readings of a wheel at constant speed (20-bit, 16-bit behind 7:1)."""
    for k in range(n):
        theta = start + speed_radps * 0.001 * k
        yield (
            int(theta / (2 * np.pi) * (1 << 20)) & 0xFFFFF,
            int(theta * 7 / (2 * np.pi) * (1 << 16)) & 0xFFFF,
        )


def test_gate_passes_genuine_motion_and_judges_each_side():
    g = gate()
    pairs = list(wheel_counts(50.0, 20))
    assert all(g.check(*p) == GATE_OK for p in pairs[:10])
    load, motor = pairs[10]
    assert g.check((load + 5000) & 0xFFFFF, motor) == GATE_LOAD  # 30 mrad load-side jump
    assert g.check(*pairs[11]) == GATE_LOAD  # the jump back is as impossible ...
    assert g.check(*pairs[12]) == GATE_OK  # ... then the load side is consistent again
    load, motor = pairs[13]
    assert g.check(load, (motor + 3000) & 0xFFFF) == GATE_MOTOR | GATE_LOAD
    assert all(g.check(*p) == GATE_OK for p in pairs[14:])  # judged over the gap: passes
    assert g.rejected == 3


def test_gate_mismatch_alone_blames_the_load_side():
    """A load side that drifts off the motor side at a plausible rate (a slipping coupling)
    passes the speed and acceleration checks but not the mismatch bound."""
    g = gate(accel_max_radps2=1e6)
    pairs = list(wheel_counts(10.0, 5))
    for p in pairs:
        assert g.check(*p) == GATE_OK
    load, motor = pairs[-1]
    assert g.check((load + 1200) & 0xFFFFF, motor) == GATE_LOAD  # 7.2 mrad in one step
    unchecked = gate(mismatch_max_rad=None, accel_max_radps2=1e6)
    for p in pairs:
        unchecked.check(*p)
    assert unchecked.check((load + 1200) & 0xFFFFF, motor) == GATE_OK


def test_late_frames_are_judged_over_the_time_they_cover(setup):
    """Live, a wheel frame may miss its cycle's deadline and arrive with the next cycle's
    frames. The gate counts the sender's samples (the frame counter), not the receiver's
    cycles, so the late frame is not mistaken for a jump in speed (a 4 rad/s wheel)."""
    from fpev_can.config import with_overrides
    from fpev_can.nodes.setup import Setup
    from fpev_can.nodes.station import ControllerStation
    from fpev_can.nodes.vehicle import VehicleStation

    cfg, _ = setup
    cfg = with_overrides(
        cfg,
        {"scenario.initial_speed_mps": 1.2, "scenario.road": [{"surface": "dry", "from_s": 0.0}]},
    )
    proto = load_protocol(cfg)
    st, vs = ControllerStation(Setup(proto)), VehicleStation(Setup(proto))
    fl = proto.wheel_ids[0]
    late = None
    words = []
    for k in range(300):
        frames = vs.sensor_frames()
        out = []
        if late is not None:
            out += st.on_frame(*late)
            late = None
        for cid, data in frames:
            if k % 7 == 3 and cid == fl:
                late = (cid, data)  # misses this cycle
                continue
            out += st.on_frame(cid, data)
        if not any(cid == proto.torque_message.frame_id for cid, _ in out):
            out += st.on_deadline()
        for cid, data in out:
            vs.on_frame(cid, data)
        words.append(st.fault_word)
        vs.advance()
    assert vs.plant.true_state().wheel_speed_radps[0] > 3.0
    assert not any(w >> SENSOR_IMPLAUSIBLE & 1 for w in words)
    assert not any(w >> LOAD_ENC & 1 for w in words)
