"""CRC-8 SAE J1850, E2E CRC over data ID + payload, rolling counter helpers."""

import pytest
from hypothesis import given
from hypothesis import strategies as st

from fpev_can.canbus import Codec
from fpev_can.canbus.e2e import (
    CRC8_TABLE,
    counter_delta,
    crc8_j1850,
    crc_preset,
    data_id,
    e2e_crc,
    next_counter,
)


def crc8_bitwise(data: bytes) -> int:
    """Reference: bit-by-bit CRC-8 SAE J1850 straight from its definition."""
    reg = 0xFF
    for byte in data:
        reg ^= byte
        for _ in range(8):
            reg = ((reg << 1) ^ 0x1D) & 0xFF if reg & 0x80 else (reg << 1) & 0xFF
    return reg ^ 0xFF


def test_check_value():
    assert crc8_j1850(b"123456789") == 0x4B


@pytest.mark.parametrize(
    ("data", "crc"),
    [  # AUTOSAR CRC library spec, SAE J1850 examples
        ("00000000", 0x59),
        ("F20183", 0x37),
        ("0FAA0055", 0x79),
        ("00FF5511", 0xB8),
        ("332255AABBCCDDEEFF", 0xCB),
        ("926B55", 0x8C),
        ("FFFFFFFF", 0x74),
    ],
)
def test_autosar_vectors(data, crc):
    assert crc8_j1850(bytes.fromhex(data)) == crc


@given(st.binary(max_size=70))
def test_table_matches_bitwise_definition(data):
    assert crc8_j1850(data) == crc8_bitwise(data)


@given(st.binary(max_size=20), st.binary(max_size=20))
def test_crc_can_be_continued(a, b):
    assert crc8_j1850(b, crc8_j1850(a) ^ 0xFF) == crc8_j1850(a + b)


def test_table_is_precomputed():
    assert len(CRC8_TABLE) == 256 and CRC8_TABLE[1] == 0x1D


def test_data_id_is_little_endian_frame_id():
    assert data_id(0x123) == b"\x23\x01"
    assert data_id(0x010) == b"\x10\x00"


@given(st.integers(0, 0x7FF), st.binary(max_size=7))
def test_e2e_crc_covers_data_id_then_payload(frame_id, payload):
    assert e2e_crc(frame_id, payload) == crc8_j1850(data_id(frame_id) + payload)
    assert crc8_j1850(payload, crc_preset(frame_id)) == e2e_crc(frame_id, payload)


def test_same_payload_under_another_id_fails():
    codec = Codec.from_dbc()
    fl, fr = codec["WHEEL_FL_ENC"], codec["WHEEL_FR_ENC"]
    data = fl.encode_e2e([123456, 789], counter=3)
    assert fl.check_e2e(data)
    assert not fr.check_e2e(data)  # same layout, other frame ID


@pytest.mark.parametrize("name", [m.name for m in Codec.from_dbc()])
def test_every_frame_detects_any_single_bit_error(name):
    mc = Codec.from_dbc()[name]
    data = mc.encode_e2e([mc.limits[mc.signal_index(n)][1] for n in mc.payload_names], counter=9)
    assert mc.check_e2e(data) and mc.decode_e2e(data) == mc.decode(data)
    assert mc.decode(data)[mc.signal_index("COUNTER")] == 9
    for bit in range(8 * len(data)):
        bad = bytearray(data)
        bad[bit // 8] ^= 1 << (bit % 8)
        assert not mc.check_e2e(bytes(bad)), bit
        assert mc.decode_e2e(bytes(bad)) is None


def test_crc_is_byte_0_and_counter_low_nibble_of_byte_1():
    mc = Codec.from_dbc()["TORQUE_CMD"]
    data = mc.encode_e2e([10.0, 20.0, 30.0, 40.0, 2], counter=0xB)
    assert data[1] & 0x0F == 0xB
    assert data[0] == e2e_crc(mc.frame_id, data[1:])


def test_next_counter_wraps():
    assert [next_counter(c) for c in (0, 1, 14, 15)] == [1, 2, 15, 0]


@pytest.mark.parametrize(
    ("prev", "cur", "delta"),
    [(5, 5, 0), (5, 6, 1), (15, 0, 1), (14, 1, 3), (0, 15, 15), (3, 2, 15)],
)
def test_counter_delta(prev, cur, delta):
    assert counter_delta(prev, cur) == delta


@given(st.integers(0, 15), st.integers(0, 15))
def test_counter_delta_inverts_steps(start, steps):
    cur = start
    for _ in range(steps):
        cur = next_counter(cur)
    assert counter_delta(start, cur) == steps
