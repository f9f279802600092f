"""The CAN service: lockstep loop against direct simulation, receive checks, sent frames."""

import json
import threading
import time

import can
import cantools
import numpy as np
import pytest

from fpev_can.canbus import DEFAULT_DBC
from fpev_can.cli import main
from fpev_can.config import PACKAGE_DATA, load_config, with_overrides
from fpev_can.core import MODE_OFF, MODE_SAFE_STOP
from fpev_can.errors import DbcError
from fpev_can.logio import read_log
from fpev_can.nodes.controller import ControllerNode
from fpev_can.nodes.setup import Setup, load_protocol
from fpev_can.nodes.station import ControllerStation
from fpev_can.nodes.vehicle import VehicleStation
from fpev_can.safety import DRIVER_LOST, WHEEL_LOST, fault_names
from fpev_can.sim.closed_loop import run_closed_loop
from fpev_can.sim.lockstep import run_lockstep_loop
from fpev_can.vehicles.protocol import Protocol
from vehicle_side import torque_command


@pytest.fixture(scope="module")
def short_cfg(sawyer_cfg):
    return with_overrides(sawyer_cfg, {"scenario.duration_s": 0.4})


@pytest.fixture(scope="module")
def proto(short_cfg):
    return load_protocol(short_cfg)


@pytest.mark.parametrize("which", ["sawyer", "paper"])
def test_lockstep_over_can_equals_direct_simulation(which, sawyer_cfg, paper_cfg):
    cfg = with_overrides(
        sawyer_cfg if which == "sawyer" else paper_cfg, {"scenario.duration_s": 0.4}
    )
    res = run_lockstep_loop(Setup(load_protocol(cfg)))
    assert res.controller.deadline_misses == 0 and res.vehicle.lockstep_timeouts == 0
    assert res.vehicle.torque_frames == 400
    # The bus quantizes the torque to the DBC's 0.25 Nm; with the same rounding the
    # direct simulation gives the identical trajectory.
    same = run_closed_loop(cfg, torque_step_nm=0.25)
    np.testing.assert_array_equal(res.trajectory.slip_true, same.slip_true)
    np.testing.assert_array_equal(res.trajectory.slip_est, same.slip_est)
    # Without it, the difference stays within a few torque steps' worth of slip.
    exact = run_closed_loop(cfg)
    assert np.max(np.abs(res.trajectory.slip_true - exact.slip_true)) < 0.01


def _frames_for_cycle(vs: VehicleStation):
    return vs.sensor_frames()


def test_station_counts_and_drops_bad_frames(short_cfg, proto):
    st = ControllerStation(Setup(proto))
    vs = VehicleStation(Setup(proto))
    for _ in range(3):  # a few good cycles
        for cid, data in vs.sensor_frames():
            st.on_frame(cid, data)
        vs.advance()
    assert st.stats.cycles == 3 and st.fault_word == 0
    frames = vs.sensor_frames()
    wheel_id, wheel_data = frames[1]
    bad_crc = bytes([wheel_data[0] ^ 0xFF]) + wheel_data[1:]
    assert st.on_frame(wheel_id, bad_crc) == []
    assert st.on_frame(wheel_id, wheel_data[:-1]) == []  # wrong DLC
    assert st.on_frame(0x7FF, b"\x00") == []  # unknown ID
    assert st.on_frame(proto.torque_message.frame_id, bytes(8)) == []  # our own TX ID
    sent = []
    for cid, data in frames:
        sent += st.on_frame(cid, data)
    assert [cid for cid, _ in sent] == [proto.torque_message.frame_id]
    err = st.error_counts()
    assert err["crc_errors"] == 1 and err["dlc_errors"] == 1
    assert st.stats.unknown_frames == 1 and st.unknown_ids[0x7FF] == 1
    assert st.stats.tx_id_conflicts == 1
    names = fault_names(st.fault_word)
    assert {"CRC_ERROR", "DLC_ERROR", "TX_ID_CONFLICT"} <= set(names)
    assert st.mode == MODE_SAFE_STOP  # a TX conflict stops torque
    # repeated counter: the same wheel frame again is rejected as stale
    vs.advance()
    frames = vs.sensor_frames()
    st.on_frame(*frames[1])
    before = st.error_counts()["counter_repeated"]
    assert st.on_frame(*frames[1]) == []
    assert st.error_counts()["counter_repeated"] == before + 1


def test_missing_wheel_frame_runs_cycle_late_then_times_out(short_cfg, proto):
    st = ControllerStation(Setup(proto))
    vs = VehicleStation(Setup(proto))
    lost_id = proto.wheel_ids[2]
    sent_per_cycle = []
    for k in range(20):
        out = []
        for cid, data in vs.sensor_frames():
            if cid == lost_id and k >= 5:
                continue
            out += st.on_frame(cid, data)
        sent_per_cycle.append(out)
        vs.advance()
    # from cycle 5 on the set never completes: each cycle runs when the next one starts
    assert st.stats.deadline_cycles >= 10
    assert st.fault_word >> (WHEEL_LOST + 2) & 1
    assert st.fault_word & (1 << DRIVER_LOST) == 0


def test_driver_lost_stops_torque_within_10_ms(short_cfg, proto):
    st = ControllerStation(Setup(proto))
    vs = VehicleStation(Setup(proto))
    last_driver = None
    for k in range(60):
        for cid, data in vs.sensor_frames():
            if cid == proto.driver_message.frame_id:
                if k > 20:
                    continue
                last_driver = k
            for tx_id, tx in st.on_frame(cid, data):
                if tx_id == proto.torque_message.frame_id:
                    torques, mode, _ = torque_command(proto, tx)
                    if mode == MODE_SAFE_STOP:
                        assert k - last_driver <= 10
                        assert all(t == 0 for t in torques)
                        return
        vs.advance()
    pytest.fail("no safe stop after the driver request was lost")


def test_dbc_disagreeing_with_config_fails_at_start(short_cfg):
    with pytest.raises(
        DbcError,
        match=r"LOAD_POS has 20 bits but the configuration's "
        r"encoders\.load_bits is 18",
    ):
        load_protocol(with_overrides(short_cfg, {"encoders.load_bits": 18}))
    from fpev_can.canbus.codec import Codec

    db = cantools.database.load_file(str(DEFAULT_DBC))
    db.messages.remove(db.get_message_by_name("ACCEL"))
    with pytest.raises(DbcError, match="missing message ACCEL"):
        Protocol(Codec(db), short_cfg)


def test_zero_torque_on_stop(short_cfg, proto):
    chan = f"stop-test-{time.time_ns()}"
    ctrl = can.Bus(interface="virtual", channel=chan)
    peer = can.Bus(interface="virtual", channel=chan)
    node = ControllerNode(ControllerStation(Setup(proto)), ctrl, lockstep=False)
    t = threading.Thread(target=node.run, daemon=True)
    t.start()
    time.sleep(0.1)
    node.stop.set()
    t.join(5)
    last = None
    while (msg := peer.recv(timeout=0.2)) is not None:
        if msg.arbitration_id == proto.torque_message.frame_id:
            last = msg
    ctrl.shutdown(), peer.shutdown()
    assert last is not None
    torques, mode, _ = torque_command(proto, bytes(last.data))
    assert mode == MODE_OFF and torques == [0.0] * 4
    # with no sensors at all, timer cycles ran and reported the loss
    assert node.station.stats.cycles > 10


def test_demo_cli_frames_decode_identically_with_cantools(tmp_path):
    out, log = tmp_path / "demo", tmp_path / "demo.log"
    assert main(["-q", "demo", "--out", str(out), "--log", str(log), "--duration", "0.3"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    for key in (
        "frames_rx",
        "frames_tx",
        "crc_errors",
        "deadline_misses",
        "latency_us_p50",
        "latency_us_p99",
        "lambda_rmse",
    ):
        assert key in summary
    assert summary["crc_errors"] == 0 and summary["deadline_misses"] == 0
    # torque every cycle; status, slip, targets at 100 Hz; peaks, friction at 50 Hz
    assert summary["frames_tx"] == 300 + 3 * 30 + 2 * 15
    assert (out / "demo.png").stat().st_size > 10_000
    db = cantools.database.load_file(str(DEFAULT_DBC), strict=True)
    proto = load_protocol(load_config(PACKAGE_DATA / "fpev4_sawyer.yaml"))
    frames, report = read_log(log)
    assert report.ok and not report.bad_lines
    tx = 0
    for _t, cid, data in frames.iter_frames():
        mc = proto.codec.by_id[cid]
        theirs = db.decode_message(cid, data, decode_choices=False)
        ours = mc.decode_dict(data)
        assert ours.keys() == theirs.keys()
        for k in ours:
            assert ours[k] == pytest.approx(theirs[k], abs=1e-9), (hex(cid), k)
        assert mc.check_e2e(data)
        if cid in proto.tx_ids:
            tx += 1
    assert tx == 300 + 3 * 30 + 2 * 15 + 1  # those, and zero torque on exit
    # python-can reads the same log
    n_pycan = sum(1 for _ in can.LogReader(str(log)))
    assert n_pycan == len(frames)
