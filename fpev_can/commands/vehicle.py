"""Check a vehicle profile before the car moves: ``fpev-can vehicle check --vehicle FILE [LOG]``
(``fpev-can vehicle reference`` prints every key of a profile: docs/profile.md).

Every start-up check at once (all failures, each with its profile key and the fix), the
effective configuration with the profile's ``config:`` applied, and with a LOG of the car:
which bound messages it holds, at what rate against the declared one, their gaps; the
acceleration signal fitted against the wheels' own acceleration (a wrong sign or scale
named with its key), the reference speed against the wheels, the wheels against each
other, and what ``replay`` would make of it (its speed estimate against the reference).
Exit status: 0 clean, 1 warnings (listed), 2 errors.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

from fpev_can.commands._helpers import (
    add_config_argument,
    add_dbc_argument,
    add_vehicle_argument,
)

if TYPE_CHECKING:
    from fpev_can.config import Config
    from fpev_can.nodes.profile_check import Finding
    from fpev_can.nodes.setup import Setup

NAME = "vehicle"
HELP = "check a vehicle profile against its DBC (and a log of the car): every error at once"


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="vehicle_command", metavar="ACTION", required=True)
    check = sub.add_parser(
        "check",
        help="every start-up check at once; with a LOG, what the recording says",
        description=__doc__.split("\n\n", 1)[1] if __doc__ else None,
    )
    add_config_argument(check)
    add_vehicle_argument(check)
    add_dbc_argument(check)
    check.add_argument(
        "log",
        nargs="?",
        type=Path,
        default=None,
        metavar="LOG",
        help="a recording of the car's bus (any format replay reads)",
    )
    check.add_argument(
        "--channel",
        default=None,
        metavar="NAME",
        help="the channel of the LOG to read (needed when it has several)",
    )
    check.add_argument(
        "--no-replay", action="store_true", help="skip the estimate replay of the LOG"
    )
    sub.add_parser(
        "reference",
        help="every key of a vehicle profile: type, default, unit, example, meaning",
        description="The vehicle profile reference as Markdown (docs/profile.md).",
    )


def _print_config(cfg: Config, keys: Mapping[str, object]) -> None:
    import yaml

    from fpev_can.config import to_dict

    print("effective configuration (the profile's config: applied):")
    for key in keys:
        print(f"  {key}: {keys[key]}")
    print("  ---")
    text = yaml.safe_dump(to_dict(cfg), sort_keys=False)
    print("\n".join("  " + line for line in text.splitlines()))


def run(args: argparse.Namespace) -> int:
    if args.vehicle_command == "reference":
        from fpev_can.vehicles.profile_reference import reference_markdown

        print(reference_markdown(), end="")
        return 0
    from fpev_can.commands._helpers import default_config
    from fpev_can.nodes.profile_check import ERROR, WARNING, check_startup
    from fpev_can.nodes.setup import Setup

    cfg = default_config(args.config)
    start = check_startup(cfg, args.vehicle, args.dbc)
    vehicle = args.vehicle or "the packaged FPEV4 profile"
    print(f"vehicle profile {vehicle} on {start.dbc or 'its DBC'}")
    findings = list(start.findings)
    if start.profile is not None and not start.errors:
        _print_config(start.cfg, start.profile.config)
    if start.protocol is not None and args.log is not None:
        findings += _check_log(args, Setup(start.protocol))
    errors = [f for f in findings if f.level == ERROR]
    warnings = [f for f in findings if f.level == WARNING]
    for f in findings:
        print(f, file=sys.stderr if f.level in (ERROR, WARNING) else sys.stdout)
    print(
        f"{len(errors)} errors, {len(warnings)} warnings"
        + ("" if errors else ": the start-up accepts this profile")
    )
    return 2 if errors else 1 if warnings else 0


def _check_log(args: argparse.Namespace, setup: Setup) -> list[Finding]:
    """The LOG against the profile: its table of messages, the fits, the replay."""
    import numpy as np

    from fpev_can.logio.reader import read_log
    from fpev_can.nodes.log_check import check_log
    from fpev_can.nodes.profile_check import ERROR, Finding

    frames, report = read_log(args.log)
    names = frames.channel_names
    if args.channel is not None:
        if args.channel not in names:
            return [Finding(ERROR, "--channel", f"{args.channel} is not in the log ({names})")]
        frames = frames.take(np.flatnonzero(frames.channel == names.index(args.channel)))
    elif len(set(frames.channel.tolist())) > 1:
        return [Finding(ERROR, "--channel", f"the log has channels {', '.join(names)}: pick one")]
    proto = setup.protocol
    res = check_log(proto, frames)
    print(f"log {args.log}: {len(frames)} frames, {frames.t[-1] - frames.t[0]:.1f} s")
    print("  message                id      frames   rate Hz  declared  longest gap s  gaps")
    for m in res.messages:
        declared = f"{m.declared_hz:g}" if m.declared_hz else "-"
        print(
            f"  {m.name:<22} 0x{m.frame_id:03X} {m.frames:>8} {m.rate_hz:>9.1f} {declared:>9}"
            f" {m.max_gap_s:>14.2f} {m.long_gaps:>5}"
        )
    if res.accel is not None:
        a = res.accel
        print(
            f"  wheels' acceleration = {a.slope:.3f} x accel_x {a.offset:+.3f} m/s^2 "
            f"(correlation {a.correlation:.2f}, {a.samples} windows of 1 s)"
        )
    if res.reference_ratio is not None:
        print(f"  wheels' mean speed / reference speed: {res.reference_ratio:.4f}")
    if res.wheel_ratios:
        ratios = ", ".join(f"{w} {r:.4f}" for w, r in res.wheel_ratios.items())
        print(f"  each wheel / the wheels' mean: {ratios}")
    if not args.no_replay:
        from fpev_can.replay import replay_frames

        summary = replay_frames(frames, report, setup).summary
        rmse = summary.get("speed_ref_rmse_mps")
        print(
            f"  replay: {summary['cycles']} cycles"
            + (
                f", speed estimate against the reference {rmse:.3f} m/s rms "
                f"({summary['speed_ref_max_err_mps']:.2f} at worst)"
                if rmse is not None
                else " (no reference speed to compare)"
            )
        )
    return list(res.findings)
