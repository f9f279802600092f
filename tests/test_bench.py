"""``fpev-can bench``: runs, writes every figure with sane types. No wall-clock thresholds."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from fpev_can.bench import (
    BASELINE_SWITCH_INTERVAL_S,
    MISS_KINDS,
    SWITCH_INTERVAL_S,
    TARGETS,
    format_table,
    percentiles,
    targets_met,
)

PCT = ("p50", "p99", "p999", "max")


def _ordered(d: dict) -> None:
    for q in PCT:
        assert isinstance(d[q], float) and d[q] >= 0, (q, d)
    assert d["p50"] <= d["p99"] <= d["p999"] <= d["max"], d


@pytest.fixture(scope="module")
def quick_result(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bench")
    out = tmp / "x.json"
    env = dict(os.environ, TMPDIR=str(tmp))  # the stream cache goes here, not to /tmp
    proc = subprocess.run(  # noqa: PLW1510 - the test asserts the exit code
        [
            sys.executable,
            "-m",
            "fpev_can",
            "bench",
            "--quick",
            "--duration",
            "1",
            "--json",
            str(out),
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(out.read_text()), proc.stdout


def test_quick_bench_writes_every_key(quick_result):
    r, stdout = quick_result
    for key in (
        "codec_us_per_cycle",
        "cantools_us_per_cycle",
        "codec_speedup_vs_cantools",
        "output_check_us_per_cycle",
        "output_check_cantools_us_per_cycle",
        "output_check_speedup_vs_cantools",
        "replay_frames_per_s",
        "replay_core_frames_per_s",
        "replay_baseline_frames_per_s",
        "replay_speedup_vs_baseline",
    ):
        assert isinstance(r[key], (int, float)) and r[key] > 0, key
    for key in (
        "cycle_compute_us",
        "cycle_station_us",
        "cycle_cantools_us",
        "cycle_compute_cpu_us",
        "cycle_station_cpu_us",
        "cycle_cantools_cpu_us",
        "cycle_fixed_target_us",
        "cycle_adaptive_target_us",
        "cycle_adaptive_target_cpu_us",
    ):
        _ordered(r[key])
        assert r[key]["p50"] > 0
    # the adaptive target's cost, beside the fixed target's core.step of the same run
    at = r["adaptive_target"]
    assert at["wheels"] == 4 and at["ratio_p50"] > 0 and at["ratio_mean_cpu"] > 0
    assert at["us_per_wheel"] == pytest.approx(
        (r["cycle_adaptive_target_cpu_us"]["mean"] - r["cycle_fixed_target_cpu_us"]["mean"]) / 4,
        abs=1e-3,
    )
    assert "adaptive slip target, us per wheel and cycle" in stdout
    for loop in ("closed_loop", "closed_loop_baseline"):
        cl = r[loop]
        assert cl["duration_s"] > 0 and cl["cycles"] > 0
        assert isinstance(cl["deadline_misses"], int) and cl["deadline_misses"] >= 0
        _ordered(cl["latency_us"])
        jit = cl["torque_period_jitter_us"]
        assert all(jit[k] >= 0 for k in ("std", "p99_abs", "max_abs"))
        assert jit["p99_abs"] <= jit["max_abs"]
        assert isinstance(cl["vehicle_overruns"], int) and cl["vehicle_max_lag_us"] >= 0
        assert 0 < cl["switch_interval_s"] < 1
        causes = cl["miss_causes"]
        assert sum(causes[k] for k in MISS_KINDS) == cl["deadline_misses"]
        _ordered(causes["send_to_read_us"])
    assert r["closed_loop"]["switch_interval_s"] == pytest.approx(SWITCH_INTERVAL_S)
    if "closed_loop_baseline" in r:
        assert r["closed_loop_baseline"]["switch_interval_s"] == pytest.approx(
            BASELINE_SWITCH_INTERVAL_S
        )
    # --duration 1 (the baseline 0.5 s under --quick), each after its warm-up, is what
    # the vehicle ran: that many 1 ms cycles, not a wall-clock window
    ts = 0.001
    for loop, seconds in (("closed_loop", 1.0), ("closed_loop_baseline", 0.5)):
        cl = r[loop]
        assert cl["vehicle_cycles"] == round((seconds + cl["warmup_s"]) / ts), loop
        assert set(cl["scheduling"]) == {"controller", "vehicle"}
        assert set(cl["context_switches"]) == {"controller", "vehicle"}
        assert len(cl["miss_times_s"]) == min(200, cl["deadline_misses"])
        assert sum(cl["miss_seconds_histogram"]) == cl["deadline_misses"]
        split = cl["misses_by_machine_load"]
        assert split["quiet_misses"] + split["loaded_misses"] <= cl["deadline_misses"]
    assert r["closed_loop"]["crc_errors"] == 0
    assert set(r["met"]) == set(TARGETS)
    assert "codec, us per cycle" in stdout and "replay, frames/s" in stdout


def test_closed_loop_restores_the_switch_interval():
    from fpev_can.bench import closed_loop
    from fpev_can.nodes.setup import load_setup

    before = sys.getswitchinterval()
    r = closed_loop(load_setup(), 0.2, switch_interval_s=0.0003, warmup_s=0.02)
    assert sys.getswitchinterval() == before
    assert r["switch_interval_s"] == 0.0003 and r["cycles"] > 0


def test_percentiles_and_targets():
    p = percentiles([3.0, 1.0, 2.0, 100.0])
    _ordered(p)
    assert p["max"] == 100.0 and p["n"] == 4
    r = {
        "codec_speedup_vs_cantools": 9.0,  # target 8
        "cycle_compute_us": {"p50": 60.0, "p999": 100.0},
        "closed_loop": {"deadline_misses": 0},
        "replay_frames_per_s": 1000.0,
    }
    met = targets_met(r)
    assert met == {
        "codec_speedup_vs_cantools": True,
        "cycle_compute_us.p50": False,
        "cycle_compute_us.p999": True,
        "cycle_adaptive_target_us.p50": None,
        "adaptive_target.us_per_wheel": None,
        "closed_loop.deadline_misses": True,
        "closed_loop_two_process.deadline_misses": None,
        "closed_loop_two_process.latency_us.p99": None,
        "replay_frames_per_s": False,
    }
    assert targets_met({})["replay_frames_per_s"] is None


def test_markdown_table(quick_result):
    r, _ = quick_result
    md = format_table(r, markdown=True)
    lines = md.splitlines()
    assert lines[0].startswith("| figure | target | measured | baseline | ratio | met? |")
    assert all(line.count("|") == 7 for line in lines)


def test_load_sampler_samples_from_start_to_stop_and_reports_progress():
    import threading

    from fpev_can.bench.machine import LoadSampler

    calls: list[float] = []
    enough = threading.Event()

    def progress(elapsed_s: float) -> None:
        calls.append(elapsed_s)
        if len(calls) >= 3:
            enough.set()

    sampler = LoadSampler(progress, progress_every_s=0.002, period_s=0.001)
    sampler.start()
    assert enough.wait(timeout=30)
    sampler.stop()
    n = len(sampler.samples)
    sampler.stop()  # a second stop takes no sample
    assert len(sampler.samples) == n >= 5
    times = [t for t, _stat, _cpu in sampler.samples]
    assert times == sorted(times)
    assert calls == sorted(calls) and calls[0] >= 0
    never = LoadSampler()
    never.stop()  # never started: nothing to join, no sample
    assert never.samples == []


def test_cpu_gaps_tool_reports_every_cpu(repo):
    """tools/cpu_gaps.py: one JSON line per CPU with the gaps it counted."""
    tool = repo / "tools" / "cpu_gaps.py"
    cmd = [sys.executable, str(tool), "--seconds", "0.2", "--threshold-us", "1"]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=60, check=False)
    assert run.returncode == 0, run.stderr
    lines = [json.loads(line) for line in run.stdout.splitlines()]
    assert sorted(r["cpu"] for r in lines) == sorted(os.sched_getaffinity(0))
    for r in lines:
        assert r["seconds"] >= 0.2 and not r["realtime"]
        assert r["gaps"] >= 0 and 0 <= r["held_fraction"] < 1
    bad = subprocess.run([*cmd[:2], "--seconds", "0"], capture_output=True, text=True, check=False)
    assert bad.returncode == 2 and "--seconds" in bad.stderr


def test_bench_says_whether_it_ran_compiled():
    from fpev_can import compiled
    from fpev_can.bench.machine import machine_info

    info = machine_info()
    assert info["compiled"] is compiled.active and info["compiled_reason"] == compiled.reason
