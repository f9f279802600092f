"""The table-driven codec (``canbus/frame_table.py``) against cantools, by property.

Random single-signal messages (any start bit, width 1 to 64, either byte order, signed or
not, integer or float scale and offset, classic and CAN FD lengths): decode of random
payloads and encode of random values (saturated to the limits first, as ours does) equal
cantools. And every message of the real DBCs (the packaged Toyota ones, ``ws_car.dbc``):
encoding what cantools decoded from a random payload (saturated to the DBC range) gives
cantools' own encoding.
"""

from __future__ import annotations

import math
import random
from pathlib import Path

import cantools
import pytest
from cantools.database.conversion import BaseConversion
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from fpev_can.canbus import Codec

ROOT = Path(__file__).resolve().parents[1]
REAL_DBCS = {
    "toyota_2017": (ROOT / "fpev_can" / "data" / "vehicles" / "toyota_2017.dbc", False),
    "toyota_rav4_2019": (ROOT / "fpev_can" / "data" / "vehicles" / "toyota_rav4_2019.dbc", False),
    "ws_car": (ROOT / "tests" / "data" / "ws_car.dbc", True),
    "fpev4_renamed": (ROOT / "tests" / "data" / "fpev4_renamed.dbc", True),
}
SCALES = [1, 3, -2, 0.25, 0.1, 0.001, -0.5, 1.5]
OFFSETS = [0, -40, 7, 0.5, -12.75, 0.1]
LENGTHS = [1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64]


@st.composite
def messages(draw):
    """A cantools message of one signal placed anywhere in its payload."""
    length = draw(st.sampled_from(LENGTHS))
    bits = draw(st.integers(1, min(64, 8 * length)))
    big_endian = draw(st.booleans())
    lsb = draw(st.integers(0, 8 * length - bits))  # in the payload as an integer
    if big_endian:  # cantools' start: the MSB's sawtooth position
        msb = lsb + bits - 1
        start = (length - 1 - msb // 8) * 8 + msb % 8
    else:
        start = lsb
    signed = draw(st.booleans())
    scale = draw(st.sampled_from(SCALES))
    offset = draw(st.sampled_from(OFFSETS))
    signal = cantools.database.can.Signal(
        "S",
        start,
        bits,
        "big_endian" if big_endian else "little_endian",
        signed,
        conversion=BaseConversion.factory(scale=scale, offset=offset),
    )
    return cantools.database.can.Message(1, "M", length, [signal], is_fd=length > 8)


def clamp(value, lo, hi):
    return lo if value < lo else hi if value > hi else value


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(messages(), st.data())
def test_random_layouts_decode_and_encode_like_cantools(message, data):
    mc = Codec(cantools.database.Database([message]))["M"]
    signal = message.signals[0]
    payload = data.draw(st.binary(min_size=message.length, max_size=message.length))
    theirs = message.decode(payload, decode_choices=False, scaling=True)["S"]
    (ours,) = mc.decode(payload)
    assert type(ours) is type(theirs) and ours == theirs

    lo, hi = mc.limits[0]
    span = hi - lo
    value = data.draw(
        st.one_of(
            st.floats(lo - span / 4, hi + span / 4, allow_nan=False, allow_infinity=False),
            st.integers(math.floor(lo) - 3, math.ceil(hi) + 3),
            st.just(theirs),
            st.sampled_from([lo, hi]),
        )
    )
    inside = clamp(value, lo, hi)
    try:
        expected = message.encode({"S": inside}, scaling=True, strict=False)
    except (OverflowError, ValueError, cantools.database.EncodeError):
        assume(False)  # cantools cannot encode it either (a raw value past the field)
    assert mc.encode([value]) == expected, (signal, value, inside)


def cantools_encoder(message):
    """``message.encode``, or None for a message whose signals overlap (cantools cannot
    pack those: RAV4's PCS_HUD)."""
    try:
        message.encode(message.decode(bytes(message.length), decode_choices=False), strict=False)
    except (cantools.database.DecodeError, cantools.database.EncodeError):
        return None
    return lambda values: message.encode(values, scaling=True, strict=False)


@pytest.mark.parametrize("dbc", REAL_DBCS)
def test_real_dbcs_encode_what_they_decode_like_cantools(dbc):
    path, strict = REAL_DBCS[dbc]
    codec = Codec.from_dbc(path, strict=strict)  # the 2019 DBC: without its orphan VAL_
    db = codec.db
    # multiplexed messages are not supported (the 2019 DBC's TRACK_B_1): listed as skipped
    assert all(db.get_message_by_name(n).is_multiplexed() for n in codec.skipped)
    rng = random.Random(21)
    checked = 0
    for message in db.messages:
        encode = cantools_encoder(message)
        if encode is None or message.name in codec.skipped:
            continue
        mc = codec.by_id[message.frame_id]
        for _ in range(50):
            payload = bytes(rng.getrandbits(8) for _ in range(message.length))
            values = message.decode(payload, decode_choices=False, scaling=True)
            ours = mc.encode([values[n] for n in mc.signal_names])
            # ours saturates to the DBC range (KINEMATICS: [0|65535] for values below 0)
            inside = {
                n: clamp(values[n], *limits)
                for n, limits in zip(mc.signal_names, mc.limits, strict=True)
            }
            assert ours == encode(inside), (dbc, message.name, payload.hex())
            back = message.decode(ours, decode_choices=False, scaling=True)
            assert mc.decode(ours) == tuple(back[n] for n in mc.signal_names)
            checked += 1
    assert checked >= 50 * (len(db.messages) - len(codec.skipped) - 1)
