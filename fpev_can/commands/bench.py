"""Benchmark the hot paths, each figure beside a baseline measured in the same run.

Codec (ours against cantools), one four-wheel cycle of estimator and controller
(core.step, the station path, and cantools decoding plus core.step), the closed loop of
controller and vehicle node on python-can's virtual bus at 1 kHz wall clock for
--duration seconds (beside a shorter run at CPython's default GIL switch interval), and
replay throughput (read_log + replay_frames against python-can's LogReader + cantools).
Prints a table; --json writes every figure. The input stream is a lockstep closed-loop
log, generated once and cached under the temporary directory. Exit status 0 when the
benchmark ran (whether or not the targets were met), 2 on bad usage.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from fpev_can.commands._helpers import add_config_argument

NAME = "bench"
HELP = "benchmark codec, cycle, closed loop and replay, each beside a baseline"
log = logging.getLogger("fpev_can.bench")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="seconds of the 1 kHz closed loop (default: 60, with --quick 1)",
    )
    p.add_argument(
        "--quick",
        action="store_true",
        help="short everything (2 s stream, one pass, 0.5 s baseline loop): "
        "for tests and CI, not for figures",
    )
    p.add_argument(
        "--json", type=Path, default=None, metavar="FILE", help="write all figures as JSON"
    )
    add_config_argument(p)
    p.add_argument(
        "--stream",
        type=float,
        default=None,
        metavar="S",
        help="simulated seconds of the recorded input stream and replay log "
        "(default: 20, with --quick 2)",
    )
    p.add_argument(
        "--baseline-duration",
        type=float,
        default=None,
        metavar="S",
        help="seconds of the baseline closed loop, at a 0.2 ms switch interval "
        "(default: 10, at most --duration; 0 skips it)",
    )
    p.add_argument(
        "--switch-interval",
        type=float,
        default=None,
        metavar="S",
        help="sys.setswitchinterval for the closed loop (default: 0.005, CPython's own)",
    )
    p.add_argument(
        "--realtime",
        action="store_true",
        help="run the closed loop's two threads SCHED_FIFO at service.rt_priority "
        "(as fpev-can run --realtime; needs the permission); in the "
        "two-process loop both processes, each pinned to a CPU of its own",
    )
    p.add_argument(
        "--only",
        default=None,
        metavar="NAME[,NAME]",
        help="run only these benchmarks, of: codec, cycle, replay, closed_loop, "
        "closed_loop_two_process",
    )
    p.add_argument("--no-loop", action="store_true", help="skip the closed loop")
    p.add_argument(
        "--keep",
        type=Path,
        default=None,
        metavar="DIR",
        help="keep the two-process loop's node files (controller log, cycle notes, "
        "receive-path trace, vehicle output) in DIR, to look into its misses",
    )
    p.add_argument(
        "--no-cache",
        action="store_true",
        help="regenerate the input stream even if a cached one exists",
    )


def run(args: argparse.Namespace) -> int:
    from fpev_can.commands._outputs import check_output_file

    check_output_file(args.json, "--json")
    from fpev_can import jsonio
    from fpev_can.bench import BenchOptions, format_table, run_all
    from fpev_can.bench.runner import BENCHMARKS, stages
    from fpev_can.commands._helpers import progress_bar
    from fpev_can.errors import FpevError
    from fpev_can.nodes.setup import load_setup

    only = tuple(x.strip() for x in args.only.split(",")) if args.only else ()
    unknown = [x for x in only if x not in BENCHMARKS]
    if unknown or (args.only is not None and not only):
        raise FpevError(
            f"--only {args.only!r}: unknown benchmark "
            f"{', '.join(map(repr, unknown)) or '(none given)'}; "
            f"choose from {', '.join(BENCHMARKS)}"
        )
    for name in ("duration", "stream", "baseline_duration", "switch_interval"):
        v = getattr(args, name)
        if v is not None and (v < 0 or (v == 0 and name != "baseline_duration")):
            raise FpevError(f"--{name.replace('_', '-')} {v}: must be positive")
    setup = load_setup(args.config)
    opts = BenchOptions.make(
        args.duration,
        args.quick,
        stream_s=args.stream,
        switch_interval_s=args.switch_interval,
        use_cache=not args.no_cache,
        skip_loop=args.no_loop,
        realtime=args.realtime,
        only=only,
        config_path=str(args.config) if args.config else None,
        keep_path=str(args.keep) if args.keep else None,
    )
    if args.baseline_duration is not None:
        opts.baseline_loop_s = min(args.baseline_duration, opts.duration_s)
    from fpev_can.bench.two_process import TwoProcessError

    names = stages(opts)
    with progress_bar(len(names), "bench", unit="stage") as bar:

        def advance(name: str) -> None:  # the stages before ``name`` are done
            bar.update(names.index(name) - bar.n)
            bar.set_description(f"bench: {name}")

        try:
            result = run_all(setup, opts, progress=advance)
        except TwoProcessError as exc:
            log.error("%s", exc)
            return 1
    result["argv"] = list(sys.argv)
    print(format_table(result))
    m = result["machine"]
    print(
        f"\n{m['cpus']} CPUs, load average {m.get('loadavg')} before, "
        f"{m.get('loadavg_after')} after; Python {m['python']}; {result['wall_time_s']} s"
    )
    missed = [k for k, ok in result["met"].items() if ok is False]
    print("targets met: all" if not missed else f"targets missed: {', '.join(missed)}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(jsonio.dumps(result, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0
