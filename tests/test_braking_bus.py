"""Braking and the slip target over the bus: the packaged profile's brake request,
regenerative limit, friction brake command and target status, the station's fault
reaction to a lost brake request, the stop of the braking study over CAN."""

from __future__ import annotations

import json

import cantools
import numpy as np
import pytest

from fpev_can.canbus.codec import Codec
from fpev_can.cli import main
from fpev_can.config import BRAKING_CONFIG, PACKAGE_DATA, load_config, to_dict, with_overrides
from fpev_can.control.slip_target import (
    NO_SLIP_TARGET,
    TARGET_ADAPTIVE,
    TARGET_FIXED,
    TARGET_REQUESTED,
)
from fpev_can.core import MODE_SAFE_STOP
from fpev_can.errors import DbcError
from fpev_can.logio import read_log
from fpev_can.nodes.setup import Setup, load_protocol
from fpev_can.nodes.station import ControllerStation
from fpev_can.sim.lockstep import run_lockstep_loop
from fpev_can.studies.braking.stops import (
    run_stop,
    run_stop_over_can,
    stop_config,
    stop_metrics,
)
from fpev_can.vehicles.profile import WHEEL_STATUS_OUTPUTS, load_profile, profile_from_dict
from fpev_can.vehicles.protocol import Protocol
from fpev_can.vehicles.vehicle_frames import VehicleFrames

DBC = cantools.database.load_file(str(PACKAGE_DATA / "fpev4.dbc"))


@pytest.fixture(scope="module")
def braking_cfg():
    return load_config(BRAKING_CONFIG)


def _protocol(cfg, profile=None, dbc=None):
    """The protocol of ``profile`` (default: the packaged one) on ``dbc`` (the packaged)."""
    path = dbc or PACKAGE_DATA / "fpev4.dbc"
    return Protocol(Codec.from_dbc(path), cfg, str(path), profile or load_profile(), "test")


def _profile(**changes):
    """The packaged profile with top-level sections changed (dicts merged one level)."""
    data = to_dict(load_profile())
    for section, values in changes.items():
        data[section] = {**data[section], **values}
    return profile_from_dict(data, "test profile")


# ---------------------------------------------------------------- 1. targets from signals
def test_station_requests_no_target_until_a_signal_carries_one(sawyer_cfg):
    st = ControllerStation(Setup(load_protocol(sawyer_cfg)))
    assert st.inp.slip_target == NO_SLIP_TARGET and st.inp.brake_slip_target == NO_SLIP_TARGET
    assert st.inp.brake_valid and not st.brake_seen  # none yet: no request, not lost


def _sources_sent(log, proto):
    """(target, source) of every wheel in each CTRL_TARGET frame of a traffic log."""
    frames, _ = read_log(log)
    msg = DBC.get_message_by_name("CTRL_TARGET")
    rows = []
    for k in np.flatnonzero(frames.can_id == msg.frame_id):
        if True:
            d = msg.decode(bytes(frames.data[k, : frames.dlc[k]]), decode_choices=False)
            rows.append([(d[f"TARGET_{w}"], d[f"SOURCE_{w}"]) for w in proto.wheel_names])
    return rows


def test_adaptive_target_is_used_over_the_bus(sawyer_cfg, tmp_path):
    """The simulated VCU requests no target: the station runs the core's own (adaptive
    here), and the status frame says which target is in use."""
    cfg = with_overrides(
        sawyer_cfg, {"controller.slip_target_mode": "adaptive", "scenario.duration_s": 0.6}
    )
    proto = load_protocol(cfg)
    log = tmp_path / "adaptive.log"
    res = run_lockstep_loop(Setup(proto), log_path=log)
    assert res.controller.crc_errors == 0
    sent = _sources_sent(log, proto)
    assert len(sent) == 60  # every 10 ms
    sources = {s for row in sent for _, s in row}
    assert TARGET_REQUESTED not in sources
    assert TARGET_ADAPTIVE in sources  # the estimate was trusted at some point
    # from the fixed target (until the estimate is trusted) to the estimate's
    assert sent[0] == [(pytest.approx(cfg.controller.slip_target), TARGET_FIXED)] * 4
    assert all(0.0 < t <= 0.6 for row in sent for t, _ in row)


def test_a_requested_target_still_wins(sawyer_cfg, tmp_path):
    cfg = with_overrides(
        sawyer_cfg, {"controller.slip_target_mode": "adaptive", "scenario.duration_s": 0.2}
    )
    proto = load_protocol(cfg)
    drv = proto.driver_message
    msg = DBC.get_message_by_name(drv.name)

    def request_0_3(_cycle, frames):
        out = []
        for fid, data in frames:
            if fid == drv.frame_id:
                d = msg.decode(data, decode_choices=False)
                torque, enable, counter = d["TORQUE_DEMAND"], bool(d["ENABLE"]), d["COUNTER"]
                out.append((fid, VehicleFrames(proto).encode_driver(torque, 0.3, enable, counter)))
            else:
                out.append((fid, data))
        return out

    log = tmp_path / "requested.log"
    run_lockstep_loop(Setup(proto), log_path=log, tamper=request_0_3)
    sent = _sources_sent(log, proto)
    assert sent and all(
        s == TARGET_REQUESTED and t == pytest.approx(0.3) for r in sent for t, s in r
    )


# ---------------------------------------------------------------- 2. DBC, profile, proof
def test_packaged_profile_binds_the_braking_messages(braking_cfg):
    p = load_protocol(braking_cfg)
    assert (
        p.inputs.brake_message.name,
        p.inputs.brake_decel.signal,
        p.inputs.brake_slip_target.signal,
    ) == (
        "BRAKE_REQ",
        "BRAKE_DECEL",
        "BRAKE_SLIP_TARGET",
    )
    assert p.inputs.regen_limit.mc.name == "BMS_LIMITS" and p.inputs.regen_limit.unit == "Nm"
    assert [w.friction.signal for w in p.wheels if w.friction] == [
        "FB_FL"
    ]  # braking.yaml: one corner
    assert [mc.name for mc in p.outputs.friction_messages] == ["BRAKE_CMD"]
    assert p.periods[DBC.get_message_by_name("BRAKE_CMD").frame_id] == 20
    names = {
        name: [w.status[name].signal for w in p.wheels if name in w.status]
        for name in WHEEL_STATUS_OUTPUTS
    }
    assert names == {
        "slip_target": ["TARGET_FL"],
        "target_source": ["SOURCE_FL"],
        "peak_slip": ["PEAK_SLIP_FL"],
        "peak_mu": ["PEAK_MU_FL"],
    }


def test_friction_output_beyond_its_grid_fails_at_start_up(braking_cfg):
    cfg = with_overrides(braking_cfg, {"brake.friction_torque_max_nm": 2500.0})
    with pytest.raises(DbcError, match=r"outputs.friction.FL: .*FB_FL covers 0 to 2047 Nm"):
        load_protocol(cfg)


def test_friction_output_whose_grid_rounds_above_the_limit_fails(braking_cfg, tmp_path):
    """A 4 N m grid: 1003 N m, the limit, is sent as 1004; the proof refuses it."""
    text = (PACKAGE_DATA / "fpev4.dbc").read_text()
    dbc = tmp_path / "coarse.dbc"
    dbc.write_text(
        text.replace("SG_ FB_FL : 12|11@1+ (1,0) [0|2047]", "SG_ FB_FL : 12|11@1+ (4,0) [0|8188]")
    )
    cfg = with_overrides(braking_cfg, {"brake.friction_torque_max_nm": 1003.0})
    with pytest.raises(DbcError, match=r"outputs.friction.FL: .*sent as 1004 Nm, outside 0..brake"):
        _protocol(cfg, dbc=dbc)


def test_friction_output_in_the_torque_message_is_refused(braking_cfg):
    profile = _profile(outputs={"friction": {"FL": {"message": "TORQUE_CMD", "signal": "TQ_FR"}}})
    cfg = with_overrides(braking_cfg, {"brake.friction_torque_max_nm": 500.0})
    with pytest.raises(DbcError, match=r"outputs.friction.FL: TORQUE_CMD.TQ_FR is in the torque"):
        _protocol(cfg, profile)


def test_friction_output_on_another_output_s_signal_is_refused(sawyer_cfg):
    fl = {"message": "BRAKE_CMD", "signal": "FB_FL"}
    profile = _profile(outputs={"friction": {"FL": fl, "FR": fl}})
    with pytest.raises(DbcError, match=r"outputs.friction.FR: BRAKE_CMD.FB_FL is bound to"):
        _protocol(sawyer_cfg, profile)


def test_brake_request_in_the_driver_message_is_refused(braking_cfg):
    profile = _profile(
        inputs={
            "brake_decel": {"message": "DRIVER_REQ", "signal": "SLIP_TARGET", "unit": "m/s^2"},
            "brake_slip_target": None,
        }
    )
    with pytest.raises(DbcError, match=r"inputs.brake_decel: the brake request must have its own"):
        _protocol(braking_cfg, profile)


def test_profile_checks_of_the_braking_keys():
    with pytest.raises(Exception, match=r"inputs.brake_slip_target: needs a brake request"):
        _profile(inputs={"brake_decel": None})
    with pytest.raises(Exception, match=r"inputs.brake_slip_target: must be in the brake"):
        _profile(inputs={"brake_slip_target": {"message": "DRIVER_REQ", "signal": "SLIP_TARGET"}})
    with pytest.raises(Exception, match=r"outputs.friction.XX: not one of the wheels"):
        _profile(outputs={"friction": {"XX": {"message": "BRAKE_CMD", "signal": "FB_FL"}}})


# ---------------------------------------------------------------- the stop over CAN
@pytest.fixture(scope="module")
def wet_stop(braking_cfg):
    cfg = stop_config(braking_cfg, "wet", 20)
    can_tr, res = run_stop_over_can(cfg)
    return cfg, can_tr, res, run_stop(cfg)


def test_stop_over_can_matches_the_in_process_study(wet_stop):
    """The same stop over the bus and in process. They differ only by what the bus
    quantises: the brake request to 0.02 m/s^2 (1 g is sent as 9.80), the motor torque to
    0.25 N m and the friction brake request to 1 N m, sent every 20 ms (held by the brake
    unit in between, against every 1 ms in process; the brake's own lag is 70 ms). Each
    moves the stop by well under a percent (measured: 18.239 against 18.232 m on wet), so
    the distance within 1 %, the energies within 2 %, the slip RMS within 0.001 (a thirtieth
    of the issue's 0.03 bound) and the estimate's error within 0.001; no lock either way."""
    cfg, can_tr, res, study_tr = wet_stop
    assert res.controller.crc_errors == 0 and res.vehicle.lockstep_timeouts == 0
    assert res.vehicle.torque_rejected == 0
    bus, ref = stop_metrics(can_tr, cfg), stop_metrics(study_tr, cfg)
    assert bus["stopping_distance_m"] == pytest.approx(ref["stopping_distance_m"], rel=0.01)
    assert bus["mean_decel_mps2"] == pytest.approx(ref["mean_decel_mps2"], rel=0.02)
    for k in ("regen_energy_kj", "friction_energy_kj"):
        assert bus[k] == pytest.approx(ref[k], rel=0.02), k
    assert abs(bus["slip_rms"] - ref["slip_rms"]) < 1e-3
    assert abs(bus["slip_est_err_rms"] - ref["slip_est_err_rms"]) < 1e-3
    assert bus["lock_ms"] == ref["lock_ms"] == 0.0
    # the friction brake acted over the bus: the plant's brake followed the frames
    assert can_tr.friction_true.max() > 400.0 and can_tr.motor_true.min() < -250.0


def test_lost_brake_request_while_braking(braking_cfg):
    """The brake request stops after 0.5 s of a stop: no motor torque from the loss on
    (safe stop), and the friction brake gets the last valid request unmodulated."""
    cfg = stop_config(braking_cfg, "wet", 20)
    proto = load_protocol(cfg)
    brake_id = proto.inputs.brake_message.frame_id

    def lose_brake(cycle, frames):
        return [f for f in frames if cycle < 500 or f[0] != brake_id]

    tr = run_lockstep_loop(Setup(proto), tamper=lose_brake, cycles=1200).trajectory
    last_valid, lost = 480, 480 + 20 + 8  # its period, then service.driver_timeout_s late
    assert np.all(tr.torque[lost:] == 0.0) and np.all(tr.mode[lost:] == MODE_SAFE_STOP)
    assert np.any(tr.torque[:last_valid] != 0.0)
    st = ControllerStation(Setup(proto))
    request = 9.80 * st.core.decel_torque  # 1 g as BRAKE_DECEL carries it
    assert np.allclose(tr.friction_cmd[lost:], request) and np.allclose(
        tr.driver_request[lost:], -request
    )
    # the plant's brake got it too (its 70 ms lag settled), from the 20 ms frames
    assert tr.friction_true[-1, 0] == pytest.approx(request, abs=1.0)


def test_demo_brake_cli(tmp_path):
    out, log = tmp_path / "b", tmp_path / "dry.log"
    args = ["-q", "demo", "--scenario", "brake", "--surface", "dry", "--out", str(out)]
    assert main([*args, "--log", str(log)]) == 0
    s = json.loads((out / "summary.json").read_text())
    frames, _ = read_log(log)  # every brake command of the stop on the wire
    brake_cmd = DBC.get_message_by_name("BRAKE_CMD")
    sent = frames.data[frames.can_id == brake_cmd.frame_id]
    fb = [brake_cmd.decode(bytes(d[: brake_cmd.length]))["FB_FL"] for d in sent]
    assert len(fb) == s["cycles"] // 20 + 1 and max(fb) > 500.0
    assert s["surface"] == "dry" and s["crc_errors"] == 0
    assert s["over_can"]["stopping_distance_m"] == pytest.approx(
        s["in_process"]["stopping_distance_m"], rel=0.01
    )
    assert (out / "brake.png").stat().st_size > 20_000
    assert main(["-q", "demo", "--scenario", "brake", "--surface", "mud", "--out", str(out)]) == 2
    assert main(["-q", "demo", "--surface", "dry", "--out", str(out)]) == 2


def test_regenerative_limit_over_the_bus(braking_cfg):
    """BMS_LIMITS says 0 from 0.3 s on: the motors stop regenerating, the friction brake
    takes the whole request; the limit's frames stopping (lost after Nt of their 100 ms
    periods) counts as 0 too."""
    cfg = stop_config(braking_cfg, "dry", 20)
    proto = load_protocol(cfg)
    regen_id = proto.inputs.regen_limit.mc.frame_id

    def limit_0(cycle, frames):
        if cycle < 300:
            return frames
        return [
            (
                f,
                VehicleFrames(proto).encode_regen(0.0, (cycle // 100) & 0xF)
                if f == regen_id
                else d,
            )
            for f, d in frames
        ]

    def silent(cycle, frames):
        return [f for f in frames if cycle < 300 or f[0] != regen_id]

    zero = run_lockstep_loop(Setup(proto), tamper=limit_0, cycles=1000).trajectory
    assert zero.torque[250, 0] < -250.0  # regenerating before
    # the motor's braking ramps out at the rate limit (50 N m a cycle), then none
    assert np.all(zero.torque[310:, 0] == 0.0) and zero.friction_cmd[-1, 0] > 900.0
    lost = run_lockstep_loop(Setup(proto), tamper=silent, cycles=1000).trajectory
    timeout = cfg.service.timeout_cycles * 100  # after the last frame, at cycle 200
    assert lost.torque[200 + timeout - 5, 0] < -250.0
    assert np.all(lost.torque[200 + timeout + 10 :, 0] == 0.0)


def test_target_source_that_cannot_hold_its_values_fails_at_start_up(braking_cfg, tmp_path):
    """SOURCE_FL as 1 bit: "requested" (2) would be sent as 0, "fixed"."""
    text = (PACKAGE_DATA / "fpev4.dbc").read_text()
    dbc = tmp_path / "one_bit.dbc"
    dbc.write_text(
        text.replace("SG_ SOURCE_FL : 52|2@1+ (1,0) [0|2]", "SG_ SOURCE_FL : 52|1@1+ (1,0) [0|1]")
    )
    with pytest.raises(
        DbcError, match=r"outputs.target_source.FL: CTRL_TARGET.SOURCE_FL: 2 is sent as"
    ):
        _protocol(braking_cfg, dbc=dbc)
