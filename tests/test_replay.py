"""Offline replay: process replay bit for bit, resolution emulation, robust input."""

import json
import math

import numpy as np
import pytest

from fpev_can.cli import main
from fpev_can.config import PACKAGE_DATA, load_config
from fpev_can.estimation.differentiator import cutoff_for_bits
from fpev_can.logio import read_log
from fpev_can.nodes.setup import Setup, load_protocol
from fpev_can.replay import replay_frames

FIXTURE = "demo_lockstep.log"
RAV4 = "comma2k19-rav4/rav4_2018-08-02_seg40_bus0.log"


@pytest.fixture(scope="module")
def cfg():
    return load_config(PACKAGE_DATA / "fpev4_sawyer.yaml")


@pytest.fixture(scope="module")
def fixture_log(repo):
    return repo / "tests" / "data" / FIXTURE


def test_process_replay_reproduces_recorded_torque_bit_for_bit(fixture_log, tmp_path):
    """Fails when the controller's behaviour changes: re-record with
    tools/record_replay_fixture.sh on purpose, and say why in the commit."""
    out = tmp_path / "r"
    rc = main(["-q", "replay", str(fixture_log), "--mode", "shadow", "--out", str(out)])
    s = json.loads((out / "summary.json").read_text())
    pr = s["process_replay"]
    assert pr["recorded"] == 300 and pr["replayed"] == 300
    assert pr["matched"] == 300 and pr["all_matched"] and pr["first_mismatch"] is None
    assert rc == 0
    assert s["frames_used"] == 1560 and s["crc_errors"] == 0 and s["cycles"] == 300


def test_changed_behaviour_is_caught(fixture_log, cfg):
    from fpev_can.config import with_overrides

    frames, report = read_log(fixture_log)
    other = with_overrides(cfg, {"controller.pole_hz": 6.0})
    res = replay_frames(frames, report, Setup(load_protocol(other)), mode="shadow")
    pr = res.summary["process_replay"]
    assert not pr["all_matched"] and pr["first_mismatch"]["index"] >= 50  # after open loop
    assert pr["first_mismatch"]["line"] > 0


def _replay_csvs(log, out, *extra):
    assert main(["-q", "replay", str(log), "--emulate-bits", "12", "--out", str(out), *extra]) == 0
    full = np.genfromtxt(out / "replay.csv", delimiter=",", names=True)
    low = np.genfromtxt(out / "replay_12bit.csv", delimiter=",", names=True)
    assert len(full) == len(low) == 300
    return full, low


def test_emulated_12_bit_at_the_paper_cutoff_lags(fixture_log, tmp_path):
    full, low = _replay_csvs(fixture_log, tmp_path / "e")
    # 12 Hz smooths the quantization (the paper's "similar noise") at the cost of delay:
    # the 12-bit wheel speed peaks after the 20-bit one in the 50 ms spin
    assert np.argmax(low["omega_FL"]) > np.argmax(full["omega_FL"]) + 5
    assert (tmp_path / "e" / "replay.png").stat().st_size > 10_000
    assert cutoff_for_bits(12, 20, 240.0) == 12.0
    assert cutoff_for_bits(14, 20, 240.0) == pytest.approx(30.0)


def test_emulated_12_bit_at_the_same_cutoff_is_noisy(fixture_log, tmp_path):
    full, low = _replay_csvs(fixture_log, tmp_path / "n", "--emulate-cutoff", "240")
    late = slice(150, 300)
    assert np.std(np.diff(low["omega_dot_FL"][late])) > 10 * np.std(
        np.diff(full["omega_dot_FL"][late])
    )


def test_estimate_mode_uses_recorded_torque(fixture_log, cfg):
    frames, report = read_log(fixture_log)
    res = replay_frames(frames, report, Setup(load_protocol(cfg)), mode="estimate")
    a = res.series[0].arrays()
    # the recorded commands: 300 Nm open loop, then slip control cutting it
    assert a["torque"][10, 0] == 300.0 and a["torque"][120, 0] < 200.0


def _corrupt(src: str, path) -> list[int]:
    """A damaged copy of a good log; returns the line numbers made bad."""
    lines = src.splitlines()
    bad = []
    out = []
    for i, line in enumerate(lines[:600], start=1):
        n = len(out) + 1
        if i == 10:
            out.append(line[: len(line) // 2])  # truncated
            bad.append(n)
            continue
        if i == 20:
            out.append("this is not a frame")  # garbage
            bad.append(n)
            continue
        if i == 30:
            out.append(line.replace("#", "#Z"))  # bad hex
            bad.append(n)
            continue
        out.append(line)
    out.insert(41, out[40])  # repeated frame and timestamp
    out.insert(50, "(0.000001) vcan0 7AB#0102")  # unknown ID, out of order
    out.insert(60, out[61].split("#")[0] + "#0102")  # a short frame of a known ID
    path.write_text("\n".join(out) + "\n")
    return bad


def test_robust_input_is_reported_with_line_numbers(fixture_log, tmp_path):
    bad_log = tmp_path / "bad.log"
    bad = _corrupt(fixture_log.read_text(), bad_log)
    out = tmp_path / "b"
    assert main(["-q", "replay", str(bad_log), "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert [b["line"] for b in s["bad_lines"]] == bad
    assert s["bad_line_count"] == 3
    assert s["unknown_ids"] == {"0x7AB": 1}
    assert s["out_of_order"] >= 1 and s["repeated_timestamps"] >= 1
    assert s["dlc_errors"] == 1 and s["counter_errors"] >= 1
    assert s["cycles"] > 50


def test_real_car_log_without_our_ids_says_so(repo, tmp_path, capsys):
    log = repo.parent / "shared" / "data" / RAV4
    if not log.exists():
        pytest.skip(f"{log} not present")
    rc = main(["-q", "replay", str(log), "--out", str(tmp_path / "rav4")])
    err = capsys.readouterr().err
    assert rc == 1
    assert "nothing usable" in err and "0x0AA" in err
    s = json.loads((tmp_path / "rav4" / "summary.json").read_text())
    assert s["frames_read"] == 53800 and s["frames_used"] == 0
    assert s["unknown_ids"]["0x0AA"] == 4974


def test_missing_and_empty_logs(tmp_path, capsys):
    assert main(["-q", "replay", str(tmp_path / "nope.log"), "--out", str(tmp_path)]) == 2
    empty = tmp_path / "empty.log"
    empty.write_text("")
    assert main(["-q", "replay", str(empty), "--out", str(tmp_path / "e")]) in (1, 2)


def test_other_formats_via_python_can(fixture_log, tmp_path):
    import can

    frames, _ = read_log(fixture_log)
    asc = tmp_path / "demo.asc"
    with can.ASCWriter(str(asc)) as w:
        for t, cid, data in frames.iter_frames():
            w.on_message_received(
                can.Message(timestamp=t, arbitration_id=cid, data=data, is_extended_id=False)
            )
    out = tmp_path / "asc"
    assert main(["-q", "replay", str(asc), "--mode", "shadow", "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["process_replay"]["all_matched"]


def test_a_station_without_encoding_runs_the_same_cycles(fixture_log, cfg):
    """Estimate mode's stations encode nothing: the same cycles, states and frame IDs as
    a station that encodes, only the payloads left empty."""
    from fpev_can.nodes.setup import Setup
    from fpev_can.nodes.station import ControllerStation

    proto = load_protocol(cfg)
    frames, _ = read_log(fixture_log)
    encoding = ControllerStation(Setup(proto))
    silent = ControllerStation(Setup(proto), encode_outputs=False)
    sent = quiet = 0
    for cid, data in zip(frames.can_id.tolist(), frames.payloads(), strict=True):
        if cid in proto.tx_ids:
            continue
        a, b = encoding.on_frame(cid, data), silent.on_frame(cid, data)
        assert [f[0] for f in a] == [f[0] for f in b]
        assert all(f[1] for f in a) and not any(f[1] for f in b)
        sent, quiet = sent + len(a), quiet + len(b)
        assert encoding.core.out == silent.core.out
        assert (encoding.mode, encoding.fault_word) == (silent.mode, silent.fault_word)
    assert sent == quiet > 300 and encoding.stats == silent.stats


def test_a_pause_in_the_sensor_frames_is_a_gap(fixture_log, cfg):
    """More than three cycle periods without a frame of the sensor set: a gap, listed with
    the line and time of the frame after it and its length."""
    proto = load_protocol(cfg)
    frames, report = read_log(fixture_log)
    before = replay_frames(frames, report, Setup(proto)).summary
    t0 = float(frames.t[len(frames) // 2])
    keep = (frames.t < t0) | (frames.t >= t0 + 0.05)
    after = replay_frames(frames.take(keep), report, Setup(proto)).summary
    new = [g for g in after["gaps"] if g not in before["gaps"]]
    assert len(new) == 1 and after["gap_count"] <= before["gap_count"] + 1
    (gap,) = new
    first_after = int(np.flatnonzero(frames.t >= t0 + 0.05)[0])
    assert gap["t"] == float(frames.t[first_after]) and gap["duration_s"] >= 0.05
    assert gap["line"] >= int(frames.line[first_after])


def test_a_decimated_plot_keeps_each_cycle_at_its_own_time():
    """A long replay's plot keeps every k-th cycle; each stays at its cycle's time, so the
    axis spans the whole log (not 1/k of it)."""
    from fpev_can.replay.output import Downsampled
    from fpev_can.report.plots import cycle_time

    n, cycles = 1, 10_000
    s = Downsampled("x", n, points=1000)
    for first in range(0, cycles, 500):
        c = np.arange(first, first + 500)
        s.write(
            {
                "cycle": c,
                "t": c * 1.7e-3,  # wall-clock stamps of a lockstep log: not the cycle time
                **{k: np.zeros((500, n)) for k in ("omega", "omega_dot", "slip", "torque")},
                **{k: np.zeros(500) for k in ("speed", "mode", "faults")},
            }
        )
    a = s.arrays()
    assert s.stride == 16 and len(a["t"]) == cycles // 16
    t = cycle_time(a, 0.001)
    assert t[0] == 0.0 and t[-1] == pytest.approx((cycles - 16) * 0.001)
    assert np.allclose(np.diff(t), 0.016)


def test_the_cycle_buffer_keeps_each_cycle_exactly(fixture_log, cfg):
    """The per-cycle buffer (raw doubles and integers until taken) gives back exactly the
    values each cycle recorded, whatever the block size, with the columns' dtypes and
    shapes; an empty buffer gives empty columns."""
    from fpev_can.replay.engine import CycleBuffer, LogReplay
    from fpev_can.replay.output import Series

    proto = load_protocol(cfg)
    frames, report = read_log(fixture_log)
    results = []
    for flush_cycles in (7, 1 << 13):
        sinks = [Series("", proto.n), Series("", proto.n)]
        replay = LogReplay(Setup(proto), mode="estimate", sinks=sinks, flush_cycles=flush_cycles)
        replay.feed(frames)
        replay.finish(report)
        assert len(sinks[0].blocks) == (-(-len(sinks[0]) // 7) if flush_cycles == 7 else 1)
        results.append(sinks[0].arrays())
    small, large = results
    assert len(small["t"]) > 200 and small.keys() == large.keys()
    for k in small:
        np.testing.assert_array_equal(small[k], large[k], strict=True)
    assert np.any(small["torque"] != 0) and np.any(small["omega"] != 0)

    # by hand: one station's cycles, recorded as the replay records them
    from fpev_can.nodes.station import ControllerStation

    station = ControllerStation(Setup(proto), encode_outputs=False)
    buffer = CycleBuffer(proto.n, reference=True)
    fields = ("t", "omega", "omega_dot", "slip", "torque", "speed", "speed_ref", "mode", "faults")
    expect: dict[str, list] = {k: [] for k in fields}
    for cid, data, t in zip(
        frames.can_id.tolist(), frames.payloads(), frames.t.tolist(), strict=True
    ):
        if cid in proto.tx_ids or not station.on_frame(cid, data):
            continue
        out, torque = station.core.out, [t * 1e3 + i for i in range(proto.n)]
        ref = math.nan if len(buffer) % 3 else t
        buffer.record(t, station, torque, ref)
        for k, v in (
            ("t", [t]),
            ("omega", out.omega),
            ("omega_dot", out.omega_dot),
            ("slip", out.slip),
            ("torque", torque),
            ("speed", [out.speed_est]),
            ("speed_ref", [ref]),
            ("mode", [station.mode]),
            ("faults", [station.fault_word]),
        ):
            expect[k] += v
    count = len(buffer)
    block = buffer.take(5)
    assert len(buffer) == 0 and count == len(expect["t"]) > 200
    np.testing.assert_array_equal(block["cycle"], np.arange(5, 5 + count), strict=True)
    for k in fields:
        dtype = {"mode": np.int16, "faults": np.int64}.get(k, np.float64)
        want = np.asarray(expect[k], dtype)
        if k in ("omega", "omega_dot", "slip", "torque"):
            want = want.reshape(-1, proto.n)
        np.testing.assert_array_equal(block[k], want, strict=True)
    empty = buffer.take(0)
    assert empty["omega"].shape == (0, proto.n) and empty["t"].shape == (0,)
