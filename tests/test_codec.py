"""The fast codec equals cantools for every message, and saturates/raises where documented."""

import functools
import math

import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fpev_can.canbus import DEFAULT_DBC, Codec, FrameLengthError, MessageCodec
from fpev_can.errors import DbcError

DB = cantools.database.load_file(str(DEFAULT_DBC), strict=True)
CODEC = Codec(DB)
NAMES = [m.name for m in DB.messages]


def raw_range(signal):
    if signal.is_signed:
        return -(1 << (signal.length - 1)), (1 << (signal.length - 1)) - 1
    return 0, (1 << signal.length) - 1


def physical(signal, raw):
    return signal.conversion.raw_to_scaled(raw, decode_choices=False)


def in_dbc_range(signal, value):
    return (signal.minimum is None or value >= signal.minimum) and (
        signal.maximum is None or value <= signal.maximum
    )


def cantools_encode(message, values):
    return message.encode(
        dict(zip([s.name for s in message.signals], values, strict=True)), scaling=True, strict=True
    )


def assert_same_values(ours, theirs, message):
    assert len(ours) == len(theirs)
    for signal, a, b in zip(message.signals, ours, theirs, strict=True):
        assert type(a) is type(b), signal.name
        assert a == b, signal.name


@st.composite
def raw_frame_values(draw, message):
    """Physical values on the raw grid, inside the DBC minimum..maximum."""
    values = []
    for signal in message.signals:
        lo, hi = raw_range(signal)
        inside = functools.partial(lambda s, r: in_dbc_range(s, physical(s, r)), signal)
        raw = draw(st.integers(lo, hi).filter(inside))
        values.append(physical(signal, raw))
    return values


@st.composite
def off_grid_values(draw, message):
    """Arbitrary floats inside the DBC range: exercises cantools' rounding."""
    values = []
    for _signal, (lo, hi) in zip(message.signals, CODEC[message.name].limits, strict=True):
        values.append(draw(st.floats(lo, hi, allow_nan=False)))
    return values


@pytest.mark.parametrize("name", NAMES)
def test_decode_equals_cantools_on_random_bytes(name):
    message = DB.get_message_by_name(name)
    mc = CODEC[name]

    @settings(max_examples=300, deadline=None)
    @given(st.binary(min_size=message.length, max_size=message.length))
    def check(data):
        theirs = message.decode(data, decode_choices=False, scaling=True)
        assert_same_values(mc.decode(data), [theirs[s.name] for s in message.signals], message)
        assert mc.decode_dict(data) == theirs

    check()


@pytest.mark.parametrize("name", NAMES)
def test_encode_equals_cantools_on_grid_values(name):
    message = DB.get_message_by_name(name)
    mc = CODEC[name]

    @settings(max_examples=300, deadline=None)
    @given(raw_frame_values(message))
    def check(values):
        data = mc.encode(values)
        assert data == cantools_encode(message, values)
        assert_same_values(
            mc.decode(data),
            [message.decode(data, decode_choices=False)[s.name] for s in message.signals],
            message,
        )
        for got, want in zip(mc.decode(data), values, strict=True):
            assert math.isclose(got, want, rel_tol=1e-12, abs_tol=1e-12)

    check()


@pytest.mark.parametrize("name", NAMES)
def test_encode_rounds_like_cantools(name):
    message = DB.get_message_by_name(name)
    mc = CODEC[name]

    @settings(max_examples=300, deadline=None)
    @given(off_grid_values(message))
    def check(values):
        assert mc.encode(values) == cantools_encode(message, values)

    check()


@pytest.mark.parametrize("name", NAMES)
def test_extremes_equal_cantools(name):
    message = DB.get_message_by_name(name)
    mc = CODEC[name]
    lows = [lo for lo, _ in mc.limits]
    highs = [hi for _, hi in mc.limits]
    assert mc.encode(lows) == cantools_encode(message, lows)
    assert mc.encode(highs) == cantools_encode(message, highs)
    for i in range(len(lows)):  # one signal at an extreme, the others at the other one
        mixed = list(lows)
        mixed[i] = highs[i]
        assert mc.encode(mixed) == cantools_encode(message, mixed)


def test_half_steps_round_half_to_even_like_cantools():
    mc, message = CODEC["TORQUE_CMD"], DB.get_message_by_name("TORQUE_CMD")
    tq = mc.signal_index("TQ_FL")
    for value, expected in [(0.125, 0.0), (0.375, 0.5), (-0.125, 0.0), (1.125, 1.0)]:
        values = [0] * len(mc.signal_names)
        values[tq] = value
        assert mc.encode(values) == cantools_encode(message, values)
        assert mc.decode(mc.encode(values))[tq] == expected


@pytest.mark.parametrize("name", NAMES)
def test_out_of_range_saturates_to_the_limits(name):
    message = DB.get_message_by_name(name)
    mc = CODEC[name]
    lows = [lo for lo, _ in mc.limits]
    highs = [hi for _, hi in mc.limits]
    below = [lo - 1000 for lo in lows]
    above = [hi + 1000 for hi in highs]
    assert mc.encode(below) == cantools_encode(message, lows)
    assert mc.encode(above) == cantools_encode(message, highs)
    assert mc.encode([-math.inf] * len(lows)) == cantools_encode(message, lows)
    assert mc.encode([math.inf] * len(lows)) == cantools_encode(message, highs)
    with pytest.raises(cantools.database.EncodeError):  # where cantools raises instead
        cantools_encode(message, above)


def test_limits_are_dbc_range_narrowed_to_the_bit_field():
    ctrl = CODEC["CTRL_STATUS"]
    assert ctrl.limits[ctrl.signal_index("SPEED_EST")] == (0, 80)  # 13 bits could hold 81.91
    req = CODEC["DRIVER_REQ"]
    assert req.limits[req.signal_index("SLIP_TARGET")] == (0, 1)  # 8 bits could hold 1.02
    tq = CODEC["TORQUE_CMD"]
    assert tq.limits[tq.signal_index("MODE")] == (0, 4)


def test_nan_and_bad_values_raise_value_error_naming_the_message():
    mc = CODEC["TORQUE_CMD"]
    with pytest.raises(ValueError, match=r"TORQUE_CMD.*TQ_FR"):
        mc.encode_e2e([1.0, math.nan, 0.0, 0.0, 2], counter=0)
    with pytest.raises(ValueError, match="TORQUE_CMD: 3 values given, expected 5"):
        mc.encode_e2e([1.0, 2.0, 3.0], counter=0)
    with pytest.raises(ValueError, match="TORQUE_CMD"):
        mc.encode([None] * len(mc.signal_names))


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("delta", [-1, 1, -100])
def test_wrong_length_raises_frame_length_error(name, delta):
    mc = CODEC[name]
    data = bytes(max(0, mc.length + delta))
    for func in (mc.decode, mc.check_e2e, mc.decode_e2e):
        with pytest.raises(FrameLengthError) as info:
            func(data)
        err = info.value
        assert isinstance(err, ValueError)
        assert (err.frame_id, err.expected, err.actual) == (mc.frame_id, mc.length, len(data))
        assert f"0x{mc.frame_id:03X}" in str(err) and f"expected DLC {mc.length}" in str(err)


def test_decode_accepts_bytearray_and_memoryview():
    mc = CODEC["WHEEL_RR_ENC"]
    data = mc.encode_e2e([0xABCDE, 0x1234], counter=4)
    assert mc.decode(bytearray(data)) == mc.decode(memoryview(data)) == mc.decode(data)


def test_integer_signals_decode_as_int():
    mc = CODEC["WHEEL_FL_ENC"]
    values = mc.decode(mc.encode_e2e([(1 << 20) - 1, 65535], counter=15))
    assert all(type(v) is int for v in values)
    assert values[mc.signal_index("LOAD_POS")] == (1 << 20) - 1


def test_codec_lookup_and_attributes():
    codec = Codec.from_dbc()
    assert len(codec) == len(DB.messages) and not codec.skipped
    tq = codec["TORQUE_CMD"]
    assert codec.by_id[tq.frame_id] is tq and "TORQUE_CMD" in codec
    assert (tq.length, tq.cycle_time_ms, tq.has_e2e) == (8, 1, True)
    assert tq.payload_names == ("TQ_FL", "TQ_FR", "TQ_RL", "TQ_RR", "MODE")
    assert codec["CTRL_STATUS"].cycle_time_ms == 10
    assert {m.name for m in codec} == set(NAMES)
    with pytest.raises(DbcError, match="NO_SUCH"):
        codec["NO_SUCH"]
    with pytest.raises(DbcError, match="has no signal TQ_XX"):
        tq.signal_index("TQ_XX")


def test_from_dbc_errors_name_the_file(tmp_path):
    with pytest.raises(DbcError, match=r"missing\.dbc"):
        Codec.from_dbc(tmp_path / "missing.dbc")
    bad = tmp_path / "bad.dbc"
    bad.write_text('VERSION ""\nBO_ 1 X: 8 Y\n SG_ A : 60|8@1+ (1,0) [0|0] "" Y\n')
    with pytest.raises(DbcError, match=r"bad\.dbc"):
        Codec.from_dbc(bad)


OTHER_DBC = """VERSION ""
BU_: A B
BO_ 291 MIXED: 8 A
 SG_ BE_SIGNED : 7|12@0- (0.5,-10) [-1034|1013.5] "" B
 SG_ BE_ODD : 11|9@0+ (1,0) [0|511] "" B
 SG_ LE_INTSCALE : 32|10@1- (2,3) [-1021|1025] "" B
 SG_ LE_FLAG : 42|1@1+ (1,0) [0|1] "" B
 SG_ BE_TAIL : 55|16@0+ (0.01,100) [100|755.35] "" B
BO_ 2566914560 EXT_NO_E2E: 3 A
 SG_ X : 0|24@1+ (1,0) [0|16777215] "" B
BO_ 7 MUXED: 2 A
 SG_ SEL M : 0|8@1+ (1,0) [0|0] "" B
 SG_ V0 m0 : 8|8@1+ (1,0) [0|0] "" B
"""


def test_big_endian_offsets_and_integer_scales_equal_cantools():
    db = cantools.database.load_string(OTHER_DBC, "dbc", strict=True)
    codec = Codec(db)
    assert "MUXED" in codec.skipped and "MUXED" not in codec
    message = db.get_message_by_name("MIXED")
    mc = codec["MIXED"]

    @settings(max_examples=500, deadline=None)
    @given(st.binary(min_size=8, max_size=8))
    def decode_matches(data):
        theirs = message.decode(data, decode_choices=False)
        assert_same_values(mc.decode(data), [theirs[s.name] for s in message.signals], message)

    @settings(max_examples=500, deadline=None)
    @given(raw_frame_values(message))
    def encode_matches(values):
        assert mc.encode(values) == cantools_encode(message, values)

    decode_matches()
    encode_matches()
    ext = codec["EXT_NO_E2E"]
    assert ext.is_extended_frame and not ext.has_e2e
    assert ext.decode(ext.encode([0x123456])) == (0x123456,)
    with pytest.raises(DbcError, match="no COUNTER and CRC"):
        ext.check_e2e(bytes(3))


def test_message_codec_without_a_whole_byte_crc_has_no_e2e_fast_path():
    """A CRC that is not one whole byte is another car's checksum (its profile's guard
    checks it): the message decodes, without the project's E2E functions."""
    text = (
        'VERSION ""\nBU_: A\nBO_ 5 F: 2 A\n SG_ CRC : 4|8@1+ (1,0) [0|255] "" A\n'
        ' SG_ COUNTER : 0|4@1+ (1,0) [0|15] "" A\n'
    )
    db = cantools.database.load_string(text, "dbc", strict=True)
    mc = MessageCodec(db.get_message_by_name("F"))
    assert not mc.has_e2e
    assert mc.signal_names == ("COUNTER", "CRC")
    assert mc.encode([3, 0xAB]) == bytes((0xB3, 0x0A))
    assert mc.decode(bytes((0xB3, 0x0A))) == (3, 0xAB)
    with pytest.raises(DbcError, match="no COUNTER and CRC"):
        mc.check_e2e(bytes(2))


@pytest.mark.parametrize(
    ("length", "signed"),
    [
        (4, False),
        (12, True),
        (16, False),
        (16, True),
        (20, False),
        (32, True),
        (32, False),
        (50, True),
    ],
)
def test_bulk_rounding_equals_round_for_every_field_width(length, signed):
    """The encoder rounds through a biased double (``frame_table.ROUNDING_BIAS``): equal
    to ``round``."""
    from fpev_can.canbus.frame_table import ROUNDING_BIAS

    sign = "-" if signed else "+"
    width = max(1, (length + 7) // 8)
    db = cantools.database.load_string(
        f'VERSION ""\nBS_:\nBU_: X\nBO_ 1 M: {width} X\n'
        f' SG_ S : 0|{length}@1{sign} (1,0) [0|0] "" X\n',
        database_format="dbc",
    )
    mc = Codec(db)["M"]
    lo, hi = mc.limits[0]
    mask = (1 << length) - 1

    @settings(max_examples=300, deadline=None)
    @given(
        st.one_of(
            st.floats(lo, hi, allow_nan=False),
            st.integers(int(lo), int(hi)).map(lambda k: k + 0.5),
            st.integers(int(lo), int(hi)),
        )
    )
    def check(value):
        expected = (round(min(max(value, lo), hi)) & mask).to_bytes(width, "little")
        assert mc.encode([value]) == expected
        assert 2.0**52 <= abs(value) + ROUNDING_BIAS < 2.0**53

    check()
