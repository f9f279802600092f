"""A short run of the receive-path fuzz campaign (the long one: tools/fuzz_rx.py)."""

import subprocess
import sys

import pytest

from fpev_can.config import with_overrides
from fpev_can.nodes.setup import load_setup
from fpev_can.studies import fuzz_rx


@pytest.fixture(scope="module")
def fuzz():
    return fuzz_rx


def test_fuzz_campaign_short(fuzz, sawyer_cfg):
    res = fuzz.campaign(40_000, seed=7, setup=load_setup(sawyer_cfg))
    assert res.ok, res.report()
    assert res.frames >= 40_000
    o = res.outcomes
    # every outcome of the receive path was reached, and so was every kind of cycle
    for key in (
        "accepted",
        "dlc_error",
        "crc_error",
        "counter_repeated",
        "range_error",
        "unknown_id",
        "tx_id_conflict",
    ):
        assert o[key] > 0, key
    c = res.cycles
    assert c["normal"] > 1000 and c["degraded"] > 100 and c["safe_stop"] > 100
    assert res.torque_frames == c["total"]
    assert res.max_abs_torque == sawyer_cfg.controller.torque_max_nm  # the limit was reached


def test_fuzz_campaign_quarter_car_with_braking(fuzz, paper_cfg):
    """The paper's one-wheel car, whose slip controller may brake (torque_min -300)."""
    cfg = with_overrides(paper_cfg, {"bus.dbc": None})
    res = fuzz.campaign(15_000, seed=3, setup=load_setup(cfg))
    assert res.ok, res.report()


# A broken build of the station, made by patching a class: the compiled modules call each
# other directly, so the patch only takes in a process that runs them from source.
_CAMPAIGN = """
import json, sys
from fpev_can.nodes.setup import load_setup
from fpev_can.studies import fuzz_rx
{patch}
res = fuzz_rx.campaign(int(sys.argv[1]), seed=2, setup=load_setup(sys.argv[2]))
print(json.dumps({{"ok": res.ok, "poisoned": res.poisoned, "violations": res.violations[:3]}}))
"""


def _broken_campaign(repo, patch: str, frames: int) -> dict:
    """The campaign's result in a child process running from source, ``patch`` applied."""
    import json
    import os

    code = _CAMPAIGN.format(patch=patch)
    env = {**os.environ, "FPEV_CAN_PURE": "1"}
    cfg = str(repo / "configs" / "fpev4_sawyer.yaml")
    run = subprocess.run(
        [sys.executable, "-c", code, str(frames), cfg],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
        env=env,
    )
    assert run.returncode == 0, run.stderr
    return json.loads(run.stdout.splitlines()[-1])


def test_fuzz_finds_a_broken_limit(repo):
    """The oracle is not blind: without the driver cap the campaign reports violations."""
    patch = (
        "from fpev_can.control.limits import TorqueLimiter\n"
        "command = TorqueLimiter.command\n"
        "TorqueLimiter.command = lambda self, request, driver: command(self, request, self.t_max)"
    )
    res = _broken_campaign(repo, patch, 20_000)
    first = res["violations"][0]  # the cap broken either way: traction or while braking
    assert not res["ok"] and ("above the driver" in first or "while the driver brakes" in first)


def test_fuzz_tool_exit_code(fuzz, capsys):
    assert fuzz.main(["--frames", "3000", "--seed", "5"]) == 0
    out = capsys.readouterr().out
    assert "frames/s" in out and "rule violations: 0" in out


def test_fuzz_command_is_the_engines_main(repo):
    """tools/fuzz_rx.py is a thin command: same options, same report, same exit code."""
    cmd = [sys.executable, str(repo / "tools" / "fuzz_rx.py"), "--frames", "2000", "--seed", "5"]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False)
    assert run.returncode == 0, run.stderr
    lines = run.stdout.splitlines()
    assert lines[0].startswith("frames: ") and "rule violations: 0" in run.stdout
    res = fuzz_rx.campaign(2000, seed=5)
    assert lines[1:] == res.report().splitlines()[1:]  # line 0 carries the timing


def test_fuzz_covers_impossible_values_and_stale_replays(fuzz, sawyer_cfg):
    res = fuzz.campaign(40_000, seed=7, setup=load_setup(sawyer_cfg))
    assert res.injected["impossible_value"] > 10 and res.injected["stale_replay"] > 10
    assert res.poisoned == 0, res.report()


def test_fuzz_poison_oracle_is_not_blind(fuzz, sawyer_cfg, repo):
    """Without the plausibility gate, impossible samples reach the estimators and the
    campaign reports poisoned states (driving only: braking phases spend much of the
    campaign in safe stop, where no estimate is in use)."""
    patch = (
        "from fpev_can.estimation.plausibility import GATE_OK, WheelSampleGate\n"
        "WheelSampleGate.check = lambda self, load, motor, samples=1: GATE_OK\n"
        "import functools\n"
        "fuzz_rx.campaign = functools.partial(fuzz_rx.campaign, braking=False)"
    )
    res = _broken_campaign(repo, patch, 40_000)
    assert res["poisoned"] > 0 and not res["ok"]
    assert fuzz.campaign(40_000, seed=2, setup=load_setup(sawyer_cfg), braking=False).poisoned == 0
    assert fuzz.campaign(40_000, seed=2, setup=load_setup(sawyer_cfg)).poisoned == 0


def test_fuzz_campaign_with_braking_phases(fuzz, sawyer_cfg):
    """The packaged profile's brake request in phases (1 g, light, random; a requested
    braking target or none) and regenerative limits, hostile frames among them: the
    output rule, with D as the station ran with it, holds on every torque frame and the
    friction brake's rule on every friction frame."""
    cfg = with_overrides(sawyer_cfg, {"brake.friction_torque_max_nm": 1500.0})
    res = fuzz.campaign(30_000, seed=4, setup=load_setup(cfg))
    assert res.ok, res.report()
    assert res.braking_frames > 500 and res.friction_frames > 100
