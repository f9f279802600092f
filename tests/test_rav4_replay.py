"""The real RAV4 log (a 12 s slice in tests/data) replayed with the shipped profile:
observe only, 83 Hz wheel speeds, the car's SPEED as reference, re-anchoring on."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fpev_can.cli import main
from fpev_can.config import load_config, with_overrides
from fpev_can.logio.reader import read_log
from fpev_can.nodes.setup import Setup, load_protocol
from fpev_can.replay import replay_frames
from fpev_can.vehicles.profile import DEFAULT_PROFILE
from fpev_can.vehicles.protocol import Protocol

REPO = Path(__file__).resolve().parents[1]
SLICE = REPO / "tests" / "data" / "rav4_2018-08-02_seg40_20-32s.log"
PROFILE = REPO / "configs" / "vehicles" / "rav4_2018.yaml"
GOAL_RMSE_MPS = 0.5  # issue 13: speed_ref_rmse_mps under 0.5 m/s against the car's SPEED


@pytest.fixture(scope="module")
def setup():
    proto = load_protocol(load_config(), vehicle=PROFILE)
    frames, report = read_log(SLICE)
    return proto, frames, report


def test_profile_is_packaged_and_linked_with_its_dbc():
    packaged = DEFAULT_PROFILE.parent / "rav4_2018.yaml"
    assert PROFILE.read_text() == packaged.read_text()
    for folder in (PROFILE.parent, packaged.parent):  # dbc: relative to either copy
        assert (folder / "toyota_2017.dbc").read_bytes() == (
            packaged.parent / "toyota_2017.dbc"
        ).read_bytes()


def test_the_profile_sets_the_cars_configuration(setup):
    proto, _, _ = setup
    cfg = proto.cfg
    assert cfg.estimator.reanchor_tau_s > 0 and cfg.vehicle.tire_radius_m == 0.362
    assert load_config().estimator.reanchor_tau_s == 0.0  # off by default
    assert not proto.outputs.torque_messages and proto.inputs.driver_torque is None  # observe only
    assert (
        proto.inputs.reference_speed is not None and proto.inputs.reference_speed.mc.name == "SPEED"
    )


def test_accel_x_counts_backward_on_the_log(setup):
    """The profile's scale -1 on KINEMATICS.ACCEL_X, checked on the log: the wheel
    speeds' change over 1 s moves against ACCEL_X averaged over that second (over the
    whole log a least-squares slope of -0.98; on this slice -0.50: it holds mostly
    cruising, where a grade and noise weigh more)."""
    proto, frames, _ = setup
    db = proto.codec
    ws, kin = db["WHEEL_SPEEDS"], db["KINEMATICS"]
    tw, v, ta, ax = [], [], [], []
    for t, cid, dlc, row in zip(frames.t, frames.can_id, frames.dlc, frames.data, strict=True):
        data = bytes(row[:dlc])
        if cid == ws.frame_id and dlc == 8:
            d = ws.decode_dict(data)
            tw.append(t)
            v.append(np.mean([d[f"WHEEL_SPEED_{w}"] for w in ("FL", "FR", "RL", "RR")]) / 3.6)
        elif cid == kin.frame_id and dlc == 8:
            ta.append(t)
            ax.append(kin.decode_dict(data)["ACCEL_X"])
    tw, v, ta = np.asarray(tw), np.asarray(v), np.asarray(ta)
    dv = (v[83:] - v[:-83]) / (tw[83:] - tw[:-83])  # 83 samples: about 1 s
    csum = np.concatenate(([0.0], np.cumsum(ax)))
    i0, i1 = np.searchsorted(ta, tw[:-83]), np.searchsorted(ta, tw[83:])
    a = (csum[i1] - csum[i0]) / (i1 - i0)
    a0, dv0 = a - a.mean(), dv - dv.mean()
    slope = float(a0 @ dv0 / (a0 @ a0))  # -0.50 on this slice (correlation -0.56)
    assert slope < 0.0 and np.corrcoef(a, dv)[0, 1] < 0.0
    assert proto.inputs.accel_x.factor == -1.0


def test_real_log_replays_with_the_shipped_profile(tmp_path, setup):
    proto, frames, _ = setup
    out = tmp_path / "rav4"
    assert main(["replay", str(SLICE), "--vehicle", str(PROFILE), "--out", str(out)]) == 0
    for name in ("replay.csv", "replay.png", "summary.json", "cycles.parquet"):
        assert (out / name).stat().st_size > 0, name
    s = json.loads((out / "summary.json").read_text())
    ids = frames.can_id
    bound = {proto.codec[m].frame_id for m in ("WHEEL_SPEEDS", "KINEMATICS", "SPEED")}
    assert s["frames_used"] == int(np.isin(ids, list(bound)).sum()) > 2000
    assert s["speed_ref_frames"] == int((ids == proto.codec["SPEED"].frame_id).sum())
    assert s["crc_errors"] == s["speed_ref_crc_errors"] == 0  # every Toyota checksum holds
    duration = float(frames.t[-1] - frames.t[0])
    assert abs(s["cycles"] - duration / 1e-3) <= 2  # a cycle per ms of log time
    assert s["speed_ref_cycles"] > 0.99 * s["cycles"]
    assert s["speed_ref_rmse_mps"] < GOAL_RMSE_MPS
    assert s["speed_ref_rmse_mps"] <= s["speed_ref_max_err_mps"]
    assert s["speed_ref_scale"] == proto.profile.inputs.reference_speed.scale
    header = (out / "replay.csv").read_text().split("\n", 1)[0].split(",")
    for col in ("t", "speed_est_mps", "speed_ref_mps", "slip_FL", "slip_FR", "slip_RL", "slip_RR"):
        assert col in header, col
    table = np.genfromtxt(out / "replay.csv", delimiter=",", names=True)
    ok = np.isfinite(table["speed_ref_mps"])
    err = table["speed_est_mps"][ok] - table["speed_ref_mps"][ok]
    assert np.sqrt(np.mean(err**2)) == pytest.approx(s["speed_ref_rmse_mps"], rel=1e-3)


def test_a_bad_toyota_checksum_is_counted(tmp_path):
    lines = SLICE.read_text().splitlines(keepends=True)
    at = next(i for i, line in enumerate(lines) if " can0 0B4#" in line)
    head, data = lines[at].rstrip("\n").split("#")
    flipped = f"{int(data[10:12], 16) ^ 0x01:02X}"
    lines[at] = f"{head}#{data[:10]}{flipped}{data[12:]}\n"
    log = tmp_path / "bad.log"
    log.write_text("".join(lines))
    assert (
        main(
            [
                "replay",
                str(log),
                "--vehicle",
                str(PROFILE),
                "--out",
                str(tmp_path / "o"),
                "--no-csv",
                "--no-plot",
            ]
        )
        == 0
    )
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["speed_ref_crc_errors"] == 1 and s["crc_errors"] == 1


def test_shadow_mode_of_an_observe_only_profile_is_a_usage_error(tmp_path, capsys):
    assert (
        main(
            [
                "replay",
                str(SLICE),
                "--vehicle",
                str(PROFILE),
                "--mode",
                "shadow",
                "--out",
                str(tmp_path),
            ]
        )
        == 2
    )
    assert "rav4_2018.yaml: the profile has no torque outputs" in capsys.readouterr().err


def _errors(cfg, setup) -> np.ndarray:
    proto, frames, report = setup
    if cfg is not proto.cfg:  # the same profile on the same DBC, built for this configuration
        proto = Protocol(proto.codec, cfg, proto.source, proto.profile, proto.profile_source)
    res = replay_frames(frames, report, Setup(proto))
    a = res.series[0].arrays()
    ok = np.isfinite(a["speed_ref"])
    return (a["speed"] - a["speed_ref"])[ok]


def test_reanchoring_holds_the_speed_the_paper_estimator_lets_drift(setup):
    """Without re-anchoring the estimate integrates the accelerometer and drifts away from
    the car's speed; with it, it stays under the goal and does not grow."""
    proto, _, _ = setup
    on = _errors(proto.cfg, setup)
    off = _errors(with_overrides(proto.cfg, {"estimator.reanchor_tau_s": 0.0}), setup)
    rms = {k: float(np.sqrt(np.mean(e**2))) for k, e in (("on", on), ("off", off))}
    assert rms["on"] < GOAL_RMSE_MPS < rms["off"]
    quarter = len(off) // 4
    drift_off = np.abs(off[-quarter:]).mean() - np.abs(off[:quarter]).mean()
    drift_on = np.abs(on[-quarter:]).mean() - np.abs(on[:quarter]).mean()
    assert drift_off > 0.5 and drift_on < drift_off / 4


def test_shadow_mode_compares_every_inverters_torque_frame(sawyer_cfg, tmp_path):
    """A per-inverter profile (four torque messages): process replay compares all four
    per cycle, and names the message and signal of a frame that differs."""
    from fpev_can.sim.lockstep import run_lockstep_loop

    renamed = REPO / "tests" / "data" / "fpev4_renamed.yaml"
    cfg = with_overrides(sawyer_cfg, {"scenario.duration_s": 0.1})
    proto = load_protocol(cfg, vehicle=renamed)
    log = tmp_path / "renamed.log"
    run_lockstep_loop(Setup(proto), log_path=log)
    frames, report = read_log(log)
    pr = replay_frames(frames, report, Setup(proto), mode="shadow").summary["process_replay"]
    cycles = int((frames.can_id == proto.torque_message.frame_id).sum())
    assert len(proto.outputs.torque_messages) == 4 and cycles > 50
    assert pr["all_matched"] and pr["recorded"] == pr["replayed"] == pr["matched"]
    assert pr["recorded"] in (4 * cycles, 4 * (cycles - 1))  # (the exit command aside)
    rr = proto.codec["INV_RR_CMD"]
    lines = log.read_text().splitlines(keepends=True)
    hits = [i for i, line in enumerate(lines) if f" {rr.frame_id:03X}#" in line]
    at = hits[len(hits) // 2]
    head, rest = lines[at].rstrip("\n").split("#")
    data, *marker = rest.split()  # python-can's R/T marker
    payload = bytearray.fromhex(data)
    values = rr.decode_dict(bytes(payload))
    values["TRQ"] += 1.0
    i_counter = proto.guards[rr.name].i_counter
    counter = int(rr.decode(bytes(payload))[i_counter]) if i_counter is not None else 0
    fields = [values[name] for name in rr.signal_names]
    new = proto.guards[rr.name].encode(fields, counter)
    lines[at] = " ".join([f"{head}#{new.hex().upper()}", *marker]) + "\n"
    log.write_text("".join(lines))
    frames, report = read_log(log)
    pr = replay_frames(frames, report, Setup(proto), mode="shadow").summary["process_replay"]
    assert not pr["all_matched"] and pr["matched"] == pr["recorded"] - 1
    assert pr["first_mismatch"]["message"] == "INV_RR_CMD"
    assert pr["first_mismatch"]["signal"] == "TRQ"


def test_a_fleet_of_car_logs_replays_with_the_profile(tmp_path):
    """`replay DIR --vehicle F`: every log of the folder is replayed with the profile (not
    the packaged FPEV4 bus), and the fleet table carries the reference-speed figures."""
    import pandas as pd

    lines = SLICE.read_text().splitlines(keepends=True)
    logs = tmp_path / "drives"
    logs.mkdir()
    half = len(lines) // 2
    (logs / "a.log").write_text("".join(lines[:half]))
    (logs / "b.log").write_text("".join(lines[half:]))
    out = tmp_path / "fleet"
    assert (
        main(
            [
                "-q",
                "replay",
                str(logs),
                "--vehicle",
                str(PROFILE),
                "--workers",
                "1",
                "--out",
                str(out),
                "--no-progress",
            ]
        )
        == 0
    )
    table = pd.read_parquet(out / "fleet.parquet").set_index("log")
    assert sorted(table.index) == ["a.log", "b.log"]
    assert table["error"].isna().all()
    assert (table["frames_used"] > 1000).all()
    assert (table["speed_ref_rmse_mps"] < GOAL_RMSE_MPS).all()


def _cut(frames, t0: float, seconds: float):
    """The frames without those stamped in [t0, t0 + seconds): a recording that paused."""
    keep = (frames.t < t0) | (frames.t >= t0 + seconds)
    return frames.take(keep)


def test_a_pause_in_the_wheel_speeds_is_a_gap(setup):
    """No sensor set at the cycle rate (83 Hz wheel speeds): gaps count on the wheels'
    frames against their own period (three periods, 36 ms), not never."""
    proto, frames, report = setup
    clean = replay_frames(frames, report, Setup(proto)).summary
    assert clean["gap_count"] == 0, clean["gaps"][:3]
    t0 = float(frames.t[0]) + 5.0
    cut = replay_frames(_cut(frames, t0, 0.2), report, Setup(proto)).summary
    assert cut["gap_count"] == 1
    (gap,) = cut["gaps"]
    assert gap["t"] >= t0 + 0.2 and 0.2 <= gap["duration_s"] < 0.25
    short = replay_frames(_cut(frames, t0, 0.02), report, Setup(proto)).summary
    assert short["gap_count"] == 0  # under three periods: not a gap
