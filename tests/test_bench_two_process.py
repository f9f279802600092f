"""The two-process closed-loop benchmark: ``fpev-can run`` and ``fpev-can sim`` over
fpev-loopback. Short runs, checked for consistent figures, never for wall-clock values."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from fpev_can.bench.machine import StallProbe
from fpev_can.bench.two_process import (
    KEY,
    STALL_US,
    TwoProcessError,
    closed_loop_two_process,
)
from fpev_can.canbus.loopback import INTERFACE, ROOT_ENV

PCT = ("p50", "p99", "p999", "max")


@pytest.fixture(autouse=True)
def loopback_root(monkeypatch):
    # a short folder: a Unix socket's path has at most 107 bytes
    with tempfile.TemporaryDirectory(prefix="lb", dir="/tmp") as tmp:
        monkeypatch.setenv(ROOT_ENV, str(Path(tmp) / "lb"))
        yield


@pytest.fixture(scope="module")
def short_run():
    return closed_loop_two_process(1.0, warmup_s=0.1)


def test_short_run_gives_consistent_figures(short_run):
    r = short_run
    assert r["transport"] == INTERFACE and r["scheduling"] == "SCHED_OTHER"
    assert r["vehicle_cycles"] == 1100  # (1.0 + 0.1) s at 1 kHz: what the vehicle ran
    assert r["duration_s"] > 0 and r["cycles"] > 0
    assert isinstance(r["deadline_misses"], int) and 0 <= r["deadline_misses"] <= r["cycles"]
    lat = r["latency_us"]
    assert lat["n"] == r["cycles"]
    assert 0 < lat["p50"] <= lat["p99"] <= lat["p999"] <= lat["max"]
    assert r["torque_frames_applied"] > 0 and r["torque_rejected"] == 0
    assert r["crc_errors"] == 0
    assert r["controller_frames_rx"] >= 5 * 1100  # four wheels and ACCEL every cycle
    assert len(r["miss_times_s"]) == min(200, r["deadline_misses"])
    assert sum(r["miss_seconds_histogram"]) == r["deadline_misses"]
    split = r["misses_by_machine_load"]
    assert split["quiet_misses"] + split["loaded_misses"] <= r["deadline_misses"]
    for name in ("controller", "vehicle"):
        p = r["processes"][name]
        assert p["exit_code"] == 0 and p["cpu_s"] > 0 and p["max_rss_mb"] > 0
    stalls = r["machine_stalls"]
    assert 0 <= stalls["misses_with_a_stall"] <= r["deadline_misses"]
    for cpu in stalls["per_cpu"].values():
        assert cpu["wake_late_us"]["n"] > 0 and cpu["stalls"] >= 0
    assert r["machine"]["others_cpus"] >= 0
    assert sum(r["miss_causes"].values()) == r["deadline_misses"]
    assert sum(r["miss_causes_with_a_stall"].values()) == r["machine_stalls"]["misses_with_a_stall"]
    # every controller-late miss has one reason; the collections were counted
    assert sum(r["controller_late_reasons"].values()) == r["miss_causes"]["controller_late"]
    assert (
        r["controller_late_reasons"]["machine_stall"]
        == (r["miss_causes_with_a_stall"]["controller_late"])
    )
    g = r["controller_gc"]
    assert g["collections"] == sum(g["by_generation"]) >= 0
    assert (
        0.0
        <= r["stall_base_rate"]["machine_stall"]
        <= r["stall_base_rate"]["short_machine_stall"]
        <= 1.0
    )
    assert 990 <= r["bursts"] <= 1100  # the 1,000 counted cycles, and warm-up ones if late
    s2t = r["sensor_to_torque_us"]
    assert 0 < s2t["p50"] <= s2t["p99"] <= s2t["max"] and s2t["n"] > 0
    json.dumps(r)  # JSON-ready


def test_bench_only_runs_the_two_process_loop(tmp_path):
    out = tmp_path / "b.json"
    env = dict(os.environ, TMPDIR=str(tmp_path))
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "fpev_can",
            "bench",
            "--only",
            KEY,
            "--duration",
            "0.5",
            "--json",
            str(out),
            "--keep",
            str(tmp_path / "kept"),
        ],
        check=False,
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    r = json.loads(out.read_text())
    assert r[KEY]["vehicle_cycles"] == 1000  # 0.5 s + the 0.5 s warm-up
    # --keep: the nodes' files, as the bench read them, and the stall probe's wake-ups
    import numpy as np

    from fpev_can.canbus.loopback import read_trace
    from fpev_can.nodes.latency import CycleNotes

    kept = tmp_path / "kept"
    notes = CycleNotes.load(kept / "cycles.npz")
    assert len(notes["cycle_end_s"]) >= r[KEY]["cycles"]
    assert len(read_trace(kept / "rx_trace.bin")["read_s"]) >= r[KEY]["controller_frames_rx"]
    assert (kept / "ctrl.log").stat().st_size > 0
    assert (kept / "vehicle" / "vehicle_summary.json").is_file()
    with np.load(kept / "stall_probe.npz") as probe:
        assert probe.files and all(len(probe[k]) > 500 for k in probe.files)
    assert "closed_loop" not in r and "codec_us_per_cycle" not in r and "stream" not in r
    assert r["met"]["closed_loop_two_process.deadline_misses"] is not None
    assert r["met"]["closed_loop_two_process.latency_us.p99"] is not None
    assert r["met"]["closed_loop.deadline_misses"] is None
    assert "closed loop, two processes over fpev-loopback" in proc.stdout
    assert "codec, us per cycle" not in proc.stdout


def test_bench_only_refuses_unknown_names():
    proc = subprocess.run(
        [sys.executable, "-m", "fpev_can", "bench", "--only", "closed_loop,warp_drive"],
        capture_output=True,
        text=True,
        check=False,
        timeout=60,
    )
    assert proc.returncode == 2
    assert "'warp_drive'" in proc.stderr and KEY in proc.stderr


def test_a_node_that_fails_is_reported_with_its_error(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("estimator: {sample_time_s: -1}\n")
    with pytest.raises(
        TwoProcessError, match=r"controller process exited \(2\)(.|\n)*estimator.sample_time_s"
    ):
        closed_loop_two_process(0.2, config=bad, startup_timeout_s=60)


def test_stall_probe_counts_late_wake_ups_and_the_misses_they_explain():
    probe = StallProbe(realtime=False)
    cpu = next(iter(probe.late))
    # wake-ups due every ms from t = 10 s; one 3 ms stall due at 10.050 s
    for k in range(100):
        probe.at[cpu].append(10.0 + k * 1e-3)
        probe.late[cpu].append(3000.0 if k == 50 else 40.0)
    misses = [10.0515, 10.090]  # the first during the stall, the second long after it
    import numpy as np

    res = probe.result(10.0, 10.1, np.array(misses), stall_us=STALL_US)
    assert res["per_cpu"][str(cpu)]["stalls"] == 1
    assert res["per_cpu"][str(cpu)]["wake_late_us"]["max"] == 3000.0
    assert res["misses_with_a_stall"] == 1


def test_frame_timing_sorts_the_misses_by_what_the_frames_show():
    import numpy as np

    from fpev_can.bench.two_process import MISS_KINDS, frame_timing
    from fpev_can.commands._helpers import default_config
    from fpev_can.logio import Frames
    from fpev_can.nodes.setup import load_protocol

    cfg = default_config(None)
    proto = load_protocol(cfg)
    period, deadline = 1e-3, cfg.service.deadline_s
    rows = []  # (time, id): bursts every ms from t = 100 s, each answered 0.2 ms later
    for k in range(20):
        if k == 10:
            continue  # the vehicle sent nothing in cycle 10
        t0 = 100.0 + k * period
        spread = 0.9e-3 if k == 5 else 50e-6  # burst 5: the vehicle stalled mid-burst
        ids = proto.sensor_ids
        for j, fid in enumerate(ids):
            rows.append((t0 + spread * j / (len(ids) - 1), fid))
        rows.append((t0 + spread + 150e-6, proto.torque_message.frame_id))
    rows.sort()
    frames = Frames.allocate(len(rows))
    frames.t[:] = [r[0] for r in rows]
    frames.can_id[:] = [r[1] for r in rows]
    late = np.array(
        [
            100.0 + 5 * period + deadline + 1e-5,  # burst 5, still arriving
            100.0 + 10 * period + deadline + 1e-5,  # nothing since burst 9
            100.0 + 15 * period + deadline + 1e-5,
        ]
    )  # burst 15 was complete
    r = frame_timing(
        frames, proto, (100.0, 100.1), late, deadline, period, stalled=np.array([False, True, True])
    )
    assert "miss_causes_with_the_frame_in_the_socket" not in r  # no trace, no figure
    in_socket = {"lacked_frame_in_the_socket": np.array([True, False, True])}
    r_socket = frame_timing(
        frames, proto, (100.0, 100.1), late, deadline, period, late_flags=in_socket
    )
    assert r_socket["miss_causes_with_the_frame_in_the_socket"] == {
        "no_sensor_frame": 0,
        "vehicle_stalled_mid_burst": 1,  # the rest of burst 5 sat in the socket
        "controller_late": 1,
    }
    assert r["miss_causes"] == {
        "no_sensor_frame": 1,
        "vehicle_stalled_mid_burst": 1,
        "controller_late": 1,
    }
    assert r["miss_causes_with_a_stall"] == {
        "no_sensor_frame": 1,
        "vehicle_stalled_mid_burst": 0,
        "controller_late": 1,
    }
    assert set(r["miss_causes"]) == set(MISS_KINDS)
    assert r["bursts"] == 19
    assert r["burst_spread_us"]["max"] == pytest.approx(900.0)
    assert r["sensor_to_torque_us"]["p50"] == pytest.approx(200.0)


def test_late_cycle_notes_tell_gc_busy_and_waiting_apart():
    """Each late cycle's window (from the cycle before it): a collection overlapping it,
    the thread's CPU share, its run-queue wait share; the reasons follow that order."""
    import numpy as np

    from fpev_can.bench.two_process import LATE_REASONS, gc_figures, late_cycle_notes

    ms = 1e-3
    notes = {
        "cycle_end_s": np.array([0.0, 1.0, 2.0, 3.0, 4.0, 5.0]) * ms,
        "cycle_cpu_s": np.array([0.0, 0.1, 0.9, 1.0, 1.1, 1.2]) * ms,  # cycle 2: busy
        "cycle_wait_s": np.array([0.0, 0.0, 0.0, 0.0, 0.6, 0.6]) * ms,  # cycle 4: waited
        "rejected": np.array([0.0, 0.0, 0.0, 0.0, 0.0, 1.0]),  # cycle 5: a frame rejected
        "gc_start_s": np.array([0.5, 2.9]) * ms,  # overlaps cycles 1 and 3
        "gc_end_s": np.array([0.6, 2.95]) * ms,
        "gc_generation": np.array([0.0, 2.0]),
    }
    late_idx = np.array([1, 2, 3, 4, 5])
    gc_during, busy, waiting, rejected = late_cycle_notes(notes, late_idx)
    assert gc_during.tolist() == [True, False, True, False, False]
    assert busy.tolist() == [False, True, False, False, False]
    assert waiting.tolist() == [False, False, False, True, False]
    assert rejected.tolist() == [False, False, False, False, True]
    g = gc_figures(notes, 0.0, 5 * ms, late_idx)
    assert g["collections"] == 2 and g["by_generation"] == [1, 0, 1]
    assert g["late_cycles_with_a_collection"] == 2
    assert g["duration_us"]["max"] == pytest.approx(100.0)
    assert LATE_REASONS[0] == "machine_stall" and LATE_REASONS[-1] == "asleep"


def test_cycle_notes_record_collections_cpu_and_wait(tmp_path):
    import gc
    from types import SimpleNamespace

    from fpev_can.nodes.latency import CycleNotes

    notes = CycleNotes()
    st = SimpleNamespace(stats=SimpleNamespace(deadline_cycles=0), ran_set_began=1, ran_set_size=5)
    notes(st)
    notes.start_gc_notes()
    gc.collect(1)
    st.stats.deadline_cycles = 1
    st.ran_set_began, st.ran_set_size = 6, 3
    notes(st)
    import array

    notes.save(tmp_path / "n.npz", array.array("d", [10.0, 20.0]))
    assert notes._on_gc not in gc.callbacks  # saved: no longer noting
    back = CycleNotes.load(tmp_path / "n.npz")
    assert back["late"].tolist() == [0.0, 1.0]
    assert back["gc_generation"].tolist() == [1.0]
    assert back["gc_start_s"][0] <= back["gc_end_s"][0] <= back["cycle_end_s"][1]
    assert back["cycle_cpu_s"][1] >= back["cycle_cpu_s"][0] > 0.0
    assert back["cycle_wait_s"][1] >= back["cycle_wait_s"][0] >= 0.0
    assert back["rejected"].tolist() == [0.0, 0.0]  # a station without receive checks
    assert back["set_began"].tolist() == [1.0, 6.0] and back["set_size"].tolist() == [5.0, 3.0]


def test_controller_late_misses_get_the_first_reason_that_applies():
    import numpy as np

    from fpev_can.bench.two_process import LATE_REASONS, frame_timing
    from fpev_can.commands._helpers import default_config
    from fpev_can.logio import Frames
    from fpev_can.nodes.setup import load_protocol

    cfg = default_config(None)
    proto = load_protocol(cfg)
    period, deadline = 1e-3, cfg.service.deadline_s
    rows = []
    for k in range(24):  # complete bursts every ms: every deadline cycle is controller-late
        t0 = 100.0 + k * period
        rows += [(t0 + 1e-5 * j, fid) for j, fid in enumerate(proto.sensor_ids)]
    frames = Frames.allocate(len(rows))
    frames.t[:] = [r[0] for r in rows]
    frames.can_id[:] = [r[1] for r in rows]
    late = np.array([100.0 + 2 * k * period + deadline + 1e-5 for k in range(11)])

    def only(*at: int) -> np.ndarray:
        return np.array([k in at for k in range(len(late))])

    r = frame_timing(
        frames,
        proto,
        (100.0, 100.1),
        late,
        deadline,
        period,
        stalled=only(0),
        late_flags={
            "short_machine_stall": only(0, 1),
            "gc": only(1, 2),
            "controller_busy": only(2, 3),
            "waiting_for_a_cpu": only(3, 4),
            "frame_rejected": only(4, 5),
            "after_a_miss": only(5, 6),
            "set_out_of_step": only(6, 7),
            "sent_late": only(7, 8),
            "woken_late": only(8, 9),
        },
    )
    assert r["miss_causes"]["controller_late"] == 11
    assert r["controller_late_reasons"] == dict.fromkeys(LATE_REASONS, 1)
    assert r["controller_late_with_a_stale_frame"] == 0
    # a wheel frame of burst 3 dropped as stale: logged at its bus time, back in time
    rows.insert(len(proto.sensor_ids) * 3, (100.0 + 2 * period + 1e-5, proto.sensor_ids[1]))
    frames = Frames.allocate(len(rows))
    frames.t[:] = [r[0] for r in rows]
    frames.can_id[:] = [r[1] for r in rows]
    r = frame_timing(frames, proto, (100.0, 100.1), late, deadline, period)
    assert r["controller_late_with_a_stale_frame"] == 1


def _trace(rows: list[tuple[int, float, float, float, float]]) -> dict:
    """A receive-path trace from (ID, sent, queued, called, read) rows, in read order."""
    import numpy as np

    cols = list(zip(*rows, strict=True))
    return {
        "can_id": np.array(cols[0], dtype=float),
        "sent_s": np.array(cols[1]),
        "queued_s": np.array(cols[2]),
        "called_s": np.array(cols[3]),
        "read_s": np.array(cols[4]),
    }


def test_receive_path_tells_a_set_out_of_step_a_late_sender_and_a_late_wake_up_apart():
    """Bursts of A, B, C; a cycle's set is what was read since the cycle before ran; each
    late cycle gets the hop that lost the time (times in ms)."""
    import numpy as np

    from fpev_can.bench.two_process import receive_path

    A, B, C = 0x10, 0x11, 0x18
    ms = 1e-3
    rows = [  # (ID, sent, queued, called, read) in read order
        (A, 0.000, 0.002, -0.100, 0.020),  # burst 0: in step, complete, cycle 0 after C
        (B, 0.010, 0.012, 0.021, 0.030),
        (C, 0.020, 0.022, 0.031, 0.040),
        (A, 1.000, 1.002, 0.050, 1.020),  # burst 1: C reaches the socket 1.28 ms after its
        (B, 1.010, 1.012, 1.021, 1.030),  # stamp: cycle 1 runs on its deadline (1.82)
        (A, -4.0, -3.9, 1.830, 2.305),  # an A 6 ms old: dropped stale, in no set
        (C, 1.020, 2.300, 1.830, 2.310),  # ... and C, burst 1's late rest: in no set
        (A, 3.000, 3.002, 2.320, 3.020),  # cycle 2 runs on burst 3's A and B (in time)
        (B, 3.010, 3.012, 3.021, 3.030),  # while its C is in the socket
        (C, 3.020, 3.022, 3.031, 3.040),  # cycle 3: only C (out of step), on its deadline
        (A, 4.000, 4.002, 3.860, 4.020),  # cycle 4: in step; B and C queued in time, the
        (B, 4.010, 4.032, 4.021, 4.850),  # controller (in recv) woken 0.8 ms late, reads B,
        (C, 4.020, 4.042, 4.855, 4.856),  # runs the cycle on its deadline, then reads C
    ]
    cols = list(zip(*rows, strict=True))
    trace = {
        name: np.array(col, dtype=float) * (1.0 if name == "can_id" else ms)
        for name, col in zip(
            ("can_id", "sent_s", "queued_s", "called_s", "read_s"), cols, strict=True
        )
    }
    runs = np.array([0.041, 1.825, 3.031, 3.850, 4.851]) * ms
    # the station's notes: each set's first frame (numbered from 1 over every frame it
    # was given, the stale one too) and its size
    sets = (np.array([1, 4, 8, 10, 11]), np.array([3, 2, 2, 1, 2]))

    def path(trace, runs, late_idx, counted=None, sets=sets):
        return receive_path(trace, runs, sets, late_idx, [A, B, C], 0.8 * ms, 5 * ms, counted)

    flags, fig = path(trace, runs, np.array([1, 3, 4]))
    assert fig["frames"] == len(rows) - 1
    assert fig["cycles_out_of_step"] == 1 and fig["cycles_with_a_set"] == 5
    assert fig["complete_cycles_after_the_deadline"] == 0  # each late one lacked a frame
    assert flags["set_out_of_step"].tolist() == [False, True, False]
    # cycle 1 lacked C, queued after its deadline; cycle 3's next A and B came after its
    assert flags["sent_late"].tolist() == [True, True, False]
    assert flags["woken_late"].tolist() == [False, False, True]
    assert flags["lacked_frame_in_the_socket"].tolist() == [False, False, True]
    assert fig["wake_up_us"]["max"] == pytest.approx(818.0)  # B of burst 4
    assert fig["wake_up_us"]["n"] == 6  # the frames that came while it waited in recv
    assert fig["stamp_to_socket_us"]["max"] == pytest.approx(1280.0)
    # one phase out of step (cycle 3), after cycle 2, which ran while its C was queued
    assert fig["phases_out_of_step"] == 1
    assert fig["phases_begun_with_the_frames_in_the_socket"] == 1
    assert fig["sets_not_traced"] == 0
    late_c = trace["queued_s"].copy()
    late_c[9] = 3.035 * ms  # C of burst 3 queued after cycle 2 ran (3.031)
    fig = path({**trace, "queued_s": late_c}, runs, np.array([1]))[1]
    assert fig["phases_begun_with_the_frames_in_the_socket"] == 0
    # cycle 2 run at 3.84 on burst 3's A, B and C: complete, after its deadline (its A
    # read at 3.02); cycle 3 then on none
    later = runs.copy()
    later[2] = 3.84 * ms
    fig = path(trace, later, np.array([1]), sets=(sets[0], np.array([3, 2, 3, 0, 2])))[1]
    assert fig["complete_cycles_after_the_deadline"] == 1
    counted = np.array([True, True, False, False, True])
    assert path(trace, runs, np.array([1]), counted)[1]["cycles_out_of_step"] == 0


def _drive_station(seed: int, cycles: int = 400):
    """A real station fed a simulated vehicle's bursts, disturbed at random: a burst cut
    after some frames (the rest arrives after the deadline cycle, or never: lost), a
    burst's frame dropped as stale, the next burst's frames before the deadline (a frame
    the set already has runs it early), a deadline cycle between bursts. Gives the trace
    the bench would see (every frame given to the station, in order), the station's cycle
    notes, and per cycle the frame numbers of the set it ran on as its public state showed
    them (``pending`` before and after each call)."""
    import random

    import numpy as np

    from fpev_can.config import load_config
    from fpev_can.nodes.latency import CycleNotes
    from fpev_can.nodes.setup import Setup, load_protocol
    from fpev_can.nodes.station import ControllerStation
    from fpev_can.nodes.vehicle import VehicleStation

    rng = random.Random(seed)
    p = load_protocol(load_config())
    st, vs = ControllerStation(Setup(p)), VehicleStation(Setup(p))
    tq_id = p.torque_message.frame_id
    notes = CycleNotes()
    rows: list[tuple[int, float]] = []  # (ID, age when read), one per frame given
    members: list[int] = []  # frame numbers in the pending set
    ran_on: list[list[int]] = []  # per cycle
    held: list = []
    kinds = dict.fromkeys(("cut", "lost", "stale", "early", "deadline"), 0)

    def give(cid: int, data: bytes, stale: bool = False) -> list:
        rows.append((cid, 1.0 if stale else 0.0))
        n = len(rows)
        before, cyc = set(st.pending), st.stats.cycles
        if stale:  # it keeps its place in the set, and never runs a cycle
            st.drop_stale(cid)
            assert st.stats.cycles == cyc
            if cid in st.pending and cid not in before:
                members.append(n)
            return []
        out = st.on_frame(cid, data)
        if st.stats.cycles != cyc:
            if cid in st.pending:  # it ran the pending set early and began the next
                ran_on.append(members[:])
                members[:] = [n]
            else:  # it completed the set
                ran_on.append([*members, n])
                members.clear()
            notes(st)
        elif cid in st.pending and cid not in before:
            members.append(n)
        return out

    def deadline() -> list:
        out = st.on_deadline()
        ran_on.append(members[:])
        members.clear()
        notes(st)
        return out

    for _ in range(cycles):
        frames = vs.sensor_frames()
        now, later = held + frames, []
        held = []
        r = rng.random()
        if r < 0.08:  # cut mid-burst: the rest after the deadline cycle (or lost)
            cut = rng.randrange(1, len(now))
            now, later = now[:cut], now[cut:]
            kinds["cut"] += 1
        elif r < 0.12:  # one frame lost
            del now[rng.randrange(len(now))]
            kinds["lost"] += 1
        out: list = []
        stale_at = rng.randrange(len(now)) if rng.random() < 0.04 else -1
        kinds["stale"] += stale_at >= 0
        for i, (cid, data) in enumerate(now):
            out += give(cid, data, stale=i == stale_at)
        early = rng.random() < 0.05
        if not any(cid == tq_id for cid, _ in out) and not early:
            out += deadline()
            kinds["deadline"] += 1
        kinds["early"] += early
        if later and rng.random() < 0.8:
            held = later  # the late rest, before the next burst
        for cid, data in out:
            vs.on_frame(cid, data)
        if rng.random() < 0.03:
            deadline()  # a timer cycle between bursts
    ids = np.array([cid for cid, _ in rows], dtype=float)
    read = np.arange(1, len(rows) + 1) * 1e-5
    age = np.array([a for _, a in rows])
    trace = {
        "can_id": ids,
        "sent_s": read - age,
        "queued_s": read,
        "called_s": read,
        "read_s": read,
    }
    return p, st, trace, notes, ran_on, kinds


@pytest.mark.parametrize("seed", range(6))
def test_the_bench_takes_each_cycle_s_frame_set_from_the_station(seed):
    """The bench's frame sets are the station's own (its cycle notes), whatever the set
    rule decided: partial bursts, deadline cycles, early runs on a repeated ID, the late
    rest of a cut burst, lost frames, and stale ones (which keep their place in a set)."""
    import numpy as np

    from fpev_can.bench.two_process import _station_sets

    p, st, trace, notes, ran_on, kinds = _drive_station(seed)
    assert all(n > 0 for n in kinds.values()), kinds
    assert len(ran_on) == st.stats.cycles == len(notes.set_size)
    keep = np.isin(trace["can_id"].astype(np.int64), p.sensor_ids)
    began = np.frombuffer(notes.set_began, dtype=float)
    size = np.frombuffer(notes.set_size, dtype=float)
    lo, hi, not_traced = _station_sets(keep, trace["can_id"].astype(np.int64), began, size)
    numbers = np.flatnonzero(keep) + 1  # each kept record's frame number
    assert [numbers[a:b].tolist() for a, b in zip(lo, hi, strict=True)] == ran_on
    assert not_traced == 0
    stale = np.flatnonzero(trace["read_s"] - trace["sent_s"] > 0.5) + 1
    assert set(stale.tolist()) & {n for s in ran_on for n in s}  # stale frames in sets
    # the disturbances took the rule through its cases: partial sets, and sets that
    # did not begin with the burst's first frame
    assert any(0 < len(s) < len(p.sensor_ids) for s in ran_on)
    first = [int(trace["can_id"][s[0] - 1]) for s in ran_on if s]
    assert any(f != p.sensor_ids[0] for f in first)
    # ... and sensor frames it took as a burst's late rest, in no set
    in_sets = {n for s in ran_on for n in s}
    assert any(n not in in_sets for n in numbers[:-10].tolist())
