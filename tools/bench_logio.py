"""Throughput of fpev_can.logio against python-can, on the RAV4 log and a synthetic log.

    .venv/bin/python tools/bench_logio.py [--lines 1000000] [--repeat 3] [--json out.json]

Prints lines/s for our reader and for python-can's ``can.LogReader`` and their ratio, the
cost of ``Frames.iter_frames``, and the writer's microseconds per frame.  Times are the
best of ``--repeat`` runs (wall clock).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import can

from fpev_can.logio import open_log_writer, read_log

RAV4 = Path("/work/shared/data/comma2k19-rav4/rav4_2018-08-02_seg40_bus0.log")
WHEEL_IDS = (0x101, 0x102, 0x103, 0x104)


def best_time(run: Callable[[], object], repeat: int) -> float:
    """Shortest wall time of ``repeat`` calls."""
    best = float("inf")
    for _ in range(repeat):
        start = time.perf_counter()
        run()
        best = min(best, time.perf_counter() - start)
    return best


def write_wheel_log(path: Path, lines: int) -> float:
    """Four wheel-encoder frames per millisecond through python-can's candump writer (what
    ``--log x.log`` uses); returns the writer's seconds per frame."""
    messages = []
    for k in range(lines):
        tick, wheel = divmod(k, 4)
        count = (tick * (7 + wheel)) & 0xFFFF
        messages.append(
            can.Message(
                timestamp=1700000000.0 + tick * 1e-3 + wheel * 1e-5,
                arbitration_id=WHEEL_IDS[wheel],
                data=count.to_bytes(2, "little") + bytes([wheel, tick & 0xFF, 0, 0]),
                is_extended_id=False,
            )
        )
    start = time.perf_counter()
    with open_log_writer(path, channel="vcan0") as writer:
        for message in messages:
            writer.on_message_received(message)
    return (time.perf_counter() - start) / lines


def listener_cost(frames: int = 100_000) -> float:
    """Seconds per ``on_message_received`` call of python-can's candump writer to /dev/null."""
    message = can.Message(timestamp=1.0, arbitration_id=0x101, data=bytes(8), is_extended_id=False)
    with open(os.devnull, "w") as sink, can.io.CanutilsLogWriter(sink) as writer:
        start = time.perf_counter()
        for _ in range(frames):
            writer.on_message_received(message)
        return (time.perf_counter() - start) / frames


def bench_file(path: Path, repeat: int, pycan_lines: int | None) -> dict:
    """Our reader vs python-can's on one candump -L file."""
    frames, report = read_log(path)
    ours = best_time(lambda: read_log(path), repeat)
    iterate = best_time(lambda: sum(1 for _ in frames.iter_frames()), repeat)

    def python_can() -> int:
        count = 0
        for _ in can.LogReader(path):
            count += 1
            if pycan_lines and count >= pycan_lines:
                break
        return count

    pycan_count = min(report.lines_read, pycan_lines or report.lines_read)
    theirs = best_time(python_can, 1 if pycan_count > 200_000 else repeat)
    result = {
        "file": str(path),
        "lines": report.lines_read,
        "frames": report.frames,
        "bad": report.bad_count,
        "ours_lines_per_s": report.lines_read / ours,
        "python_can_lines_per_s": pycan_count / theirs,
        "iter_frames_per_s": len(frames) / iterate,
    }
    result["ratio"] = result["ours_lines_per_s"] / result["python_can_lines_per_s"]
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--lines",
        type=int,
        default=1_000_000,
        help="lines in the synthetic log (default 1,000,000)",
    )
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument(
        "--pycan-lines",
        type=int,
        default=200_000,
        help="python-can reads only this many lines of the synthetic log",
    )
    parser.add_argument("--json", type=Path, help="also write the results here")
    args = parser.parse_args()
    results = []
    if RAV4.exists():
        results.append(bench_file(RAV4, args.repeat, None))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "wheels.log"
        per_frame = write_wheel_log(path, args.lines)
        results.append(bench_file(path, args.repeat, args.pycan_lines))
    for r in results:
        print(
            f"{r['file']}: {r['lines']:,} lines, {r['bad']} bad\n"
            f"  ours       {r['ours_lines_per_s']:>12,.0f} lines/s\n"
            f"  python-can {r['python_can_lines_per_s']:>12,.0f} lines/s\n"
            f"  ratio      {r['ratio']:>12.1f} x\n"
            f"  iter_frames {r['iter_frames_per_s']:>11,.0f} frames/s"
        )
    listener = listener_cost()
    print(
        f"python-can candump writer: {per_frame * 1e6:.2f} us/frame (to a file), "
        f"on_message_received: {listener * 1e6:.2f} us/frame (to /dev/null)"
    )
    if args.json:
        args.json.write_text(
            json.dumps(
                {"files": results, "write_us": per_frame * 1e6, "listener_us": listener * 1e6},
                indent=2,
            )
        )


if __name__ == "__main__":
    main()
