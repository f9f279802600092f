"""``fpev-can monitor`` for scripts: --snapshot-after, --snapshot-svg, --json, errors."""

from __future__ import annotations

import json

import pytest

from fpev_can.cli import main
from test_monitor_model import DEMO_LOG, reference

WHEELS = ("FL", "FR", "RL", "RR")


def test_snapshot_prints_wheels_mode_and_faults(repo, capsys, tmp_path):
    log = repo / "tests" / "data" / DEMO_LOG
    svg = tmp_path / "shot.svg"
    assert (
        main(["monitor", "--log", str(log), "--snapshot-after", "1", "--snapshot-svg", str(svg)])
        == 0
    )
    out = capsys.readouterr().out
    # the log is 0.55 s long: the snapshot shows its end
    last = reference(log, "CTRL_SLIP")[-1][1]
    for w in WHEELS:
        assert f"━ {w} ━" in out or f"─ {w} ─" in out  # the panel's title in its border
    assert out.count(f"slip       {last['SLIP_FL']:.3f}") == 4
    assert "mode OFF" in out  # the controller's last command, at its stop
    assert "state     SLIP_CONTROL" in out and "faults (0):" in out
    assert "END" in out and "no frames from the controller" not in out
    assert svg.read_text().startswith("<svg") and "WHEEL_FL_ENC" in svg.read_text()


def test_json_one_object_per_second_of_input(repo, capsys):
    log = repo / "tests" / "data" / DEMO_LOG
    assert main(["monitor", "--log", str(log), "--json", "--speed", "4"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 1  # 0.55 s of log: the last, partial second
    fig = json.loads(lines[0])
    last = reference(log, "CTRL_SLIP")[-1][1]
    assert [w["slip"] for w in fig["wheels"]] == [last[f"SLIP_{w}"] for w in WHEELS]
    assert fig["state"] == "SLIP_CONTROL" and fig["faults"] == []
    assert {m["name"]: m["frames"] for m in fig["messages"]}["CTRL_SLIP"] == 30


def test_json_on_a_silent_bus(capsys):
    assert (
        main(
            [
                "monitor",
                "--interface",
                "virtual",
                "--channel",
                "monitor-cli-silent",
                "--json",
                "--duration",
                "1.2",
            ]
        )
        == 0
    )
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert len(lines) == 2
    assert not any(f["controller_ever_seen"] for f in lines)
    since = {f["controller_silent_since"] for f in lines}
    assert len(since) == 1 and None not in since  # the start, not each second anew


def test_snapshot_of_a_silent_bus_says_so(capsys):
    assert (
        main(
            [
                "monitor",
                "--interface",
                "virtual",
                "--channel",
                "monitor-cli-silent2",
                "--snapshot-after",
                "0.3",
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "no frames from the controller since start" in out
    assert "LIVE" in out and "bus virtual monitor-cli-silent2" in out


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--interface", "udp_multicast"], "refused"),
        (["--interface", "socketcan", "--channel", "fpev-no-such-can9"], "cannot open CAN bus"),
        (["--log", "nowhere.log"], "file not found"),
        (["--snapshot-svg", "x.svg"], "--snapshot-svg needs --snapshot-after"),
    ],
)
def test_bad_input_exits_2_naming_it(argv, message, capsys):
    runs = "--snapshot-svg" not in argv  # that one fails before running
    assert main(["monitor", *argv, *(["--snapshot-after", "0"] if runs else [])]) == 2
    assert message in capsys.readouterr().err


def test_bad_speed_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["monitor", "--speed", "0"])
    assert exc.value.code == 2 and "--speed" in capsys.readouterr().err


def test_the_browser_app_gets_the_same_options_but_web():
    from fpev_can.cli import build_parser
    from fpev_can.commands.monitor import _child_argv

    args = build_parser().parse_args(
        [
            "monitor",
            "--web",
            "--port",
            "9000",
            "--log",
            "x.log",
            "--speed",
            "2",
            "--interface",
            "virtual",
        ]
    )
    child = _child_argv(args)
    assert child[child.index("--log") + 1] == "x.log"
    assert child[child.index("--speed") + 1] == "2.0"
    assert child[child.index("--interface") + 1] == "virtual"
    assert not {"--web", "--port", "--host", "--lockstep"} & set(child)
