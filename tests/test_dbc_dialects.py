"""DBCs as cars publish them: unit spellings, orphan entries, counters and checksums of any
width and position, Honda's nibble checksum and 2-bit counter."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest
import yaml

from fpev_can.canbus.codec import Codec
from fpev_can.canbus.rx import RX_COUNTER, RX_CRC, RX_OK, RxCheck
from fpev_can.errors import DbcError
from fpev_can.nodes.setup import load_protocol
from fpev_can.vehicles.integrity import CHECKERS, FrameGuard, honda_checksum
from fpev_can.vehicles.profile import UNIT_SPELLINGS, UNITS, canonical_unit

REPO = Path(__file__).resolve().parents[1]
RAV4_2018 = REPO / "configs" / "vehicles" / "rav4_2018.yaml"

# ------------------------------------------------------------------------------- units


@pytest.mark.parametrize(
    ("spelling", "canonical"),
    [
        ("kph", "km/h"),
        ("KPH", "km/h"),
        ("kmh", "km/h"),
        ("km/hr", "km/h"),
        ("Km/H", "km/h"),
        ("mph", "mph"),
        ("MPH", "mph"),
        ("m/s", "m/s"),
        ("m/sec", "m/s"),
        ("rad/s", "rad/s"),
        ("rad/sec", "rad/s"),
        ("rpm", "rpm"),
        ("RPM", "rpm"),
        ("1/min", "rpm"),
        ("m/s2", "m/s^2"),
        ("m/s^2", "m/s^2"),
        ("m/s²", "m/s^2"),
        ("m/sec^2", "m/s^2"),
        ("g", "g"),
        ("G", "g"),
        ("deg/s", "deg/s"),
        ("deg/sec", "deg/s"),
        ("°/s", "deg/s"),
        ("Nm", "Nm"),
        ("N.m", "Nm"),
        ("N·m", "Nm"),
        ("N m", "Nm"),
        ("", ""),
    ],
)
def test_unit_spellings_normalise_through_one_table(spelling, canonical):
    assert canonical_unit(spelling) == canonical


def test_every_canonical_unit_is_a_unit_of_some_quantity():
    known = {u for units in UNITS.values() for u in units}
    assert set(UNIT_SPELLINGS) <= known | {"count"}
    assert canonical_unit("furlong/fortnight") == "furlong/fortnight"  # unknown: as it is


def _rav4_2018_with(tmp_path: Path, edit) -> Path:
    data = yaml.safe_load(RAV4_2018.read_text())
    data["dbc"] = str(RAV4_2018.parent / data["dbc"])
    edit(data)
    path = tmp_path / "car.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.mark.parametrize("spelling", ["kph", "KPH", "kmh", "km/hr"])
def test_profile_unit_spelled_otherwise_than_the_dbc_binds(sawyer_cfg, tmp_path, spelling):
    """The DBC says km/h, the profile another spelling of it: the same unit, it binds with
    the same factor (today: "the profile says 'kph', the DBC gives ... 'km/h'")."""

    def edit(d):
        for w in d["inputs"]["wheels"].values():
            w["speed"]["unit"] = spelling

    plain = load_protocol(sawyer_cfg, vehicle=RAV4_2018)
    spelled = load_protocol(sawyer_cfg, vehicle=_rav4_2018_with(tmp_path, edit))
    assert [w.speed.factor for w in spelled.wheels] == [w.speed.factor for w in plain.wheels]
    assert {w.speed.unit for w in spelled.wheels} == {"km/h"}


def test_a_different_unit_is_still_refused(sawyer_cfg, tmp_path):
    def edit(d):
        d["inputs"]["wheels"]["FL"]["speed"]["unit"] = "mph"

    with pytest.raises(DbcError, match=r"inputs\.wheels\.FL\.speed: the profile says 'mph'"):
        load_protocol(sawyer_cfg, vehicle=_rav4_2018_with(tmp_path, edit))


# ----------------------------------------------------------------------- orphan entries

ORPHANS = """VERSION ""
BU_: ABS
BO_ 170 WHEEL_SPEEDS: 4 ABS
 SG_ WHEEL_SPEED_FL : 7|16@0+ (0.01,0) [0|250] "kph" ABS
 SG_ WHEEL_SPEED_FR : 23|16@0+ (0.01,0) [0|250] "KPH" ABS

CM_ SG_ 170 WHEEL_SPEED_RL "a signal that is not there";
CM_ SG_ 170 WHEEL_SPEED_FL "front left,
over two lines; with a semicolon in quotes";
VAL_ 170 WHEEL_SPEED_FL 0 "stopped" ;
VAL_ 295 GEAR 0 "P" 1 "R" 2 "N" 3 "D" ;
"""


def test_dbc_with_orphan_value_table_loads_with_a_warning_naming_the_lines(tmp_path, caplog):
    path = tmp_path / "car.dbc"
    path.write_text(ORPHANS)
    before = path.read_bytes()
    with caplog.at_level(logging.WARNING, "fpev_can.dbc"):
        codec = Codec.from_dbc(path)
    assert path.read_bytes() == before  # never edits the user's file
    assert [(e.line, e.reason) for e in codec.dropped] == [
        (7, "message 170 has no signal WHEEL_SPEED_RL"),
        (11, "no message with ID 295"),
    ]
    assert "line 11: VAL_ 295 GEAR" in caplog.text and "line 7: CM_ SG_ 170" in caplog.text
    mc = codec["WHEEL_SPEEDS"]
    assert mc.message.get_signal_by_name("WHEEL_SPEED_FL").comment.startswith("front left")
    assert mc.message.get_signal_by_name("WHEEL_SPEED_FL").choices == {0: "stopped"}


def test_dbc_broken_otherwise_is_still_refused(tmp_path):
    path = tmp_path / "car.dbc"
    path.write_text(ORPHANS.replace("WHEEL_SPEED_FR : 23|16@0+", "WHEEL_SPEED_FR : 23|x@0+"))
    with pytest.raises(DbcError, match="cannot load DBC"):
        Codec.from_dbc(path)


# ------------------------------------------------- Honda: nibble checksum, 2-bit counter

#: LKAS_HUD as opendbc defines it (commaai/opendbc,
#: ``opendbc/dbc/generator/honda/_lkas_hud_8byte.dbc``, MIT licence): CHECKSUM 59|4 (the
#: last byte's low nibble) and COUNTER 61|2 beside it.
HONDA_DBC = """VERSION ""
BU_: ADAS XXX
BO_ 829 LKAS_HUD: 8 ADAS
 SG_ SET_ME_X41 : 6|7@0+ (1,0) [0|127] "" XXX
 SG_ STEERING_REQUIRED : 8|1@0+ (1,0) [0|1] "" XXX
 SG_ SOLID_LANES : 10|1@0+ (1,0) [0|1] "" XXX
 SG_ BEEP : 17|2@0+ (1,0) [0|1] "" XXX
 SG_ CHECKSUM : 59|4@0+ (1,0) [0|15] "" XXX
 SG_ COUNTER : 61|2@0+ (1,0) [0|3] "" XXX
BO_ 2147484477 LKAS_HUD_EXT: 8 ADAS
 SG_ SET_ME_X41 : 6|7@0+ (1,0) [0|127] "" XXX
 SG_ CHECKSUM : 59|4@0+ (1,0) [0|15] "" XXX
 SG_ COUNTER : 61|2@0+ (1,0) [0|3] "" XXX
"""


def opendbc_honda_checksum(address: int, d: bytes) -> int:
    """opendbc's ``honda_checksum`` (``opendbc/can/common.cc``), line by line: the reference
    the project's checker is held to."""
    s = 0
    extended = address > 0x7FF
    while address:
        s += address & 0xF
        address >>= 4
    for i, byte in enumerate(d):
        x = byte >> 4 if i == len(d) - 1 else byte  # remove checksum
        s += (x & 0xF) + (x >> 4)
    s = 8 - s
    if extended:
        s += 3
    return s & 0xF


@pytest.fixture(scope="module")
def honda(tmp_path_factory):
    path = tmp_path_factory.mktemp("honda") / "honda.dbc"
    path.write_text(HONDA_DBC)
    return Codec.from_dbc(path)


def _lkas_hud(mc, guard, counter: int) -> bytes:
    values = [0] * len(mc.signal_names)
    for name, v in {"SET_ME_X41": 0x41, "STEERING_REQUIRED": 1, "SOLID_LANES": 1}.items():
        values[mc.signal_index(name)] = v
    return guard.encode(values, counter)


def test_honda_checksum_matches_opendbcs_known_values(honda):
    """opendbc's own test (``opendbc/can/tests/test_checksums.py``): LKAS_HUD with
    SET_ME_X41 0x41, STEERING_REQUIRED 1, SOLID_LANES 1 carries checksums 11, 10, 9, 8 for
    counters 0 to 3."""
    mc = honda["LKAS_HUD"]
    guard = FrameGuard(mc, "honda", "CHECKSUM", "COUNTER")
    frames = [_lkas_hud(mc, guard, k) for k in range(4)]
    assert [mc.decode_dict(f)["CHECKSUM"] for f in frames] == [11, 10, 9, 8]
    assert [mc.decode_dict(f)["COUNTER"] for f in frames] == [0, 1, 2, 3]
    assert CHECKERS["honda"] is honda_checksum


@pytest.mark.parametrize("name", ["LKAS_HUD", "LKAS_HUD_EXT"])
def test_honda_frames_built_from_opendbcs_definition_pass_and_corrupted_fail(honda, name):
    mc = honda[name]
    guard = FrameGuard(mc, "honda", "CHECKSUM", "COUNTER")
    for payload in (0x00, 0x41, 0x7F, 0x13):
        for counter in range(4):
            values = [0] * len(mc.signal_names)
            values[mc.signal_index("SET_ME_X41")] = payload
            values[mc.signal_index("COUNTER")] = counter
            body = mc.encode(values)  # checksum nibble 0
            frame = body[:-1] + bytes((body[-1] | opendbc_honda_checksum(mc.frame_id, body),))
            assert guard.decode(frame) is not None, frame.hex()
            assert guard.encode(list(mc.decode(frame)), counter) == frame
            for bit in range(60):  # any flipped bit outside the checksum nibble fails it
                bad = bytearray(frame)
                bad[bit // 8] ^= 1 << (bit % 8)
                if bit // 8 == 7 and bit % 8 < 4:
                    continue
                assert guard.decode(bytes(bad)) is None, (frame.hex(), bit)


def test_two_bit_counter_counts_modulo_four(honda):
    mc = honda["LKAS_HUD"]
    guard = FrameGuard(mc, "honda", "CHECKSUM", "COUNTER")
    assert guard.counter_mask == 3
    rx = RxCheck(mc, guard=guard, max_delta=5)
    verdicts = []
    for counter in (0, 1, 2, 3, 4, 5, 5, 7, 8):  # the sender counts freely: 4 is 0, 5 is 1
        verdict, values = rx.verify(_lkas_hud(mc, guard, counter))
        verdicts.append(verdict)
        if values is not None:
            rx.accept(values)
    assert verdicts == [RX_OK] * 6 + [RX_COUNTER, RX_OK, RX_OK]
    assert rx.stats.counter_repeated == 1 and rx.stats.counter_jumps == 1
    assert rx.stats.frames_lost == 1  # 5 -> 7 lost 6
    bad = bytearray(_lkas_hud(mc, guard, 9))
    bad[0] ^= 1
    assert rx.verify(bytes(bad))[0] == RX_CRC


def test_counter_of_eight_bits_and_checksum_in_the_first_byte(tmp_path):
    """Any width, any position: an 8-bit counter in byte 3 and a Toyota-style byte sum in
    byte 0 (not the last byte) of a little-endian message."""
    path = tmp_path / "car.dbc"
    path.write_text(
        'VERSION ""\nBU_: A\nBO_ 300 M: 4 A\n'
        ' SG_ CHECKSUM : 0|8@1+ (1,0) [0|255] "" A\n'
        ' SG_ VALUE : 8|16@1+ (0.5,0) [0|30000] "" A\n'
        ' SG_ COUNTER : 24|8@1+ (1,0) [0|255] "" A\n'
    )
    mc = Codec.from_dbc(path)["M"]
    guard = FrameGuard(mc, "toyota", "CHECKSUM", "COUNTER")
    assert guard.counter_mask == 255
    rx = RxCheck(mc, guard=guard)
    for counter in range(250, 262):  # through the wrap at 256
        values = [0, 0, 1234.5]
        frame = guard.encode(values, counter)
        assert frame[3] == counter % 256
        assert frame[0] == (4 + (300 >> 8) + (300 & 0xFF) + sum(frame[1:])) & 0xFF
        verdict, got = rx.verify(frame)
        assert verdict == RX_OK, counter
        rx.accept(got)
    assert rx.stats.counter_jumps == 0 and rx.stats.counter_wrong == 0


def test_checksum_signal_of_the_wrong_width_is_refused_naming_it(honda):
    with pytest.raises(DbcError, match=r"LKAS_HUD\.CHECKSUM cannot hold the toyota checksum"):
        FrameGuard(honda["LKAS_HUD"], "toyota", "CHECKSUM", "COUNTER")
