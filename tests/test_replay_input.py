"""Replay input hardening (issue 12, items 5, 9 and 13): frame flags, channels, torque
frames by cycle, pipes, output checks, strict JSON, odd timestamps, BOM, cut .gz."""

import gzip
import json
import os
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from fpev_can.cli import main
from fpev_can.config import PACKAGE_DATA, load_config
from fpev_can.logio import read_log
from fpev_can.nodes.setup import Setup, load_protocol
from fpev_can.nodes.station import ControllerStation

FIXTURE = "demo_lockstep.log"


@pytest.fixture(scope="module")
def fixture_log(repo):
    return repo / "tests" / "data" / FIXTURE


@pytest.fixture(scope="module")
def lines(fixture_log):
    return fixture_log.read_text().splitlines()


def _write(path, lines):
    path.write_text("\n".join(lines) + "\n")
    return path


def _shadow(log, out, *extra):
    rc = main(
        [
            "-q",
            "replay",
            str(log),
            "--mode",
            "shadow",
            "--out",
            str(out),
            "--no-plot",
            "--no-csv",
            *extra,
        ]
    )
    summary = out / "summary.json"
    return rc, (json.loads(summary.read_text()) if summary.exists() else None)


def _stamp(line):
    return line.split(")")[0] + ")"


# ---------------------------------------------------------------- frame flags (item 5)


def test_no_ack_error_frame_is_counted_not_read_as_torque_cmd(lines, tmp_path):
    # CAN_ERR_ACK is 0x020, TORQUE_CMD's ID: the class bits once read as a torque frame
    log = _write(
        tmp_path / "err.log",
        [*lines[:99], f"{_stamp(lines[99])} vcan0 20000020#0000000000000000", *lines[99:]],
    )
    rc, s = _shadow(log, tmp_path / "o")
    assert rc == 0 and s["process_replay"]["matched"] == 300
    assert s["process_replay"]["all_matched"]
    assert s["frames_by_kind"]["error"] == 1 and s["error_classes"] == {"no_ack": 1}
    assert s["ignored_frames"] == {"error": 1}


def test_remote_frames_are_counted_not_replayed(lines, tmp_path):
    remote = f"{_stamp(lines[50])} vcan0 010#R6"
    log = _write(tmp_path / "rtr.log", [*lines[:50], remote, *lines[50:]])
    rc, s = _shadow(log, tmp_path / "o")
    assert rc == 0 and s["process_replay"]["all_matched"]
    assert s["frames_by_kind"]["remote"] == 1 and s["ignored_frames"] == {"remote": 1}
    assert s["crc_errors"] == 0 and s["dlc_errors"] == 0


def test_unknown_29_bit_ids_are_named_with_8_digits(lines, tmp_path):
    t = _stamp(lines[50])
    log = _write(
        tmp_path / "x.log",
        [*lines[:50], f"{t} vcan0 00000005#01", f"{t} vcan0 005#01", *lines[50:]],
    )
    rc, s = _shadow(log, tmp_path / "o")
    assert rc == 0 and s["process_replay"]["all_matched"]
    assert s["unknown_ids"] == {"0x005": 1, "0x00000005": 1}
    assert s["frames_by_kind"]["extended"] == 1


@pytest.mark.parametrize("copy", [r"\g<1>00000\g<2>#", r"\g<1>\g<2>##0"], ids=["29-bit", "CAN FD"])
def test_ids_in_another_frame_format_are_not_the_dbc_messages(lines, tmp_path, capsys, copy):
    import re

    converted = [re.sub(r"^(\(\S+\) vcan0 )([0-9A-F]{3})#", copy, line) for line in lines]
    assert converted != lines
    rc, s = _shadow(_write(tmp_path / "copy.log", converted), tmp_path / "o")
    assert rc == 1
    assert s["frames_used"] == 0 and s["cycles"] == 0
    assert s["ignored_frames"]["wrong_format"] == len(lines)
    assert "another frame format" in capsys.readouterr().err


def test_two_channels_need_channel(lines, tmp_path, capsys):
    log = _write(
        tmp_path / "two.log", lines + [line.replace(" vcan0 ", " vcan1 ") for line in lines[:40]]
    )
    rc, s = _shadow(log, tmp_path / "o")
    err = capsys.readouterr().err
    assert rc == 2 and "vcan0" in err and "vcan1" in err and "--channel" in err
    rc, s = _shadow(log, tmp_path / "o", "--channel", "vcan0")
    assert rc == 0 and s["process_replay"]["all_matched"]
    assert s["ignored_frames"] == {"other_channel": 40}
    assert s["channels"] == {"vcan0": len(lines), "vcan1": 40}
    assert _shadow(log, tmp_path / "o", "--channel", "can9")[0] == 2
    assert "can9" in capsys.readouterr().err


def _rerecord(fixture_log, path, spoof_after: int | None = None, spoof: bytes = b""):
    """What the live controller would have sent on the fixture's inputs, recorded as
    candump -L: the recorded inputs in order, each cycle's frames after the frame that
    completed it, and optionally a foreign TORQUE_CMD frame that the controller saw."""
    cfg = load_config(PACKAGE_DATA / "fpev4_sawyer.yaml")
    proto = load_protocol(cfg)
    station = ControllerStation(Setup(proto))
    frames, _ = read_log(fixture_log)
    out = []
    inputs = [(t, cid, data) for t, cid, data in frames.iter_frames() if cid not in proto.tx_ids]
    if spoof_after is not None:
        t = inputs[spoof_after][0]
        inputs.insert(spoof_after + 1, (t, proto.torque_message.frame_id, spoof))
    for t, cid, data in inputs:
        out.append(f"({t:.6f}) vcan0 {cid:03X}#{data.hex().upper()}")
        for ocid, odata in station.on_frame(cid, data):
            out.append(f"({t:.6f}) vcan0 {ocid:03X}#{odata.hex().upper()}")
    return _write(path, out), station.stats.tx_id_conflicts


@pytest.mark.parametrize("kind", ["bad CRC", "valid CRC, foreign counter"])
def test_foreign_torque_frame_the_controller_saw_replays_bit_for_bit(fixture_log, tmp_path, kind):
    cfg = load_config(PACKAGE_DATA / "fpev4_sawyer.yaml")
    proto = load_protocol(cfg)
    clean, _ = _rerecord(fixture_log, tmp_path / "clean.log")
    rc, s = _shadow(clean, tmp_path / "c")
    assert rc == 0 and s["process_replay"]["matched"] == 300  # the re-recording is faithful
    spoof = bytes(8) if kind == "bad CRC" else proto.torque_frames([100.0] * 4, 1, 9)[0][1]
    log, conflicts = _rerecord(fixture_log, tmp_path / "spoof.log", 400, spoof)
    assert conflicts == 1
    rc, s = _shadow(log, tmp_path / "o")
    pr = s["process_replay"]
    assert pr["recorded"] == pr["replayed"] == pr["matched"] == 300, pr["first_mismatch"]
    assert rc == 0
    assert s["tx_id_conflicts"] == 1 and s["faults_by_bit"].get("TX_ID_CONFLICT")
    assert pr["foreign_frames"] == 1 and s["foreign_torque_frames"] == 1


# ---------------------------------------------------------------- output and input paths


def test_bad_out_is_refused_before_any_work(fixture_log, tmp_path, monkeypatch, capsys):
    import fpev_can.replay.job as job

    def no_work(*a, **k):
        raise AssertionError("the log was read before the output was checked")

    monkeypatch.setattr(job, "LogChunks", no_work)
    a_file = tmp_path / "file"
    a_file.write_text("x")
    unwritable = Path("/sys/fpev-can-replay-test")  # not writable even for root
    for out in (a_file, a_file / "under", unwritable):
        assert main(["-q", "replay", str(fixture_log), "--out", str(out)]) == 2
        assert str(out) in capsys.readouterr().err
    assert a_file.read_text() == "x"


def test_replay_from_a_pipe_on_stdin(fixture_log, tmp_path):
    out = tmp_path / "o"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "fpev_can",
            "-q",
            "replay",
            "/dev/stdin",
            "--mode",
            "shadow",
            "--no-plot",
            "--out",
            str(out),
        ],
        input=fixture_log.read_bytes(),
        capture_output=True,
        timeout=120,
        check=False,
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr.decode()
    s = json.loads((out / "summary.json").read_text())
    assert s["process_replay"]["all_matched"] and s["frames_read"] == 1921


def test_replay_from_a_fifo(fixture_log, tmp_path):
    fifo = tmp_path / "log.fifo"
    os.mkfifo(fifo)

    def feed():
        with open(fifo, "wb") as w:
            w.write(fixture_log.read_bytes())

    writer = threading.Thread(target=feed, daemon=True)
    writer.start()
    rc, s = _shadow(fifo, tmp_path / "o")
    writer.join(timeout=10)
    assert rc == 0 and s["process_replay"]["all_matched"]


def test_binary_format_from_a_pipe_is_a_clear_error(fixture_log, tmp_path, capsys):
    fifo = tmp_path / "log.fifo"
    os.mkfifo(fifo)

    def feed() -> None:
        with open(fifo, "wb") as f:
            f.write(b"LOGG" + bytes(200))

    threading.Thread(target=feed, daemon=True).start()
    assert main(["-q", "replay", str(fifo), "--out", str(tmp_path / "o")]) == 2
    assert "regular file" in capsys.readouterr().err


# ---------------------------------------------------------------- options and odd input


@pytest.mark.parametrize(
    "extra",
    [
        ["--emulate-bits", "12", "--emulate-cutoff", "0"],
        ["--emulate-bits", "12", "--emulate-cutoff", "nan"],
        ["--emulate-bits", "12", "--emulate-cutoff", "900"],
        ["--emulate-cutoff", "40"],
    ],
)
def test_bad_emulate_cutoff_is_an_error(fixture_log, tmp_path, capsys, extra):
    assert main(["-q", "replay", str(fixture_log), "--out", str(tmp_path), *extra]) == 2
    assert "--emulate-cutoff" in capsys.readouterr().err


def _strict(text):
    def refuse(name):
        raise ValueError(f"not JSON: {name}")

    return json.loads(text, parse_constant=refuse)


def test_summary_is_strict_json_without_timestamps(lines, tmp_path):
    # default candump output without -t: no timestamps, t is NaN
    plain = [
        f"  vcan0  {f.split()[2][:3]}   [{len(f.split('#')[1]) // 2}]  "
        + " ".join(f.split("#")[1][i : i + 2] for i in range(0, len(f.split("#")[1]), 2))
        for f in lines
    ]
    out = tmp_path / "o"
    main(
        ["-q", "replay", str(_write(tmp_path / "plain.log", plain)), "--out", str(out), "--no-plot"]
    )
    s = _strict((out / "summary.json").read_text())
    assert s["frames_read"] == len(lines) and s["duration_s"] == 0.0


def test_backwards_log_has_no_negative_duration(lines, tmp_path, capsys):
    out = tmp_path / "o"
    main(
        [
            "-q",
            "replay",
            str(_write(tmp_path / "back.log", lines[::-1])),
            "--out",
            str(out),
            "--no-plot",
        ]
    )
    s = _strict((out / "summary.json").read_text())
    forward = float(_stamp(lines[-1])[1:-1]) - float(_stamp(lines[0])[1:-1])
    assert s["duration_s"] == pytest.approx(forward)
    assert s["out_of_order"] > 1000
    assert "go backwards" in capsys.readouterr().err


def test_utf8_bom_keeps_the_first_line(fixture_log, tmp_path):
    log = tmp_path / "bom.log"
    log.write_bytes(b"\xef\xbb\xbf" + fixture_log.read_bytes())
    rc, s = _shadow(log, tmp_path / "o")
    assert rc == 0 and s["bad_line_count"] == 0 and s["frames_read"] == 1921
    assert s["process_replay"]["all_matched"]


def test_truncated_gz_keeps_the_frames_before_and_says_so(fixture_log, tmp_path, capsys):
    whole = gzip.compress(fixture_log.read_bytes())
    log = tmp_path / "cut.log.gz"
    log.write_bytes(whole[: len(whole) // 2])
    out = tmp_path / "o"
    assert main(["-q", "replay", str(log), "--out", str(out), "--no-plot"]) == 0
    s = _strict((out / "summary.json").read_text())
    assert 500 < s["frames_read"] < 1921 and s["cycles"] > 50
    assert "Compressed file ended" in s["read_error"]
    assert "reading stopped" in capsys.readouterr().err
