"""The second shipped car: a Toyota RAV4 (2019-20) on its DBC as strym publishes it,
its profile extending the 2017-18 one, its real log replayed (a 40 s slice in tests/data
that always runs; the whole 115 s log of ../shared/data when it is here)."""

from __future__ import annotations

import json
from pathlib import Path

import cantools
import numpy as np
import pytest
import yaml

from fpev_can.cli import main
from fpev_can.config import load_config
from fpev_can.errors import ConfigError
from fpev_can.logio.reader import read_log
from fpev_can.nodes.setup import Setup, load_protocol
from fpev_can.replay import replay_frames
from fpev_can.vehicles.profile import DEFAULT_PROFILE, load_profile

REPO = Path(__file__).resolve().parents[1]
PROFILE = REPO / "configs" / "vehicles" / "rav4_2019.yaml"
SIBLING = REPO / "configs" / "vehicles" / "rav4_2018.yaml"
SLICE = REPO / "tests" / "data" / "rav4_2019_2020-02-03_44-84s_bound.log"
SHARED = REPO.parent / "shared" / "data" / "rav4-2019-verifiedcan"
FULL_LOG = SHARED / "rav4_2019_2020-02-03.log"
GOAL_RMSE_MPS = 0.3  # issue 22: under 0.3 m/s against the car's SPEED over the whole log
STANDSTILL = (52.0, 74.0)  # seconds into the full log: the car stands (SPEED 0)


def test_profile_and_dbc_are_packaged_and_the_dbc_is_as_published():
    packaged = DEFAULT_PROFILE.parent
    assert PROFILE.read_text() == (packaged / "rav4_2019.yaml").read_text()
    dbc = packaged / "toyota_rav4_2019.dbc"
    assert (PROFILE.parent / "toyota_rav4_2019.dbc").read_bytes() == dbc.read_bytes()
    if (SHARED / "toyota_rav4_2019.dbc").exists():
        assert dbc.read_bytes() == (SHARED / "toyota_rav4_2019.dbc").read_bytes()
    with pytest.raises(cantools.database.UnsupportedDatabaseFormatError, match="VAL_ 295"):
        cantools.database.load_file(str(dbc), strict=False)  # unedited: cantools refuses it


def test_the_profile_extends_its_sibling_and_binds_on_the_published_dbc(caplog):
    newer, older = load_profile(PROFILE), load_profile(SIBLING)
    assert newer.inputs.wheels == older.inputs.wheels  # written once, in the sibling
    assert newer.driven == older.driven == ("FL", "FR")
    assert newer.config == older.config
    assert newer.inputs.accel_x.scale == 1 and older.inputs.accel_x.scale == -1
    assert newer.inputs.reference_speed.message == "SPEED"
    assert newer.inputs.reference_speed.scale == 1
    assert "KINEMATICS" not in newer.messages and "KINEMATICS" in older.messages
    proto = load_protocol(load_config(), vehicle=PROFILE)
    assert "VAL_ 295 GEAR" in caplog.text  # the orphan line left out, named
    assert [line.line for line in proto.codec.dropped] == [710, 723, 724, 735, 753, 781]
    assert {w.speed.unit for w in proto.wheels} == {"km/h"}  # the DBC says kph
    assert proto.cfg.vehicle.tire_radius_m == 0.362 and proto.cfg.vehicle.mass_kg == 1600


def _replay(log: Path, vehicle: Path, channel: str | None) -> tuple[dict, dict]:
    proto = load_protocol(load_config(), vehicle=vehicle)
    frames, report = read_log(log)
    res = replay_frames(frames, report, Setup(proto), channel=channel)
    return res.summary, res.series[0].arrays()


def _flipped(tmp_path: Path) -> Path:
    """The profile with the sibling's sign copied onto the accelerometer."""
    data = yaml.safe_load(PROFILE.read_text())
    data["extends"] = str(SIBLING)
    data["dbc"] = str(PROFILE.parent / data["dbc"])
    data["inputs"]["accel_x"]["scale"] = -1
    path = tmp_path / "flipped.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_slice_replays_under_the_goal_through_the_stop(tmp_path):
    """The slice: braking from 7 m/s to a stop, 25 s standing, the launch to 8 m/s; bound
    messages only, as the logger dropped them (gaps up to 0.58 s)."""
    out = tmp_path / "out"
    assert main(["replay", str(SLICE), "--vehicle", str(PROFILE), "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["crc_errors"] == 0 and s["frames_used"] == 2210
    assert s["speed_ref_signal"] == "SPEED.SPEED" and s["speed_ref_scale"] == 1
    assert s["speed_ref_rmse_mps"] < GOAL_RMSE_MPS  # 0.102
    flipped, _ = _replay(SLICE, _flipped(tmp_path), None)
    assert flipped["speed_ref_rmse_mps"] > 2 * s["speed_ref_rmse_mps"]


@pytest.mark.skipif(not FULL_LOG.exists(), reason=f"{FULL_LOG} not here (the slice runs)")
def test_whole_log_replays_under_the_goal_through_gaps_and_standstill(tmp_path):
    """The README's closing figures: 115 s, 115,278 cycles, RMSE 0.085 m/s (at worst
    0.58 m/s), the ten WHEEL_SPEEDS gaps longer than 0.5 s and the 25 s standstill held."""
    summary, a = _replay(FULL_LOG, PROFILE, "can0")
    assert summary["cycles"] == 115_278
    assert summary["speed_ref_rmse_mps"] < GOAL_RMSE_MPS
    assert round(summary["speed_ref_rmse_mps"], 3) == 0.085
    assert summary["speed_ref_max_err_mps"] < 0.6
    t = a["t"] - a["t"][0]
    standing = (t > STANDSTILL[0]) & (t < STANDSTILL[1])
    assert np.all(a["speed_ref"][standing] == 0.0)
    assert np.max(np.abs(a["speed"][standing])) < 0.05
    wheel_t = _wheel_times()
    gaps = np.diff(wheel_t)
    assert np.sum(gaps > 0.5) == 10 and 0.68 < gaps.max() < 0.70
    for i in np.flatnonzero(gaps > 0.5):  # each long gap: the second after it stays close
        after = (a["t"] > wheel_t[i + 1]) & (a["t"] < wheel_t[i + 1] + 1.0)
        ok = np.isfinite(a["speed_ref"]) & after
        assert np.max(np.abs(a["speed"] - a["speed_ref"])[ok]) < 0.6


def _wheel_times() -> np.ndarray:
    """Receive times of WHEEL_SPEEDS (0xAA) on can0 of the full log."""
    frames, _ = read_log(FULL_LOG)
    can0 = frames.channel == frames.channel_names.index("can0")
    return frames.t[can0 & (frames.can_id == 0xAA)]


# ------------------------------------------------------------------------------ extends


def _write(path: Path, data: dict) -> Path:
    path.write_text(yaml.safe_dump(data))
    return path


def test_extends_cycle_and_missing_base_are_errors_naming_the_files(tmp_path):
    a, b = tmp_path / "a.yaml", tmp_path / "b.yaml"
    _write(a, {"extends": "b.yaml", "name": "a"})
    _write(b, {"extends": "a.yaml", "name": "b"})
    with pytest.raises(
        ConfigError,
        match=r"b\.yaml: extends: a\.yaml: a cycle \(.*a\.yaml -> .*b\.yaml -> .*a\.yaml\)",
    ):
        load_profile(a)
    _write(a, {"extends": "nowhere.yaml"})
    with pytest.raises(ConfigError, match=r"a\.yaml: extends: nowhere\.yaml: no such profile"):
        load_profile(a)
    _write(a, {"extends": 3})
    with pytest.raises(ConfigError, match=r"a\.yaml: extends: the path of a profile file"):
        load_profile(a)


def test_extends_merges_mappings_and_keeps_the_bases_dbc_relative_to_it(tmp_path):
    sub = tmp_path / "sub"
    sub.mkdir()
    child = _write(
        sub / "child.yaml",
        {
            "extends": str(SIBLING),
            "inputs": {"wheels": {"FL": {"cutoff_hz": 20}}},
            "messages": {"KINEMATICS": None},
        },
    )
    p = load_profile(child)
    assert p.inputs.wheels["FL"].cutoff_hz == 20
    assert p.inputs.wheels["FL"].speed == load_profile(SIBLING).inputs.wheels["FL"].speed
    assert "KINEMATICS" not in p.messages
    proto = load_protocol(load_config(), vehicle=child)  # the sibling's DBC, found from sub/
    assert "WHEEL_SPEEDS" in proto.codec
