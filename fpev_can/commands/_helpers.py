"""Helpers shared by the subcommands (not a subcommand: :mod:`fpev_can.cli` skips ``_`` names)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import can.cli

from fpev_can.config import Config, load_config

#: The destinations of python-can's bus options (``can.cli.add_bus_arguments``).
BUS_OPTIONS = ("interface", "channel", "bitrate", "fd", "data_bitrate", "timing", "bus_kwargs")


def add_bus_arguments(p: argparse.ArgumentParser) -> None:
    """The options of anything on a CAN bus: config, python-can's bus options (-i, -c, -b,
    --fd, --data-bitrate, --timing, --bus-kwargs, as ``can.logger`` has them), DBC and
    vehicle profile. A node adds :func:`add_node_arguments`."""
    add_config_argument(p)
    can.cli.add_bus_arguments(p)
    # not given: None (python-can's defaults are SUPPRESS, which leaves no attribute)
    p.set_defaults(**dict.fromkeys(BUS_OPTIONS))
    add_dbc_argument(p)
    add_vehicle_argument(p)


def add_node_arguments(p: argparse.ArgumentParser) -> None:
    """The options of a node that takes part in the control loop (``run``, ``sim``):
    lockstep pacing and the traffic log it writes."""
    p.add_argument(
        "--lockstep",
        action="store_true",
        help="cycles follow the simulated vehicle's frames, no wall-clock deadline",
    )
    p.add_argument(
        "--log",
        type=Path,
        default=None,
        help="write all traffic seen and sent; the suffix names the format: "
        ".log (candump -L), .asc, .blf, .trc, .csv, .mf4, .db (+ .gz)",
    )


def bus_options(args: argparse.Namespace) -> dict[str, Any]:
    """The bus options given on the command line (None where not given)."""
    return {name: getattr(args, name, None) for name in BUS_OPTIONS}


def default_config(path: Path | None) -> Config:
    """The configuration at ``path``, or the packaged fpev4_sawyer.yaml when it is None."""
    return load_config(path)


def human_number(value: Any) -> str:
    """A number as a person reads it: integers with separators, floats to 3 significant
    digits (JSON output keeps full precision); anything else unchanged."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return str(value)
    if isinstance(value, int):
        return f"{value:,}"
    return f"{value:.3g}" if abs(value) < 1000 else f"{value:,.0f}"


def progress_bar(total: int, desc: str, **kwargs: Any) -> Any:
    """A tqdm bar on stderr when stdout is a terminal; a bar that shows nothing otherwise."""
    from tqdm import tqdm

    return tqdm(
        total=total,
        desc=desc,
        disable=not sys.stdout.isatty(),
        mininterval=0.5,
        leave=False,
        **kwargs,
    )


def add_config_argument(p: argparse.ArgumentParser) -> None:
    """``--config FILE``: the configuration YAML (default: the packaged fpev4_sawyer.yaml)."""
    p.add_argument(
        "--config",
        type=Path,
        default=None,
        help="configuration YAML (default: the embedded fpev4_sawyer.yaml)",
    )


def add_dbc_argument(p: argparse.ArgumentParser) -> None:
    """``--dbc FILE``: the DBC the vehicle profile is bound onto, instead of its own."""
    p.add_argument(
        "--dbc",
        type=Path,
        default=None,
        help="DBC file (default: the vehicle profile's, else packaged fpev4.dbc)",
    )


def add_vehicle_argument(p: argparse.ArgumentParser) -> None:
    """``--vehicle FILE``: the vehicle profile that binds the service to the car's DBC."""
    p.add_argument(
        "--vehicle",
        type=Path,
        default=None,
        metavar="FILE",
        help="vehicle profile YAML (default: the packaged FPEV4 bus, configs/vehicles/fpev4.yaml)",
    )
