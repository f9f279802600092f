"""Receive checks (fpev_can.canbus.rx) on the station's live path, ``on_frame``."""

import re
from pathlib import Path

import pytest

from fpev_can.canbus.e2e import COUNTER_MODULO
from fpev_can.config import SLIP_TARGET_MAX
from fpev_can.nodes.setup import Setup, load_protocol
from fpev_can.nodes.station import ControllerStation
from fpev_can.safety import COUNTER_ERROR, CRC_ERROR, DLC_ERROR, RANGE_ERROR
from fpev_can.vehicles.vehicle_frames import VehicleFrames


@pytest.fixture(scope="module")
def proto(sawyer_cfg):
    return load_protocol(sawyer_cfg)


def taken(st: ControllerStation, can_id: int, data: bytes) -> bool:
    """Feed one frame to the station; True if its receive check took the values."""
    stats = st.checks[can_id].stats
    before = stats.accepted
    st.on_frame(can_id, data)
    return stats.accepted == before + 1


def raised(st: ControllerStation, bit: int) -> bool:
    """The fault bit is raised for the station's pending cycle."""
    return bool(st.raised >> bit & 1)


def test_repeated_and_jumped_counters(sawyer_cfg, proto):
    st = ControllerStation(Setup(proto))
    w0, w1 = proto.wheel_ids[0], proto.wheel_ids[1]
    stats = st.wheels[0].check.stats
    data = [VehicleFrames(proto).encode_wheel(0, 1000 + k, 10, k & 0xF) for k in range(6)]
    assert taken(st, w0, data[0])
    assert not taken(st, w0, data[0]) and raised(st, COUNTER_ERROR)  # repeated: dropped
    assert taken(st, w0, data[3])  # jumped: taken, 2 lost
    assert st.fault_word >> COUNTER_ERROR & 1  # latched by its cycle
    assert stats.counter_repeated == 1 and stats.counter_jumps == 1
    assert stats.frames_lost == 2
    assert not taken(st, w0, data[4][:3]) and raised(st, DLC_ERROR)
    assert stats.dlc_errors == 1
    assert not taken(st, w0, bytes([data[5][0] ^ 1]) + data[5][1:]) and raised(st, CRC_ERROR)
    assert stats.crc_errors == 1
    # a frame copied to another wheel's ID fails: the CRC covers the data ID
    assert not taken(st, w1, data[5]) and st.wheels[1].check.stats.crc_errors == 1
    # the last one taken
    assert st.wheels[0].check.values[proto.wheels[0].position.index] == 1003


def test_stale_copy_of_an_older_frame_is_rejected(sawyer_cfg, proto):
    """A frame sent again after newer ones (counter step 15) must not be taken: its old
    position would make the wheel run backwards for one sample (found in the VM test)."""
    st = ControllerStation(Setup(proto))
    w0 = proto.wheel_ids[0]
    chk = st.wheels[0].check
    frames = [VehicleFrames(proto).encode_wheel(0, 1000 + 50 * k, 10, k & 0xF) for k in range(8)]
    assert taken(st, w0, frames[0]) and taken(st, w0, frames[1])
    assert not taken(st, w0, frames[0]) and raised(st, COUNTER_ERROR)  # step 15: stale
    assert chk.stats.counter_wrong == 1 and chk.values[proto.wheels[0].position.index] == 1050
    assert taken(st, w0, frames[5])  # step 4: 3 lost
    assert taken(st, w0, frames[7]) and chk.stats.frames_lost == 4
    assert not taken(st, w0, frames[7 - 4]) and raised(st, COUNTER_ERROR)  # step 12
    assert chk.stats.counter_wrong == 2 and chk.values[proto.wheels[0].position.index] == 1350


def _stale_copy_verdict(cfg, proto, frames_old: int) -> str:
    """What the receive check does with a copy of the wheel frame sent ``frames_old``
    frames before the last one it took (no receive timestamps, as in a replay)."""
    st = ControllerStation(Setup(proto))
    w0, chk = proto.wheel_ids[0], st.wheels[0].check
    frames = [VehicleFrames(proto).encode_wheel(0, 1000 + k, 10, k & 0xF) for k in range(40)]
    for data in frames[:33]:
        assert taken(st, w0, data)
    s = chk.stats
    wrong, jumps, repeated = s.counter_wrong, s.counter_jumps, s.counter_repeated
    took = taken(st, w0, frames[32 - frames_old])
    if took:
        return "jump" if s.counter_jumps > jumps else "next"
    if s.counter_wrong > wrong:
        return "out of sequence"
    return "repeat" if s.counter_repeated > repeated else "?"


def test_what_a_4_bit_counter_catches_is_what_docs_safety_md_says(sawyer_cfg, proto):
    verdicts = {k: _stale_copy_verdict(sawyer_cfg, proto, k) for k in range(1, 17)}
    text = " ".join(
        (Path(__file__).resolve().parents[1] / "docs" / "safety.md").read_text().split()
    )
    doc = re.search(
        r"a copy (\d+)-(\d+) frames old \(a step of (\d+)-(\d+): out of sequence\).*?"
        r"cannot tell a copy (\d+)-(\d+) frames old from a jump \(its step wraps to "
        r"(\d+)-(\d+)\), a copy (\d+) frames old from the next frame \(step (\d+)\), nor a "
        r"copy (\d+) frames old from a repeat \(step (\d+)\)",
        text,
    )
    assert doc, "docs/safety.md no longer states the counter's limits as this test reads them"
    o1, o2, os1, os2, j1, j2, js1, js2, nxt, nxt_step, rep, rep_step = map(int, doc.groups())

    def step(k: int) -> int:  # the counter step a copy k frames old shows
        return -k % COUNTER_MODULO

    said = {
        **dict.fromkeys(range(o1, o2 + 1), "out of sequence"),
        **dict.fromkeys(range(j1, j2 + 1), "jump"),
        nxt: "next",
        rep: "repeat",
    }
    assert said == verdicts
    assert (step(o1), step(o2), step(j1), step(j2)) == (os1, os2, js1, js2)
    assert (step(nxt), step(rep)) == (nxt_step, rep_step)


def test_slip_target_range_is_closed_at_0_for_none_and_at_the_maximum(sawyer_cfg, proto):
    """DRIVER_REQ.SLIP_TARGET in [0, SLIP_TARGET_MAX]: 0 is no request (the core's own
    target), the bound itself is taken, anything above it is implausible (RANGE_ERROR);
    the counter goes on either way."""
    st = ControllerStation(Setup(proto))
    drv = proto.driver_message.frame_id
    stats = st.driver_check.stats

    def request(target, counter):
        return taken(st, drv, VehicleFrames(proto).encode_driver(100.0, target, True, counter))

    assert request(0.2, 0) and request(SLIP_TARGET_MAX, 1) and not raised(st, RANGE_ERROR)
    assert st.driver_check.values[proto.inputs.slip_target.index] == SLIP_TARGET_MAX
    assert request(0.0, 2) and not raised(st, RANGE_ERROR)
    assert st.driver_check.values[proto.inputs.slip_target.index] == 0.0
    assert not request(0.95, 3) and raised(st, RANGE_ERROR) and stats.range_errors == 1
    assert not request(1.0, 4) and stats.range_errors == 2
    assert request(0.1, 5)  # counters 3 and 4 were taken: in sequence
    assert stats.counter_repeated == stats.counter_jumps == 0
    assert st.driver_check.values[proto.inputs.slip_target.index] == pytest.approx(0.1)


def test_a_guard_s_own_checker_decides_where_the_message_has_the_project_s_crc():
    """The receive check takes the codec table's fast path only where the guard's decode
    is the table's E2E decode. A guard with another checker (here none) on a message that
    has this project's CRC and COUNTER signals keeps its own: a frame whose CRC the E2E
    check refuses is taken, and the project's own check (no guard) refuses it."""
    from fpev_can.canbus.codec import Codec
    from fpev_can.canbus.rx import RX_CRC, RX_OK, RxCheck
    from fpev_can.vehicles.integrity import FrameGuard

    mc = Codec.from_dbc()["ACCEL"]
    data = mc.encode([0, 3, 1.0, 0.0, 0.0])  # CRC 0: not the frame's CRC-8
    assert RxCheck(mc).verify(data)[0] == RX_CRC
    own = RxCheck(mc, guard=FrameGuard(mc, "none", None, "COUNTER"))
    verdict, values = own.verify(data)
    assert verdict == RX_OK and values is not None and values[2] == pytest.approx(1.0)
