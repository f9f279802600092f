"""Closed-loop benchmark across two processes: the controller (``fpev-can run``) in one
interpreter and the simulated vehicle (``fpev-can sim``) in another, frames crossing the
``fpev-loopback`` transport, 1 kHz wall clock.

In the one-process closed loop (:mod:`.closed_loop`) the plant (about 0.5 ms a cycle) and
the controller share one interpreter, so most misses there are late vehicle frames. Here
each node has its own interpreter (and, on two cores, its own CPU): what is counted is
the controller as it runs on the vehicle PC, on its own, against a vehicle that is
another program on the bus. Both commands run unchanged; the controller writes per-cycle
notes (``--cycle-notes``), the vehicle when it started and ended (``vehicle_summary.json``),
both on CLOCK_MONOTONIC, which the processes of a machine share, so the counted window
(the vehicle's cycles after its warm-up) lines up with the controller's cycles.
"""

from __future__ import annotations

import itertools
import json
import logging
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from fpev_can.bench.machine import LoadSampler, StallProbe, loadavg, misses_by_load
from fpev_can.bench.stats import jitter, percentiles
from fpev_can.canbus.loopback import INTERFACE, TRACE_ENV, read_trace, root_dir
from fpev_can.logio import Frames, read_log
from fpev_can.nodes.latency import CycleNotes
from fpev_can.nodes.setup import load_setup
from fpev_can.vehicles.protocol import Protocol

log = logging.getLogger(__name__)

#: The benchmark's key in ``fpev-can bench --json``.
KEY = "closed_loop_two_process"
#: A wake-up of the stall probe later than this is a machine stall: longer than the
#: controller's deadline and than a node's work in a cycle (the probe runs below them).
STALL_US = 1000.0
_RUNS = itertools.count()
#: The controller's receive-path trace in the run's folder (``$FPEV_LOOPBACK_TRACE``).
TRACE_FILE = "rx_trace.bin"


class TwoProcessError(RuntimeError):
    """A node process of the two-process benchmark failed; the message has its stderr."""


def _cpu_s(pid: int) -> float | None:
    """User plus system CPU seconds of process ``pid`` so far (None once it is gone)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


class _TreeSampler(LoadSampler):
    """:class:`LoadSampler` whose "own" CPU is this process's and its node processes', so
    that ``others`` is the rest of the machine (other developers, steal)."""

    def __init__(self, pids: list[int], **kw: Any) -> None:
        super().__init__(**kw)
        self.pids = pids
        self._last: dict[int, float] = {}

    def sample(self) -> tuple[float, list[int] | None, float]:  # type: ignore[override]
        t, stat, own = LoadSampler.sample()
        for pid in self.pids:
            cpu = _cpu_s(pid)
            if cpu is not None:
                self._last[pid] = cpu  # a reaped process keeps its last reading
            own += self._last.get(pid, 0.0)
        return t, stat, own


#: Why a counted cycle ran on its deadline, from the frames' send times (see
#: :func:`frame_timing`).
MISS_KINDS = ("no_sensor_frame", "vehicle_stalled_mid_burst", "controller_late")
#: What a ``controller_late`` miss coincided with, the first that applies, in this order:
#: a machine stall (the stall probe woke more than :data:`STALL_US` late), a shorter one
#: (more than :data:`SHORT_STALL_US`: enough to cost the controller its deadline's
#: margin), a garbage collection in the controller, the controller on the CPU for most
#: of the cycle (its own work: the receive path, the cycle), the controller ready to run
#: but without a CPU for a good part of it (the run queue: the machine's other work), a
#: frame of it rejected by the receive checks (the set stayed incomplete), another
#: deadline cycle less than two periods and a deadline before it (a knock-on: the
#: station's frame sets still out of step with the bursts after a disturbance); then,
#: from the controller's receive-path trace (:func:`receive_path`): the cycle's frame set
#: began mid-burst (``set_out_of_step``: it waited for the next burst's first frame), a
#: frame it lacked reached the controller's socket only after the deadline
#: (``sent_late``: the vehicle stamped or queued it late), a frame it lacked was in the
#: socket before the deadline and read after the cycle ran (``woken_late``: the
#: controller was woken or given the CPU late, the machine's scheduling); else the
#: controller asleep (no explanation found).
LATE_REASONS = (
    "machine_stall",
    "short_machine_stall",
    "gc",
    "controller_busy",
    "waiting_for_a_cpu",
    "frame_rejected",
    "after_a_miss",
    "set_out_of_step",
    "sent_late",
    "woken_late",
    "asleep",
)
#: The reasons :func:`receive_path` gives from the controller's receive-path trace.
TRACE_REASONS = ("set_out_of_step", "sent_late", "woken_late")
#: :func:`receive_path`'s flag of a deadline cycle that ran while a frame its set lacked
#: was already in the controller's socket (whatever the miss's kind).
IN_SOCKET = "lacked_frame_in_the_socket"
#: A stall probe's wake-up later than this is a ``short_machine_stall``.
SHORT_STALL_US = 500.0
#: A late cycle's window (from the end of the cycle before it) with more thread CPU time
#: than this share of it is ``controller_busy``.
BUSY_SHARE = 0.5
#: ... with more run-queue wait than this share of it, ``waiting_for_a_cpu``.
WAIT_SHARE = 0.25


def frame_timing(
    frames: Frames,
    proto: Protocol,
    window: tuple[float, float],
    late_wall: np.ndarray,
    deadline_s: float,
    period_s: float,
    stalled: np.ndarray | None = None,
    late_flags: dict[str, np.ndarray] | None = None,
) -> dict[str, Any]:
    """Timing of the traffic in the controller's log (``fpev-can run --log``): a received frame
    carries the wall-clock time the controller took it from the bus, a sent one the time of
    the cycle that sent it (a frame dropped as stale its sender's time). Per burst of sensor
    frames (first wheel frame to ACCEL) inside ``window`` (wall clock): its spread, the time
    to the TORQUE_CMD that answers it, its period jitter; and each deadline cycle
    (``late_wall``: when it ended) sorted by cause: ``no_sensor_frame``, no burst began
    within a period plus the deadline before it; ``vehicle_stalled_mid_burst``, the vehicle
    took longer than the deadline to send the burst; ``controller_late``, the burst was on
    the bus in time, the controller did not run the cycle by its deadline (it was off the
    CPU or read late). With ``stalled`` (per deadline cycle: a machine stall before it),
    ``miss_causes_with_a_stall`` counts those per cause;
    ``controller_late_with_a_stale_frame`` counts the controller-late misses whose burst
    had a frame dropped as stale; with ``late_flags[IN_SOCKET]``,
    ``miss_causes_with_the_frame_in_the_socket`` counts per kind the misses whose cycle
    ran with a frame it lacked already in the controller's socket; with ``late_flags`` too (per
    reason of :data:`LATE_REASONS` but the first and the last, per deadline cycle: whether
    it applies), ``controller_late_reasons`` gives each controller-late miss the first
    reason that applies."""
    t, ids = frames.t, frames.can_id
    first, last = t[ids == proto.wheel_ids[0]], t[ids == proto.accel_message.frame_id]
    n = min(len(first), len(last))
    first, last = first[:n], last[:n]
    torque = t[ids == proto.torque_message.frame_id]
    w_a, w_b = window
    inw = (first >= w_a) & (first <= w_b)
    f_in = first[inw]
    idx = np.searchsorted(torque, f_in)
    ok = idx < len(torque)
    s2t = (torque[idx[ok]] - f_in[ok]) * 1e6
    period = np.diff(f_in) * 1e6 - period_s * 1e6 if len(f_in) > 2 else np.zeros(1)
    kinds, with_stall = dict.fromkeys(MISS_KINDS, 0), dict.fromkeys(MISS_KINDS, 0)
    in_socket = dict.fromkeys(MISS_KINDS, 0)
    reasons = dict.fromkeys(LATE_REASONS, 0)
    # a frame the controller dropped as stale (older than the timeout when it took it) is
    # logged at its bus time, before the entry it came after: where the log goes back
    stale_t = np.sort(t[1:][np.diff(t) < 0])
    late_with_stale = 0
    for j, m in enumerate(late_wall):
        k = int(np.searchsorted(first, m, "right")) - 1
        if k < 0 or m - first[k] > period_s + deadline_s:
            kind = "no_sensor_frame"
        elif last[k] - first[k] > deadline_s or last[k] > m:
            kind = "vehicle_stalled_mid_burst"
        else:
            kind = "controller_late"
        kinds[kind] += 1
        if stalled is not None and stalled[j]:
            with_stall[kind] += 1
        if late_flags is not None and IN_SOCKET in late_flags and late_flags[IN_SOCKET][j]:
            in_socket[kind] += 1
        if kind == "controller_late":
            a, b = np.searchsorted(stale_t, [first[k], m])
            late_with_stale += int(b > a)
        if kind == "controller_late" and stalled is not None and late_flags is not None:
            flags = {"machine_stall": stalled, **late_flags}
            why = next(
                (r for r in LATE_REASONS[:-1] if r in flags and flags[r][j]), LATE_REASONS[-1]
            )
            reasons[why] += 1
    out: dict[str, Any] = {"miss_causes": kinds}
    if stalled is not None:
        out["miss_causes_with_a_stall"] = with_stall
    if stalled is not None and late_flags is not None:
        out["controller_late_reasons"] = reasons
    if late_flags is not None and IN_SOCKET in late_flags:
        #: per kind, the misses whose cycle ran while a frame it lacked was already in
        #: the controller's socket (a kind judged by take times, so the controller's)
        out["miss_causes_with_the_frame_in_the_socket"] = in_socket
    #: controller-late misses whose burst had a frame dropped as stale (the station never
    #: had the burst complete): it reached the controller more than the timeout after the
    #: vehicle stamped it (sent late after its stamp, or read late)
    out["controller_late_with_a_stale_frame"] = late_with_stale
    return {
        **out,
        "bursts": int(inw.sum()),
        "burst_spread_us": percentiles((last - first)[inw] * 1e6),
        "sensor_to_torque_us": percentiles(s2t),
        "burst_period_jitter_us": jitter(period),
    }


def receive_path(
    trace: dict[str, np.ndarray],
    run_s: np.ndarray,
    sets: tuple[np.ndarray, np.ndarray],
    late_idx: np.ndarray,
    sensor_ids: list[int],
    deadline_s: float,
    timeout_s: float,
    counted: np.ndarray | None = None,
) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The controller's receive path from its trace (``fpev-loopback``'s probe,
    :data:`~fpev_can.canbus.loopback.TRACE_FIELDS`) beside its cycles (``run_s``: when
    each cycle ran, on the trace's clock; ``sets``: per cycle, the station's own note of
    the set it ran on, :class:`~fpev_can.nodes.latency.CycleNotes`' ``set_began`` and
    ``set_size``; ``late_idx``: the deadline cycles to explain; ``counted``: the cycles
    of the counted window, default all).

    The trace holds every frame the controller read, in the order the station was
    given them, so a set's first frame is the trace's record ``set_began - 1`` and its
    frames are the next ``set_size`` sensor frames (``sensor_ids``, in the order the
    vehicle sends a burst; one the station dropped as stale keeps its place in its
    set); its deadline is ``deadline_s`` after the first of them was read. Per late
    cycle, the :data:`TRACE_REASONS` flags: ``set_out_of_step``, the set began with
    another frame than a burst's first (it waited for the next burst);
    ``sent_late``, a frame the set lacked (its next one) reached the socket (the
    kernel's timestamp) after the deadline; ``woken_late``, such a frame was in the
    socket by the deadline and read after the cycle ran; and :data:`IN_SOCKET`, such a
    frame was in the socket when the cycle ran. And the figures: the hop times of every
    frame not older than ``timeout_s`` when read (stamp to socket; socket to read for
    the frames that arrived while the controller waited in ``recv``: its wake-up; and
    for all), and how many cycles ran
    with a set out of step and how many ran complete but after their deadline (no
    deadline miss, yet late), in how many phases out of step, how many of those began
    with a cycle that ran while a frame it lacked was already in the socket, and how
    many of the station's sets the trace does not hold as noted (``sets_not_traced``,
    0 unless the trace lost frames or the receive checks rejected one inside a set)."""
    all_ids = trace["can_id"].astype(np.int64)
    keep = np.isin(all_ids, sensor_ids)
    ids, read = all_ids[keep], trace["read_s"][keep]
    queued, called, sent = trace["queued_s"][keep], trace["called_s"][keep], trace["sent_s"][keep]
    lo, hi, not_traced = _station_sets(keep, all_ids, *sets)
    has_set = hi > lo
    out_of_step = np.zeros(len(run_s), dtype=bool)
    out_of_step[has_set] = ids[lo[has_set]] != sensor_ids[0]
    by_id = {i: np.flatnonzero(ids == i) for i in sensor_ids}
    flags = {name: np.zeros(len(late_idx), dtype=bool) for name in (*TRACE_REASONS, IN_SOCKET)}
    for n, j in enumerate(late_idx):
        flags["set_out_of_step"][n] = out_of_step[j]
        a, b = int(lo[j]), int(hi[j])
        deadline = read[a] + deadline_s if b > a else run_s[j]
        have = set(ids[a:b].tolist())
        for i in sensor_ids:
            if i in have:
                continue
            rows = by_id[i]
            k = int(np.searchsorted(rows, b))  # its next frame, read after the cycle ran
            if k == len(rows):
                continue
            q = queued[rows[k]]
            if q <= run_s[j]:
                flags[IN_SOCKET][n] = True
            if q > deadline:
                flags["sent_late"][n] = True
            else:
                flags["woken_late"][n] = True
    past = np.zeros(len(run_s), dtype=bool)
    past[has_set] = run_s[has_set] > read[lo[has_set]] + deadline_s
    past &= np.array(
        [set(ids[a:b].tolist()) >= set(sensor_ids) for a, b in zip(lo, hi, strict=True)]
    )
    fresh = read - sent <= timeout_s  # (the stale ones' hops: the stall that made them)
    waiting = (called < queued) & fresh  # it arrived while the controller waited in recv
    window = np.ones(len(run_s), dtype=bool) if counted is None else counted
    # each phase out of step begins after a cycle that ran without part of a burst: were
    # the frames it lacked already in the socket when it ran?
    begins = np.flatnonzero(out_of_step[1:] & ~out_of_step[:-1] & window[1:])
    in_socket = 0
    for j in begins:  # j: the cycle before the phase
        a, b = int(lo[j]), int(hi[j])
        have = set(ids[a:b].tolist())
        for i in sensor_ids:
            rows = by_id[i]
            k = int(np.searchsorted(rows, b))
            if i not in have and k < len(rows) and queued[rows[k]] <= run_s[j]:
                in_socket += 1
                break
    figures = {
        "frames": int(fresh.sum()),
        "stamp_to_socket_us": percentiles((queued - sent)[fresh] * 1e6),
        "socket_to_read_us": percentiles((read - queued)[fresh] * 1e6),
        "wake_up_us": percentiles((read - queued)[waiting] * 1e6),
        "arrived_while_waiting": round(float(waiting.sum() / max(1, fresh.sum())), 3),
        "cycles_out_of_step": int((out_of_step & window).sum()),
        "cycles_with_a_set": int((has_set & window).sum()),
        # ran complete but after its deadline: no deadline miss, yet late
        "complete_cycles_after_the_deadline": int((past & window).sum()),
        "phases_out_of_step": int(len(begins)),
        "phases_begun_with_the_frames_in_the_socket": in_socket,
        "sets_not_traced": not_traced,
    }
    return flags, figures


def _station_sets(
    keep: np.ndarray, ids: np.ndarray, set_began: np.ndarray, set_size: np.ndarray
) -> tuple[np.ndarray, np.ndarray, int]:
    """Per cycle, the rows ``[lo, hi)`` of the kept frames (``keep``: per trace record,
    a sensor frame) that its set took, from the station's notes
    (``set_began``: the number of the set's first frame, counted from 1 over every frame
    the station was given; ``set_size``: its frames, 0 for none); and how many sets with
    frames the trace does not hold so: the first frame not kept, or the rows not as many
    distinct IDs as the set had."""
    kept_before = np.concatenate(([0], np.cumsum(keep)))  # kept records before each one
    size = set_size.astype(np.int64)
    first = np.clip(set_began.astype(np.int64) - 1, 0, len(keep))
    lo = kept_before[first]
    hi = np.minimum(lo + size, int(kept_before[-1]))
    kept_ids = ids[keep]
    has = size > 0
    bad = has & ~np.append(keep, False)[first]
    for j in np.flatnonzero(has & ~bad):
        bad[j] = len(set(kept_ids[lo[j] : hi[j]].tolist())) != size[j]
    return lo, hi, int(bad.sum())


def _machine(samples: list) -> dict[str, Any]:
    """CPUs the node processes and everything else used, first to last sample."""
    if len(samples) < 2 or not samples[0][1] or not samples[-1][1]:
        return {}
    (t0, s0, c0), (t1, s1, c1) = samples[0], samples[-1]
    wall, hz = t1 - t0, os.sysconf("SC_CLK_TCK")
    d = [b - a for a, b in zip(s0, s1, strict=False)]
    busy = (sum(d[:3]) + sum(d[5:8])) / hz
    return {
        "wall_s": round(wall, 2),
        "own_cpus": round((c1 - c0) / wall, 2),
        "machine_busy_cpus": round(busy / wall, 2),
        "others_cpus": round(max(0.0, busy - (c1 - c0)) / wall, 2),
        "steal_cpus": round(d[7] / hz / wall, 3) if len(d) > 7 else None,
    }


def _wait(proc: subprocess.Popen, timeout_s: float, name: str) -> dict[str, Any]:
    """Reap ``proc`` (killed after ``timeout_s``); its exit code and resource use."""
    end = time.monotonic() + timeout_s
    while True:
        pid, status, ru = os.wait4(proc.pid, os.WNOHANG)
        if pid:
            break
        if time.monotonic() > end:
            log.error("%s did not end within %.0f s: killing it", name, timeout_s)
            proc.kill()
            pid, status, ru = os.wait4(proc.pid, 0)
            break
        time.sleep(0.05)
    proc.returncode = os.waitstatus_to_exitcode(status)
    return {
        "exit_code": proc.returncode,
        "cpu_s": round(ru.ru_utime + ru.ru_stime, 3),
        "voluntary_switches": ru.ru_nvcsw,
        "involuntary_switches": ru.ru_nivcsw,
        "max_rss_mb": round(ru.ru_maxrss / 1024, 1),
    }


def _tail(path: Path, chars: int = 2000) -> str:
    try:
        return path.read_text(errors="replace")[-chars:]
    except OSError:
        return ""


def _wait_until_listening(
    channel: str, proc: subprocess.Popen, stderr: Path, timeout_s: float
) -> None:
    """Until the controller's bus is on the channel (its socket file is there)."""
    folder = root_dir() / channel
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if proc.poll() is not None:
            raise TwoProcessError(
                f"the controller process exited ({proc.returncode}) "
                f"before opening {INTERFACE} {channel}:\n{_tail(stderr)}"
            )
        try:
            if any(not e.name.startswith(".") for e in os.scandir(folder)):
                return
        except FileNotFoundError:
            pass
        time.sleep(0.02)
    proc.kill()
    raise TwoProcessError(
        f"the controller did not open {INTERFACE} {channel} within "
        f"{timeout_s:.0f} s:\n{_tail(stderr)}"
    )


def _node_cpus(pin: bool) -> dict[str, list[int] | None]:
    """With ``pin`` and two CPUs or more: the vehicle on the first this process may use,
    the controller on the second; else no pinning."""
    allowed = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    if not pin or len(allowed) < 2:
        return {"controller": None, "vehicle": None}
    return {"controller": [allowed[1]], "vehicle": [allowed[0]]}


def _start(
    cmd: list[str], err: Any, cpus: list[int] | None, env: dict[str, str] | None = None
) -> subprocess.Popen:
    """Start ``cmd`` with stderr to ``err``, pinned to ``cpus`` (None: anywhere), with
    ``env`` added to the environment. The parent pins the child (no ``preexec_fn``: it
    is unsafe beside threads)."""
    proc = subprocess.Popen(
        cmd,
        stdout=subprocess.DEVNULL,
        stderr=err,
        env={**os.environ, **env} if env else None,
    )
    if cpus is not None:
        os.sched_setaffinity(proc.pid, cpus)
    return proc


def _node_commands(
    tmp: Path, channel: str, config: Path | None, duration_s: float, *, realtime: bool
) -> tuple[list[str], list[str]]:
    """The command lines of the controller (``fpev-can run``: summary, cycle notes and
    traffic log into ``tmp``) and of the vehicle (``fpev-can sim`` for ``duration_s``)."""
    base = [sys.executable, "-m", "fpev_can", "-q"]
    common = ["--interface", INTERFACE, "--channel", channel]
    if config is not None:
        common += ["--config", str(config)]
    ctrl_cmd = [
        *base,
        "run",
        *common,
        "--summary",
        str(tmp / "controller.json"),
        "--cycle-notes",
        str(tmp / "cycles.npz"),
        "--log",
        str(tmp / "ctrl.log"),
        *(["--realtime"] * realtime),
    ]
    veh_cmd = [
        *base,
        "sim",
        *common,
        "--duration",
        repr(duration_s),
        "--out",
        str(tmp / "vehicle"),
        *(["--realtime"] * realtime),
    ]
    return ctrl_cmd, veh_cmd


def closed_loop_two_process(
    duration_s: float,
    *,
    config: Path | None = None,
    warmup_s: float = 0.5,
    realtime: bool = False,
    pin: bool = False,
    progress_every_s: float = 10.0,
    startup_timeout_s: float = 60.0,
    keep: Path | None = None,
) -> dict[str, Any]:
    """``fpev-can run`` and ``fpev-can sim`` as two processes on a fresh ``fpev-loopback``
    channel for ``duration_s`` (plus the vehicle's ``warmup_s``, not counted); the
    controller's deadline misses and latency in that window, and what the machine did.

    ``realtime`` passes ``--realtime`` to both (SCHED_FIFO at ``service.rt_priority``,
    locked memory, the controller's CPU affinity, where permitted); ``pin`` puts each
    process on a CPU of its own (:func:`_node_cpus`); ``keep``: copy the nodes' files
    (summary, cycle notes, traffic log, receive-path trace, the vehicle's output, stderr)
    and the stall probe's wake-ups (:meth:`StallProbe.save`) into that directory. Raises
    :class:`TwoProcessError` when a node fails (the files kept all the same).
    """
    with tempfile.TemporaryDirectory(prefix="fpev-bench-2p-") as tmp_name:
        tmp = Path(tmp_name)
        channel = f"bench-{os.getpid()}-{next(_RUNS)}"
        ctrl_cmd, veh_cmd = _node_commands(
            tmp, channel, config, warmup_s + duration_s, realtime=realtime
        )
        cpus = _node_cpus(pin)
        log.info(
            "%s: %s and %s on %s %s, %.0f s + %.1f s warm-up",
            KEY,
            "fpev-can run",
            "fpev-can sim",
            INTERFACE,
            channel,
            duration_s,
            warmup_s,
        )
        load_before = loadavg()
        wall_minus_mono = time.time() - time.perf_counter()
        probe = StallProbe(realtime)
        try:
            samples, use = _run_nodes(
                ctrl_cmd,
                veh_cmd,
                channel,
                cpus,
                probe,
                tmp,
                startup_timeout_s + warmup_s + duration_s + 30,
                startup_timeout_s,
                progress_every_s,
            )
        finally:
            if keep is not None:
                shutil.copytree(tmp, keep, dirs_exist_ok=True)
                probe.save(keep / "stall_probe.npz")
                log.info("%s: the nodes' files kept in %s", KEY, keep)
        notes = CycleNotes.load(tmp / "cycles.npz")
        vehicle = json.loads((tmp / "vehicle" / "vehicle_summary.json").read_text())
        controller = json.loads((tmp / "controller.json").read_text())
        frames, _report = read_log(tmp / "ctrl.log")
        trace = {k: np.asarray(v) for k, v in read_trace(tmp / TRACE_FILE).items()}
    result = _figures(
        notes, vehicle, controller, use, samples, probe, warmup_s, load_before, realtime, cpus
    )
    # the log's times are time.time(), the notes' CLOCK_MONOTONIC: one offset for both
    t_a, t_b = vehicle["started_s"] + warmup_s, vehicle["ended_s"]
    t = notes["cycle_end_s"]
    late_idx = np.flatnonzero((notes["late"] > 0) & (t >= t_a) & (t <= t_b))
    late = t[late_idx]
    gc_during, busy, waiting, rejected = late_cycle_notes(notes, late_idx)
    result["controller_gc"] = gc_figures(notes, t_a, t_b, late_idx)
    # how often a stall precedes any moment at all: a miss "with a stall" is a
    # coincidence as often as this, whatever caused it
    grid = np.linspace(t_a, t_b, 2000)
    result["stall_base_rate"] = {
        "machine_stall": round(float(probe.stalled(grid, STALL_US).mean()), 3),
        "short_machine_stall": round(float(probe.stalled(grid, SHORT_STALL_US).mean()), 3),
    }
    setup = load_setup(config)
    cfg, proto = setup.cfg, setup.protocol
    timeout_s = cfg.service.timeout_cycles * cfg.estimator.sample_time_s
    # when each cycle ran (its end less its latency), on the trace's clock (perf_counter)
    lat = np.zeros(len(t))
    lat[: min(len(t), len(notes["latency_us"]))] = notes["latency_us"][: len(t)] * 1e-6
    trace_flags, result["receive_path"] = receive_path(
        trace,
        t - lat,
        (notes["set_began"], notes["set_size"]),
        late_idx,
        proto.sensor_ids,
        cfg.service.deadline_s,
        timeout_s,
        counted=(t >= t_a) & (t <= t_b),
    )
    wait_us = np.diff(notes["cycle_wait_s"])[((t >= t_a) & (t <= t_b))[1:]] * 1e6
    result["controller_run_queue_wait_us"] = percentiles(wait_us)
    result.update(
        frame_timing(
            frames,
            proto,
            # a burst the vehicle sent by t_b is taken within the timeout (else dropped
            # as stale and logged at its sending time)
            (t_a + wall_minus_mono, t_b + wall_minus_mono + timeout_s),
            late + wall_minus_mono,
            cfg.service.deadline_s,
            cfg.estimator.sample_time_s,
            probe.stalled(late, STALL_US),
            {
                "short_machine_stall": probe.stalled(late, SHORT_STALL_US),
                "gc": gc_during,
                "controller_busy": busy,
                "waiting_for_a_cpu": waiting,
                "frame_rejected": rejected,
                "after_a_miss": np.r_[
                    False, np.diff(late) < 2 * cfg.estimator.sample_time_s + cfg.service.deadline_s
                ],
                **trace_flags,
            },
        )
    )
    return result


def late_cycle_notes(
    notes: dict[str, np.ndarray], late_idx: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per late cycle (``late_idx`` into the notes): whether a collection in the
    controller overlapped it (from the end of the cycle before it to its own end),
    whether the controller's thread was on the CPU for more than :data:`BUSY_SHARE` of
    that span, whether it waited in the run queue for more than :data:`WAIT_SHARE` of
    it, and whether the receive checks rejected a frame in it."""
    t, cpu, wait = notes["cycle_end_s"], notes["cycle_cpu_s"], notes["cycle_wait_s"]
    prev = np.maximum(late_idx - 1, 0)
    a, b = t[prev], t[late_idx]
    g0, g1 = notes["gc_start_s"], notes["gc_end_s"]  # in time order, one at a time
    # a collection overlaps [a, b] if it began before b and ended after a
    gc_during = np.searchsorted(g0, b) > np.searchsorted(g1, a, "right")
    span = np.maximum(b - a, 1e-9)
    busy = (cpu[late_idx] - cpu[prev]) / span > BUSY_SHARE
    waiting = (wait[late_idx] - wait[prev]) / span > WAIT_SHARE
    rejected = notes["rejected"][late_idx] > notes["rejected"][prev]
    return gc_during, busy, waiting, rejected


def gc_figures(
    notes: dict[str, np.ndarray], t_a: float, t_b: float, late_idx: np.ndarray
) -> dict[str, Any]:
    """The controller's collections in the counted window: how many of each generation,
    their durations, and how many late cycles one overlapped."""
    g0, g1, gen = notes["gc_start_s"], notes["gc_end_s"], notes["gc_generation"]
    inw = (g0 >= t_a) & (g0 <= t_b)
    us = (g1 - g0)[inw] * 1e6
    gc_during = late_cycle_notes(notes, late_idx)[0]
    return {
        "collections": int(inw.sum()),
        "by_generation": [int((gen[inw] == g).sum()) for g in (0, 1, 2)],
        "duration_us": percentiles(us) if len(us) else None,
        "total_ms": round(float(us.sum()) / 1e3, 3),
        "late_cycles_with_a_collection": int(gc_during.sum()),
    }


def _run_nodes(
    ctrl_cmd: list[str],
    veh_cmd: list[str],
    channel: str,
    cpus: dict[str, list[int] | None],
    probe: StallProbe,
    tmp: Path,
    vehicle_timeout_s: float,
    startup_timeout_s: float,
    progress_every_s: float,
) -> tuple[list, dict[str, dict]]:
    """Start the controller, once it is on the channel the vehicle; wait for the vehicle
    to end, stop the controller (SIGTERM). The load samples and each process's resource
    use; :class:`TwoProcessError` with its stderr when one failed."""
    with open(tmp / "controller.err", "wb") as ctrl_err, open(tmp / "vehicle.err", "wb") as veh_err:
        # the receive-path probe in the controller's bus (fpev-loopback's trace)
        ctrl = _start(ctrl_cmd, ctrl_err, cpus["controller"], {TRACE_ENV: str(tmp / TRACE_FILE)})
        veh = None
        sampler = None
        try:
            _wait_until_listening(channel, ctrl, tmp / "controller.err", startup_timeout_s)
            veh = _start(veh_cmd, veh_err, cpus["vehicle"])
            sampler = _TreeSampler(
                [ctrl.pid, veh.pid],
                progress=lambda s: log.info("%s: %.0f s", KEY, s),
                progress_every_s=progress_every_s,
            )
            sampler.start()
            probe.start()
            use = {"vehicle": _wait(veh, vehicle_timeout_s, "vehicle")}
            sampler.stop()
            probe.stop()
            ctrl.send_signal(signal.SIGTERM)
            use["controller"] = _wait(ctrl, 30.0, "controller")
        finally:
            if sampler is not None:
                sampler.stop()
            probe.stop()
            for p in (veh, ctrl):
                if p is not None and p.returncode is None and p.poll() is None:
                    p.kill()
                    p.wait()
    for name in ("vehicle", "controller"):
        if use[name]["exit_code"] != 0:
            raise TwoProcessError(
                f"the {name} process exited {use[name]['exit_code']}:\n{_tail(tmp / f'{name}.err')}"
            )
    return sampler.samples, {"controller": use["controller"], "vehicle": use["vehicle"]}


def _figures(
    notes: dict[str, np.ndarray],
    vehicle: dict,
    controller: dict,
    use: dict[str, dict],
    samples: list,
    probe: StallProbe,
    warmup_s: float,
    load_before: list[float],
    realtime: bool,
    cpus: dict[str, list[int] | None],
) -> dict[str, Any]:
    """The figures over the counted window: the vehicle's cycles after its warm-up."""
    t_a, t_b = vehicle["started_s"] + warmup_s, vehicle["ended_s"]
    t, late = notes["cycle_end_s"], notes["late"]
    lat = notes["latency_us"][: len(t)]
    inside = (t >= t_a) & (t <= t_b)
    miss_abs = t[inside & (late > 0)]
    miss_t = miss_abs - t_a
    wall = t_b - t_a
    for name in use:
        use[name]["cpu_fraction_of_window"] = (
            round(use[name]["cpu_s"] / wall, 3) if wall > 0 else None
        )
    return {
        "transport": INTERFACE,
        "duration_s": round(wall, 3),
        "cycles": int(inside.sum()),
        "deadline_misses": int(late[inside].sum()),
        "latency_us": percentiles(lat[inside[: len(lat)]]),
        "vehicle_cycles": vehicle["cycles"],
        "vehicle_overruns": vehicle["overruns"],
        "vehicle_max_lag_us": round(vehicle["max_lag_s"] * 1e6, 1),
        "torque_frames_applied": vehicle["torque_frames"],
        "torque_rejected": vehicle["torque_rejected"],
        "controller_frames_rx": controller["frames_rx"],
        "crc_errors": controller["crc_errors"],
        "counter_errors": controller["counter_errors"],
        "deadline_cycles_outside_window": int(late[~inside].sum()),
        "warmup_s": warmup_s,
        "scheduling": "SCHED_FIFO (--realtime)" if realtime else "SCHED_OTHER",
        "cpus": cpus,
        "processes": use,
        "miss_times_s": [round(float(x), 4) for x in miss_t[:200]],
        "miss_seconds_histogram": np.bincount(miss_t.astype(int), minlength=int(wall) + 1).tolist()
        if len(miss_t)
        else [],
        "machine": {**_machine(samples), "loadavg_before": load_before, "loadavg_after": loadavg()},
        "misses_by_machine_load": misses_by_load(samples, miss_abs, t_a, t_b),
        "machine_stalls": probe.result(t_a, t_b, miss_abs, stall_us=STALL_US),
    }
