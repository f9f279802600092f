"""Vehicle profiles: bindings to any DBC, driven wheels, wheel-speed sources, checkers."""

from __future__ import annotations

import math
from pathlib import Path

import cantools
import numpy as np
import pytest
import yaml

from fpev_can.canbus import DEFAULT_DBC
from fpev_can.canbus.codec import Codec
from fpev_can.config import with_overrides
from fpev_can.errors import ConfigError, DbcError
from fpev_can.estimation.speed_source import SpeedSampleEstimator
from fpev_can.logio.reader import read_log
from fpev_can.nodes.setup import Setup, load_protocol
from fpev_can.safety import SENSOR_IMPLAUSIBLE
from fpev_can.sim.lockstep import run_lockstep_loop
from fpev_can.vehicles.integrity import CHECKERS, FrameGuard, toyota_checksum
from fpev_can.vehicles.profile import DEFAULT_PROFILE, load_profile
from fpev_can.vehicles.vehicle_frames import VehicleFrames

DATA = Path(__file__).parent / "data"
RENAMED = DATA / "fpev4_renamed.yaml"
RAV4_LOG = (
    Path(__file__).resolve().parents[2]
    / "shared"
    / "data"
    / "comma2k19-rav4"
    / "rav4_2018-08-02_seg40_bus0.log"
)


@pytest.fixture(scope="module")
def short_sawyer(sawyer_cfg):
    return with_overrides(sawyer_cfg, {"scenario.duration_s": 0.2})


def _profile_dict() -> dict:
    return yaml.safe_load(DEFAULT_PROFILE.read_text())


def _write(tmp_path: Path, data: dict, name: str = "car.yaml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data))
    return path


def test_packaged_profile_is_the_configs_copy(repo):
    assert (repo / "configs" / "vehicles" / "fpev4.yaml").read_text() == DEFAULT_PROFILE.read_text()


# --------------------------------------------------------------------------- renamed bus


def _frames(log: Path) -> list[tuple[int, bytes]]:
    frames, _report = read_log(log)
    return [
        (int(cid), bytes(row[:dlc]))
        for cid, dlc, row in zip(frames.can_id, frames.dlc, frames.data, strict=False)
    ]


def _torques(log: Path, db_path: Path, messages: dict[str, list[str]]) -> list[list[float]]:
    """Per torque cycle, the decoded torques of ``messages`` (name -> signals) in order."""
    db = cantools.database.load_file(str(db_path))
    by_id = {db.get_message_by_name(m).frame_id: (m, sigs) for m, sigs in messages.items()}
    rows: list[list[float]] = []
    current: dict[str, list[float]] = {}
    for can_id, data in _frames(log):
        if can_id in by_id:
            name, sigs = by_id[can_id]
            dec = db.decode_message(can_id, data, decode_choices=False)
            current[name] = [dec[s] for s in sigs]
            if len(current) == len(messages):
                rows.append([t for m in messages for t in current[m]])
                current = {}
    return rows


def test_renamed_rearranged_bus_gives_the_same_closed_loop(short_sawyer, tmp_path):
    """Other names and IDs, big-endian signals, one torque frame per inverter and an
    accelerometer with the opposite sign: the same slip, bit for bit, as the FPEV4 bus."""
    base = run_lockstep_loop(Setup(load_protocol(short_sawyer)), log_path=tmp_path / "base.log")
    proto = load_protocol(short_sawyer, vehicle=RENAMED)
    assert len(proto.outputs.torque_messages) == 4 and proto.codec["ENC_FL"].frame_id == 0x101
    renamed = run_lockstep_loop(Setup(proto), log_path=tmp_path / "renamed.log")
    assert renamed.controller.crc_errors == 0 and renamed.vehicle.lockstep_timeouts == 0
    for col in ("slip_est", "slip_true", "speed_est", "torque", "omega_est"):
        np.testing.assert_array_equal(
            getattr(renamed.trajectory, col), getattr(base.trajectory, col), err_msg=col
        )
    wheels = ("FL", "FR", "RL", "RR")
    sent = _torques(
        tmp_path / "renamed.log",
        DATA / "fpev4_renamed.dbc",
        {f"INV_{w}_CMD": ["TRQ"] for w in wheels},
    )
    expected = _torques(
        tmp_path / "base.log", DEFAULT_DBC, {"TORQUE_CMD": [f"TQ_{w}" for w in wheels]}
    )
    assert len(sent) == len(expected) > 100 and sent == expected
    assert max(max(row) for row in sent) > 100  # torque really flowed


def test_demo_command_takes_vehicle(tmp_path, capsys):
    from fpev_can.cli import main

    assert (
        main(["demo", "--vehicle", str(RENAMED), "--duration", "0.2", "--out", str(tmp_path)]) == 0
    )
    assert "lambda_rmse" in capsys.readouterr().out


# --------------------------------------------------------------------------- rear-wheel drive

ABS_SPEEDS = """
BO_ 48 ABS_SPEEDS: 6 ABS
 SG_ ALIVE : 0|4@1+ (1,0) [0|15] "" FPEV_CTRL
 SG_ WS_FL : 8|16@1+ (0.01,0) [0|655.35] "km/h" FPEV_CTRL
 SG_ WS_FR : 24|16@1+ (0.01,0) [0|655.35] "km/h" FPEV_CTRL

"""


def _rwd_profile(tmp_path: Path) -> Path:
    """FPEV4 with rear-wheel drive: the front wheels measured by an ABS wheel-speed frame
    at 100 Hz (km/h, counter only), the rear ones by their encoders."""
    text = DEFAULT_DBC.read_text()
    at = text.index("CM_ ")
    text = text[:at] + ABS_SPEEDS + text[at:] + 'BA_ "GenMsgCycleTime" BO_ 48 10;\n'
    (tmp_path / "rwd.dbc").write_text(text)
    data = _profile_dict()
    data.update(name="rwd", dbc="rwd.dbc", driven=["RL", "RR"])
    for w in ("FL", "FR"):
        data["inputs"]["wheels"][w] = {
            "speed": {"message": "ABS_SPEEDS", "signal": f"WS_{w}", "unit": "km/h"},
            "cutoff_hz": 20.0,
        }
    data["outputs"]["torque"] = {
        w: {"message": "TORQUE_CMD", "signal": f"TQ_{w}"} for w in ("RL", "RR")
    }
    data["messages"] = {"ABS_SPEEDS": {"checker": "none", "counter": "ALIVE"}}
    return _write(tmp_path, data, "rwd.yaml")


def test_rear_wheel_drive_closes_the_loop_on_the_driven_wheels(short_sawyer, tmp_path):
    cfg = with_overrides(short_sawyer, {"scenario.duration_s": 0.6})
    proto = load_protocol(cfg, vehicle=_rwd_profile(tmp_path))
    assert [w.driven for w in proto.wheels] == [False, False, True, True]
    assert proto.sensor_ids == [0x12, 0x13, 0x18]  # ABS_SPEEDS (100 Hz) is not waited for
    res = run_lockstep_loop(Setup(proto), log_path=tmp_path / "rwd.log")
    tr = res.trajectory
    assert res.controller.crc_errors == 0 and res.vehicle.lockstep_timeouts == 0
    assert res.controller.fault_word == 0
    assert np.all(tr.torque[:, :2] == 0.0)  # the front wheels get no torque
    assert tr.torque[:, 2:].max() > 200.0  # the rear ones the driver's 250 Nm
    assert tr.slip_true[:, 2:].max() > 0.9  # spun up in the open-loop pulse ...
    last = tr.t >= 0.4  # ... and brought back to the target
    assert np.abs(tr.slip_est[last][:, 2:] - cfg.controller.slip_target).max() < 0.01
    assert np.abs(tr.slip_true[last][:, 2:] - cfg.controller.slip_target).max() < 0.1
    assert np.abs(tr.slip_true[:, :2]).max() < 0.02  # the free-rolling front wheels
    # the front wheels' speed from 100 Hz samples of 0.01 km/h filtered at 20 Hz: behind
    # by tau + half a sample (13 ms) of the body's ~1.3 rad/s^2, plus a 0.01 rad/s step
    after = tr.t >= 0.05
    omega_err = np.abs(tr.omega_est[after][:, :2] - tr.omega_true[after][:, :2])
    assert omega_err.max() < 0.04
    torques = _torques(
        tmp_path / "rwd.log",
        tmp_path / "rwd.dbc",
        {"TORQUE_CMD": ["TQ_FL", "TQ_FR", "TQ_RL", "TQ_RR"]},
    )
    assert all(fl == fr == 0.0 for fl, fr, _, _ in torques)


def test_an_impossible_wheel_speed_sample_never_reaches_the_estimator(short_sawyer, tmp_path):
    """Issue 12 item 1 for wheel-speed sources: one ABS frame in sequence with a speed no
    wheel can have (600 km/h) is dropped by the plausibility gate (SENSOR_IMPLAUSIBLE),
    and the front wheels' estimates stay as in the clean run."""
    cfg = with_overrides(short_sawyer, {"scenario.duration_s": 0.6})
    proto = load_protocol(cfg, vehicle=_rwd_profile(tmp_path))
    abs_mc = proto.wheel_messages[0]
    guard, index = proto.guards[abs_mc.name], proto.wheels[0].speed.index
    glitched: list[int] = []

    def tamper(cycle, frames):
        out = []
        for can_id, data in frames:
            if can_id == abs_mc.frame_id and cycle >= 300 and not glitched:
                values = list(guard.decode(data))
                values[index] = 600.0
                out.append((can_id, guard.encode(values, values[guard.i_counter])))
                glitched.append(cycle)
                continue
            out.append((can_id, data))
        return out

    clean = run_lockstep_loop(Setup(proto)).trajectory
    log = tmp_path / "glitch.log"
    tr = run_lockstep_loop(Setup(proto), tamper=tamper, log_path=log).trajectory
    assert glitched
    assert np.abs(tr.omega_est[:, :2] - clean.omega_est[:, :2]).max() < 0.05
    assert np.abs(tr.slip_true[:, 2:] - clean.slip_true[:, 2:]).max() < 0.01
    frames, _ = read_log(log)
    status, seen = proto.outputs.status["state"].mc, 0
    for can_id, data, dlc in zip(frames.can_id, frames.data, frames.dlc, strict=True):
        if can_id == status.frame_id:
            seen |= int(status.decode_dict(bytes(data[:dlc]))["FAULTS_EXT"]) << 16
    assert seen >> SENSOR_IMPLAUSIBLE & 1


def test_speed_samples_every_12_cycles_track_a_ramp():
    """83 Hz samples into a 1 kHz loop: w follows, w_dot settles on the slope."""
    ts, fc, slope, every = 0.001, 10.0, 3.0, 12
    est = SpeedSampleEstimator(ts, fc)
    t = 0.0
    for k in range(200):
        t = k * every * ts
        w, wd = est.step(20.0 + slope * t, every if k else 1)
    assert wd == pytest.approx(slope, rel=1e-6)
    # backward Euler lags a ramp by tau, the trapezoid's angle by half a sample more
    lag = 1.0 / (2 * math.pi * fc) + every * ts / 2
    assert w == pytest.approx(20.0 + slope * (t - lag), abs=1e-6)


# --------------------------------------------------------------------------- start-up checks


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (
            lambda d: d["inputs"].update(accel_x={"message": "IMU", "signal": "ACC_X"}),
            "inputs.accel_x: missing message IMU",
        ),
        (
            lambda d: d["inputs"].update(accel_x={"message": "ACCEL", "signal": "AX"}),
            "inputs.accel_x: missing signal ACCEL.AX",
        ),
        (
            lambda d: d["inputs"].update(
                accel_x={"message": "ACCEL", "signal": "ACC_X", "unit": "km/h"}
            ),
            "inputs.accel_x: unit 'km/h' of ACCEL.ACC_X is not a unit of acceleration",
        ),
        (
            lambda d: d["inputs"].update(
                accel_x={"message": "ACCEL", "signal": "ACC_X", "unit": "g"}
            ),
            "inputs.accel_x: the profile says 'g', the DBC gives ACCEL.ACC_X in 'm/s^2'",
        ),
        (
            lambda d: d.update(messages={"ACCELL": {"rate_hz": 1000}}),
            "messages.ACCELL: missing message ACCELL",
        ),
        (
            lambda d: d.update(messages={"ACCEL": {"checker": "none", "counter": "ACC_Y"}}),
            "messages.ACCEL: ACCEL.ACC_Y cannot be a rolling counter: it must be an unsigned field",
        ),
        (
            lambda d: d["outputs"]["torque"].update(
                FL={"message": "TORQUE_CMD", "signal": "TQ_FL", "scale": 0.5}
            ),
            (
                "outputs.torque.FL: TORQUE_CMD.TQ_FL covers -256 to 255.875 Nm, but "
                "controller.torque_max_nm is 500"
            ),
        ),
        (
            lambda d: d.update(messages={"ACCEL": {"checker": "crc8_j1850", "checksum": "ACC_Y"}}),
            "messages.ACCEL: ACCEL.ACC_Y cannot hold the crc8_j1850 checksum",
        ),
        (
            lambda d: d["inputs"]["wheels"].update(
                FL={"speed": {"message": "WHEEL_FL_ENC", "signal": "LOAD_POS"}}
            ),
            (
                "inputs.wheels.FL.speed: unit 'count' of WHEEL_FL_ENC.LOAD_POS is not a unit of "
                "wheel speed"
            ),
        ),
    ],
)
def test_bad_binding_fails_at_start_naming_key_and_signal(sawyer_cfg, tmp_path, edit, message):
    data = _profile_dict()
    edit(data)
    path = _write(tmp_path, data)
    with pytest.raises(DbcError, match="^" + str(path).replace(".", r"\.") + ": ") as exc:
        load_protocol(sawyer_cfg, vehicle=path)
    assert message in str(exc.value) and "(DBC: packaged fpev4.dbc)" in str(exc.value)


def test_cutoff_above_the_wheel_speed_rate_fails(short_sawyer, tmp_path):
    data = yaml.safe_load(_rwd_profile(tmp_path).read_text())
    del data["inputs"]["wheels"]["FL"]["cutoff_hz"]
    with pytest.raises(
        DbcError,
        match=r"inputs\.wheels\.FL\.cutoff_hz: 240 Hz \(estimator\.cutoff_hz, not set here\) is "
        r"at or above half the sample rate of ABS_SPEEDS\.WS_FL "
        r"\(100 Hz.*set inputs\.wheels\.FL\.cutoff_hz below 50 Hz",
    ):
        load_protocol(short_sawyer, vehicle=_write(tmp_path, data, "rwd.yaml"))
    data["messages"]["ABS_SPEEDS"]["rate_hz"] = 1000.0  # the profile's rate overrides the DBC's
    assert load_protocol(short_sawyer, vehicle=_write(tmp_path, data, "rwd.yaml")).periods[48] == 1


def test_bad_profile_exits_2_naming_the_key(tmp_path, capsys):
    from fpev_can.cli import main

    data = _profile_dict()
    data["messages"] = {"ACCEL": {"checker": "crc16_secret", "checksum": "CRC"}}
    path = _write(tmp_path, data)
    assert main(["demo", "--vehicle", str(path), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert f"{path}: messages.ACCEL.checker: unknown checker 'crc16_secret'" in err
    assert "toyota" in err


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d.update(driven=["RL", "XX"]), "driven: must be distinct wheels"),
        (
            lambda d: d.update(driven=["RL"]),
            "outputs.torque: needs exactly the driven wheels ['RL']",
        ),
        (lambda d: d["inputs"]["wheels"].pop("RR"), "inputs.wheels: needs exactly the wheels"),
        (
            lambda d: d["inputs"]["wheels"]["FL"].update(speed={"message": "A", "signal": "B"}),
            "inputs.wheels.FL: give exactly one of position or speed",
        ),
        (
            lambda d: d["inputs"].update(accel_x={"message": "ACCEL"}),
            "inputs.accel_x.signal: required",
        ),
        (lambda d: d["inputs"].pop("driver_torque"), "inputs.driver_torque: required"),
        (
            lambda d: d["inputs"].update(
                accel_x={"message": "ACCEL", "signal": "ACC_X", "scale": 0}
            ),
            "inputs.accel_x.scale: must not be 0",
        ),
        (
            lambda d: d["inputs"].update(
                accel_x={"message": "ACCEL", "signal": "ACC_X", "sign": -1}
            ),
            "inputs.accel_x.sign: unknown key",
        ),
        (lambda d: d.update(integrity={"checker": "toyota"}), "integrity.checksum: checker toyota"),
    ],
)
def test_profile_validation_names_file_and_key(tmp_path, edit, message):
    data = _profile_dict()
    edit(data)
    path = _write(tmp_path, data)
    with pytest.raises(ConfigError) as exc:
        load_profile(path)
    assert str(exc.value).startswith(f"{path}: ") and message in str(exc.value)


def test_profile_with_fewer_wheels_than_the_config(sawyer_cfg, tmp_path):
    data = _profile_dict()
    data.update(wheels=["RL", "RR"], driven=["RL", "RR"])
    for w in ("FL", "FR"):
        del data["inputs"]["wheels"][w], data["outputs"]["torque"][w], data["outputs"]["slip"][w]
        for key in ("friction", "slip_target", "target_source", "peak_slip", "peak_mu"):
            del data["outputs"][key][w]
    with pytest.raises(
        DbcError,
        match=r"wheels: the configuration's vehicle\.wheels is 4, the "
        "profile has 2 wheels",
    ):
        load_protocol(sawyer_cfg, vehicle=_write(tmp_path, data))
    proto = load_protocol(
        with_overrides(sawyer_cfg, {"vehicle.wheels": 2}), vehicle=_write(tmp_path, data)
    )
    assert proto.wheel_ids == [0x12, 0x13] and proto.wheel_names == ("RL", "RR")


# --------------------------------------------------------------------------- integrity

#: SPEED (0xB4) frames of the comma2k19 RAV4 log (commaai/comma2k19, MIT licence), the
#: first three of the segment and three later ones; the last byte is the Toyota checksum.
RAV4_SPEED = ["000000001D0B7A5E", "00000000210B7D65", "00000000250B8A76"]


def test_toyota_checksum_on_real_rav4_frames():
    for hexdata in RAV4_SPEED:
        data = bytes.fromhex(hexdata)
        mask = bytes(7) + b"\xff"
        cleared = data[:7] + b"\x00"
        assert toyota_checksum(0xB4, cleared, mask) == data[7]
        assert toyota_checksum(0xB5, cleared, mask) != data[7]  # the ID is in the sum
    assert CHECKERS["toyota"] is toyota_checksum


def test_toyota_checksum_on_the_whole_rav4_log():
    """Every full-length frame of the real log's checksummed messages (SPEED,
    STEER_TORQUE_SENSOR, PCM_CRUISE_2) passes its guard; a bit flipped fails it."""
    if not RAV4_LOG.exists():
        pytest.skip(f"{RAV4_LOG} not here (the literal frames above are always checked)")
    codec = Codec.from_dbc(RAV4_LOG.parent / "toyota_2017.dbc", strict=False)
    guards = {
        mc.frame_id: FrameGuard(mc, "toyota", "CHECKSUM", None)
        for mc in codec
        if "CHECKSUM" in mc.signal_names
    }
    log = [
        (cid, data)
        for cid, data in _frames(RAV4_LOG)
        if cid in guards and len(data) == codec.by_id[cid].length
    ]
    counts = {codec.by_id[cid].name: 0 for cid, _ in log}
    for cid, data in log:
        assert guards[cid].decode(data) is not None, (hex(cid), data.hex())
        counts[codec.by_id[cid].name] += 1
    assert counts.keys() == {"SPEED", "STEER_TORQUE_SENSOR", "PCM_CRUISE_2"}
    assert min(counts.values()) > 1500
    frames = [data for cid, data in log if cid == 0xB4]
    guard = FrameGuard(codec["SPEED"], "toyota", "CHECKSUM", None)
    speeds = [guard.decode(data)[codec["SPEED"].signal_index("SPEED")] for data in frames]
    assert 25 < np.mean(speeds) < 80  # km/h: 8-20 m/s
    bad = bytearray(frames[100])
    bad[5] ^= 0x10
    assert guard.decode(bytes(bad)) is None


def test_guard_without_checker_or_counter_and_counter_only(sawyer_cfg):
    """Receive checks stay for every message: DLC and range whatever the integrity;
    a counter-only message still has its repeats dropped."""
    from fpev_can.canbus.rx import RX_COUNTER, RX_DLC, RX_OK, RangeCheck, RxCheck

    mc = Codec.from_dbc()["ACCEL"]
    plain = FrameGuard(mc, "none", None, None)
    chk = RxCheck(mc, (RangeCheck(mc.signal_index("ACC_X"), -20, 20),), guard=plain)
    data = mc.encode([0, 3, 1.0, 0.0, 0.0])
    assert chk.verify(data)[0] == RX_OK and chk.verify(data[:3])[0] == RX_DLC
    assert chk.verify(mc.encode([0, 3, 25.0, 0.0, 0.0]))[0] != RX_OK  # range
    counted = RxCheck(mc, guard=FrameGuard(mc, "none", None, "COUNTER"))
    _verdict, values = counted.verify(data)
    counted.accept(values)
    assert counted.verify(data)[0] == RX_COUNTER


# --------------------------------------------------------------------------- observe only


def _rav4_profile(tmp_path: Path) -> Path:
    """The RAV4 of the real log, observe only: four wheel speeds in km/h at 83 Hz, the
    accelerometer with the opposite sign, the car's SPEED (Toyota checksum) as reference."""
    wheels = ("FL", "FR", "RL", "RR")
    return _write(
        tmp_path,
        {
            "name": "rav4-observe",
            "dbc": str(RAV4_LOG.parent / "toyota_2017.dbc"),
            "dbc_strict": False,
            "wheels": list(wheels),
            "driven": ["FL", "FR"],
            "inputs": {
                "wheels": {
                    w: {
                        "speed": {
                            "message": "WHEEL_SPEEDS",
                            "signal": f"WHEEL_SPEED_{w}",
                            "unit": "km/h",
                        },
                        "cutoff_hz": 10.0,
                    }
                    for w in wheels
                },
                "accel_x": {"message": "KINEMATICS", "signal": "ACCEL_X", "scale": -1},
                "reference_speed": {"message": "SPEED", "signal": "SPEED", "unit": "km/h"},
            },
            "messages": {
                "SPEED": {"checker": "toyota", "checksum": "CHECKSUM"},
                "WHEEL_SPEEDS": {"rate_hz": 83.3},
                "KINEMATICS": {"rate_hz": 83.3},
            },
        },
        "rav4.yaml",
    )


def test_observe_only_profile_on_the_real_rav4_log(sawyer_cfg, tmp_path):
    """A profile can describe a car the service does not drive: the station runs the
    estimator on the RAV4's 83 Hz km/h wheel speeds, sends nothing, and the reference
    SPEED frames pass their Toyota checksum through the profile's guard."""
    if not RAV4_LOG.exists():
        pytest.skip(f"{RAV4_LOG} not here")
    from fpev_can.nodes.setup import Setup
    from fpev_can.nodes.station import ControllerStation

    cfg = with_overrides(sawyer_cfg, {"service.accel_max_mps2": 15.0})
    proto = load_protocol(cfg, vehicle=_rav4_profile(tmp_path))
    r = cfg.vehicle.tire_radius_m
    assert (
        not proto.outputs.torque_messages
        and proto.inputs.driver_torque is None
        and proto.tx_ids == []
    )
    assert proto.periods[0xAA] == 12 and proto.sensor_ids == []  # cycles on the clock
    assert proto.wheels[0].speed.factor == pytest.approx(1 / 3.6 / r)
    assert proto.inputs.accel_x.factor == -1.0
    frames = _frames(RAV4_LOG)
    speed = [d for cid, d in frames if cid == 0xB4 and len(d) == 8]
    assert all(proto.guards["SPEED"].decode(d) is not None for d in speed)
    st = ControllerStation(Setup(proto))
    wheel_mc, ts = proto.codec["WHEEL_SPEEDS"], cfg.estimator.sample_time_s
    log, _ = read_log(RAV4_LOG)
    t0, cycle, errors = float(log.t[0]), 0, []
    for t, (cid, data) in zip(log.t, frames[:12000], strict=False):
        while t - t0 >= (cycle + 1) * ts:  # the 1 ms clock: a cycle per period
            assert st.on_deadline() == []  # observe only: nothing is ever sent
            cycle += 1
        st.on_frame(cid, data)
        if cid == 0xAA and len(data) == 8 and cycle > 500:
            measured = wheel_mc.decode_dict(data)["WHEEL_SPEED_FL"] / 3.6 / r
            errors.append(abs(st.core.out.omega[0] - measured) / measured)
    assert cycle > 5000 and len(errors) > 300
    # the estimate before each new sample against that sample: a 10 Hz filter on 83 Hz
    # samples lags by 22 ms, and a real wheel's speed jumps on bumps (the worst is 5 %)
    median, p99 = np.percentile(errors, [50, 99])
    assert median < 0.005 and p99 < 0.02
    assert st.driver_check is None and st.fault_word == 0


def test_fault_bits_name_the_corner_whatever_the_wheel_list(sawyer_cfg, tmp_path):
    """A two-wheel profile [RL, RR]: losing RL's frames raises WHEEL_LOST_RL (bit 6)."""
    from fpev_can.nodes.station import ControllerStation
    from fpev_can.safety import FAULT_NAMES, WHEEL_LOST

    data = _profile_dict()
    data.update(wheels=["RL", "RR"], driven=["RL", "RR"])
    for w in ("FL", "FR"):
        del data["inputs"]["wheels"][w], data["outputs"]["torque"][w], data["outputs"]["slip"][w]
        for key in ("friction", "slip_target", "target_source", "peak_slip", "peak_mu"):
            del data["outputs"][key][w]
    cfg = with_overrides(sawyer_cfg, {"vehicle.wheels": 2})
    proto = load_protocol(cfg, vehicle=_write(tmp_path, data))
    st = ControllerStation(Setup(proto))
    for k in range(20):
        c = k & 0xF
        if k % 5 == 0:
            st.on_frame(
                proto.driver_message.frame_id,
                VehicleFrames(proto).encode_driver(100.0, 0.2, True, k // 5),
            )
        if k < 5:  # RL goes silent after 5 cycles
            st.on_frame(proto.wheel_ids[0], VehicleFrames(proto).encode_wheel(0, 1000 + k, 10, c))
        st.on_frame(proto.wheel_ids[1], VehicleFrames(proto).encode_wheel(1, 1000 + k, 10, c))
        st.on_frame(
            proto.accel_message.frame_id, VehicleFrames(proto).encode_accel(0.0, 0.0, 0.0, c)
        )
        # without RL the set never completes: the next cycle's frames run each cycle late
    lost = [FAULT_NAMES[b] for b in range(WHEEL_LOST, WHEEL_LOST + 4) if st.fault_word >> b & 1]
    assert lost == ["WHEEL_LOST_RL"]


def test_run_and_sim_take_vehicle(tmp_path):
    """The controller service and the simulated vehicle start on a renamed bus."""
    import json

    from fpev_can.cli import main

    common = ["--vehicle", str(RENAMED), "--interface", "virtual", "--duration", "0.05"]
    # nothing sends sensor frames on this bus: the run ends having never received a valid
    # frame, which is exit status 1; it still cycled and commanded every inverter
    assert (
        main(["run", *common, "--channel", "profile-run", "--summary", str(tmp_path / "run.json")])
        == 1
    )
    summary = json.loads((tmp_path / "run.json").read_text())
    assert summary["cycles"] > 0 and summary["frames_tx"] >= 4 * summary["cycles"]  # 4 inverters
    assert main(["sim", *common, "--channel", "profile-sim", "--out", str(tmp_path)]) == 0
    header = (tmp_path / "trajectory.csv").read_text().splitlines()[0]
    assert "omega_RR" in header


def test_without_slip_target_and_enable_signals(sawyer_cfg, tmp_path):
    """A driver request with torque only: no target requested (the core uses its own,
    the configured one), slip control enabled."""
    from fpev_can.nodes.station import ControllerStation

    data = _profile_dict()
    del data["inputs"]["slip_target"], data["inputs"]["enable"]
    cfg = with_overrides(sawyer_cfg, {"controller.slip_target": 0.15})
    proto = load_protocol(cfg, vehicle=_write(tmp_path, data))
    st = ControllerStation(Setup(proto))
    st.on_frame(
        proto.driver_message.frame_id, VehicleFrames(proto).encode_driver(120.0, 0.5, False, 0)
    )
    for i, fid in enumerate(proto.wheel_ids):
        st.on_frame(fid, VehicleFrames(proto).encode_wheel(i, 100, 10, 0))
    st.on_frame(proto.accel_message.frame_id, VehicleFrames(proto).encode_accel(0.0, 0.0, 0.0, 0))
    assert st.stats.cycles == 1
    assert (st.inp.driver_torque, st.inp.slip_target, st.inp.slip_enable) == (120.0, 0.0, True)
    assert st.core.out.slip_target == [0.15] * 4 and st.core.out.target_source == [0] * 4


def test_observe_only_profile_names_what_a_driving_caller_needs(short_sawyer, tmp_path):
    """An observe-only profile (no torque outputs, no driver request) builds; asking it
    for the torque command or the driver request fails naming the profile key it lacks,
    while the report messages it does bind are returned as they are."""
    data = _profile_dict()
    del data["outputs"]["torque"], data["outputs"]["mode"], data["outputs"]["friction"]
    for key in ("driver_torque", "slip_target", "enable"):
        del data["inputs"][key]
    proto = load_protocol(short_sawyer, vehicle=_write(tmp_path, data))
    assert (
        not proto.outputs.torque_messages
        and proto.inputs.driver_torque is None
        and proto.inputs.driver_torque is None
    )
    with pytest.raises(DbcError, match=r"outputs\.torque: .*observe only"):
        _ = proto.torque_message
    with pytest.raises(DbcError, match=r"inputs\.driver_torque: .*no driver request"):
        _ = proto.driver_message
    with pytest.raises(DbcError, match=r"inputs\.driver_torque: .*no driver request"):
        VehicleFrames(proto).encode_driver(100.0, 0.2, True, 0)


def test_slip_target_without_a_driver_request_is_a_clear_error(short_sawyer, tmp_path):
    """A slip target bound without a driver torque names the key, not an AttributeError."""
    data = _profile_dict()
    del data["outputs"]["torque"], data["outputs"]["mode"], data["outputs"]["friction"]
    del data["inputs"]["driver_torque"], data["inputs"]["enable"]
    with pytest.raises(
        DbcError,
        match=r"inputs\.slip_target: .*binds no "
        r"inputs\.driver_torque",
    ):
        load_protocol(short_sawyer, vehicle=_write(tmp_path, data))
