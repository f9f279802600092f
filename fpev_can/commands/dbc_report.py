"""Print the frames of a DBC with their rates and worst-case (bit-stuffed) bus load.

Exit status: 0 if the worst-case load is at or below --max-load, 1 if above it,
2 if the DBC cannot be loaded.
"""

from __future__ import annotations

import argparse
import json
import sys

from fpev_can.canbus import DEFAULT_DBC
from fpev_can.canbus.busload import MAX_WORST_CASE_LOAD, bus_load
from fpev_can.canbus.codec import Codec

NAME = "dbc-report"
HELP = "frame table and worst-case bus load of a DBC (exit 1 if above --max-load)"

DEFAULT_BITRATE = 1_000_000


def _positive_int(text: str) -> int:
    value = int(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive number of bit/s, not {text}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--dbc",
        metavar="FILE",
        default=None,
        help=f"DBC file (default: the packaged {DEFAULT_DBC.name})",
    )
    parser.add_argument(
        "--bitrate",
        metavar="N",
        type=_positive_int,
        default=DEFAULT_BITRATE,
        help="nominal bitrate in bit/s (default: %(default)s)",
    )
    parser.add_argument(
        "--data-bitrate",
        metavar="N",
        type=_positive_int,
        default=None,
        help="CAN FD data-phase bitrate for FD frames (default: no rate switch)",
    )
    parser.add_argument(
        "--max-load",
        metavar="FRACTION",
        type=float,
        default=MAX_WORST_CASE_LOAD,
        help="worst-case load above which the exit status is 1 (default: %(default)s)",
    )
    parser.add_argument(
        "--json",
        action="store_true",
        help="machine-readable output; the total is key 'bus_load_worst_case'",
    )


def format_report(report: dict, dbc: str) -> str:
    """The human-readable frame table and totals of a :func:`bus_load` report."""
    header = (
        f"{'ID':>10}  {'name':<16} {'DLC':>3} {'rate Hz':>8} {'bits':>6} {'worst':>6} {'load %':>7}"
    )
    lines = [f"{dbc} at {report['bitrate']} bit/s", header, "-" * len(header)]
    for f in report["frames"]:
        fid = f"0x{f['frame_id']:08X}" if f["extended"] else f"0x{f['frame_id']:03X}"
        name = f["name"] + (" (FD)" if f["fd"] else "")
        lines.append(
            f"{fid:>10}  {name:<16} {f['dlc']:>3} {f['rate_hz']:>8.1f} "
            f"{f['bits_nominal']:>6.0f} {f['bits_worst_case']:>6.0f} "
            f"{100 * f['load_worst_case']:>7.2f}"
        )
    lines.append("-" * len(header))
    lines.append(
        f"{report['frames_per_second']:.0f} frames/s; bus load "
        f"{100 * report['bus_load_nominal']:.1f} % without stuffing, "
        f"{100 * report['bus_load_worst_case']:.1f} % worst case "
        f"(limit {100 * report['max_worst_case_load']:.0f} %)"
    )
    if report["event_driven"]:
        lines.append("not counted (no GenMsgCycleTime): " + ", ".join(report["event_driven"]))
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    dbc = args.dbc or str(DEFAULT_DBC)
    db = Codec.from_dbc(dbc).db  # DbcError (exit 2) names the file
    report = bus_load(db, args.bitrate, args.data_bitrate)
    report["max_worst_case_load"] = args.max_load
    report["dbc"] = dbc
    report["within_limit"] = report["bus_load_worst_case"] <= args.max_load
    if args.json:
        json.dump(report, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print(format_report(report, dbc))
    return 0 if report["within_limit"] else 1
