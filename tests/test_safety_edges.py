"""Edges of the safety layer that mutation testing found untested: exact bounds, counts
that add up, the first frame of a message, a check that reads every frame."""

from __future__ import annotations

import math

import pytest

from fpev_can.canbus.rx import RX_COUNTER, RangeCheck, RxCheck
from fpev_can.canbus.tx_check import SignalBits, TorqueMessageCheck, TorqueOutputCheck
from fpev_can.estimation.plausibility import GATE_LOAD, GATE_MOTOR, GATE_OK, WheelSampleGate
from fpev_can.safety import EncoderCheck, FaultMonitor
from fpev_can.vehicles.vehicle_frames import VehicleFrames


@pytest.fixture(scope="module")
def fpev4(sawyer_cfg):
    from fpev_can.nodes.setup import load_protocol

    return load_protocol(sawyer_cfg)


def test_range_check_bounds_are_inclusive_unless_open(fpev4):
    i = fpev4.accel_message.signal_index("ACC_X")
    rc = RangeCheck(i, -20.0, 20.0, name="ACC_X")
    assert rc.name == "ACC_X" and not rc.lo_open
    values = [0.0] * 8
    for v, ok in ((-20.0, True), (20.0, True), (-20.001, False), (20.001, False)):
        values[i] = v
        assert rc.ok(tuple(values)) is ok, v  # the decoder's values are a tuple
    opened = RangeCheck(i, 0.0, 1.0, lo_open=True)
    values[i] = 0.0
    assert not opened.ok(tuple(values))


def test_rx_check_defaults(fpev4):
    chk = RxCheck(fpev4.wheel_messages[0])
    assert chk.max_delta == 5 and chk.jump == 0 and chk.values == ()
    assert chk.period_s == pytest.approx(0.001)  # the DBC's GenMsgCycleTime
    assert chk.i_counter == fpev4.wheel_messages[0].signal_index("COUNTER")
    assert RxCheck(fpev4.wheel_messages[0], period_s=0.004).period_s == 0.004
    guard = fpev4.guards[fpev4.wheel_messages[0].name]
    assert RxCheck(fpev4.wheel_messages[0], guard=guard).decode is guard.decode


def test_rx_counts_repeats_after_a_timeout_one_by_one(fpev4):
    p = fpev4
    chk = RxCheck(p.wheel_messages[0], max_delta=5, period_s=0.001)
    data = VehicleFrames(p).encode_wheel(0, 5, 0, 3)
    _, values = chk.verify(data)
    chk.accept(values)
    chk.resync()  # a timeout: the counter forgotten
    assert chk.last_counter is None and chk.before_jump is None
    assert chk.verify(data) == (RX_COUNTER, None)  # the very frame taken last
    assert chk.verify(data) == (RX_COUNTER, None)
    assert chk.stats.counter_repeated == 2
    chk.accept(
        chk.verify(VehicleFrames(p).encode_wheel(0, 6, 0, 9))[1]
    )  # another frame: taken anew
    assert chk.last_counter == 9 and chk.step is None


def test_rx_counts_jumps_refused_for_want_of_time(fpev4):
    p = fpev4
    chk = RxCheck(p.wheel_messages[0], max_delta=5, period_s=0.001)
    _, values = chk.verify(VehicleFrames(p).encode_wheel(0, 0, 0, 0), 0.0)
    chk.accept(values, 0.0)
    for _ in range(2):
        assert chk.verify(VehicleFrames(p).encode_wheel(0, 0, 0, 3), 0.0001)[0] == RX_COUNTER
    assert chk.stats.counter_wrong == 2


def test_the_output_check_reads_every_frame_and_both_bounds():
    sig = SignalBits(12, 12, False, True, 0.25, 0.0, 1.0)  # TQ_FL's layout

    def frame(t: float) -> bytes:
        raw = round(t / 0.25) & 0xFFF
        return (raw << 12).to_bytes(8, "little")

    check = TorqueOutputCheck(
        [TorqueMessageCheck(0x20, 8, [(0, sig)], []), TorqueMessageCheck(0x21, 8, [(1, sig)], [])],
        500.0,
    )
    assert check.check([(0x7FF, bytes(8)), (0x20, frame(600.0 / 2))], 300.0, False) is None
    # a frame of another message first does not end the check
    assert check.check([(0x7FF, bytes(8)), (0x21, frame(400.0))], 300.0, False) is not None
    assert check.check([(0x20, frame(-500.0))], 0.0, False) is None  # -torque_max: allowed
    assert check.check([(0x20, frame(-500.0))], 0.0, False) is None
    low = SignalBits(12, 12, False, True, 0.25, -1.0, 1.0)  # -501 Nm possible
    c2 = TorqueOutputCheck([TorqueMessageCheck(0x20, 8, [(0, low)], [])], 500.0)
    data = (((-2000) & 0xFFF) << 12).to_bytes(8, "little")  # -2000 * 0.25 - 1 = -501
    assert "beyond torque_max" in str(c2.check([(0x20, data)], 0.0, False))
    assert check.check([(0x20, frame(300.125))], 300.0, False) is None  # the half step
    big = SignalBits(12, 12, False, True, 1.0, 0.0, 1.0)  # 1 Nm grid: up to 2047
    c3 = TorqueOutputCheck([TorqueMessageCheck(0x20, 8, [(0, big)], [])], 500.0)
    at_max = (500 << 12).to_bytes(8, "little")
    assert c3.check([(0x20, at_max)], 1e9, False) is None  # exactly torque_max
    assert c3.check([(0x20, (501 << 12).to_bytes(8, "little"))], 1e9, False) is not None
    at_low = ((-500 & 0xFFF) << 12).to_bytes(8, "little")
    assert c3.check([(0x20, at_low)], 0.0, False) is None  # exactly -torque_max
    at_cap = (300 << 12).to_bytes(8, "little")
    assert c3.check([(0x20, at_cap)], 299.5, False) is None  # the cap plus half a step
    assert c3.check([(0x20, at_low)], 0.0, False) is None


def test_the_encoder_check_at_its_bound_and_across_the_motor_wrap():
    c = EncoderCheck(20, 16, 7.0, 0.0, 1)
    assert not c.step(0, 0)
    # the motor side wraps backwards by one count: a tiny mismatch, within one count each
    assert not c.step(0, 2**16 - 1)
    assert c.error == pytest.approx(-c.k_motor)
    assert c.peak == pytest.approx(c.k_motor)
    edge = EncoderCheck(20, 16, 7.0, 0.0, 1)
    edge.tol = edge.k_motor  # a bound met exactly by one motor count
    edge.step(0, 0)
    assert not edge.step(0, 1)  # a == tol: within
    assert edge.step(0, 3)  # beyond
    neg = EncoderCheck(20, 16, 7.0, 0.0, 1)
    neg.step(0, 0)
    neg.step(0, 2**16 - 1)
    assert neg.error == pytest.approx(-neg.k_motor) and neg.peak == pytest.approx(neg.k_motor)
    zero = EncoderCheck(20, 16, 7.0, 0.0, 1)
    zero.step(5, 7)
    assert not zero.step(5, 7) and zero.peak == 0.0 and zero.error == 0.0


def test_the_fault_monitor_restarts_a_bits_count_when_it_clears():
    fm = FaultMonitor(2)
    fm.update(1 << 3)
    fm.update(0)
    assert fm.update(0) == 0 and fm.clean[3] == 0  # cleared: its count back to 0
    fm.update(1 << 3)
    fm.update(0)
    assert fm.active == 1 << 3 and fm.clean[3] == 1  # counted from 0 again
    assert fm.update(0) == 0


def test_the_gate_counts_each_rejection_once():
    g = WheelSampleGate(20, 16, 7.0, 0.001, 300.0, 2000.0, 0.0065)
    g.check(0, 0)
    assert g.check(500_000, 30_000) == GATE_MOTOR | GATE_LOAD
    assert g.check(500_000, 30_000) != GATE_OK  # over the gap: the load side's judgement
    assert g.rejected == 2
    g2 = WheelSampleGate(20, 16, 7.0, 0.001, 300.0, 2000.0, 0.0065)
    g2.check(0, 0)
    assert g2.check(2000, 0) == GATE_LOAD  # the load side off the motor side
    assert g2.check(4000, 0) == GATE_LOAD
    assert g2.rejected == 2
    assert g2.load.last == 4000 and not g2.load.speed_known  # the reference, speed unknown
    assert g2.check(4000, 0) == GATE_OK  # consistent again from its second reading
    assert math.isfinite(g2.load.speed)
