"""Helpers shared by the subcommands (not a subcommand: :mod:`fpev_can.cli` skips ``_`` names)."""

from __future__ import annotations

import argparse
from pathlib import Path

from fpev_can.config import PACKAGE_DATA, Config, load_config


def add_bus_arguments(p: argparse.ArgumentParser) -> None:
    """The options of a node on a CAN bus: config, interface, channel, DBC, lockstep, log."""
    p.add_argument("--config", type=Path, default=None,
                   help="configuration YAML (default: the embedded fpev4_sawyer.yaml)")
    p.add_argument("--interface", default=None,
                   help="python-can interface: socketcan, virtual, pcan, kvaser, vector, ... "
                        "(default: bus.interface of the config)")
    p.add_argument("--channel", default=None, help="channel, e.g. can0 or vcan0")
    p.add_argument("--dbc", type=Path, default=None, help="DBC file (default: packaged fpev4.dbc)")
    p.add_argument("--lockstep", action="store_true",
                   help="cycles follow the simulated vehicle's frames, no wall-clock deadline")
    p.add_argument("--log", type=Path, default=None,
                   help="write all traffic seen and sent in candump -L format")


def default_config(path: Path | None) -> Config:
    """The configuration at ``path``, or the packaged fpev4_sawyer.yaml when it is None."""
    return load_config(path or PACKAGE_DATA / "fpev4_sawyer.yaml")
