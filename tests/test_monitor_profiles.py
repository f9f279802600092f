"""The monitor on other vehicle profiles: a renamed bus, rear-wheel drive, observe only;
and the bus options it takes (python-can's, as ``run`` has them), not a node's."""

from __future__ import annotations

import json

import cantools
import pytest
import yaml

from fpev_can.cli import build_parser, main
from fpev_can.config import with_overrides
from fpev_can.logio import read_log
from fpev_can.monitor.app import OBSERVE_ONLY
from fpev_can.monitor.model import MonitorModel
from fpev_can.monitor.sources import LogPlayer
from fpev_can.nodes.events import MODE_NAMES
from fpev_can.nodes.setup import Setup, load_protocol
from fpev_can.replay import replay_frames
from fpev_can.sim.lockstep import run_lockstep_loop
from fpev_can.vehicles.profile import DEFAULT_PROFILE
from test_monitor_model import DEMO_LOG, reference
from test_profile import RAV4_LOG, RENAMED, _rav4_profile, _rwd_profile


@pytest.fixture(scope="module")
def short_cfg(sawyer_cfg):
    return with_overrides(sawyer_cfg, {"scenario.duration_s": 0.3})


def _feed(model: MonitorModel, path) -> MonitorModel:
    for f in LogPlayer.from_file(path).frames:
        model.feed(f.t, f.can_id, f.data, f.is_extended, f.is_fd)
    return model


def test_renamed_bus_shows_its_own_messages_and_values(short_cfg, tmp_path, capsys):
    """Other names, IDs and byte order, one torque frame per inverter: the monitor decodes
    the profile's signals (checked against cantools on the renamed DBC)."""
    proto = load_protocol(short_cfg, vehicle=RENAMED)
    log = tmp_path / "renamed.log"
    run_lockstep_loop(Setup(proto), log_path=log)
    assert (
        main(["monitor", "--vehicle", str(RENAMED), "--log", str(log), "--json", "--speed", "10"])
        == 0
    )
    fig = json.loads(capsys.readouterr().out.splitlines()[-1])
    db = cantools.database.load_file(str(RENAMED.parent / "fpev4_renamed.dbc"))
    frames, _ = read_log(log)
    decoded = {
        name: [
            db.get_message_by_name(name).decode(d, decode_choices=False)
            for _, cid, d in frames.iter_frames()
            if cid == db.get_message_by_name(name).frame_id
        ]
        for name in ("TC_SLIP", "INV_RR_CMD", "TC_STATUS")
    }
    slip, rr, status = (decoded[n][-1] for n in ("TC_SLIP", "INV_RR_CMD", "TC_STATUS"))
    assert [w["slip"] for w in fig["wheels"]] == pytest.approx(
        [slip[f"S_{w}"] for w in ("FL", "FR", "RL", "RR")], abs=1e-9
    )
    assert fig["wheels"][3]["torque_cmd_nm"] == pytest.approx(rr["TRQ"], abs=1e-9)
    assert fig["speed_est_mps"] == pytest.approx(status["VEH_SPD"], abs=1e-9)
    # the renamed DBC has no value tables: the service's own names of its state numbers
    assert not db.get_message_by_name("TC_STATUS").get_signal_by_name("STATE").choices
    assert fig["state"] == MODE_NAMES[int(status["STATE"])] == "SLIP_CONTROL"
    assert fig["mode"] == MODE_NAMES[int(rr["OPMODE"])]
    msgs = {m["name"]: m for m in fig["messages"]}
    assert {
        "ENC_FL",
        "IMU_DATA",
        "VCU_REQ",
        "INV_FL_CMD",
        "INV_RR_CMD",
        "TC_STATUS",
        "TC_SLIP",
    } <= set(msgs)
    assert msgs["INV_FL_CMD"]["frames"] == len(decoded["INV_RR_CMD"])  # one per cycle each
    assert all(
        m["crc_errors"] == m["counter_errors"] == m["dlc_errors"] == 0 for m in msgs.values()
    )
    assert fig["frames_other"] == 0 and fig["controller_outputs"]
    assert fig["wheels"][0]["speed_radps"] > 0  # from the big-endian POS_LOAD steps


def test_rear_wheel_drive_shows_its_wheels(short_cfg, tmp_path, capsys):
    """RWD: the front wheels are measured by an ABS wheel-speed frame (km/h, 100 Hz) and
    get no torque; the panels say so and show their speed in rad/s."""
    vehicle = _rwd_profile(tmp_path)
    proto = load_protocol(short_cfg, vehicle=vehicle)
    log = tmp_path / "rwd.log"
    res = run_lockstep_loop(Setup(proto), log_path=log)
    player, model = LogPlayer.from_file(log), MonitorModel(Setup(proto))
    for f in player.play_to(0.2):  # mid-run: the controller holds RL's slip
        model.feed(f.t, f.can_id, f.data)
    mid = model.figures(player.position).wheels
    k = round(0.2 / short_cfg.estimator.sample_time_s)
    assert mid[2].torque_cmd_nm == pytest.approx(res.trajectory.torque[k - 1, 2], abs=0.2)
    slip = [v for t, v in reference(log, "CTRL_SLIP") if t <= player.position][-1]
    assert mid[2].torque_cmd_nm > 10.0 and mid[2].slip == pytest.approx(slip["SLIP_RL"])
    model = _feed(MonitorModel(Setup(proto)), log)
    fig = model.figures()
    fl, _, rl, _ = fig.wheels
    assert (fl.driven, fl.commanded, fl.torque_cmd_nm, fl.driver_torque_nm) == (
        False,
        False,
        None,
        None,
    )
    assert rl.commanded and rl.torque_cmd_nm == 0.0  # the zero torque sent on exit
    # the front wheel's speed: the last ABS_SPEEDS sample (0.01 km/h steps) in rad/s
    r = short_cfg.vehicle.tire_radius_m
    abs_mc = proto.codec["ABS_SPEEDS"]
    last = [
        v
        for _, v in (
            (t, abs_mc.decode_dict(d))
            for t, cid, d in read_log(log)[0].iter_frames()
            if cid == abs_mc.frame_id
        )
    ][-1]
    assert fl.speed_radps == pytest.approx(last["WS_FL"] / 3.6 / r, rel=1e-9)
    assert {m.name: m.rate_hz for m in fig.messages}["ABS_SPEEDS"] == pytest.approx(100, abs=1)
    assert (
        main(["monitor", "--vehicle", str(vehicle), "--log", str(log), "--snapshot-after", "1"])
        == 0
    )
    screen = capsys.readouterr().out
    assert screen.count("command      not driven") == 2
    assert "ABS_SPEEDS" in screen and "no output" not in screen


def _observe_only(tmp_path):
    """The FPEV4 bus watched by a profile with no controller outputs and no driver."""
    data = yaml.safe_load(DEFAULT_PROFILE.read_text())
    data["name"] = "fpev4-observe"
    data["outputs"] = {}
    for key in ("driver_torque", "slip_target", "enable"):
        del data["inputs"][key]
    path = tmp_path / "observe.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_observe_only_profile_estimates_here_as_replay_does(repo, sawyer_cfg, tmp_path, capsys):
    """No controller output: the monitor runs the replay's estimator on what it hears,
    and shows the very slip and speed estimate ``replay`` computes from the same frames."""
    vehicle = _observe_only(tmp_path)
    demo = repo / "tests" / "data" / DEMO_LOG
    proto = load_protocol(sawyer_cfg, vehicle=vehicle)
    model = _feed(MonitorModel(Setup(proto)), demo)
    fig = model.figures()
    assert not fig.controller_outputs and fig.controller_silent_since is None
    assert fig.mode is fig.state is fig.slip_control_enabled is None and fig.faults == ()
    assert fig.estimated_here and model.slip_wheels == (0, 1, 2, 3)
    assert all(w.speed_radps > 0 and not w.commanded for w in fig.wheels)
    frames, report = read_log(demo)
    replayed = replay_frames(frames, report, Setup(proto)).series[0].arrays()
    assert len(replayed["t"]) > 200
    assert [w.slip for w in fig.wheels] == replayed["slip"][-1].tolist()
    assert fig.speed_est_mps == replayed["speed"][-1]
    assert max(w.slip for w in fig.wheels) > 0.1  # the launch's spin, seen from outside
    by_time = dict(zip(replayed["t"].tolist(), map(tuple, replayed["slip"].tolist()), strict=True))
    assert len(model.history) > 20  # the plot's: every 10th cycle, the same values
    assert all(by_time[t] == slips and target is None for t, slips, target in model.history)
    # the controller's and the driver's frames are not the profile's: counted apart
    others = (
        len(reference(demo, "TORQUE_CMD"))
        + len(reference(demo, "CTRL_SLIP"))
        + len(reference(demo, "CTRL_STATUS"))
        + len(reference(demo, "DRIVER_REQ"))
    )
    assert fig.frames_other == others
    assert (
        main(["monitor", "--vehicle", str(vehicle), "--log", str(demo), "--snapshot-after", "1"])
        == 0
    )
    screen = capsys.readouterr().out
    assert OBSERVE_ONLY in screen and "no frames from the controller" not in screen
    assert screen.count("command      no output") == 4 and "rad/s" in screen


def test_observe_only_on_the_real_rav4_log(repo, sawyer_cfg, tmp_path, capsys):
    if not RAV4_LOG.exists():
        pytest.skip(f"{RAV4_LOG} not here")
    vehicle = _rav4_profile(tmp_path)
    config = yaml.safe_load((repo / "configs" / "fpev4_sawyer.yaml").read_text())
    config.setdefault("service", {})["accel_max_mps2"] = 15.0  # the DBC's ACCEL_X range
    (tmp_path / "cfg.yaml").write_text(yaml.safe_dump(config))
    assert (
        main(
            [
                "monitor",
                "--config",
                str(tmp_path / "cfg.yaml"),
                "--vehicle",
                str(vehicle),
                "--log",
                str(RAV4_LOG),
                "--snapshot-after",
                "5",
            ]
        )
        == 0
    )
    screen = capsys.readouterr().out
    assert OBSERVE_ONLY in screen and "WHEEL_SPEEDS" in screen and "car speed" in screen
    assert screen.count(" km/h") >= 6  # four wheels, the estimate, the car's own speed
    assert "DBC worst case -- (no cycle times)" in screen and "0.0 %" not in screen
    cfg = with_overrides(sawyer_cfg, {"service.accel_max_mps2": 15.0})
    proto = load_protocol(cfg, vehicle=vehicle)
    player = LogPlayer.from_file(RAV4_LOG)
    model = MonitorModel(Setup(proto))
    for f in player.play_to(5.0):
        model.feed(f.t, f.can_id, f.data)
    fig = model.figures(player.position)
    msgs = {m.name: m for m in fig.messages}
    assert msgs["WHEEL_SPEEDS"].rate_hz == pytest.approx(83, abs=3)
    assert msgs["SPEED"].crc_errors == 0 and msgs["SPEED"].frames > 150  # Toyota checksum
    assert all(8.0 / 0.287 < w.speed_radps < 21.0 / 0.287 for w in fig.wheels)
    assert all(w.speed_unit == "km/h" and 28 < w.speed < 76 for w in fig.wheels)  # the DBC's
    # estimated here; this profile has no re-anchoring, so the estimate has drifted 2 m/s
    # below the car's speed in 5 s, and the slips read 0.1 (the shipped profile's do not:
    # test_monitor_terminal.py)
    assert all(w.slip is not None and 0.05 < w.slip < 0.15 for w in fig.wheels)
    assert 0.8 * fig.reference_speed_mps < fig.speed_est_mps < fig.reference_speed_mps
    assert fig.speed_unit == "km/h" and fig.bus_load_worst_case is None
    speed = [
        v
        for t, v in (
            (t, proto.codec["SPEED"].decode_dict(d))
            for t, cid, d in read_log(RAV4_LOG)[0].iter_frames()
            if cid == 0xB4 and t <= player.position
        )
    ][-1]["SPEED"]
    assert fig.reference_speed_mps == pytest.approx(speed / 3.6)


def test_monitor_takes_bus_options_and_no_node_options(capsys):
    assert (
        main(
            [
                "monitor",
                "-i",
                "virtual",
                "-c",
                "monitor-opts",
                "-b",
                "500000",
                "--json",
                "--duration",
                "0.2",
            ]
        )
        == 0
    )
    fig = json.loads(capsys.readouterr().out.splitlines()[-1])
    assert fig["bitrate"] == 500_000
    assert fig["bus_load_worst_case"] == pytest.approx(2 * 0.799, abs=1e-3)  # half the rate
    parser = build_parser()
    for node_option in ("--lockstep",):
        with pytest.raises(SystemExit):
            parser.parse_args(["monitor", node_option])
    args = parser.parse_args(
        [
            "monitor",
            "--log",
            "x.log",
            "--fd",
            "--data-bitrate",
            "2000000",
            "--bus-kwargs",
            "receive_own_messages=True",
        ]
    )
    assert (args.fd, args.data_bitrate, args.bus_kwargs) == (
        True,
        2_000_000,
        {"receive_own_messages": True},
    )
    run = parser.parse_args(["run", "--lockstep", "--log", "out.asc", "-i", "virtual"])
    assert run.lockstep and str(run.log) == "out.asc"  # run keeps both kinds
