"""The safety layer at the edges its other tests reach from one side only.

Each test here holds one edge of the output rule, the friction brake's rule, the receive
checks or the encoder checks that a mutation run (``make mutation``, docs/mutation.md)
showed untested: the braking branches (a driver request beyond the torque limit, the
re-spin cap), requests that are not finite or between 0 and 1 N m, the byte checks built
by hand, a receive check whose guard is not this project's E2E (opendbc's Honda nibble
checksum and 2-bit counter under another name), and encoders turning backwards by more
than a quarter of a turn a sample.
"""

from __future__ import annotations

import math
import struct

import pytest

from fpev_can.canbus.codec import Codec
from fpev_can.canbus.rx import RX_COUNTER, RX_CRC, RX_OK, RX_RANGE, RangeCheck, RxCheck
from fpev_can.canbus.tx_check import (
    FrictionOutputCheck,
    SignalBits,
    TorqueMessageCheck,
    TorqueOutputCheck,
    torque_window,
)
from fpev_can.control.limits import TorqueLimiter
from fpev_can.estimation.plausibility import GATE_LOAD, GATE_OK, WheelSampleGate
from fpev_can.safety import EncoderCheck, output_rule_violation
from fpev_can.vehicles.integrity import FrameGuard

# ------------------------------------------------------------------ the output rule


def test_a_braking_request_that_is_not_finite_allows_no_drive_torque():
    assert torque_window(-math.inf, 500.0, respin_max=20.0) == (-500.0, 0.0)
    assert torque_window(math.nan, 500.0, respin_max=20.0) == (-500.0, 0.0)


def test_the_limiter_brakes_no_harder_than_the_torque_limit():
    lim = TorqueLimiter(100.0, -30.0, 1e9, 0.001)
    assert lim.command(-500.0, -300.0) == -100.0  # the driver asks beyond T_max
    assert lim.command(-500.0, -300.0) == -100.0


@pytest.mark.parametrize("driver", [-math.inf, math.nan, math.inf])
def test_a_driver_request_that_is_not_finite_counts_as_none(driver):
    lim = TorqueLimiter(100.0, -30.0, 1e9, 0.001)
    assert lim.command(-50.0, driver) == -30.0  # D = 0: down to T_min, no further
    assert lim.command(50.0, driver) == 0.0


@pytest.mark.parametrize("asked", [-math.inf, math.inf, math.nan])
def test_a_torque_request_that_is_not_finite_becomes_zero(asked):
    assert TorqueLimiter(100.0, -30.0, 1e9, 0.001).command(asked, 50.0) == 0.0


def test_a_driver_request_below_one_newton_metre_is_a_request():
    lim = TorqueLimiter(100.0, -30.0, 100.0, 0.001)  # 0.1 N m a cycle
    assert lim.command(0.5, 0.5) == pytest.approx(0.1)  # ramps towards the 0.5 asked
    assert lim.command(0.5, 0.5) == pytest.approx(0.2)


def test_a_cut_to_a_request_below_one_newton_metre_is_at_once():
    lim = TorqueLimiter(100.0, -30.0, 100.0, 0.001)
    for _ in range(9):
        lim.command(10.0, 10.0)
    assert lim.last == pytest.approx(0.9)
    assert lim.command(0.2, 0.2) == 0.2  # the driver lowered D: cut to it, not ramped


def test_a_driver_who_lets_go_cuts_the_torque_to_zero_whatever_the_respin_cap():
    lim = TorqueLimiter(100.0, -30.0, 100.0, 0.001, respin_max_nm=20.0)
    for _ in range(9):
        lim.command(10.0, 10.0)
    assert lim.command(0.0, 0.0) == 0.0  # D = 0 is no braking: the cap is D, not re-spin


@pytest.mark.parametrize("driver", [-math.inf, 0.0, 0.5])
def test_traction_above_a_driver_who_does_not_brake_is_named_traction(driver):
    cap = driver if driver > 0 else 0.0
    why = output_rule_violation(0.0, 2.0, driver, 100.0, 10.0)
    assert why == f"traction 2 Nm above the driver's {cap:g}"


@pytest.mark.parametrize("respin", [20.0, 0.5])
def test_a_cut_to_the_respin_cap_while_braking_is_allowed(respin):
    assert output_rule_violation(80.0, respin, -50.0, 100.0, 1.0, respin_max=respin) is None
    why = output_rule_violation(80.0, respin / 2, -50.0, 100.0, 1.0, respin_max=respin)
    assert why is not None and why.startswith("cut 80 ->")


# ------------------------------------------------------------------ the checks on the bytes

TORQUE_ID, FRICTION_ID = 0x20, 0x50


def _reader(signed: bool, scale: float) -> SignalBits:
    """A 16-bit little-endian field in bytes 0-1."""
    return SignalBits(0, 16, False, signed, scale, 0.0, 1.0)


def _torque_check(torque_max: float, **kw) -> TorqueOutputCheck:
    m = TorqueMessageCheck(TORQUE_ID, 2, [(0, _reader(True, 1.0))], [])
    return TorqueOutputCheck([m], torque_max, **kw)


def _torque(nm: int) -> list[tuple[int, bytes]]:
    return [(TORQUE_ID, struct.pack("<h", nm))]


def test_no_respin_cap_unless_one_is_given():
    assert _torque_check(100.0).check(_torque(1), -50.0, False) is not None
    assert _torque_check(100.0, respin_max=20.0).check(_torque(20), -50.0, False) is None
    assert _torque_check(100.0, respin_max=20.0).check(_torque(21), -50.0, False) is not None


def test_a_torque_limit_of_zero_lets_zero_through():
    check = _torque_check(0.0)
    assert check.check(_torque(0), 0.0, False) is None
    assert check.check(_torque(0), -10.0, False) is None
    assert check.check(_torque(-1), -10.0, False) is not None


def _friction_check() -> FrictionOutputCheck:
    return FrictionOutputCheck({FRICTION_ID: (2, [(0, _reader(False, 0.1))])}, 100.0)


def _friction(nm: float) -> tuple[int, bytes]:
    return (FRICTION_ID, struct.pack("<H", round(nm / 0.1)))


def test_no_friction_brake_while_the_driver_drives():
    check = _friction_check()
    assert check.check([_friction(0.0)], 0.5) is None
    assert check.check([_friction(0.0)], 0.0) is None
    assert check.check([_friction(0.9)], 10.0) is not None
    assert check.check([_friction(0.9)], 0.5) is not None


def test_the_friction_brake_never_more_than_the_driver_asks():
    check = _friction_check()
    assert check.check([_friction(20.0)], -20.0) is None
    why = check.check([_friction(30.0)], -20.0)
    assert why == (
        "frame 0x050: wheel 0 friction brake reads 30 Nm, outside 0..20 Nm for the "
        "driver's request -20"
    )
    assert check.check([_friction(100.0)], -500.0) is None  # the brake's own maximum
    assert check.check([_friction(100.1)], -500.0) is not None


def test_a_friction_frame_after_other_frames_is_checked_too():
    check = _friction_check()
    frames = [(0x99, b"\xff\xff"), *_torque(5), _friction(30.0)]
    assert check.check(frames, -20.0) is not None
    assert check.check([(0x99, b"\xff\xff"), _friction(10.0)], -20.0) is None
    assert check.check([(FRICTION_ID, b"\x00")], -20.0) == "frame 0x050 has 1 bytes, not 2"


def _bound_at(value: float, slack: float, *, below: bool) -> float:
    """The float b with b + slack == value exactly (``below``: the bound lies below the
    reading), or b - slack == value: a reading exactly at the rule's edge, which a request
    off the signal's grid by the slack's billionth makes."""
    b = value - slack if below else value + slack
    for _ in range(64):
        got = b + slack if below else b - slack
        if got == value:
            return b
        b = math.nextafter(b, math.inf if got < value else -math.inf)
    raise AssertionError(f"no float bound puts {value} exactly at the edge")


def test_a_torque_reading_exactly_at_the_request_plus_half_a_step_passes():
    check, slack = _torque_check(100.0), _reader(True, 1.0).slack
    request = _bound_at(7.0, slack, below=True)  # the cap, half a step under 7 Nm
    assert check.check(_torque(7), request, False) is None
    assert check.check(_torque(7), math.nextafter(request, -math.inf), False) is not None


def test_a_braking_torque_exactly_at_the_request_minus_half_a_step_passes():
    check, slack = _torque_check(100.0), _reader(True, 1.0).slack
    request = _bound_at(-7.0, slack, below=False)  # braking: -6.5 Nm and a billionth
    assert check.check(_torque(-7), request, False) is None
    assert check.check(_torque(-7), math.nextafter(request, math.inf), False) is not None


def test_a_friction_reading_exactly_at_the_request_plus_half_a_step_passes():
    check, slack = _friction_check(), _reader(False, 0.1).slack
    reading = _reader(False, 0.1).value(_friction(2.0)[1])
    allowed = _bound_at(reading, slack, below=True)
    assert check.check([_friction(2.0)], -allowed) is None
    assert check.check([_friction(2.0)], -math.nextafter(allowed, -math.inf)) is not None


def test_a_friction_reading_exactly_half_a_step_below_zero_passes():
    slack = _reader(False, 0.1).slack
    for offset, passes in ((-slack, True), (math.nextafter(-slack, -math.inf), False)):
        reader = SignalBits(0, 16, False, False, 0.1, offset, 1.0)  # raw 0 reads the offset
        check = FrictionOutputCheck({FRICTION_ID: (2, [(0, reader)])}, 100.0)
        assert (check.check([(FRICTION_ID, bytes(2))], 0.0) is None) is passes


# ------------------------------------------------------------------ the receive checks


def test_an_open_range_keeps_its_upper_end():
    rc = RangeCheck(0, 0.0, 10.0, lo_open=True, name="V")
    assert rc.ok((10.0,)) and not rc.ok((0.0,)) and not rc.ok((10.5,))
    closed = RangeCheck(0, 0.0, 10.0, name="V")
    assert closed.ok((10.0,)) and closed.ok((0.0,))


#: A message as opendbc's Honda DBCs lay theirs out (CHECKSUM 59|4, a 2-bit counter at
#: 61|2), its counter under another name, and no GenMsgCycleTime.
HONDA_STYLE_DBC = """VERSION ""

NS_ :

BS_:

BU_: XXX

BO_ 780 ACC_HUD: 8 XXX
 SG_ VALUE : 7|16@0+ (1,0) [0|65535] "" XXX
 SG_ ROLLING : 61|2@0+ (1,0) [0|3] "" XXX
 SG_ CHECKSUM : 59|4@0+ (1,0) [0|15] "" XXX
"""


@pytest.fixture
def honda_style(tmp_path):
    path = tmp_path / "honda_style.dbc"
    path.write_text(HONDA_STYLE_DBC)
    mc = Codec.from_dbc(path)["ACC_HUD"]
    return mc, FrameGuard(mc, "honda", "CHECKSUM", "ROLLING")


def _frame(mc, guard, value: int, counter: int) -> bytes:
    values = [0] * len(mc.signal_names)
    values[mc.signal_index("VALUE")] = value
    return guard.encode(values, counter)


def _take(chk: RxCheck, data: bytes, t: float | None = None) -> int:
    verdict, values = chk.verify(data, t)
    if verdict == RX_OK:
        assert values is not None
        chk.accept(values, t)
    return verdict


def test_a_guard_that_is_not_e2e_checks_its_own_checksum_and_counter(honda_style):
    mc, guard = honda_style
    chk = RxCheck(mc, guard=guard)
    assert chk.period_s is None  # no GenMsgCycleTime, none given: no time check of jumps
    assert chk.counter_mask == 3 and chk.i_counter == mc.signal_index("ROLLING")
    frames = [_frame(mc, guard, 100 + k, k) for k in range(6)]
    assert [_take(chk, f) for f in frames] == [RX_OK] * 6  # 0 1 2 3 0 1: wraps at 4
    assert _take(chk, frames[5]) == RX_COUNTER  # the same frame again: a repeat
    bad = bytearray(_frame(mc, guard, 7, 2))
    bad[7] ^= 0x01  # the checksum nibble
    assert _take(chk, bytes(bad)) == RX_CRC
    assert _take(chk, _frame(mc, guard, 7, 2)) == RX_OK


def test_a_range_refused_first_frame_starts_the_sequence_without_a_time(honda_style):
    mc, guard = honda_style
    ranges = (RangeCheck(mc.signal_index("VALUE"), 0.0, 100.0, name="VALUE"),)
    chk = RxCheck(mc, ranges, max_delta=2, guard=guard, period_s=0.01)
    assert _take(chk, _frame(mc, guard, 500, 0), t=1.0) == RX_RANGE
    assert _take(chk, _frame(mc, guard, 50, 2), t=1.001) == RX_OK  # a jump: 1 lost
    assert chk.jump == 1 and chk.stats.frames_lost == 1
    chk = RxCheck(mc, ranges, max_delta=1, guard=guard, period_s=0.01)
    assert _take(chk, _frame(mc, guard, 500, 0), t=1.0) == RX_RANGE
    assert _take(chk, _frame(mc, guard, 50, 2), t=1.02) == RX_COUNTER  # out of sequence


# ------------------------------------------------------------------ the encoder checks

TURN = 256  # counts of an 8-bit encoder


@pytest.mark.parametrize("step", [-77, -120, 77, 120])  # 0.3 and 0.47 of a turn a sample
def test_both_encoders_turning_fast_either_way_agree(step):
    enc = EncoderCheck(8, 8, 1.0, tol_rad=0.01, confirm=1)
    flagged = [enc.step(k * step % TURN, k * step % TURN) for k in range(20)]
    assert not any(flagged) and enc.peak < 1e-12


def test_the_gate_unwraps_a_backward_step_of_up_to_half_a_turn():
    rad = math.tau / TURN
    gate = WheelSampleGate(8, 8, 1.0, 0.001, 1.2 * TURN / 2 * rad / 0.001, 1e12, 0.01)
    for k in range(20):
        reading = -k * 100 % TURN  # 0.39 of a turn backwards a sample
        assert gate.check(reading, reading) == GATE_OK
    assert gate.rejected == 0


def test_the_gate_counts_every_rejected_sample():
    rad = math.tau / TURN
    gate = WheelSampleGate(8, 8, 1.0, 0.001, 10 * rad / 0.001, 1e12, None)
    assert gate.check(0, 0) == GATE_OK
    assert gate.check(100, 0) == GATE_LOAD  # 100 counts a sample: above 10 + 2
    assert gate.check(200, 0) == GATE_LOAD
    assert gate.rejected == 2


def test_the_gate_counts_every_rejected_motor_side_sample():
    from fpev_can.estimation.plausibility import GATE_MOTOR

    rad = math.tau / TURN
    gate = WheelSampleGate(8, 8, 1.0, 0.001, 10 * rad / 0.001, 1e12, None)
    assert gate.check(0, 0) == GATE_OK
    assert gate.check(0, 100) == GATE_MOTOR | GATE_LOAD  # the motor side jumps
    assert gate.check(0, 100) == GATE_MOTOR | GATE_LOAD
    assert gate.rejected == 2
