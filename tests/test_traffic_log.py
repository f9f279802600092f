"""--log: the traffic in the format its suffix names, stamped with simulated time in lockstep."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import can
import numpy as np
import pytest

from fpev_can.canbus import DEFAULT_DBC
from fpev_can.cli import main
from fpev_can.config import with_overrides
from fpev_can.logio import read_log
from fpev_can.logio.frames import DIR_RX, DIR_TX
from fpev_can.nodes.controller import LOCKSTEP_EPOCH_S
from fpev_can.nodes.setup import Setup, load_protocol
from fpev_can.sim.lockstep import run_lockstep_loop

CYCLES = 200


@pytest.fixture(scope="module")
def lockstep_log(tmp_path_factory, sawyer_cfg):
    cfg = with_overrides(sawyer_cfg, {"scenario.duration_s": 0.4})
    proto = load_protocol(cfg)
    path = tmp_path_factory.mktemp("lockstep") / "lockstep.log"
    run_lockstep_loop(Setup(proto), cycles=CYCLES, log_path=path)
    return path, proto


def test_lockstep_log_is_stamped_with_simulated_time(lockstep_log):
    path, proto = lockstep_log
    frames, report = read_log(path)
    assert report.ok and report.bad_count == 0
    for frame_id in proto.sensor_ids:  # each sensor frame once a cycle, 1 ms apart
        t = frames.t[frames.can_id == frame_id] - LOCKSTEP_EPOCH_S
        assert len(t) == CYCLES
        np.testing.assert_allclose(t, np.arange(CYCLES) * 1e-3, atol=1e-6)
    torque = frames.t[frames.can_id == proto.torque_message.frame_id] - LOCKSTEP_EPOCH_S
    # each answer half a period after its inputs (and one zero-torque frame on exit)
    np.testing.assert_allclose(torque[:CYCLES], np.arange(CYCLES) * 1e-3 + 5e-4, atol=1e-6)
    # python-can reads the same frames at the same times
    theirs = list(can.LogReader(path))
    assert [m.arbitration_id for m in theirs] == frames.can_id.tolist()
    np.testing.assert_allclose([m.timestamp for m in theirs], frames.t, atol=1e-6)


def test_lockstep_log_is_written_the_same_twice(tmp_path, lockstep_log, sawyer_cfg):
    path, proto = lockstep_log
    again = tmp_path / "again.log"
    run_lockstep_loop(Setup(proto), cycles=CYCLES, log_path=again)
    assert again.read_bytes() == path.read_bytes()


@pytest.mark.skipif(shutil.which("log2asc") is None, reason="can-utils log2asc not installed")
def test_can_utils_log2asc_reads_the_candump_log(tmp_path, lockstep_log):
    path, _ = lockstep_log
    out = tmp_path / "from_log2asc.asc"
    subprocess.run(["log2asc", "-I", str(path), "-O", str(out), "vcan0"], check=True, timeout=60)
    frames, _ = read_log(path)
    converted, report = read_log(out)
    assert report.bad_count == 0 and len(converted) == len(frames)
    assert converted.can_id.tolist() == frames.can_id.tolist()
    assert converted.payloads() == frames.payloads()


@pytest.mark.parametrize("suffix", [".asc", ".blf"])
def test_demo_log_in_the_format_its_suffix_names(tmp_path, suffix):
    log = tmp_path / f"demo{suffix}"
    assert (
        main(
            ["-q", "demo", "--out", str(tmp_path / "out"), "--log", str(log), "--duration", "0.05"]
        )
        == 0
    )
    frames, report = read_log(log)
    assert report.fmt == suffix[1:] and report.ok and len(frames) > 300
    assert len(list(can.LogReader(log))) == len(frames)


def test_bad_log_suffix_and_sim_log_exit_2(tmp_path, capsys):
    assert (
        main(
            [
                "-q",
                "demo",
                "--out",
                str(tmp_path),
                "--log",
                str(tmp_path / "x.pcap"),
                "--duration",
                "0.05",
            ]
        )
        == 2
    )
    assert "unknown log format '.pcap'" in capsys.readouterr().err
    assert main(["-q", "sim", "-i", "virtual", "-c", "x", "--log", str(tmp_path / "v.log")]) == 2
    assert "sim: --log" in capsys.readouterr().err


def test_cantools_plot_reads_the_candump_log(tmp_path, lockstep_log):
    path, _ = lockstep_log
    cantools = shutil.which("cantools", path=str(Path(sys.executable).parent))
    if cantools is None:
        pytest.skip("the cantools command is not installed next to this Python")
    png = tmp_path / "plot.png"
    proc = subprocess.run(
        [cantools, "plot", str(DEFAULT_DBC), "TORQUE_CMD.TQ_FL", "-o", str(png)],
        input=path.read_bytes(),
        capture_output=True,
        timeout=120,
        check=False,
        env={**os.environ, "MPLBACKEND": "Agg"},
    )
    assert proc.returncode == 0, proc.stderr
    assert b"not plotted" not in proc.stdout + proc.stderr and png.stat().st_size > 10_000


# --- logs are kept: numbered siblings, --log-append, --log-max-bytes --------------------


def _run_node(log: Path, *extra: str, seconds: float = 0.2) -> int:
    """``fpev-can run`` alone on a virtual bus for ``seconds``: its timer cycles send
    torque (zero: no sensor ever comes), which is all these tests need in the log."""
    return main(
        [
            *("-q", "run", "-i", "virtual", "-c", f"keep-{log.name}"),
            *("--duration", str(seconds), "--log", str(log), *extra),
        ]
    )


def test_a_second_run_keeps_the_first_log_and_says_where_it_wrote(tmp_path, capsys):
    log = tmp_path / "ow.log"
    _run_node(log)
    first = log.read_bytes()
    assert first.count(b" T\n") > 50
    capsys.readouterr()
    _run_node(log)
    assert log.read_bytes() == first  # untouched
    second = tmp_path / "ow.1.log"
    assert second.exists() and second.read_bytes() != first
    said = capsys.readouterr().err
    assert f"--log {log} exists (kept): writing the traffic log to {second}" in said
    _run_node(log)
    assert (tmp_path / "ow.2.log").exists() and log.read_bytes() == first


def test_numbered_siblings_keep_the_format_suffix(tmp_path):
    from fpev_can.logio.writer import free_sibling

    for name, sibling in [
        ("a.log.gz", "a.1.log.gz"),
        ("b.blf", "b.1.blf"),
        ("c.d.asc", "c.d.1.asc"),
    ]:
        (tmp_path / name).write_bytes(b"")
        assert free_sibling(tmp_path / name) == tmp_path / sibling
    assert free_sibling(tmp_path / "new.log") == tmp_path / "new.log"


@pytest.mark.parametrize("suffix", [".log", ".blf", ".csv"])
def test_log_append_adds_the_second_run_to_the_first(tmp_path, suffix):
    log = tmp_path / f"app{suffix}"
    _run_node(log)
    first = list(can.LogReader(log))
    _run_node(log, "--log-append")
    both = list(can.LogReader(log))
    assert len(both) > len(first) > 50
    assert [(m.arbitration_id, bytes(m.data)) for m in both[: len(first)]] == [
        (m.arbitration_id, bytes(m.data)) for m in first
    ]
    assert not (tmp_path / f"app.1{suffix}").exists()
    frames, report = read_log(log)
    assert report.bad_count == 0 and len(frames) == len(both)


def test_log_append_to_a_format_that_cannot_is_refused_with_the_reason(tmp_path, capsys):
    assert _run_node(tmp_path / "x.asc", "--log-append") == 2
    assert "python-can cannot append to .asc" in capsys.readouterr().err
    assert _run_node(tmp_path / "x.trc", "--log-max-bytes", "1000") == 2
    assert "--log-max-bytes: python-can rotates only" in capsys.readouterr().err
    assert main(["-q", "run", "-i", "virtual", "-c", "x", "--log-append"]) == 2
    assert "need --log FILE" in capsys.readouterr().err


@pytest.mark.parametrize("suffix", [".log", ".blf"])
def test_log_max_bytes_rotates_and_every_file_reads_back(tmp_path, suffix):
    log = tmp_path / f"rot{suffix}"
    summary = tmp_path / "summary.json"
    _run_node(log, "--log-max-bytes", "8000", "--summary", str(summary), seconds=0.6)
    _run_node(log, "--log-max-bytes", "8000", seconds=0.3)  # a restart: nothing lost
    first_run = sorted(p for p in tmp_path.glob(f"rot_*{suffix}"))
    assert len(first_run) >= 2
    assert (tmp_path / f"rot.1{suffix}").exists()  # the second run's base: rot was kept
    total = 0
    for path in [*first_run, log, tmp_path / f"rot.1{suffix}"]:
        theirs = list(can.LogReader(path))  # python-can reads each file
        frames, report = read_log(path)  # and so do we, with the node's marks
        assert report.bad_count == 0 and len(frames) == len(theirs) > 0
        assert set(frames.direction.tolist()) <= {DIR_RX, DIR_TX}
        total += len(frames)
    d = json.loads(summary.read_text())
    assert total > d["frames_tx"] > 0  # the first run's frames are all there, and more


@pytest.mark.skipif(shutil.which("log2asc") is None, reason="can-utils log2asc not installed")
def test_can_utils_log2asc_reads_a_rotated_wall_clock_log(tmp_path):
    log = tmp_path / "wall.log"
    _run_node(log, "--log-max-bytes", "8000", seconds=0.4)
    for path in [*tmp_path.glob("wall_*.log"), log]:
        out = path.with_suffix(".asc")
        channel = path.read_text().split(maxsplit=2)[1]  # log2asc converts named channels
        subprocess.run(["log2asc", "-I", str(path), "-O", str(out), channel], check=True)
        frames, _ = read_log(path)
        converted, report = read_log(out)
        assert report.bad_count == 0 and converted.can_id.tolist() == frames.can_id.tolist()
        assert converted.payloads() == frames.payloads()


@pytest.mark.parametrize("max_bytes", [0, 1 << 20])
def test_a_frame_logged_before_the_first_keeps_its_time(tmp_path, max_bytes):
    """python-can's candump writer would write it at the first frame's time (its clamp
    starts there): a stale frame dropped in a run's first microsecond then read as in
    order, and the replay took it."""
    from fpev_can.logio.writer import TrafficLog

    path = tmp_path / "back.log"
    with TrafficLog(path, "vcan0", max_bytes=max_bytes) as log:
        log.received(can.Message(arbitration_id=0x40, data=b"\x01"), 1_766_000_050.006)
        log.sent(can.Message(arbitration_id=0x20, data=b"\x02"), 1_766_000_050.006)
        log.received(can.Message(arbitration_id=0x10, data=b"\x03"), 1_766_000_050.001)
    written = sorted(tmp_path.glob("back*.log"))
    frames, report = read_log(written[-1])
    assert report.out_of_order == 1 and frames.can_id.tolist() == [0x40, 0x20, 0x10]
    np.testing.assert_allclose(frames.t - 1_766_000_050, [0.006, 0.006, 0.001], atol=1e-7)
    assert [m.timestamp for m in can.LogReader(written[-1])][2] == pytest.approx(frames.t[2])
