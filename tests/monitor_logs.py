"""Logs for the monitor tests: the closed loop of controller and vehicle stations with
faults injected as in tests/test_safety.py, written as candump -L at the cycle's time."""

from __future__ import annotations

from pathlib import Path

import can

from fpev_can.config import with_overrides
from fpev_can.logio.writer import TrafficLog
from fpev_can.nodes.setup import Setup, load_protocol
from fpev_can.nodes.station import ControllerStation
from fpev_can.nodes.vehicle import VehicleStation

T0 = 1_800_000_000.0
FL, RL = 0, 2
#: (first cycle, last cycle + 1) of each injection.
RL_LOST = (100, 120)  # RL's encoder frames dropped: WHEEL_LOST_RL, LOAD_ENC_RL
FL_CRC = (150, 153)  # FL's encoder frames with a wrong CRC: CRC_ERROR
CYCLES = 260


def drive_cfg(sawyer_cfg):
    """Four wheels at 10 m/s on dry tarmac with 300 Nm each (tests/test_safety.py)."""
    return with_overrides(
        sawyer_cfg,
        {
            "scenario.initial_speed_mps": 10.0,
            "scenario.road": [{"surface": "dry", "from_s": 0.0}],
            "scenario.driver": [{"from_s": 0.0, "torque_nm": 300.0, "slip_control": True}],
        },
    )


def write_fault_log(path: Path, sawyer_cfg) -> Path:
    """Write a closed-loop log with the RL_LOST and FL_CRC injections; return ``path``."""
    cfg = drive_cfg(sawyer_cfg)
    p = load_protocol(cfg)
    st, vs = ControllerStation(Setup(p)), VehicleStation(Setup(p))
    ts = cfg.estimator.sample_time_s
    rl, fl = p.wheel_ids[RL], p.wheel_ids[FL]
    writer = TrafficLog(path, channel="vcan0")
    try:
        for k in range(CYCLES):
            t = T0 + k * ts
            frames = vs.sensor_frames()
            if RL_LOST[0] <= k < RL_LOST[1]:
                frames = [f for f in frames if f[0] != rl]
            if FL_CRC[0] <= k < FL_CRC[1]:
                frames = [
                    (cid, bytes((d[0] ^ 0x5A,)) + d[1:]) if cid == fl else (cid, d)
                    for cid, d in frames
                ]
            out = []
            for j, (cid, data) in enumerate(frames):
                writer.received(_message(cid, data), t + j * 1e-6)
                out += st.on_frame(cid, data)
            if not any(cid == p.torque_message.frame_id for cid, _ in out):
                out += st.on_deadline()
            for j, (cid, data) in enumerate(out):
                writer.sent(_message(cid, data), t + 2e-4 + j * 1e-6)
                vs.on_frame(cid, data)
            vs.advance()
    finally:
        writer.close()
    return path


def _message(can_id: int, data: bytes) -> can.Message:
    return can.Message(arbitration_id=can_id, data=data, is_extended_id=False)
