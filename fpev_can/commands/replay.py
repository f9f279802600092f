"""Replay a CAN log through the estimator (and, in shadow mode, the controller).

Reads candump -L and default candump text, and every format python-can's LogReader
reads (.asc, .blf, .trc, .csv, .mf4). Writes DIR/replay.csv, DIR/summary.json and
DIR/replay.png. Exit status: 0 done; 1 nothing usable in the log (no frame of the DBC's
messages), or in shadow mode a torque frame differed from the recording; 2 bad input.
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

NAME = "replay"
HELP = "replay a CAN log offline: estimation, resolution emulation, process replay"
log = logging.getLogger("fpev_can.replay")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", type=Path, help="the log (candump -L, candump, .asc, .blf, .trc, ...)")
    p.add_argument("--config", type=Path, default=None,
                   help="configuration (default: the embedded fpev4_sawyer.yaml)")
    p.add_argument("--dbc", type=Path, default=None, help="DBC (default: packaged fpev4.dbc)")
    p.add_argument("--vehicle", type=Path, default=None, help="vehicle profile (default: FPEV4)")
    p.add_argument("--mode", choices=("estimate", "shadow"), default="estimate",
                   help="estimate: estimator only; shadow: controller too, its torque "
                        "frames compared with the recorded ones (default: %(default)s)")
    p.add_argument("--emulate-bits", type=int, default=None, metavar="N",
                   help="also run on the load-side encoder reduced to N bits, side by side")
    p.add_argument("--emulate-cutoff", type=float, default=None, metavar="HZ",
                   help="cutoff for the emulated resolution (default: the paper's for 12 bit, "
                        "else scaled as 2^(n/2))")
    p.add_argument("--format", dest="fmt", default=None,
                   help="force the log format (default: from suffix and content)")
    p.add_argument("--out", type=Path, default=Path("out/replay"),
                   help="output folder (default: %(default)s)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    import sys

    from tqdm import tqdm

    from fpev_can.commands._helpers import default_config
    from fpev_can.errors import FpevError
    from fpev_can.logio import read_log
    from fpev_can.nodes.setup import load_protocol
    from fpev_can.replay import replay_frames, write_csv
    from fpev_can.report.plots import plot_replay

    cfg = default_config(args.config)
    proto = load_protocol(cfg, args.dbc, args.vehicle)
    if args.emulate_bits is not None and not 4 <= args.emulate_bits <= cfg.encoders.load_bits:
        raise FpevError(f"--emulate-bits {args.emulate_bits}: must be 4 to "
                        f"{cfg.encoders.load_bits} (the log's load-side resolution)")
    show = not args.no_progress and sys.stderr.isatty()
    with tqdm(total=None, unit="B", unit_scale=True, desc="reading", disable=not show,
              leave=False) as bar:
        def on_read(done, total):
            bar.total = total
            bar.update(done - bar.n)
        frames, report = read_log(args.log, fmt=args.fmt, progress=on_read)
    if report.error and not len(frames):
        raise FpevError(f"{args.log}: {report.error}")
    for b in report.bad_lines[:10]:
        log.warning("%s:%d: %s: %r", args.log, b.line, b.reason, b.text)
    if report.bad_count > 10:
        log.warning("%s: %d more bad lines (see summary.json)", args.log, report.bad_count - 10)
    with tqdm(total=len(frames), unit="frame", unit_scale=True, desc="replay",
              disable=not show or len(frames) < 200_000, leave=False) as bar:
        res = replay_frames(frames, report, cfg, proto, mode=args.mode,
                            emulate_bits=args.emulate_bits,
                            emulate_cutoff_hz=args.emulate_cutoff,
                            progress=lambda k: bar.update(k - bar.n))
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    s = res.summary
    (out / "summary.json").write_text(json.dumps(s, indent=2) + "\n")
    for i, series in enumerate(res.series):
        write_csv(out / ("replay.csv" if i == 0 else f"replay_{args.emulate_bits}bit.csv"),
                  series)
    print(f"{args.log}: {s['frames_read']} frames read, {s['frames_used']} used, "
          f"{s['cycles']} cycles, {s['bad_line_count']} bad lines, "
          f"{len(s['unknown_ids'])} unknown IDs, {s['crc_errors']} CRC errors, "
          f"{s['counter_errors']} counter errors, {s['gap_count']} gaps, "
          f"{s['duration_s']:.3f} s")
    if s["frames_used"] == 0:
        seen = ", ".join(f"{k} ({v})" for k, v in list(s["unknown_ids"].items())[:8])
        print(f"{args.log}: nothing usable: none of the DBC's messages "
              f"({', '.join(f'0x{i:03X}' for i in proto.rx_ids)}) is in the log; "
              f"IDs seen: {seen}{' ...' if len(s['unknown_ids']) > 8 else ''}",
              file=sys.stderr)
        return 1
    plot_replay(res.series, out / "replay.png",
                title=f"replay of {args.log.name} ({args.mode})",
                sample_time_s=cfg.estimator.sample_time_s)
    print(f"wrote {out / 'summary.json'}, {out / 'replay.csv'}, {out / 'replay.png'}")
    if args.mode == "shadow":
        pr = s["process_replay"]
        print(f"process replay: {pr['matched']}/{pr['recorded']} torque frames match"
              + ("" if pr["all_matched"] else f"; first mismatch: {pr['first_mismatch']}"))
        return 0 if pr["all_matched"] else 1
    return 0
