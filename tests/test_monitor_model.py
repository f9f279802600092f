"""Monitor model and log player: figures from frames, checked against cantools' own decode."""

from __future__ import annotations

import math

import cantools
import pytest

from fpev_can.canbus import DEFAULT_DBC
from fpev_can.canbus.busload import frame_bits
from fpev_can.logio import read_log
from fpev_can.monitor.model import SILENCE_S, MonitorModel
from fpev_can.monitor.sources import Frame, LogPlayer
from fpev_can.nodes.setup import Setup, load_protocol
from monitor_logs import FL_CRC, RL_LOST, T0, write_fault_log

DEMO_LOG = "demo_lockstep.log"


@pytest.fixture(scope="module")
def proto(sawyer_cfg):
    return load_protocol(sawyer_cfg)


@pytest.fixture(scope="module")
def demo(repo):
    return LogPlayer.from_file(repo / "tests" / "data" / DEMO_LOG)


@pytest.fixture(scope="module")
def fault_log(tmp_path_factory, sawyer_cfg):
    return write_fault_log(tmp_path_factory.mktemp("monitor") / "faults.log", sawyer_cfg)


def reference(path, name):
    """(t, decoded signals) of every frame of message ``name``, by cantools."""
    db = cantools.database.load_file(str(DEFAULT_DBC))
    msg = db.get_message_by_name(name)
    frames, _ = read_log(path)
    return [
        (t, msg.decode(d, decode_choices=False))
        for t, cid, d in frames.iter_frames()
        if cid == msg.frame_id
    ]


def test_wheels_show_the_recorded_slip_at_the_recorded_time(repo, demo, proto):
    slips = reference(repo / "tests" / "data" / DEMO_LOG, "CTRL_SLIP")
    drivers = reference(repo / "tests" / "data" / DEMO_LOG, "DRIVER_REQ")
    model = MonitorModel(Setup(proto))
    checked = 0
    for f in demo.frames:
        model.feed(f.t, f.can_id, f.data)
        if f.can_id == proto.wheels[0].slip.mc.frame_id:
            t, want = next((t, v) for t, v in slips if t == f.t)
            fig = model.figures(t)
            target = [v for td, v in drivers if td <= t][-1]["SLIP_TARGET"]
            for w in fig.wheels:
                assert w.slip == pytest.approx(want[f"SLIP_{w.name}"], abs=1e-9)
                assert w.slip_target == pytest.approx(target, abs=1e-9)
            checked += 1
    assert checked == len(slips) == 30
    fig = model.figures()
    assert fig.state == "SLIP_CONTROL" and fig.faults == () and fig.fault_word == 0
    assert fig.controller_silent_since is None
    # the recording has none of the braking messages (BRAKE_CMD, BRAKE_REQ, BMS_LIMITS)
    # nor the target status (CTRL_TARGET, CTRL_PEAK): the profile binds them, they read 0
    assert [m.frames for m in fig.messages][:10] == [300, 300, 300, 300, 300, 301, 0, 60, 0, 0]
    assert [m.frames for m in fig.messages][10:] == [30, 30, 0, 0]
    assert {w.target_source for w in fig.wheels} == {"requested"}  # SLIP_TARGET 0.2
    assert all(
        m.crc_errors == m.counter_errors == m.dlc_errors == m.frames_lost == 0 for m in fig.messages
    )  # though the recording's clock has pauses of 6 ms
    # the controller's last command (zero torque at its stop) came 54 ms after the one before
    assert [m.gaps for m in fig.messages] == [0, 0, 0, 0, 0, 1] + [0] * 8
    assert fig.bus_load_worst_case == pytest.approx(0.799, abs=5e-4)  # dbc-report's figure
    assert len(model.history) == 30 and model.history[-1][1][0] == slips[-1][1]["SLIP_FL"]


def test_fault_log_names_the_faults_and_counts_the_errors(fault_log, proto):
    player = LogPlayer.from_file(fault_log)
    model = MonitorModel(Setup(proto))
    seen: set[str] = set()
    rl_faults: set[str] = set()
    for f in player.frames:
        model.feed(f.t, f.can_id, f.data)
        if f.can_id == proto.outputs.status["state"].mc.frame_id:
            fig = model.figures(f.t)
            seen.update(fig.faults)
            rl_faults.update(fig.wheels[2].faults)
            assert fig.wheels[1].faults == ()  # FR never had a fault
            if fig.faults:
                assert fig.state == "DEGRADED" or "WHEEL_LOST_RL" not in fig.faults
    assert {"WHEEL_LOST_RL", "LOAD_ENC_RL", "CRC_ERROR"} <= seen
    assert rl_faults == {"WHEEL_LOST_RL", "LOAD_ENC_RL"}
    fig = model.figures()
    msgs = {m.name: m for m in fig.messages}
    assert msgs["WHEEL_FL_ENC"].crc_errors == FL_CRC[1] - FL_CRC[0]
    assert msgs["WHEEL_RL_ENC"].gaps == 1 and msgs["WHEEL_RL_ENC"].frames_lost == 0
    assert msgs["WHEEL_FL_ENC"].frames_lost == FL_CRC[1] - FL_CRC[0]  # counter jumps over them
    assert msgs["WHEEL_RL_ENC"].frames == 260 - (RL_LOST[1] - RL_LOST[0])
    assert msgs["WHEEL_FR_ENC"].crc_errors == msgs["WHEEL_FR_ENC"].frames_lost == 0


def test_wheel_speed_from_load_positions_across_the_wrap(proto):
    model = MonitorModel(Setup(proto))
    mc = proto.wheel_messages[0]
    step, start = 3000, (1 << 20) - 10_000  # wraps past 2^20 after 4 frames
    for k in range(12):
        data = mc.encode_e2e([(start + k * step) % (1 << 20), 0], k)
        model.feed(T0 + k * 0.0007, mc.frame_id, data)  # receive times jitter; frames are 1 ms
    want = step * 2 * math.pi / (1 << 20) / 1e-3
    assert model.figures().wheels[0].speed_radps == pytest.approx(want, rel=1e-12)
    # a lost frame (counter jumps by 2) spans two periods
    model.feed(
        T0 + 13 * 0.0007, mc.frame_id, mc.encode_e2e([(start + 13 * step) % (1 << 20), 0], 13)
    )
    assert model.figures().wheels[0].speed_radps == pytest.approx(want, rel=1e-12)
    assert model.figures().wheels[1].speed_radps is None
    assert model.figures().messages[0].frames_lost == 1
    # 8 ms late but in sequence: the sender's clock, no loss; then 21 ms without a frame:
    # a gap, whose losses the 4-bit counter cannot count
    t = T0 + 13 * 0.0007
    for k, dt in ((14, 0.008), (35, 0.021), (36, 0.001)):
        t += dt
        model.feed(t, mc.frame_id, mc.encode_e2e([(start + k * step) % (1 << 20), 0], k))
        fig = model.figures()
        assert fig.messages[0].frames_lost == 1
        assert fig.messages[0].gaps == (k >= 35)
        assert fig.messages[0].counter_errors == 1
    assert fig.wheels[0].speed_radps == pytest.approx(want, rel=1e-12)


def test_silent_controller_and_bus_load(proto):
    model = MonitorModel(Setup(proto))
    fig = model.figures(T0)
    assert fig.controller_silent_since == T0 and not fig.controller_ever_seen
    mc = proto.wheel_messages[0]
    for k in range(1000):  # sensor frames only, 1 ms apart
        model.feed(T0 + k * 1e-3, mc.frame_id, mc.encode_e2e([k, k], k))
    fig = model.figures(T0 + 0.999)
    assert fig.controller_silent_since == T0 and fig.mode is None and fig.faults == ()
    assert fig.messages[0].rate_hz == pytest.approx(1000, rel=2e-3)
    assert fig.bus_load == pytest.approx(1000 * frame_bits(6, worst_case=False) / 1e6, rel=2e-3)
    st = proto.outputs.status["state"].mc
    status = dict(proto.report_frames(5.0, 2, 0, 0, [0.0] * 4, 0))
    model.feed(T0 + 1.0, st.frame_id, status[st.frame_id])
    assert model.figures(T0 + 1.0 + SILENCE_S / 2).controller_silent_since is None
    late = model.figures(T0 + 1.0 + 2 * SILENCE_S)
    assert late.controller_silent_since == T0 + 1.0 and late.controller_ever_seen
    assert late.speed_est_mps == pytest.approx(5.0) and late.state == "SLIP_CONTROL"


def test_bad_frames_count_and_do_not_change_the_values(proto):
    model = MonitorModel(Setup(proto))
    sl = proto.wheels[0].slip.mc
    good = dict(proto.report_frames(0.0, 2, 0, 0, [0.1, 0.2, 0.3, 0.4], 0))[sl.frame_id]
    other = dict(proto.report_frames(0.0, 2, 0, 0, [0.5] * 4, 1))[sl.frame_id]
    model.feed(T0, sl.frame_id, good)
    model.feed(T0 + 0.01, sl.frame_id, other[:-1])  # DLC
    model.feed(T0 + 0.02, sl.frame_id, bytes((good[0] ^ 1,)) + good[1:])  # CRC
    model.feed(T0 + 0.03, sl.frame_id, good)  # repeated
    model.feed(T0 + 0.04, 0x7FF, b"\x01\x02")  # not in the profile
    fig = model.figures()
    assert [w.slip for w in fig.wheels] == [0.1, 0.2, 0.3, 0.4]
    m = {m.name: m for m in fig.messages}["CTRL_SLIP"]
    assert (m.frames, m.dlc_errors, m.crc_errors, m.counter_errors) == (4, 1, 1, 1)
    assert fig.frames_other == 1 and fig.frames_total == 5
    model.reset_counters()
    fig = model.figures()
    m = {m.name: m for m in fig.messages}["CTRL_SLIP"]
    assert (m.frames, m.dlc_errors, m.crc_errors, fig.frames_total) == (0, 0, 0, 0)
    assert [w.slip for w in fig.wheels] == [0.1, 0.2, 0.3, 0.4]  # values stay
    assert fig.as_dict()["wheels"][3]["slip"] == 0.4


def test_log_player_pace_pause_and_seek():
    frames = [Frame(100.0 + 0.01 * k, 0x100, b"") for k in range(101)]  # 1 s of log
    p = LogPlayer(frames, "x", speed=2.0)
    assert len(p.poll(0.0)) == 1
    assert len(p.poll(0.1)) == 20 and p.elapsed == pytest.approx(0.2)
    p.paused = True
    assert p.poll(10.0) == [] and p.elapsed == pytest.approx(0.2)
    assert len(p.seek(0.3)) == 30 and not p.rewound
    back = p.seek(-0.25)
    assert p.rewound and len(back) == 26 and back[0] is frames[0]
    p.paused = False
    p.poll(100.0)
    assert p.finished and p.elapsed == pytest.approx(1.0)
    with pytest.raises(Exception, match="--speed"):
        LogPlayer(frames, "x", speed=0)


def test_lockstep_log_at_simulated_time_reads_its_real_rates(sawyer_cfg, proto, tmp_path):
    """A lockstep run's log is stamped with simulated time (1 kHz from a fixed epoch,
    issue 14), however fast it ran: the monitor reads each message at its DBC rate and
    the bus load at dbc-report's figure without stuffing, not the wall clock's."""
    from fpev_can.canbus.busload import bus_load
    from fpev_can.config import with_overrides
    from fpev_can.sim.lockstep import run_lockstep_loop

    cfg = with_overrides(sawyer_cfg, {"scenario.duration_s": 1.2})
    log = tmp_path / "lockstep.log"
    run_lockstep_loop(Setup(load_protocol(cfg)), log_path=log)  # a protocol of its own config
    player = LogPlayer.from_file(log)
    model = MonitorModel(Setup(proto))
    for f in player.play_to(1.1):  # the last second before the controller's stop
        model.feed(f.t, f.can_id, f.data)
    fig = model.figures(player.position)
    rates = {m.name: m.rate_hz for m in fig.messages}
    dbc = {f["name"]: f for f in bus_load(proto.codec.db)["frames"]}
    assert rates == pytest.approx({name: f["rate_hz"] for name, f in dbc.items()}, abs=1.0)
    assert fig.bus_load == pytest.approx(bus_load(proto.codec.db)["bus_load_nominal"], abs=0.002)
    assert all(m.gaps == m.frames_lost == m.counter_errors == 0 for m in fig.messages)


def test_status_target_source_and_peak_when_bound(sawyer_cfg, proto, tmp_path):
    """A lockstep run with the adaptive target: each wheel shows the target in use and its
    source from CTRL_TARGET, the peak estimates from CTRL_PEAK (the simulated VCU
    requests none: no "requested")."""
    from fpev_can.config import with_overrides
    from fpev_can.sim.lockstep import run_lockstep_loop

    cfg = with_overrides(
        sawyer_cfg, {"scenario.duration_s": 0.6, "controller.slip_target_mode": "adaptive"}
    )
    log = tmp_path / "adaptive.log"
    run_lockstep_loop(Setup(load_protocol(cfg)), log_path=log)  # a protocol of its own config
    targets = reference(log, "CTRL_TARGET")
    peaks = reference(log, "CTRL_PEAK")
    player = LogPlayer.from_file(log)
    model = MonitorModel(Setup(proto))
    seen = set()
    for f in player.play_to(0.6):
        model.feed(f.t, f.can_id, f.data)
        if f.can_id == targets_id(proto):
            fig = model.figures(f.t)
            want = [v for t, v in targets if t == f.t][-1]
            for w in fig.wheels:
                assert w.slip_target == pytest.approx(want[f"TARGET_{w.name}"], abs=1e-9)
                src = {0: "fixed", 1: "adaptive", 2: "requested"}[want[f"SOURCE_{w.name}"]]
                assert w.target_source == src
                seen.add(src)
    assert seen == {"fixed", "adaptive"}
    last = model.figures()
    assert last.wheels[0].peak_mu == pytest.approx(peaks[-1][1]["PEAK_MU_FL"], abs=1e-9)
    assert last.wheels[0].peak_mu > 0.0 and last.wheels[0].friction_cmd_nm == 0.0


def targets_id(proto):
    return proto.codec["CTRL_TARGET"].frame_id
