"""Every shipped vehicle profile through load, a replay of a log of its bus and the check
command. A new profile needs a log here (the test fails until it has one)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from fpev_can.cli import main
from fpev_can.config import load_config
from fpev_can.nodes.setup import load_protocol
from fpev_can.vehicles.profile import DEFAULT_PROFILE

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "tests" / "data"
SHIPPED = sorted(DEFAULT_PROFILE.parent.glob("*.yaml"))
#: Profile -> a log of its bus in tests/data.
LOGS = {
    "fpev4.yaml": DATA / "demo_lockstep.log",
    "rav4_2018.yaml": DATA / "rav4_2018-08-02_seg40_20-32s.log",
    "rav4_2019.yaml": DATA / "rav4_2019_2020-02-03_44-84s_bound.log",
}


def test_every_shipped_profile_has_a_log_and_a_link_in_configs():
    assert {p.name for p in SHIPPED} == set(LOGS)
    for p in SHIPPED:
        assert (REPO / "configs" / "vehicles" / p.name).read_text() == p.read_text()


@pytest.mark.parametrize("profile", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_shipped_profile_loads_replays_and_checks(profile, tmp_path, capsys):
    proto = load_protocol(load_config(), vehicle=profile)
    assert proto.profile.name == profile.stem
    log = LOGS[profile.name]
    out = tmp_path / "replay"
    args = ["-q", "replay", str(log), "--vehicle", str(profile), "--out", str(out)]
    assert main([*args, "--no-plot", "--no-csv", "--no-progress"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames_used"] > 0 and summary["cycles"] > 100
    assert summary["crc_errors"] == 0
    if proto.inputs.reference_speed is not None:
        assert summary["speed_ref_rmse_mps"] < 0.3
    capsys.readouterr()
    code = main(["-q", "vehicle", "check", "--vehicle", str(profile), str(log), "--no-replay"])
    captured = capsys.readouterr()
    assert code in (0, 1), captured.err  # warnings (a logger's dropped frames), no errors
    assert "0 errors" in captured.out
    assert "accel_x reads opposite" not in captured.err
