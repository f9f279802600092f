"""The safety layer's small functions, case by case, at their boundaries: what mutation
testing (``make mutation``) showed the closed-loop tests could not tell apart."""

from __future__ import annotations

import math

import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fpev_can.canbus.tx_check import SAFE_STOP_MODE, SignalBits, bit_positions, torque_window
from fpev_can.control.limits import TorqueLimiter
from fpev_can.safety import (
    FAULT_NAMES,
    EncoderCheck,
    FaultMonitor,
    encoder_tolerance_rad,
    fault_names,
    output_rule_violation,
)
from fpev_can.vehicles.vehicle_frames import VehicleFrames

RAD_L, RAD_M = math.tau / 2**20, math.tau / (2**16 * 7)


# --------------------------------------------------------------------------- fault names


def test_fault_names_lowest_first():
    assert fault_names(0) == []
    assert fault_names(1) == ["LOAD_ENC_FL"]
    assert fault_names(1 << 9 | 1 << 4 | 1 << 18) == ["WHEEL_LOST_FL", "DRIVER_LOST", "STALL"]
    assert fault_names((1 << 19) - 1) == [FAULT_NAMES[b] for b in range(19)]
    assert fault_names(1 << 25) == []  # no such fault


# --------------------------------------------------------------------------- encoder check


def test_encoder_tolerance_is_backlash_twist_and_margin():
    assert encoder_tolerance_rad(0.001, 100.0, 1000.0, 0.01) == pytest.approx(0.211)
    assert encoder_tolerance_rad(0.0, 0.0, 1.0, 0.0) == 0.0


def _pair(angle_load: float, angle_motor: float) -> tuple[int, int]:
    """Raw counts of a load side at ``angle_load`` and a motor side at ``angle_motor``
    (both wheel-side radians; the motor turns 7 times as far)."""
    return math.floor(angle_load / RAD_L) % 2**20, math.floor(angle_motor / RAD_M) % 2**16


@pytest.mark.parametrize("sign", [1.0, -1.0], ids=["motor-ahead", "load-ahead"])
def test_a_mismatch_either_way_is_confirmed_after_confirm_cycles(sign):
    tol = 0.0065
    c = EncoderCheck(20, 16, 7.0, tol, 3)
    assert c.tol == pytest.approx(tol + RAD_L + RAD_M)
    assert not c.step(*_pair(1.0, 1.0))  # the reference
    # the sides part by 0.004 rad a cycle, one way or the other: beyond the bound (0.0065
    # and a count of each side) from the 2nd cycle, confirmed in the 4th
    hits = [c.step(*_pair(1.0, 1.0 + sign * 0.004 * k)) for k in range(1, 5)]
    assert hits == [False, False, False, True]
    assert c.peak == pytest.approx(0.016, abs=2 * (RAD_L + RAD_M))
    assert c.count == 0 and c.error == 0.0  # a new reference after the confirmation


def test_a_mismatch_within_the_bound_is_never_confirmed():
    c = EncoderCheck(20, 16, 7.0, 0.0065, 3)
    c.step(*_pair(0.0, 0.0))
    for _ in range(20):
        assert not c.step(*_pair(0.0, -0.006))  # just inside, the negative way
    assert c.count == 0 and c.error == pytest.approx(-0.006, abs=RAD_L + RAD_M)


def test_confirm_counts_consecutive_cycles_only():
    c = EncoderCheck(20, 16, 7.0, 0.0065, 3)
    c.step(*_pair(0.0, 0.0))
    assert not c.step(*_pair(0.0, 0.01)) and c.count == 1
    assert not c.step(*_pair(0.0, 0.01)) and c.count == 2
    assert not c.step(*_pair(0.0, 0.0)) and c.count == 0  # back within: the count restarts
    assert not c.step(*_pair(0.0, 0.01)) and not c.step(*_pair(0.0, 0.01))
    assert c.step(*_pair(0.0, 0.01))


def test_confirm_of_one_cycle_flags_at_once():
    c = EncoderCheck(20, 16, 7.0, 0.0065, 1)
    c.step(*_pair(0.0, 0.0))
    assert c.step(*_pair(0.0, 0.01))


def test_unwrapping_crosses_zero_either_way():
    """Readings wrap modulo 2^n: a step over the wrap is a small step, not a mismatch."""
    for start, step in ((-0.002, 0.001), (0.002, -0.001)):
        c = EncoderCheck(20, 16, 7.0, 0.0065, 1)
        angle = start
        c.step(*_pair(angle, angle))
        for _ in range(4):
            angle += step
            assert not c.step(*_pair(angle, angle))
        assert abs(c.error) <= RAD_L + RAD_M


def test_reset_and_skip_take_a_new_reference():
    c = EncoderCheck(20, 16, 7.0, 0.0065, 1)
    c.step(*_pair(0.0, 0.0))
    c.step(*_pair(0.0, 0.005))
    c.reset()
    assert c.last_load is None and c.error == 0.0 and c.count == 0
    assert not c.step(*_pair(5.0, 0.0))  # a new reference: no comparison
    c.skip(*_pair(9.0, 3.0))
    assert (c.last_load, c.last_motor) == _pair(9.0, 3.0)
    assert not c.step(*_pair(9.001, 3.001))


# --------------------------------------------------------------------------- fault monitor


def test_fault_monitor_counts_clean_cycles_per_bit():
    fm = FaultMonitor(3)
    assert fm.clean_cycles(4) == 0  # not set
    fm.update(1 << 4 | 1 << 7)
    assert fm.clean_cycles(4) == 0 and fm.clean_cycles(7) == 0
    fm.update(1 << 7)
    assert fm.clean_cycles(4) == 1 and fm.clean_cycles(7) == 0
    fm.update(0)
    assert fm.clean_cycles(4) == 2 and fm.clean_cycles(7) == 1
    assert fm.update(0) == 1 << 7  # bit 4 clear after 3 clean cycles
    assert fm.clean_cycles(4) == 0 and fm.clean_cycles(7) == 2
    assert fm.update(1 << 7) == 1 << 7 and fm.clean_cycles(7) == 0  # back: restarts
    assert fm.update(0) == fm.update(0) == 1 << 7 and fm.update(0) == 0


def test_fault_monitor_of_one_recovery_cycle():
    fm = FaultMonitor(1)
    assert fm.update(1 << 2) == 1 << 2
    assert fm.update(0) == 0 and fm.clean_cycles(2) == 0


def test_fault_monitor_with_no_fault_stays_clean():
    fm = FaultMonitor(2, bits=4)
    assert fm.clean == [0] * 4
    for _ in range(3):
        assert fm.update(0) == 0 and fm.active == 0


# --------------------------------------------------------------------------- output rule


@pytest.mark.parametrize(
    ("prev", "torque", "driver", "tol", "broken"),
    [
        (0.0, 50.0, 300.0, 0.0, None),  # a step of exactly the rate limit
        (0.0, 50.0 + 1e-6, 300.0, 0.0, "rate"),
        (0.0, 50.0 + 1e-6, 300.0, 1e-3, None),  # within the tolerance
        (0.0, 500.0, 500.0, 0.0, "rate"),
        (450.0, 500.0, 500.0, 0.0, None),  # at torque_max
        (500.0, 500.5, 600.0, 0.0, "torque_max"),
        (500.0, 500.5, 600.0, 1.0, None),
        (0.0, -500.0, 0.0, 0.0, "rate"),
        (-460.0, -500.0, 0.0, 0.0, None),  # braking at -torque_max, no driver cap below
        (-500.0, -500.5, 0.0, 0.0, "torque_max"),
        (0.0, 10.0, 10.0, 0.0, None),  # at the driver's request
        (0.0, 10.5, 10.0, 0.0, "above the driver"),
        (0.0, 10.5, 10.0, 1.0, None),
        (0.0, 1.0, -50.0, 0.0, "while the driver brakes"),  # braking: no drive torque
        (0.0, -40.0, -50.0, 0.0, None),  # braking within the request
        (-40.0, -60.0, -50.0, 0.0, "beyond the driver"),  # braking beyond the request
        (0.0, 1.0, math.inf, 0.0, "above the driver"),  # not finite: no request
        (0.0, 1.0, math.nan, 0.0, "above the driver"),
        (0.0, -1.0, math.nan, 0.0, None),
        (400.0, 0.0, 0.0, 0.0, None),  # the safe stop's cut
        (-400.0, 0.0, 0.0, 0.0, None),
        (400.0, 100.0, 100.0, 0.0, None),  # cut to the lowered request
        (400.0, 120.0, 100.0, 0.0, "above the driver"),
        (400.0, 100.0, 120.0, 0.0, "neither 0 nor the driver's 120"),  # not a real cut
        (400.0, 100.0, 120.0, 0.5, None),  # decoded values: no exactness asked
        (400.0, -100.0, 0.0, 0.0, "rate"),  # a cut never crosses zero
        (-400.0, 100.0, 300.0, 0.0, "rate"),
        (100.0, 160.0, 300.0, 0.0, "rate"),  # away from zero: the rate limit
        (-100.0, -160.0, 0.0, 0.0, "rate"),
        (0.0, math.nan, 0.0, 0.0, "not finite"),
        (0.0, -math.inf, 0.0, 0.0, "not finite"),
    ],
)
def test_output_rule_violation_at_its_boundaries(prev, torque, driver, tol, broken):
    why = output_rule_violation(prev, torque, driver, 500.0, 50.0, tol)
    if broken is None:
        assert why is None, why
    else:
        assert why is not None and broken in why, why


def test_the_rate_check_allows_a_billionth_of_slack_and_no_more():
    """Float rounding of a step of exactly the rate limit is not a violation: the slack is
    1e-9 of the step, included at its end."""
    step = 50.0
    at_slack = step + 0.0 + 1e-9 * step  # the rule's own threshold, to the bit
    assert output_rule_violation(0.0, at_slack, 300.0, 500.0, step) is None
    assert output_rule_violation(0.0, step + 1e-8, 300.0, 500.0, step) is None
    assert output_rule_violation(0.0, step + 1e-7, 300.0, 500.0, step) is not None


def test_output_rule_messages_name_the_values():
    assert output_rule_violation(0.0, math.nan, 0.0, 500.0, 50.0) == "torque nan is not finite"
    assert output_rule_violation(0.0, 600.0, 900.0, 500.0, 1e9) == ("|600| Nm above torque_max 500")
    assert output_rule_violation(0.0, 20.0, 10.0, 500.0, 50.0) == (
        "traction 20 Nm above the driver's 10"
    )
    assert output_rule_violation(0.0, 60.0, 100.0, 500.0, 50.0) == (
        "step 0 -> 60 Nm beyond the rate limit 50"
    )
    assert output_rule_violation(200.0, 100.0, 150.0, 500.0, 50.0) == (
        "cut 200 -> 100 Nm to neither 0 nor the driver's 150"
    )


def test_torque_window_edges():
    assert torque_window(0.0, 500.0) == (-500.0, 0.0)
    assert torque_window(500.0, 500.0) == (-500.0, 500.0)
    assert torque_window(-math.inf, 500.0) == (-500.0, 0.0)
    assert torque_window(math.inf, 500.0) == (-500.0, 0.0)
    assert torque_window(1e-9, 500.0) == (-500.0, 1e-9)


# --------------------------------------------------------------------------- limiter


def test_limiter_clamps_each_way():
    lim = TorqueLimiter(100.0, -30.0, 1e9, 0.001)
    assert lim.command(150.0, 200.0) == 100.0  # torque_max
    assert lim.command(-150.0, 200.0) == -30.0  # torque_min while the driver asks >= 0
    assert lim.command(-150.0, -10.0) == -10.0  # the driver brakes: down to D only
    assert lim.command(50.0, -10.0) == 0.0  # no traction while the driver asks < 0
    assert lim.command(50.0, 0.0) == 0.0  # nor at 0
    assert lim.command(70.0, 70.0) == 70.0
    assert lim.command(math.inf, 80.0) == 0.0  # a request that is not finite: 0
    assert lim.command(80.0, -math.inf) == 0.0  # a driver that is not finite: none


def test_limiter_rate_limits_both_ways_and_cuts_to_the_request():
    lim = TorqueLimiter(500.0, -500.0, 50000.0, 0.001)  # 50 Nm a cycle
    assert lim.step_max == 50.0
    assert [lim.command(300.0, 300.0) for _ in range(3)] == [50.0, 100.0, 150.0]
    assert lim.command(300.0, 150.0) == 150.0  # at the cap: no cut needed
    assert lim.command(300.0, 140.0) == 140.0  # lowered by less than a step: followed
    assert lim.command(300.0, 20.0) == 20.0  # lowered by more: cut at once
    assert lim.command(-300.0, 0.0) == -30.0  # away from zero across it: at the rate
    assert lim.command(-300.0, 0.0) == -80.0
    assert lim.command(0.0, 0.0) == -30.0  # back towards zero: the rate too (no cut)
    assert lim.last == -30.0
    lim.reset()
    assert lim.last == 0.0 and lim.command(0.0, 0.0) == 0.0


def test_limiter_rate_step_is_exact():
    lim = TorqueLimiter(500.0, 0.0, 1000.0, 0.01)  # 10 Nm a cycle
    assert lim.command(10.0, 100.0) == 10.0  # exactly one step: taken as it is
    assert lim.command(25.0, 100.0) == 20.0
    assert lim.command(10.0, 100.0) == 10.0  # down by exactly one step
    assert lim.command(-100.0, 100.0) == 0.0  # torque_min 0 while traction


# --------------------------------------------------------------------------- the reader


SIGNAL = st.tuples(
    st.integers(0, 63),  # start
    st.integers(1, 32),  # length
    st.booleans(),  # big endian
    st.booleans(),  # signed
    st.sampled_from((1, 0.25, 0.1, 2.0, 0.001)),
    st.sampled_from((0, -10.0, 3.5)),
)


@settings(max_examples=300, deadline=None)
@given(signal=SIGNAL, payload=st.binary(min_size=8, max_size=8))
def test_the_reader_is_cantools_on_any_single_signal(signal, payload):
    start, length, big, signed, scale, offset = signal
    bits = bit_positions(start, length, big)
    if not all(0 <= b < 64 for b in bits) or (signed and length < 2):
        return
    sg = (
        f" SG_ S : {start}|{length}@{0 if big else 1}{'-' if signed else '+'} "
        f'({scale},{offset}) [0|0] "" X'
    )
    db = cantools.database.load_string(
        f'VERSION ""\nBU_: X\nBO_ 1 M: 8 X\n{sg}\n', database_format="dbc", strict=True
    )
    sig = db.messages[0].signals[0]
    want = db.messages[0].decode(payload, decode_choices=False, scaling=True)["S"]
    reader = SignalBits.of(sig, 1.0)
    assert sorted(reader.positions) == sorted(set(reader.positions))  # each bit once
    assert reader.value(payload) == pytest.approx(want, rel=1e-12, abs=1e-12)
    assert SignalBits.of(sig, -2.0).value(payload) == pytest.approx(-2 * want, rel=1e-12, abs=1e-12)


def test_the_reader_reads_the_safe_stop_mode():
    assert SAFE_STOP_MODE == 4


# --------------------------------------------------------------------------- plausibility


def test_speed_gate_bounds_speed_and_its_change():
    from fpev_can.estimation.plausibility import GATE_LOAD, GATE_MOTOR, GATE_OK, SpeedSampleGate

    bad = GATE_MOTOR | GATE_LOAD
    g = SpeedSampleGate(0.01, 100.0, 50.0, 0.1)  # quantization: 2 x 0.1 rad/s
    assert g.check(100.2) == GATE_OK and g.last == 100.2  # the bound plus two steps
    g.restart()
    assert g.last is None
    assert g.check(100.3) == bad and g.rejected == 1 and g.last is None
    assert g.check(-100.2) == GATE_OK  # either sign
    g.restart()
    for value in (math.nan, math.inf, -math.inf):
        assert g.check(value) == bad
    assert g.rejected == 4
    assert g.check(10.0) == GATE_OK
    # change: 50 rad/s^2 x 0.01 s = 0.5 rad/s a cycle, plus 0.2
    assert g.check(10.7) == GATE_OK
    assert g.check(11.41) == bad and g.last == 10.7  # the reference stays
    assert g.check(11.41, cycles=2) == GATE_OK  # judged over the two cycles since
    assert g.check(10.71) == GATE_OK  # down by exactly 0.7
    assert g.check(10.0) == bad and g.rejected == 6


def test_wheel_gate_restart_takes_the_next_pair_as_reference():
    from fpev_can.estimation.plausibility import GATE_MOTOR, GATE_OK, WheelSampleGate

    g = WheelSampleGate(20, 16, 7.0, 0.001, 300.0, 2000.0, 0.0065)
    assert g.check(1000, 7 * 1000 // 16) == GATE_OK
    assert g.check(1010, (7 * 1010) // 16) == GATE_OK
    assert g.check(500_000, 30_000) == GATE_MOTOR | 1  # a jump no wheel makes
    assert g.motor_age == 1 and g.load_age == 1
    g.restart()
    assert g.load.last is None and g.motor.last is None
    assert not g.load.speed_known and not g.motor.speed_known
    assert g.load_age == 0 and g.motor_age == 0
    assert g.check(500_000, 30_000) == GATE_OK  # the new reference
    assert g.check(500_010, 30_000 + 7 * 10 // 16) == GATE_OK


# --------------------------------------------------------------------------- receive path


def test_frame_age_on_the_host_clock_and_on_an_adapters():
    from fpev_can.canbus.rx import FrameAge

    host = FrameAge()
    assert host.age(0.0, 1000.0) == 0.0 and host.host_clock is None  # no timestamps
    assert host.age(999.7, 1000.0) == pytest.approx(0.3) and host.host_clock is True
    assert host.age(1000.5, 1000.0) == 0.0  # stamped after now: not negative
    assert host.age(990.0, 1000.0) == pytest.approx(10.0)
    at_zero = FrameAge()
    assert at_zero.age(1000.0, 1000.0) == 0.0 and at_zero.host_clock is True
    a = FrameAge(drift_per_s=1e-4)
    assert a.age(5.0, 1005.0) == 0.0  # 1000 s apart: the adapter's own clock
    assert a.host_clock is False and a.offset == 1000.0 and a.since == 1005.0
    assert a.age(6.0, 1006.5) == pytest.approx(0.5 - 1e-4 * 1.5)  # the offset creeps
    assert a.age(10.0, 1009.9) == 0.0  # a smaller lag: the new offset
    assert a.offset == pytest.approx(999.9) and a.since == 1009.9
    one = FrameAge()
    assert one.age(999.0, 1000.0) == 0.0 and one.host_clock is False  # 1 s: not the host's


def test_rx_stats_as_dict_names_every_count(sawyer_cfg):
    from fpev_can.canbus.rx import ERROR_COUNTS, RxStats

    s = RxStats()
    s.frames, s.accepted, s.stale_frames, s.crc_errors = 5, 3, 1, 1
    assert s.as_dict() == {
        "frames": 5,
        "accepted": 3,
        **dict.fromkeys(ERROR_COUNTS, 0),
        "stale_frames": 1,
        "crc_errors": 1,
    }
    assert repr(s).startswith("RxStats({'frames': 5")


def test_stale_frames_are_counted_and_a_bus_fault_forgets_everything(sawyer_cfg):
    from fpev_can.canbus.rx import NEVER
    from fpev_can.nodes.setup import Setup, load_protocol
    from fpev_can.nodes.station import ControllerStation

    p = load_protocol(sawyer_cfg)
    st = ControllerStation(Setup(p))
    fid = p.wheel_ids[0]
    chk = st.checks[fid]
    st.drop_stale(fid)
    st.drop_stale(fid)
    assert chk.stats.stale_frames == 2 and chk.stats.frames == 2 and chk.stats.accepted == 0
    assert st.stats.frames_rx == 2
    st.drop_stale(0x7AB)  # not ours: counted as received only
    assert st.stats.frames_rx == 3
    for c in range(3):
        st.on_frame(fid, VehicleFrames(p).encode_wheel(0, 100 * c, 10 * c, c))
    assert chk.last_counter == 2 and chk.age == 0
    st.inputs_lost()
    assert chk.last_counter is None and chk.before_jump is None and chk.age == NEVER
    st.on_frame(
        fid, VehicleFrames(p).encode_wheel(0, 400, 40, 2)
    )  # the counter of before: taken anew
    assert chk.age == 0 and chk.stats.counter_repeated == 0


def _gate(speed_max: float, accel_max: float = 1e9):
    from fpev_can.estimation.plausibility import WheelSampleGate

    g = WheelSampleGate(20, 16, 7.0, 0.001, speed_max, accel_max, None)
    g.check(0, 0)  # the reference
    return g


def _exact(lo: float, add: float, want: float) -> float:
    """``lo`` nudged by ulps until ``lo + add == want`` in floats (a bound met exactly)."""
    while lo + add < want:
        lo = math.nextafter(lo, math.inf)
    while lo + add > want:
        lo = math.nextafter(lo, -math.inf)
    assert lo + add == want
    return lo


def test_wheel_gate_speed_bound_is_the_limit_plus_two_counts():
    from fpev_can.estimation.plausibility import GATE_LOAD, GATE_OK

    n = 50_000  # counts of the load side in one sample
    v = n * RAD_L / 0.001  # the speed the gate computes, rad/s
    count = RAD_L / 0.001  # one count per sample, in rad/s
    assert _gate(v - 0.5 * count).check(n, 0) == GATE_OK  # within two counts
    assert _gate(v - 2.5 * count).check(n, 0) == GATE_LOAD  # beyond them
    assert _gate(_exact(v - 2 * count, 2.0 * RAD_L / 0.001, v)).check(n, 0) == GATE_OK
    assert _gate(v - 2.5 * count).check((-n) % 2**20, 0) == GATE_LOAD  # backwards too


def test_wheel_gate_acceleration_bound_is_met_exactly():
    from fpev_can.estimation.plausibility import GATE_LOAD, GATE_OK

    quant = 2.0 * RAD_L / 0.001
    v1, v2 = 1000 * RAD_L / 0.001, 1800 * RAD_L / 0.001
    accel = (v2 - v1 - quant) / 0.001
    # accel * dt + quant must equal the change exactly: nudge accel until it does
    while accel * 0.001 + quant < v2 - v1:
        accel = math.nextafter(accel, math.inf)
    while accel * 0.001 + quant > v2 - v1:
        accel = math.nextafter(accel, -math.inf)
    g = _gate(1e9, accel)
    assert g.check(1000, 0) == GATE_OK  # speed v1, now known
    assert g.check(2800, 0) == GATE_OK  # the change is the bound exactly
    g = _gate(1e9, accel * 0.9)
    g.check(1000, 0)
    assert g.check(2800, 0) == GATE_LOAD


def test_wheel_gate_at_rest_knows_its_speed_is_zero():
    """A wheel at rest (two equal readings: speed 0, known) may start either way within
    the acceleration bound."""
    from fpev_can.estimation.plausibility import GATE_OK

    g = _gate(300.0, 2000.0)  # 2 rad/s a sample, plus two counts
    assert g.check(0, 0) == GATE_OK and g.load.speed_known and g.load.speed == 0.0
    back = round(1.5 * 0.001 / RAD_L)  # -1.5 rad/s
    assert g.check((-back) % 2**20, 0) == GATE_OK


def test_speed_gate_change_bound_is_met_exactly():
    from fpev_can.estimation.plausibility import GATE_LOAD, GATE_MOTOR, GATE_OK, SpeedSampleGate

    g = SpeedSampleGate(0.01, 100.0, 50.0, 0.25)  # 0.5 rad/s a cycle, plus 2 x 0.25
    assert g.check(10.0) == GATE_OK
    assert g.check(11.0) == GATE_OK  # a change of exactly 1.0
    assert g.check(10.0) == GATE_OK
    assert g.check(11.0 + 2**-20) == GATE_MOTOR | GATE_LOAD


def _motor(angle_wheel: float) -> int:
    """Motor-side counts (16 bit, behind the 7:1 gear) at a wheel angle, wrapped."""
    return math.floor(angle_wheel * 7 / math.tau * 2**16) % 2**16


def _load(angle_wheel: float) -> int:
    return math.floor(angle_wheel / math.tau * 2**20) % 2**20


def test_a_gap_over_which_the_motor_side_may_wrap_is_not_judged_on_it():
    """At 269 rad/s the motor side turns 0.3 of a revolution a sample: over two samples
    (a frame lost) it may have wrapped, so its speed and the mismatch are not judged then,
    while the load side still is."""
    from fpev_can.estimation.plausibility import GATE_OK, WheelSampleGate

    g = WheelSampleGate(20, 16, 7.0, 0.001, 300.0, 2000.0, 0.0065)
    w, angle = 269.0, 0.0
    for _ in range(4):  # steady at 269 rad/s, both sides agreeing
        assert g.check(_load(angle), _motor(angle)) == GATE_OK
        angle += w * 0.001
    angle += w * 0.001  # one frame lost: two samples since the last
    assert g.check(_load(angle), _motor(angle), samples=2) == GATE_OK
    angle += w * 0.001
    assert g.check(_load(angle), _motor(angle)) == GATE_OK


def test_the_motor_side_is_judged_only_strictly_below_half_a_turn_a_sample():
    """speed_max x Ts x gear exactly pi: a motor step could be half a turn either way, so
    the motor side is not judged (a wild motor reading passes, the load side decides)."""
    from fpev_can.estimation.plausibility import GATE_OK, WheelSampleGate

    speed_max = math.pi / (0.001 * 7.0)
    while speed_max * 1 * 0.001 * 7.0 < math.pi:
        speed_max = math.nextafter(speed_max, math.inf)
    while speed_max * 1 * 0.001 * 7.0 > math.pi:
        speed_max = math.nextafter(speed_max, -math.inf)
    assert speed_max * 1 * 0.001 * 7.0 == math.pi
    g = WheelSampleGate(20, 16, 7.0, 0.001, speed_max, 2000.0, None)
    assert g.check(_load(0.0), _motor(0.0)) == GATE_OK
    assert g.check(_load(0.01), _motor(0.01)) == GATE_OK  # 10 rad/s
    assert g.check(_load(0.02), _motor(-1.0)) == GATE_OK  # the motor side not judged
    g3 = WheelSampleGate(20, 16, 7.0, 0.001, speed_max, 2000.0, 0.0065)
    g3.check(_load(0.0), _motor(0.0))
    g3.check(_load(0.01), _motor(0.01))
    assert g3.check(_load(0.02), _motor(0.5)) == GATE_OK  # nor the mismatch
    g2 = WheelSampleGate(20, 16, 7.0, 0.001, speed_max * 0.99, 2000.0, None)
    g2.check(_load(0.0), _motor(0.0))
    g2.check(_load(0.01), _motor(0.01))
    assert g2.check(_load(0.02), _motor(-0.1)) != GATE_OK  # below pi: judged


def _mismatch_gate(mismatch_max: float):
    from fpev_can.estimation.plausibility import WheelSampleGate

    g = WheelSampleGate(20, 16, 7.0, 0.001, 300.0, 1e9, mismatch_max)
    g.check(0, 0)
    return g


def test_the_mismatch_bound_is_the_range_plus_two_counts_of_each_side():
    from fpev_can.estimation.plausibility import GATE_LOAD, GATE_OK

    probe = _mismatch_gate(0.0)
    extra = 2.0 * (probe.load.rad + probe.motor.rad)  # two counts of each side
    load, motor = 1000, 0  # the load side moved, the motor side did not
    d = abs(0.0 - load * probe.load.rad)  # the mismatch, as the gate computes it
    assert _mismatch_gate(d - 0.5 * extra).check(load, motor) == GATE_OK
    assert _mismatch_gate(d - 1.25 * extra).check(load, motor) == GATE_LOAD
    exact = d - extra
    while exact + extra < d:
        exact = math.nextafter(exact, math.inf)
    while exact + extra > d:
        exact = math.nextafter(exact, -math.inf)
    assert _mismatch_gate(exact).check(load, motor) == GATE_OK  # met exactly: taken
    g = _mismatch_gate(d - 0.5 * extra)
    assert g.check(load, 2**16 - 1) == GATE_OK  # the motor side a count back, wrapped


# --------------------------------------------------------------------------- rx counters


@pytest.fixture(scope="module")
def fpev4(sawyer_cfg):
    from fpev_can.nodes.setup import load_protocol

    return load_protocol(sawyer_cfg)


def _rx(p, **kw):
    from fpev_can.canbus.rx import RxCheck

    return RxCheck(p.wheel_messages[0], max_delta=5, period_s=0.001, **kw)


def _feed(chk, p, counter, load=0, t=None):
    from fpev_can.canbus.rx import RX_OK

    verdict, values = chk.verify(VehicleFrames(p).encode_wheel(0, load, 0, counter), t)
    if verdict == RX_OK:
        chk.accept(values, t)
    return verdict


def test_rx_counts_every_error_of_each_kind(fpev4):
    from fpev_can.canbus.rx import RX_COUNTER, RX_CRC, RX_DLC, RX_OK

    p, chk = fpev4, _rx(fpev4)
    good = VehicleFrames(p).encode_wheel(0, 5, 0, 0)
    for _ in range(2):
        assert chk.verify(good[:-1]) == (RX_DLC, None)
        assert chk.verify(bytes([good[0] ^ 1]) + good[1:]) == (RX_CRC, None)
    assert _feed(chk, p, 0) == RX_OK and chk.step is None  # the first: no step known
    assert _feed(chk, p, 0) == RX_COUNTER and _feed(chk, p, 0, load=1) == RX_COUNTER
    assert _feed(chk, p, 1) == RX_OK and chk.step == 1
    assert _feed(chk, p, 3) == RX_OK and chk.step == 2 and chk.jump == 1
    assert _feed(chk, p, 6) == RX_OK and chk.jump == 2
    s = chk.stats
    assert (s.dlc_errors, s.crc_errors, s.counter_repeated) == (2, 2, 2)
    assert (s.counter_jumps, s.frames_lost, s.accepted, s.frames) == (2, 3, 4, 10)


def test_rx_a_step_of_max_delta_is_a_jump_one_more_is_out_of_sequence(fpev4):
    from fpev_can.canbus.rx import RX_COUNTER, RX_OK

    p, chk = fpev4, _rx(fpev4)
    _feed(chk, p, 0)
    assert _feed(chk, p, 5) == RX_OK and chk.jump == 4  # max_delta: 4 frames lost
    assert _feed(chk, p, 11) == RX_COUNTER  # a step of 6
    assert _feed(chk, p, 13) == RX_COUNTER  # 8 on, and 13 on from before the jump
    assert chk.stats.counter_wrong == 2 and chk.stats.frames_lost == 4


def test_rx_a_stale_copy_after_a_jump_restores_the_sequence(fpev4):
    """A copy 12 frames old looks like a jump of 4; the next genuine frame (one after the
    frame before that 'jump') is out of sequence against it but continues the old one."""
    from fpev_can.canbus.rx import RX_COUNTER, RX_OK

    p, chk = fpev4, _rx(fpev4)
    _feed(chk, p, 7)
    assert _feed(chk, p, 11) == RX_OK and chk.before_jump == 7  # the stale copy (a jump)
    assert _feed(chk, p, 8) == RX_OK  # continues 7: taken
    assert chk.jump == 0 and chk.last_counter == 8 and chk.step == 1
    assert chk.stats.counter_wrong == 1 and chk.stats.counter_jumps == 1
    chk2 = _rx(p)
    _feed(chk2, p, 7)
    _feed(chk2, p, 11)
    assert _feed(chk2, p, 7) == RX_COUNTER  # the frame before the jump again: a repeat
    chk4 = _rx(p)
    _feed(chk4, p, 0)
    _feed(chk4, p, 4)  # before_jump 0
    assert _feed(chk4, p, 14) == RX_COUNTER  # 10 on from 4, and 14 on from 0: neither
    chk5 = _rx(p)
    _feed(chk5, p, 0)
    _feed(chk5, p, 4)
    assert _feed(chk5, p, 15) == RX_COUNTER  # from 0 a step of 15 > 5
    chk6 = _rx(p)
    _feed(chk6, p, 2)
    _feed(chk6, p, 7)  # a jump of 5 (4 lost), before_jump 2
    assert _feed(chk6, p, 5) == RX_OK  # 14 on from 7, 3 on from 2: restored, 2 lost
    assert chk6.jump == 2 and chk6.last_counter == 5 and chk6.stats.frames_lost == 4 + 2


def test_rx_a_jump_needs_the_time_of_the_frames_it_says_were_lost(fpev4):
    from fpev_can.canbus.rx import RX_COUNTER, RX_OK

    p = fpev4
    chk = _rx(p)
    _feed(chk, p, 0, t=0.0)
    assert _feed(chk, p, 3, t=0.0015) == RX_OK  # delta 3 needs >= 1.5 periods: exactly
    assert 0.0015 - 0.0 == (3 - 1.5) * 0.001
    chk = _rx(p)
    _feed(chk, p, 0, t=0.0)
    assert _feed(chk, p, 3, t=0.0014) == RX_COUNTER and chk.stats.counter_wrong == 1
    chk = _rx(p)
    _feed(chk, p, 0, t=1.0)
    assert _feed(chk, p, 1, t=0.99) == RX_OK  # a step of 1 is never judged on time


def test_rx_a_range_refused_frame_still_advances_the_counter(fpev4, sawyer_cfg):
    from fpev_can.canbus.rx import RX_COUNTER, RX_OK, RX_RANGE, RangeCheck, RxCheck

    p = fpev4
    mc = p.accel_message
    i = mc.signal_index("ACC_X")
    chk = RxCheck(mc, (RangeCheck(i, -20.0, 20.0),), max_delta=5, period_s=0.001)

    def feed(counter, ax):
        verdict, values = chk.verify(VehicleFrames(p).encode_accel(ax, 0.0, 0.0, counter))
        if verdict == RX_OK:
            chk.accept(values)
        return verdict

    assert feed(0, 1.0) == RX_OK
    assert feed(1, 30.0) == RX_RANGE and chk.last_counter == 1 and chk.stats.range_errors == 1
    assert feed(1, 2.0) == RX_COUNTER  # the refused frame's counter, again: a repeat
    assert feed(2, 2.0) == RX_OK
