"""Bus options as python-can's tools have them, and where the interface comes from."""

import logging

import pytest

from fpev_can.canbus.bus import NO_INTERFACE, BusOpenError, resolve_bus_settings
from fpev_can.cli import build_parser, main
from fpev_can.commands._helpers import bus_options

NOT_GIVEN = {
    "interface": None,
    "channel": None,
    "bitrate": None,
    "fd": None,
    "data_bitrate": None,
    "timing": None,
    "bus_kwargs": None,
}
NO_CONFIG = {"interface": None, "channel": None, "bitrate": None, "fd": False, "data_bitrate": None}


@pytest.fixture(autouse=True)
def no_python_can_config(monkeypatch, tmp_path):
    """No CAN_* variables and a home without ~/.canrc, whatever the developer's machine has."""
    for name in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.chdir(tmp_path)  # python-can also reads can.ini in the working directory
    return tmp_path


@pytest.mark.parametrize("command", ["run", "sim"])
def test_python_can_bus_options_on_every_bus_command(command):
    args = build_parser().parse_args(
        [
            command,
            "-i",
            "pcan",
            "-c",
            "PCAN_USBBUS1",
            "-b",
            "500000",
            "--fd",
            "--data-bitrate",
            "2000000",
            "--bus-kwargs",
            "auto_reset=True",
            "serial=12",
        ]
    )
    assert bus_options(args) == {
        "interface": "pcan",
        "channel": "PCAN_USBBUS1",
        "bitrate": 500000,
        "fd": True,
        "data_bitrate": 2000000,
        "timing": None,
        "bus_kwargs": {"auto_reset": True, "serial": 12},
    }
    assert bus_options(build_parser().parse_args([command])) == NOT_GIVEN


def test_command_line_over_config_and_a_channel_belongs_to_its_interface():
    config = dict(NO_CONFIG, interface="virtual", channel="vcan0", bitrate=1_000_000)
    got = resolve_bus_settings(dict(NOT_GIVEN, interface="pcan"), config)
    assert got["interface"] == "pcan" and got["channel"] is None  # not the config's vcan0
    assert got["bitrate"] == 1_000_000  # the config's bit rate
    got = resolve_bus_settings(dict(NOT_GIVEN, channel="vcan7", bitrate=500_000), config)
    assert (got["interface"], got["channel"], got["bitrate"]) == ("virtual", "vcan7", 500_000)


def test_python_can_environment_applies_where_neither_names_an_interface(monkeypatch):
    monkeypatch.setenv("CAN_INTERFACE", "socketcan")
    monkeypatch.setenv("CAN_CHANNEL", "can0")
    monkeypatch.setenv("CAN_BITRATE", "250000")
    got = resolve_bus_settings(NOT_GIVEN, NO_CONFIG)
    assert (got["interface"], got["channel"], got["bitrate"]) == ("socketcan", "can0", 250000)
    got = resolve_bus_settings(dict(NOT_GIVEN, interface="virtual", channel="x"), NO_CONFIG)
    assert (got["interface"], got["channel"]) == ("virtual", "x")


def test_canrc_in_home_applies(no_python_can_config):
    (no_python_can_config / ".canrc").write_text(
        "[default]\ninterface = virtual\nchannel = from-canrc\n"
    )
    got = resolve_bus_settings(NOT_GIVEN, NO_CONFIG)
    assert (got["interface"], got["channel"]) == ("virtual", "from-canrc")


def test_no_interface_anywhere_says_where_to_give_one():
    with pytest.raises(BusOpenError) as exc:
        resolve_bus_settings(NOT_GIVEN, NO_CONFIG)
    assert str(exc.value) == NO_INTERFACE
    assert "--interface" in NO_INTERFACE and "CAN_INTERFACE" in NO_INTERFACE


def test_run_without_interface_exits_2_with_the_message(capsys):
    assert main(["run", "--duration", "0.01"]) == 2
    assert "no CAN interface given" in capsys.readouterr().err


def test_bus_kwargs_reach_the_bus():
    got = resolve_bus_settings(
        dict(
            NOT_GIVEN, interface="virtual", channel="k", bus_kwargs={"receive_own_messages": True}
        ),
        NO_CONFIG,
    )
    assert got["receive_own_messages"] is True


def test_verbosity_after_the_subcommand():
    assert main(["dbc-report", "-q"]) == 0
    assert logging.getLogger().level == logging.WARNING
    assert main(["dbc-report", "-v"]) == 0
    assert logging.getLogger().level == logging.DEBUG
    assert main(["-q", "dbc-report"]) == 0
    assert logging.getLogger().level == logging.WARNING


def test_bus_factory_opens_what_was_resolved(sawyer_cfg):
    from fpev_can.nodes.setup import bus_factory, bus_settings

    bus = bus_factory(sawyer_cfg, [0x10], interface="virtual", channel="factory-x")()
    try:
        assert bus.channel_info.startswith("Virtual bus channel factory-x")
    finally:
        bus.shutdown()
    settings = bus_settings(sawyer_cfg, dict(NOT_GIVEN, interface="virtual", channel="y"))
    assert settings["bitrate"] == sawyer_cfg.bus.bitrate == 1_000_000


def test_sim_opens_the_bus_the_options_name():
    import time

    import can

    channel = f"sim-opts-{time.time_ns()}"
    with can.Bus(interface="virtual", channel=channel) as peer:
        assert main(["-q", "sim", "-i", "virtual", "-c", channel, "--duration", "0.02"]) == 0
        ids = set()
        while (msg := peer.recv(timeout=0.2)) is not None:
            ids.add(msg.arbitration_id)
    assert {0x10, 0x11, 0x12, 0x13, 0x18} <= ids  # the four wheels' encoders and ACCEL
