"""--log: the traffic in the format its suffix names, stamped with simulated time in lockstep."""

import os
import shutil
import socket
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
from fpev_can.nodes.controller import LOCKSTEP_EPOCH_S
from fpev_can.nodes.setup import load_protocol
from fpev_can.sim.lockstep import run_lockstep_loop

CYCLES = 200


@pytest.fixture(scope="module")
def lockstep_log(tmp_path_factory, sawyer_cfg):
    cfg = with_overrides(sawyer_cfg, {"scenario.duration_s": 0.4})
    proto = load_protocol(cfg)
    path = tmp_path_factory.mktemp("lockstep") / "lockstep.log"
    run_lockstep_loop(cfg, proto, cycles=CYCLES, log_path=path)
    return path, proto


def test_lockstep_log_is_stamped_with_simulated_time(lockstep_log):
    path, proto = lockstep_log
    frames, report = read_log(path)
    assert report.ok and report.bad_count == 0
    for frame_id in proto.sensor_ids:  # each sensor frame once a cycle, 1 ms apart
        t = frames.t[frames.can_id == frame_id] - LOCKSTEP_EPOCH_S
        assert len(t) == CYCLES
        np.testing.assert_allclose(t, np.arange(CYCLES) * 1e-3, atol=1e-6)
    torque = frames.t[frames.can_id == proto.torque.frame_id] - LOCKSTEP_EPOCH_S
    # each answer half a period after its inputs (and one zero-torque frame on exit)
    np.testing.assert_allclose(torque[:CYCLES], np.arange(CYCLES) * 1e-3 + 5e-4, atol=1e-6)
    # python-can reads the same frames at the same times
    theirs = list(can.LogReader(path))
    assert [m.arbitration_id for m in theirs] == frames.can_id.tolist()
    np.testing.assert_allclose([m.timestamp for m in theirs], frames.t, atol=1e-6)


def test_lockstep_log_is_written_the_same_twice(tmp_path, lockstep_log, sawyer_cfg):
    path, proto = lockstep_log
    again = tmp_path / "again.log"
    cfg = with_overrides(sawyer_cfg, {"scenario.duration_s": 0.4})
    run_lockstep_loop(cfg, proto, cycles=CYCLES, log_path=again)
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


def _has_socketcan() -> bool:
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except (AttributeError, OSError):
        return False
    return True


@pytest.mark.skipif(
    shutil.which("canplayer") is None or not _has_socketcan(),
    reason="canplayer needs can-utils and a kernel with SocketCAN (none here)",
)
def test_can_utils_canplayer_accepts_the_log(lockstep_log):
    path, _ = lockstep_log
    # -n 1: one frame; an error in the file makes canplayer exit non-zero before sending
    subprocess.run(["canplayer", "-n", "1", "-I", str(path), "vcan0=vcan0"], check=True, timeout=60)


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
