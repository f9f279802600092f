"""How often this machine takes a CPU away from a thread that never sleeps.

    .venv/bin/python tools/cpu_gaps.py [--seconds 20] [--threshold-us 1000] [--realtime]

One process per CPU, pinned to it, reads the clock in a tight loop for ``--seconds`` and
counts the gaps between two reads longer than ``--threshold-us``. A process that never
sleeps never waits for a wake-up, so each gap is time the CPU was given to something
else: another task (none, on an idle machine; ``--realtime`` runs the loops SCHED_FIFO
so no ordinary task can preempt them) or, in a virtual machine, the hypervisor. No
deadline shorter than the gaps can be held every time on that machine, whatever the
controller does. With ``--realtime`` the kernel's real-time throttle
(``/proc/sys/kernel/sched_rt_runtime_us``, 950000 by default) itself takes 50 ms of each
second from a spinning SCHED_FIFO task: write -1 there for the measurement (root) and put
the old value back after. ``fpev-can bench``'s stall probe (sleeping threads) measures the same
floor as seen by a thread that waits. Exit code 0; the figures go to standard output,
one JSON line per CPU.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import time


def spin(cpu: int, seconds: float, threshold_s: float, realtime: bool) -> dict:
    """Spin on ``cpu`` for ``seconds``: the gaps longer than ``threshold_s``."""
    os.sched_setaffinity(0, {cpu})
    if realtime:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
    clock = time.perf_counter
    gaps, longest, held = 0, 0.0, 0.0
    last = start = clock()
    end = start + seconds
    while last < end:
        now = clock()
        gap = now - last
        if gap > threshold_s:
            gaps += 1
            held += gap
            longest = max(longest, gap)
        last = now
    return {
        "cpu": cpu,
        "seconds": round(last - start, 3),
        "gaps": gaps,
        "gaps_per_s": round(gaps / (last - start), 2),
        "longest_us": round(longest * 1e6, 1),
        "held_fraction": round(held / (last - start), 5),
        "realtime": realtime,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="how long to spin (default 20)")
    ap.add_argument(
        "--threshold-us", type=float, default=1000.0, help="a gap longer than this counts (1000)"
    )
    ap.add_argument("--realtime", action="store_true", help="spin SCHED_FIFO (needs root)")
    args = ap.parse_args(argv)
    if args.seconds <= 0 or args.threshold_us <= 0:
        ap.error("--seconds and --threshold-us must be positive")
    cpus = sorted(os.sched_getaffinity(0))
    work = [(c, args.seconds, args.threshold_us * 1e-6, args.realtime) for c in cpus]
    with multiprocessing.Pool(len(cpus)) as pool:  # processes: threads would share the GIL
        for res in pool.starmap(spin, work):
            print(json.dumps(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
