"""The table-driven codec against the references on whole DBCs: cantools' decode on every
message of the packaged FPEV4 DBC, the renamed FPEV4 DBC and the packaged RAV4 (Toyota)
DBC; the E2E functions against :func:`fpev_can.canbus.e2e.e2e_crc` wherever the CRC byte
sits (first, last, in the middle; little or big endian; extended ID)."""

import random
from pathlib import Path

import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fpev_can.canbus import DEFAULT_DBC, Codec
from fpev_can.canbus.e2e import e2e_crc

ROOT = Path(__file__).resolve().parents[1]
RAV4_DBC = ROOT / "fpev_can" / "data" / "vehicles" / "toyota_2017.dbc"
RENAMED_DBC = ROOT / "tests" / "data" / "fpev4_renamed.dbc"
DBCS = {"fpev4": (DEFAULT_DBC, True), "renamed": (RENAMED_DBC, True), "rav4": (RAV4_DBC, False)}


def load(name):
    path, strict = DBCS[name]
    return cantools.database.load_file(str(path), strict=strict)


def edge_and_random_frames(length, count=200, seed=0):
    rng = random.Random(seed)
    yield bytes(length)
    yield b"\xff" * length
    yield bytes(range(length))
    yield bytes(0x80 >> (i % 8) for i in range(length))  # sign bits of big-endian fields
    for _ in range(count):
        yield bytes(rng.getrandbits(8) for _ in range(length))


def cantools_decoder(message):
    """``message.decode``; for a message whose signals overlap (which cantools cannot
    unpack: RAV4's PCS_HUD), the decode of one single-signal message per signal."""
    try:
        message.decode(bytes(message.length), decode_choices=False)
    except cantools.database.DecodeError:
        singles = [
            cantools.database.can.Message(message.frame_id, message.name, message.length, [s])
            for s in message.signals
        ]
        return lambda data: {
            k: v for m in singles for k, v in m.decode(data, decode_choices=False).items()
        }
    return lambda data: message.decode(data, decode_choices=False, scaling=True)


@pytest.mark.parametrize("dbc", DBCS)
def test_decode_equals_cantools_on_every_message(dbc):
    db = load(dbc)
    codec = Codec(db)
    assert not codec.skipped, codec.skipped
    for message in db.messages:
        mc = codec.by_id[message.frame_id]
        decode = cantools_decoder(message)
        for data in edge_and_random_frames(message.length, seed=message.frame_id):
            theirs = decode(data)
            ours = mc.decode(data)
            for signal, value in zip(message.signals, ours, strict=True):
                want = theirs[signal.name]
                assert type(value) is type(want) and value == want, (message.name, signal.name)


def test_rav4_dbc_covers_signed_big_endian_scaled_and_choice_signals():
    """The RAV4 DBC really exercises what the previous test claims to check."""
    signals = [s for m in load("rav4").messages for s in m.signals]
    big = [s for s in signals if s.byte_order == "big_endian"]
    assert any(s.is_signed for s in big)
    assert any(s.conversion.scale != 1 or s.conversion.offset for s in big)
    assert any(s.choices for s in signals)
    assert any(s.length > 16 for s in big)


# CRC byte first, last and in the middle; a message of one or two payload bytes; a
# big-endian message; an extended ID.
E2E_DBC = """VERSION ""
BU_: A B
BO_ 5 ONE_BYTE: 2 A
 SG_ CRC : 0|8@1+ (1,0) [0|255] "" B
 SG_ COUNTER : 8|4@1+ (1,0) [0|15] "" B
 SG_ X : 12|4@1+ (1,0) [0|15] "" B
BO_ 6 ONE_WORD: 3 A
 SG_ CRC : 0|8@1+ (1,0) [0|255] "" B
 SG_ COUNTER : 8|4@1+ (1,0) [0|15] "" B
 SG_ X : 12|12@1- (0.5,0) [-1024|1023.5] "" B
BO_ 7 CRC_LAST: 6 A
 SG_ COUNTER : 0|4@1+ (1,0) [0|15] "" B
 SG_ X : 4|20@1+ (1,0) [0|1048575] "" B
 SG_ Y : 24|16@1- (0.01,5) [-322.68|332.67] "" B
 SG_ CRC : 40|8@1+ (1,0) [0|255] "" B
BO_ 8 CRC_MIDDLE: 7 A
 SG_ COUNTER : 0|4@1+ (1,0) [0|15] "" B
 SG_ X : 4|12@1+ (1,0) [0|4095] "" B
 SG_ Y : 16|8@1- (1,0) [-128|127] "" B
 SG_ CRC : 24|8@1+ (1,0) [0|255] "" B
 SG_ Z : 32|24@1+ (1,0) [0|16777215] "" B
BO_ 9 BIG: 5 A
 SG_ CRC : 7|8@0+ (1,0) [0|255] "" B
 SG_ COUNTER : 15|4@0+ (1,0) [0|15] "" B
 SG_ X : 11|20@0- (0.25,-3) [-131075|131068.75] "" B
 SG_ Y : 39|8@0+ (1,0) [0|255] "" B
BO_ 2566914560 EXT: 4 A
 SG_ CRC : 0|8@1+ (1,0) [0|255] "" B
 SG_ COUNTER : 8|4@1+ (1,0) [0|15] "" B
 SG_ X : 12|20@1+ (1,0) [0|1048575] "" B
"""


def e2e_messages():
    db = cantools.database.load_string(E2E_DBC, "dbc", strict=True)
    packaged = load("fpev4")
    return [*db.messages, *(m for m in packaged.messages if len(m.signals) > 2)]


def crc_byte(message):
    """The payload byte of the CRC signal (a whole byte, in either byte order)."""
    return message.get_signal_by_name("CRC").start // 8


@pytest.mark.parametrize("message", e2e_messages(), ids=lambda m: m.name)
def test_e2e_functions_equal_the_reference_crc(message):
    mc = Codec(cantools.database.Database([message]))[message.name]
    assert mc.has_e2e
    k = crc_byte(message)

    @settings(max_examples=300, deadline=None)
    @given(st.binary(min_size=mc.length, max_size=mc.length), st.booleans())
    def check(data, fix_crc):
        crc = e2e_crc(mc.frame_id, data[:k] + data[k + 1 :])
        if fix_crc:  # half of the frames valid, whatever the random CRC byte was
            data = data[:k] + bytes([crc]) + data[k + 1 :]
        valid = data[k] == crc
        assert mc.check_e2e(data) is valid
        assert mc.decode_e2e(data) == (mc.decode(data) if valid else None)

    check()


@pytest.mark.parametrize("message", e2e_messages(), ids=lambda m: m.name)
def test_encode_e2e_writes_the_reference_crc_and_counter(message):
    mc = Codec(cantools.database.Database([message]))[message.name]
    k = crc_byte(message)
    i_ctr = mc.signal_index("COUNTER")
    rng = random.Random(mc.frame_id)
    for counter in range(20):
        values = [rng.uniform(*mc.limits[mc.signal_index(n)]) for n in mc.payload_names]
        data = mc.encode_e2e(values, counter)
        assert data[k] == e2e_crc(mc.frame_id, data[:k] + data[k + 1 :])
        assert mc.check_e2e(data) and mc.decode(data)[i_ctr] == counter % 16
        plain = list(mc.decode(data))
        plain[mc.signal_index("CRC")] = 0
        assert mc.encode(plain)[:k] + mc.encode(plain)[k + 1 :] == data[:k] + data[k + 1 :]
