"""Benchmarks of the service's hot paths, each measured beside a baseline in the same run.

* codec (:mod:`.codec`): one cycle's sensor frames (four wheels and ACCEL) through
  ``decode_e2e`` and its TORQUE_CMD through ``encode_e2e``, against cantools'
  ``decode_message`` and ``encode_message`` on the same frames;
* cycle (:mod:`.cycle`): :meth:`ControllerCore.step` per cycle on a recorded
  launch-on-ice input stream (the plant ran beforehand, so it is not timed), the station
  path (:meth:`ControllerStation.on_frame` over a whole cycle's frames, encode included),
  and as a baseline cantools decoding plus ``core.step`` plus cantools encoding;
* closed loop (:mod:`.closed_loop`): controller node and wall-clock vehicle node in two
  threads of this process on python-can's virtual bus at 1 kHz, with a second, shorter
  run at a short GIL switch interval as the baseline;
* replay (:mod:`.replay`): ``read_log`` + ``replay_frames(mode="estimate")`` over a
  recorded four-wheel 1 kHz log, against python-can's ``LogReader`` plus cantools
  decoding of every frame.

The input stream of the cycle and codec benchmarks and the replay log are one log of the
lockstep closed loop (:func:`fpev_can.sim.lockstep.run_lockstep_loop`), written once and cached
under the temporary directory (:mod:`.stream`). Times come from ``time.perf_counter_ns``
after ``gc.freeze()``; nothing here is a pass/fail test, the caller compares with the
targets (:mod:`.runner`; the report table is :mod:`.table`).

The machine may be shared (:mod:`.machine`): per-cycle figures come with the thread's CPU
time (``*_cpu_us``) and a count of preempted samples, the closed loop with the CPU the
other processes used (from /proc/stat, one sample a second) and its misses split into the
seconds when the machine was quiet and the others.
"""

from fpev_can.bench.closed_loop import (
    BASELINE_SWITCH_INTERVAL_S,
    MISS_KINDS,
    SWITCH_INTERVAL_S,
    closed_loop,
)
from fpev_can.bench.codec import bench_codec
from fpev_can.bench.cycle import bench_cycle
from fpev_can.bench.replay import BUS_FRAMES_PER_S, bench_replay
from fpev_can.bench.runner import TARGETS, BenchOptions, run_all, targets_met
from fpev_can.bench.stats import percentiles
from fpev_can.bench.stream import Stream, fill_input, load_stream, stream_log
from fpev_can.bench.table import format_table, table_rows

__all__ = [
    "BASELINE_SWITCH_INTERVAL_S",
    "BUS_FRAMES_PER_S",
    "MISS_KINDS",
    "SWITCH_INTERVAL_S",
    "TARGETS",
    "BenchOptions",
    "Stream",
    "bench_codec",
    "bench_cycle",
    "bench_replay",
    "closed_loop",
    "fill_input",
    "format_table",
    "load_stream",
    "percentiles",
    "run_all",
    "stream_log",
    "table_rows",
    "targets_met",
]
