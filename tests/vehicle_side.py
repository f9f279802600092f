"""Test helpers on the vehicle's side of a protocol (fpev_can.vehicles.vehicle_frames)."""

from __future__ import annotations

from fpev_can.canbus.codec import Value
from fpev_can.vehicles.protocol import Protocol
from fpev_can.vehicles.vehicle_frames import VehicleFrames


def torque_command(p: Protocol, data: bytes) -> tuple[list[float], Value, int | None] | None:
    """(every wheel's torque, 0 where the frame carries none; mode; counter) of a frame
    of ``p``'s first torque message, as the inverters read it; None for a wrong length or
    checksum."""
    assert bool(p.outputs.torque_messages), "the profile binds no torque command"
    dec = VehicleFrames(p).decode_torque(p.torque_message.frame_id, data)
    if dec is None:
        return None
    torques, mode, counter = dec
    return [torques.get(i, 0.0) for i in range(p.n)], mode, counter
