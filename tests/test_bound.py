"""The profile bound onto a DBC as typed records (fpev_can.vehicles.bound), the protocol
on them, and the vehicle's side apart from the controller's."""

import dataclasses
from pathlib import Path

import pytest

from fpev_can.canbus.codec import Codec
from fpev_can.config import load_config
from fpev_can.core import WheelSetup
from fpev_can.errors import DbcError
from fpev_can.nodes.setup import load_protocol
from fpev_can.nodes.station import core_wheels
from fpev_can.vehicles.bound import (
    BoundInputs,
    BoundOutputs,
    BoundWheel,
    bind_vehicle,
    period_cycles,
)
from fpev_can.vehicles.profile import load_profile
from fpev_can.vehicles.protocol import Protocol
from fpev_can.vehicles.vehicle_frames import VehicleFrames
from test_layout import imported_modules

REPO = Path(__file__).resolve().parents[1]
RAV4 = REPO / "configs" / "vehicles" / "rav4_2018.yaml"


def test_the_records_of_the_packaged_bus():
    p = load_protocol(load_config())
    assert [w.name for w in p.wheels] == ["FL", "FR", "RL", "RR"] == list(p.wheel_names)
    for w in p.wheels:
        assert isinstance(w, BoundWheel) and w.driven and w.speed is None
        assert w.position is not None and w.source is w.position
        assert w.motor_position is not None and w.torque is not None
        assert w.torque.signal == f"TQ_{w.name}" and w.torque.mc is p.torque_message
        assert w.cutoff_hz == p.cfg.estimator.cutoff_hz  # the profile gives none
    assert isinstance(p.inputs, BoundInputs) and isinstance(p.outputs, BoundOutputs)
    assert p.inputs.accel_x.mc is p.accel_message
    assert p.inputs.driver_torque is not None and p.inputs.driver_torque.mc is p.driver_message
    assert [mc.name for mc in p.outputs.torque_messages] == ["TORQUE_CMD"]
    assert [b.signal for b in p.outputs.mode] == ["MODE"]
    assert p.wheel_messages == [w.position.mc for w in p.wheels]
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.wheels[0].torque = None  # type: ignore[misc]


def test_the_records_of_a_car_that_only_listens():
    """The RAV4: wheel speeds from the ABS at its own rate, nothing commanded."""
    cfg = load_config()
    profile = load_profile(RAV4)
    codec = Codec.from_dbc(REPO / "configs" / "vehicles" / "toyota_2017.dbc", strict=False)
    bound = bind_vehicle(codec, profile, cfg, str(RAV4), "toyota_2017.dbc")
    assert all(w.speed is not None and w.source is w.speed for w in bound.wheels)
    assert all(w.position is None and w.torque is None for w in bound.wheels)
    assert {w.cutoff_hz for w in bound.wheels} == {10.0}  # the profile's
    assert bound.outputs.torque_messages == () and bound.inputs.driver_torque is None
    assert bound.inputs.reference_speed is not None
    assert bound.inputs.reference_speed.mc.name == "SPEED"
    ts = cfg.estimator.sample_time_s
    for mc in bound.rx_messages:  # one period function, every cycle where nothing says
        assert bound.periods[mc.frame_id] == (period_cycles(profile, ts, mc) or 1)
    speeds = bound.wheels[0].source.mc
    assert bound.periods[speeds.frame_id] == 12  # about 83 Hz of a 1 kHz cycle


def test_a_binding_that_does_not_fit_names_the_key_the_signal_and_both_files(tmp_path):
    text = RAV4.read_text().replace("signal: WHEEL_SPEED_RL,", "signal: WHEEL_SPEED_XX,")
    bad = tmp_path / "rav4_bad.yaml"
    bad.write_text(text)
    (tmp_path / "toyota_2017.dbc").symlink_to(REPO / "configs" / "vehicles" / "toyota_2017.dbc")
    with pytest.raises(DbcError) as exc:
        load_protocol(load_config(), vehicle=bad)
    msg = str(exc.value)
    assert msg.startswith(
        f"{bad}: inputs.wheels.RL.speed: missing signal WHEEL_SPEEDS.WHEEL_SPEED_XX"
    )
    assert "(DBC: " in msg and "toyota_2017.dbc" in msg


def test_the_station_builds_the_core_wheel_setup_and_the_protocol_imports_no_core():
    p = load_protocol(load_config())
    assert core_wheels(p) == (WheelSetup("position", True, True, None),) * 4
    source = (REPO / "fpev_can" / "vehicles" / "protocol.py").read_text(encoding="utf-8")
    assert "fpev_can.core" not in imported_modules(source, "fpev_can.vehicles.protocol")
    bound = (REPO / "fpev_can" / "vehicles" / "bound.py").read_text(encoding="utf-8")
    assert not [
        m
        for m in imported_modules(bound, "fpev_can.vehicles.bound")
        if m.startswith(("fpev_can.nodes", "fpev_can.core"))
    ]


def test_the_vehicle_side_is_apart_from_the_controller_side():
    vehicle_side = {
        "encode_sensor_message",
        "encode_wheel",
        "encode_accel",
        "encode_driver",
        "encode_brake",
        "encode_regen",
        "decode_torque",
        "decode_friction",
    }
    assert vehicle_side <= set(dir(VehicleFrames))
    assert not vehicle_side & set(dir(Protocol))
    assert not {"decode_torque_frame", "core_wheels", "report_every"} & set(dir(Protocol))
    p = load_protocol(load_config())
    frames = p.torque_frames([10.0, -20.0, 30.0, 0.0], 2, 5)
    assert len(frames) == 1
    torques, mode, counter = VehicleFrames(p).decode_torque(*frames[0])
    assert torques == pytest.approx({0: 10.0, 1: -20.0, 2: 30.0, 3: 0.0}, abs=0.06)
    assert (mode, counter) == (2, 5)
    assert VehicleFrames(p).decode_torque(frames[0][0], bytes(8)) is None  # bad checksum


def test_a_yaw_rate_bound_without_acc_y_gets_the_yaw_rate(tmp_path):
    """The simulated car sends each bound acceleration signal its own value: a profile
    that binds the yaw rate but not ACC_Y gets the yaw rate in YAW_RATE, not ACC_Y's."""
    import cantools

    from fpev_can.canbus import DEFAULT_DBC

    text = (REPO / "configs" / "vehicles" / "fpev4.yaml").read_text()
    lines = [line for line in text.splitlines() if "accel_y:" not in line]
    assert len(lines) == len(text.splitlines()) - 1
    no_y = tmp_path / "fpev4_no_acc_y.yaml"
    no_y.write_text("\n".join(lines) + "\n")
    p = load_protocol(load_config(), vehicle=no_y)
    assert p.inputs.accel_y is None and p.inputs.yaw_rate is not None
    data = VehicleFrames(p).encode_accel(1.5, 2.0, 0.25, 0)
    got = cantools.database.load_file(str(DEFAULT_DBC)).decode_message(
        p.accel_message.frame_id, data
    )
    assert got["ACC_X"] == pytest.approx(1.5, abs=1e-3) and got["ACC_Y"] == 0
    assert got["YAW_RATE"] == pytest.approx(0.25, abs=1e-3)
