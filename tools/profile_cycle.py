"""Profile (a) ControllerCore.step and (b) replay_frames on the benchmark's input stream.

    .venv/bin/python tools/profile_cycle.py [--what core,replay,station,loop] [--top 25]
        [--profiler pyinstrument|cprofile] [--stream 20] [--passes 5] [--tree]
        [--loop-seconds 10] [--repeats 2] [--switch-intervals 0.0002,0.001,default]

The stream is the one ``fpev-can bench`` uses (a lockstep launch-on-ice log, cached
under the temporary directory). pyinstrument (sampling, 0.1 ms) prints the functions by
self time, the share of the profiled time spent in their own code; ``--tree`` also prints
the call tree. Without pyinstrument, or with ``--profiler cprofile``, cProfile's
``tottime`` ranking is printed instead (deterministic, with call counts, but its per-call
overhead inflates the small functions of the hot path).

``--what loop`` profiles the closed loop's deadline misses instead: it runs the 1 kHz
closed loop of ``fpev-can bench`` for ``--loop-seconds`` at each switch interval in turn
(``default`` is CPython's 5 ms; suffix ``:fifo`` runs both threads SCHED_FIFO), repeated
``--repeats`` times interleaved so a change in the machine's load hits every variant,
and prints the misses by cause with the load the other processes put on the machine.

With a compiled build (``make fast``, ``fpev_can/compiled.py``) a profiler sees a
compiled function as one opaque call: run this with ``FPEV_CAN_PURE=1`` (or on a plain
install, which compiles nothing) to see inside them (interpreted, about three times
slower).
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import sys
import time
from collections.abc import Callable

from fpev_can.bench import Stream, fill_input, load_stream, stream_log
from fpev_can.core import ControllerCore, CycleInput
from fpev_can.nodes.setup import Setup, load_setup


def core_job(cfg, stream: Stream, passes: int) -> Callable[[], None]:
    def job() -> None:
        for _ in range(passes):
            core, inp = ControllerCore(cfg), CycleInput(cfg.vehicle.wheels)
            forced = [False] * cfg.vehicle.wheels
            for rec in stream.inputs:
                fill_input(inp, rec)
                core.step(inp, forced_zero=forced, safe_stop=False)

    return job


def station_job(setup: Setup, stream: Stream, passes: int) -> Callable[[], None]:
    from fpev_can.nodes.station import ControllerStation

    def job() -> None:
        for _ in range(passes):
            st = ControllerStation(setup)
            for group in stream.cycles:
                for cid, data in group:
                    st.on_frame(cid, data)

    return job


def replay_job(path, setup: Setup, passes: int) -> Callable[[], None]:
    from fpev_can.logio import read_log
    from fpev_can.replay import replay_frames

    frames, report = read_log(path)

    def job() -> None:
        for _ in range(passes):
            replay_frames(frames, report, setup, mode="estimate")

    return job


def flat_profile(root) -> list:
    """[((function, file:line), (self seconds, inclusive seconds))], by self time.

    Self time is the frame's ``[self]`` samples; inclusive time is counted once per call
    stack (a function nested in itself is not counted twice)."""
    acc: dict[tuple[str, str], list[float]] = {}

    def walk(frame, on_stack: frozenset) -> None:
        if getattr(frame, "is_synthetic", False):
            return
        cls = getattr(frame, "class_name", None)
        func = f"{cls}.{frame.function}" if cls else frame.function
        key = (func, f"{frame.file_path_short}:{frame.line_no}")
        a = acc.setdefault(key, [0.0, 0.0])
        a[0] += sum(c.time for c in frame.children if getattr(c, "is_synthetic", False))
        if key not in on_stack:
            a[1] += frame.time
        for c in frame.children:
            walk(c, on_stack | {key})

    walk(root, frozenset())
    return sorted(((k, (v[0], v[1])) for k, v in acc.items()), key=lambda kv: -kv[1][0])


def loop_ab(setup: Setup, seconds: float, repeats: int, variants: list[str]) -> None:
    from fpev_can.bench import closed_loop

    print(f"\n=== closed loop, {seconds:g} s per run, {repeats} x {', '.join(variants)} ===")
    print(
        "misses by cause: nf no sensor frame, vs vehicle stalled mid-burst, cs controller "
        "starved, gc: misses with a collection; s2t sensor burst -> TORQUE_CMD"
    )
    for _ in range(repeats):
        for v in variants:
            si = None if v.split(":")[0] == "default" else float(v.split(":")[0])
            prio = setup.cfg.service.rt_priority if v.endswith(":fifo") else None
            r = closed_loop(setup, seconds, switch_interval_s=si, realtime_priority=prio)
            m, c, lat = r["machine"], r["miss_causes"], r["latency_us"]
            s2t = r["sensor_to_torque_us"]
            print(
                f"{v:>14}: misses {r['deadline_misses']:4d} (nf {c['no_sensor_frame']} "
                f"vs {c['vehicle_stalled_mid_burst']} cs {c['controller_starved']} "
                f"gc {c['with_gc']})  node latency p99 {lat['p99']:6.0f} us  s2t p50 "
                f"{s2t['p50']:5.0f} p99 {s2t['p99']:6.0f} us  others {m['others_cpus']} "
                f"(steal {m['steal_cpus']}) own {m['own_cpus']} CPUs",
                flush=True,
            )


def profile(name: str, job: Callable[[], None], profiler: str, top: int, tree: bool) -> None:
    print(f"\n=== {name} ===")
    if profiler == "pyinstrument":
        from pyinstrument import Profiler

        p = Profiler(interval=0.0001)
        t0 = time.perf_counter()
        p.start()
        job()
        p.stop()
        wall = time.perf_counter() - t0
        root = p.last_session.root_frame()
        rows = flat_profile(root)
        total = root.time or 1.0
        print(
            f"wall {wall:.2f} s under the profiler, {p.last_session.sample_count} samples; "
            f"top {top} by self time (% of the profiled time):"
        )
        print(f"{'self %':>7} {'total %':>8}  function")
        for (func, where), (self_t, incl) in rows[:top]:
            print(f"{100 * self_t / total:7.1f} {100 * incl / total:8.1f}  {func}  {where}")
        if tree:
            print(p.output_text(unicode=False, color=False, time="percent_of_total"))
    else:
        pr = cProfile.Profile()
        t0 = time.perf_counter()
        pr.enable()
        job()
        pr.disable()
        wall = time.perf_counter() - t0
        out = io.StringIO()
        pstats.Stats(pr, stream=out).sort_stats("tottime").print_stats(top)
        print(f"wall {wall:.2f} s (under cProfile)")
        print(out.getvalue())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--what",
        default="core,replay",
        help="comma-separated: core, replay, station (default: core,replay)",
    )
    ap.add_argument("--profiler", choices=("pyinstrument", "cprofile"), default=None)
    ap.add_argument("--top", type=int, default=25)
    ap.add_argument(
        "--stream",
        type=float,
        default=20.0,
        help="simulated seconds of the input stream (default 20)",
    )
    ap.add_argument("--passes", type=int, default=3, help="passes over the stream")
    ap.add_argument("--tree", action="store_true", help="also print pyinstrument's call tree")
    ap.add_argument("--loop-seconds", type=float, default=10.0)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument(
        "--switch-intervals",
        default="0.0002,0.001,default",
        help="comma-separated seconds, 'default', each optionally ':fifo'",
    )
    args = ap.parse_args()
    profiler = args.profiler
    if profiler is None:
        try:
            import pyinstrument  # noqa: F401

            profiler = "pyinstrument"
        except ImportError:
            profiler = "cprofile"
    setup = load_setup()
    cfg = setup.cfg
    what = [w.strip() for w in args.what.split(",") if w.strip()]
    if "loop" in what:
        loop_ab(
            setup,
            args.loop_seconds,
            args.repeats,
            [v.strip() for v in args.switch_intervals.split(",") if v.strip()],
        )
        what.remove("loop")
        if not what:
            return 0
    path, cached = stream_log(setup, int(round(args.stream / cfg.estimator.sample_time_s)))
    stream = load_stream(path, setup)
    print(
        f"stream {path} ({'cached' if cached else 'new'}): {len(stream)} cycles, "
        f"{stream.frames_in_log} frames; profiler {profiler}; {args.passes} passes"
    )
    jobs = {
        "core": lambda: core_job(cfg, stream, args.passes),
        "station": lambda: station_job(setup, stream, args.passes),
        "replay": lambda: replay_job(path, setup, args.passes),
    }
    for name in what:
        if name not in jobs:
            print(f"unknown --what {name!r}: {', '.join(jobs)}, loop", file=sys.stderr)
            return 2
        label = {
            "core": "(a) ControllerCore.step",
            "replay": "(b) replay_frames, estimate",
            "station": "(c) ControllerStation.on_frame",
        }[name]
        profile(
            f"{label}, {args.passes} x {len(stream)} cycles",
            jobs[name](),
            profiler,
            args.top,
            args.tree,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
