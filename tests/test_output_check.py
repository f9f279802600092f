"""The output check on the bytes of every torque frame, and the start-up proof of the
encoding: swapped limits, overlaps, grids without 0 or above the limit, placement."""

from __future__ import annotations

import logging
import random
from pathlib import Path

import cantools
import pytest
import yaml

from fpev_can.canbus import DEFAULT_DBC
from fpev_can.canbus.tx_check import (
    SignalBits,
    TorqueMessageCheck,
    TorqueOutputCheck,
    bit_positions,
    torque_window,
)
from fpev_can.core import MODE_SAFE_STOP
from fpev_can.errors import DbcError
from fpev_can.nodes.setup import Setup, load_protocol
from fpev_can.nodes.station import ControllerStation
from fpev_can.nodes.vehicle import VehicleStation
from fpev_can.vehicles.profile import DEFAULT_PROFILE
from vehicle_side import torque_command

REPO = Path(__file__).resolve().parents[1]
TQ_FL = "SG_ TQ_FL : 12|12@1- (0.25,0) [-512|511.75]"


def _signals(path: Path, strict: bool = True):
    db = cantools.database.load_file(str(path), strict=strict)
    for m in db.messages:
        for s in m.signals:
            if not s.conversion.is_float:
                yield m, s


@pytest.mark.parametrize(
    ("path", "strict"),
    [
        (DEFAULT_DBC, True),
        (REPO / "tests/data/fpev4_renamed.dbc", True),
        (REPO / "fpev_can/data/vehicles/toyota_2017.dbc", False),
    ],
)
def test_the_readers_agree_with_cantools_on_real_dbcs(path, strict):
    """Every integer signal of the project's and opendbc's DBCs, both byte orders, on
    random payloads: the output check's own reader gives cantools' value."""
    rng = random.Random(7)
    for m, s in _signals(path, strict):
        reader = SignalBits.of(s)
        for _ in range(20):
            data = bytes(rng.randrange(256) for _ in range(m.length))
            try:
                want = m.decode(data, decode_choices=False)[s.name]
            except cantools.database.DecodeError:
                break  # a signal past the message's end (strict=False): cantools refuses
            assert reader.value(data) == pytest.approx(want, rel=1e-12, abs=1e-12), s.name


def test_bit_positions_follow_the_dbc_numbering():
    assert bit_positions(12, 4, big_endian=False) == [12, 13, 14, 15]
    # Motorola: MSB at bit 1 of byte 0, on at bit 7 of byte 1
    assert bit_positions(1, 4, big_endian=True) == [14, 15, 0, 1]


def test_torque_window_is_the_traction_cap():
    assert torque_window(300.0, 500.0) == (-500.0, 300.0)
    assert torque_window(900.0, 500.0) == (-500.0, 500.0)
    assert torque_window(float("nan"), 500.0) == (-500.0, 0.0)
    assert torque_window(float("inf"), 500.0) == (-500.0, 0.0)


def test_torque_window_while_the_driver_brakes():
    # between the braking request and 0; drive torque only up to the re-spin cap
    assert torque_window(-50.0, 500.0) == (-50.0, 0.0)
    assert torque_window(-900.0, 500.0) == (-500.0, 0.0)
    assert torque_window(-50.0, 500.0, respin_max=20.0) == (-50.0, 20.0)
    assert torque_window(-50.0, 500.0, respin_max=900.0) == (-50.0, 500.0)
    assert torque_window(float("-inf"), 500.0) == (-500.0, 0.0)


@pytest.fixture(scope="module")
def fpev4(sawyer_cfg):
    return load_protocol(sawyer_cfg)


def _frame(p, torques, mode=2):
    return p.torque_frames(torques, mode, 3)


def test_the_check_passes_a_legal_frame_and_names_what_is_wrong(fpev4):
    p, check = fpev4, fpev4.output_check
    fid = p.torque_message.frame_id
    assert check.check(_frame(p, [300.0, 300.0, 0.0, -100.0]), 300.0, False) is None
    assert check.check(_frame(p, [300.1, 0.0, 0.0, 0.0]), 300.0, False) is None  # rounding
    above = check.check(_frame(p, [300.25, 0.0, 0.0, 0.0]), 300.0, False)
    assert above == (
        f"frame 0x{fid:03X}: wheel 0 reads 300.25 Nm, outside -500..300 Nm for the "
        "driver's request 300"
    )
    lost = check.check(_frame(p, [0.0, 5.0, 0.0, 0.0]), 0.0, False)  # driver lost: 0
    assert lost is not None and "wheel 1 reads 5 Nm" in lost
    stop = check.check(_frame(p, [0.0, 0.0, 1.0, 0.0]), 300.0, True)
    assert stop == f"frame 0x{fid:03X}: wheel 2 reads 1 Nm in safe stop"
    by_mode = check.check(_frame(p, [0.0, 0.0, 0.0, 1.0], MODE_SAFE_STOP), 300.0, False)
    assert by_mode is not None and "wheel 3 reads 1 Nm in safe stop" in by_mode
    assert "bytes, not 8" in str(check.check([(fid, bytes(7))], 300.0, False))
    assert check.check([(0x7FF, bytes(8))], 0.0, True) is None  # not a torque frame


def test_the_check_bounds_the_magnitude_whatever_the_request(fpev4):
    tq = fpev4.wheels[0].torque
    reader = SignalBits.of(tq.mc.message.get_signal_by_name(tq.signal))
    check = TorqueOutputCheck([TorqueMessageCheck(tq.mc.frame_id, 8, [(0, reader)], [])], 100.0)
    why = check.check(_frame(fpev4, [200.0, 0.0, 0.0, 0.0]), 1e9, False)
    assert why is not None and "200 Nm, beyond torque_max 100" in why


def _run(cfg, p, station, cycles):
    vs = VehicleStation(Setup(p))
    sent = []
    for _ in range(cycles):
        for cid, data in vs.sensor_frames():
            for frame in station.on_frame(cid, data):
                sent.append(frame)
                vs.on_frame(*frame)
        vs.advance()
    return sent


def test_a_refused_frame_is_not_sent_and_the_station_stays_in_safe_stop(sawyer_cfg, caplog):
    """A check stricter than the limiter (torque_max 100 against the limiter's 500)
    stands for an encoder gone wrong: the first 300 Nm frame fails, is not sent, a checked
    zero goes instead, the station stays in safe stop and says why once."""
    p = load_protocol(sawyer_cfg)
    strict = p.output_check
    p.output_check = TorqueOutputCheck(list(strict.messages.values()), 100.0)
    st = ControllerStation(Setup(p))
    with caplog.at_level(logging.ERROR, logger="fpev_can.station"):
        sent = _run(sawyer_cfg, p, st, 200)
    torque = [data for fid, data in sent if fid == p.torque_message.frame_id]
    decoded = [torque_command(p, d) for d in torque]
    assert all(max(abs(t) for t in d[0]) <= 100.0 for d in decoded if d is not None)
    first = next(k for k, d in enumerate(decoded) if d is not None and d[1] == MODE_SAFE_STOP)
    assert first > 0 and all(d is not None and d[0] == [0.0] * 4 for d in decoded[first:])
    assert all(d is not None and d[1] == MODE_SAFE_STOP for d in decoded[first:])
    assert st.stats.frames_refused == 1 and st.output_refused is not None
    assert "beyond torque_max 100" in st.output_refused
    lines = [r.getMessage() for r in caplog.records if "output check" in r.getMessage()]
    assert len(lines) == 1 and "safe stop until restart" in lines[0]


def test_the_packaged_run_never_trips_its_own_check(sawyer_cfg):
    p = load_protocol(sawyer_cfg)
    st = ControllerStation(Setup(p))
    sent = _run(sawyer_cfg, p, st, 300)
    assert st.stats.frames_refused == 0 and st.output_refused is None
    assert (
        max(torque_command(p, d)[0][0] for fid, d in sent if fid == p.torque_message.frame_id) > 250
    )


# --------------------------------------------------------------------------- start-up proof


def _profile(tmp_path, dbc_text: str | None = None, strict: bool = True, edit=None) -> Path:
    data = yaml.safe_load(DEFAULT_PROFILE.read_text())
    dbc = tmp_path / "car.dbc"
    dbc.write_text(dbc_text if dbc_text is not None else DEFAULT_DBC.read_text())
    data["dbc"], data["dbc_strict"] = str(dbc), strict
    if edit is not None:
        edit(data)
    path = tmp_path / "car.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _dbc(old: str, new: str) -> str:
    text = DEFAULT_DBC.read_text()
    assert old in text
    return text.replace(old, new)


BAD_ENCODINGS = [
    (
        "swapped",
        _dbc(TQ_FL, "SG_ TQ_FL : 12|12@1- (0.25,0) [511.75|-512]"),
        True,
        "outputs.torque.FL: TORQUE_CMD.TQ_FL has minimum 511.75 above maximum -512",
    ),
    (
        "no-zero",
        _dbc(TQ_FL, "SG_ TQ_FL : 12|12@1- (40,20) [-81900|81900]"),
        True,
        "outputs.torque.FL: TORQUE_CMD.TQ_FL: 0 Nm is sent as 20 Nm, not exactly 0",
    ),
    (
        "above",
        _dbc(TQ_FL, "SG_ TQ_FL : 12|12@1- (30,0) [-61440|61410]"),
        True,
        (
            "outputs.torque.FL: TORQUE_CMD.TQ_FL: -500 Nm is sent as -510 Nm, above "
            "controller.torque_max_nm 500"
        ),
    ),
    (
        "overlaps-mode",
        _dbc(
            "SG_ TQ_RR : 48|12@1- (0.25,0) [-512|511.75]",
            "SG_ TQ_RR : 48|14@1- (0.25,0) [-2048|2047.75]",
        ),
        False,
        "outputs.torque.RR: TORQUE_CMD.TQ_RR overlaps outputs.mode[0] (TORQUE_CMD.MODE)",
    ),
    (
        "overlaps-counter",
        _dbc(TQ_FL, "SG_ TQ_FL : 10|14@1- (0.25,0) [-2048|2047.75]"),
        False,
        "outputs.torque.FL: TORQUE_CMD.TQ_FL overlaps the counter (TORQUE_CMD.COUNTER)",
    ),
    (
        "overlaps-crc",
        _dbc(TQ_FL, "SG_ TQ_FL : 4|20@1- (0.25,0) [-512|511.75]"),
        False,
        "outputs.torque.FL: TORQUE_CMD.TQ_FL overlaps the checksum (TORQUE_CMD.CRC)",
    ),
]


@pytest.mark.parametrize(
    ("name", "text", "strict", "message"), BAD_ENCODINGS, ids=[b[0] for b in BAD_ENCODINGS]
)
def test_an_encoding_that_does_not_come_back_is_refused(
    name, text, strict, message, sawyer_cfg, tmp_path
):
    path = _profile(tmp_path, text, strict)
    with pytest.raises(DbcError) as err:
        load_protocol(sawyer_cfg, vehicle=path)
    assert str(err.value).startswith(f"{path}: ") and message in str(err.value)


def _bind(key: str, message: str, signal: str):
    def edit(data):
        outs = data["outputs"]
        if key.startswith("torque."):
            outs["torque"][key.split(".")[1]] = {"message": message, "signal": signal}
        else:
            outs[key] = {"message": message, "signal": signal}

    return edit


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (
            _bind("state", "TORQUE_CMD", "MODE"),
            "outputs.state: TORQUE_CMD.MODE is in the torque message TORQUE_CMD",
        ),
        (
            _bind("torque.FR", "TORQUE_CMD", "TQ_FL"),
            "outputs.torque.FR: TORQUE_CMD.TQ_FL is bound to outputs.torque.FL too",
        ),
        (
            lambda d: d["outputs"].update(mode=[{"message": "CTRL_STATUS", "signal": "STATE"}]),
            "outputs.mode[0]: CTRL_STATUS.STATE is not in a torque message",
        ),
        (
            _bind("deadline_misses", "CTRL_STATUS", "COUNTER"),
            "outputs.deadline_misses: CTRL_STATUS.COUNTER is the counter of CTRL_STATUS",
        ),
    ],
    ids=["status-in-torque-message", "two-wheels-one-signal", "mode-elsewhere", "on-counter"],
)
def test_outputs_in_the_wrong_place_are_refused(edit, message, sawyer_cfg, tmp_path):
    path = _profile(tmp_path, edit=edit)
    with pytest.raises(DbcError, match=message.replace(".", r"\.").replace("[", r"\[")):
        load_protocol(sawyer_cfg, vehicle=path)


#: The DBC with a signal no input binds in two messages the controller receives: the
#: battery's limits and the acceleration sensor's.
SPARE_IN_INPUTS = _dbc(
    "BO_ 72 BMS_LIMITS: 3 BMS",
    'BO_ 72 BMS_LIMITS: 4 BMS\n SG_ SPARE : 24|8@1+ (1,0) [0|255] "" FPEV_CTRL',
)


@pytest.mark.parametrize(
    ("key", "message", "input_key"),
    [
        ("deadline_misses", "BMS_LIMITS", "inputs.regen_limit"),
        ("torque.FL", "BMS_LIMITS", "inputs.regen_limit"),
    ],
    ids=["status-in-the-battery-s-message", "torque-in-the-battery-s-message"],
)
def test_an_output_in_a_message_the_controller_receives_is_refused(
    key, message, input_key, sawyer_cfg, tmp_path
):
    """An output bound to a free signal of an input message would put the controller's
    frames on an ID the car sends (here the battery's): refused at start-up, whatever
    the other checks make of it."""
    signal = "SPARE"
    text = SPARE_IN_INPUTS
    if key.startswith("torque."):  # a signal that can carry the torque range
        text = text.replace(
            'SG_ SPARE : 24|8@1+ (1,0) [0|255] ""', 'SG_ SPARE : 24|8@1- (4,0) [-512|508] "Nm"'
        )
    path = _profile(tmp_path, text, edit=_bind(key, message, signal))
    with pytest.raises(DbcError) as err:
        load_protocol(sawyer_cfg, vehicle=path)
    assert (
        f"outputs.{key}: {message}.{signal} is in {message}, which the controller receives "
        f"({input_key})"
    ) in str(err.value)
    # the same DBC with the outputs where the profile has them loads
    load_protocol(sawyer_cfg, vehicle=_profile(tmp_path, text))


def test_an_output_in_the_car_s_own_message_is_refused_on_opendbc_s_toyota_dbc(
    sawyer_cfg, tmp_path
):
    """On opendbc's Toyota DBC as published (packaged for the RAV4 profile): the speed
    estimate bound to a spare signal of SPEED, the car's own message (0xB4, Toyota
    checksum) that the profile reads as its reference speed, would go out on the car's
    ID. Refused, naming the input; the profile as packaged (observe only) loads."""
    from fpev_can.config import PACKAGE_DATA

    data = yaml.safe_load((PACKAGE_DATA / "vehicles" / "rav4_2018.yaml").read_text())
    data["dbc"] = str(PACKAGE_DATA / "vehicles" / "toyota_2017.dbc")
    load_protocol(sawyer_cfg, vehicle=_write_yaml(tmp_path / "as_packaged.yaml", data))
    data.setdefault("outputs", {})["speed_estimate"] = {
        "message": "SPEED",
        "signal": "ENCODER",
        "unit": "km/h",
    }
    with pytest.raises(DbcError) as err:
        load_protocol(sawyer_cfg, vehicle=_write_yaml(tmp_path / "car.yaml", data))
    assert (
        "outputs.speed_estimate: SPEED.ENCODER is in SPEED, which the controller receives "
        "(inputs.reference_speed)"
    ) in str(err.value)


def _write_yaml(path: Path, data: dict) -> Path:
    path.write_text(yaml.safe_dump(data))
    return path


def test_a_value_rounded_by_exactly_half_a_step_passes_despite_float_rounding():
    """Found by the layout property test: 5 Nm, sent on a 2 Nm grid in kNm with the sign
    flipped by the profile (-1000 Nm per DBC unit), is raw 254.5, rounded half to even to
    254, and reads back as 6.000000000000005 Nm: half a step above 5, plus float rounding.
    The check allows a billionth of a step for that; it refused the frame before."""
    db = cantools.database.load_string(
        'VERSION ""\nBU_: X\nBO_ 33 TQ1: 8 X\n'
        ' SG_ T_FL : 18|9@0+ (0.002,-0.514) [-0.514|0.508] "kNm" X\n',
        database_format="dbc",
    )
    message = db.messages[0]
    data = message.encode({"T_FL": 5.0 / -1000.0}, scaling=True)
    reader = SignalBits.of(message.signals[0], -1000.0)
    assert reader.raw(data) == 254 and reader.value(data) > 6.0  # a few ulps above
    check = TorqueOutputCheck([TorqueMessageCheck(33, 8, [(0, reader)], [])], 500.0)
    assert check.check([(33, data)], 5.0, False) is None
    assert check.check([(33, data)], 4.9, False) is not None  # a tenth more: refused
