"""Fault messages in the profile's words, and encoder faults only where there are encoders."""

from __future__ import annotations

from pathlib import Path

from fpev_can.config import load_config
from fpev_can.logio.reader import read_log
from fpev_can.nodes.events import fault_events, fault_reasons
from fpev_can.nodes.setup import Setup, load_protocol
from fpev_can.replay import replay_frames
from fpev_can.safety import ACCEL_LOST, DRIVER_LOST, LOAD_ENC, WHEEL_LOST

REPO = Path(__file__).resolve().parents[1]
RAV4_2019 = REPO / "configs" / "vehicles" / "rav4_2019.yaml"
RENAMED = REPO / "tests" / "data" / "fpev4_renamed.yaml"
SLICE_2019 = REPO / "tests" / "data" / "rav4_2019_2020-02-03_44-84s_bound.log"


def test_a_wheel_speed_car_hears_of_its_own_messages():
    proto = load_protocol(load_config(), vehicle=RAV4_2019)
    reasons = fault_reasons(proto)
    assert "WHEEL_SPEEDS.WHEEL_SPEED_FL" in reasons[WHEEL_LOST + 0]
    assert "WHEEL_SPEEDS.WHEEL_SPEED_RR" in reasons[WHEEL_LOST + 3]
    assert "ACCELEROMETER.ACCEL_X" in reasons[ACCEL_LOST]
    assert not any(LOAD_ENC <= bit < LOAD_ENC + 4 for bit in reasons)  # no encoders
    assert DRIVER_LOST not in reasons  # observe only: no driver request
    text = " ".join(e.message() for e in fault_events(0, 1 << ACCEL_LOST, 100, reasons))
    assert "no valid ACCELEROMETER frame" in text and "no valid ACCEL frame" not in text


def test_a_renamed_bus_hears_of_its_names():
    proto = load_protocol(load_config(), vehicle=RENAMED)
    reasons = fault_reasons(proto)
    events = fault_events(0, (1 << LOAD_ENC) | (1 << DRIVER_LOST), 100, reasons)
    text = " | ".join(e.message() for e in events)
    fl = proto.wheels[0].position
    assert (
        fl is not None
        and proto.wheels[0].motor_position is not None
        and proto.inputs.driver_torque is not None
    )
    assert f"{fl.mc.name}.{fl.signal}" in text
    assert f"no valid {proto.inputs.driver_torque.mc.name} frame" in text
    assert "DRIVER_REQ" not in text and proto.inputs.driver_torque.mc.name != "DRIVER_REQ"


def test_no_encoder_faults_on_a_car_without_encoders():
    """The logger's gaps lose the wheel speeds for a while: WHEEL_LOST, never LOAD_ENC
    (which the replay of the 2017-18 RAV4 counted 53 times)."""
    proto = load_protocol(load_config(), vehicle=RAV4_2019)
    frames, report = read_log(SLICE_2019)
    faults = replay_frames(frames, report, Setup(proto)).summary["faults_by_bit"]
    assert faults.get("WHEEL_LOST_FL", 0) > 0
    assert not [name for name in faults if name.startswith("LOAD_ENC")]
