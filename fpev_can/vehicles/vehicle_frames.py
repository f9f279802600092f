"""The vehicle's side of a protocol: the frames the simulated vehicle sends and reads.

:class:`VehicleFrames` is built on a :class:`~fpev_can.vehicles.protocol.Protocol` (the
controller's side: its bindings, guards and frames) and gives the frames of the other
nodes: the sensor frames, the driver and brake requests, the regenerative limit, and
the reading of the torque and friction brake commands. The simulated vehicle node
(:mod:`fpev_can.nodes.vehicle`), the fuzz campaign and the tests use it.
"""

from __future__ import annotations

from collections.abc import Sequence

from fpev_can.canbus.codec import MessageCodec, Value
from fpev_can.vehicles.bound import Bound
from fpev_can.vehicles.protocol import Protocol


class VehicleFrames:
    """The frames of the nodes around the controller, from its protocol's bindings."""

    def __init__(self, protocol: Protocol) -> None:
        self.protocol = protocol
        #: The reading of each torque message, by CAN ID (:meth:`decode_torque`).
        self.torque_readings = {
            mc.frame_id: TorqueReading(protocol, mc) for mc in protocol.outputs.torque_messages
        }

    def encode_sensor_message(
        self,
        mc: MessageCodec,
        loads: list[int],
        motors: list[int],
        speeds: list[float],
        accel: list[float],
        counter: int,
    ) -> bytes:
        """Payload of sensor message ``mc`` from the plant's readings (per wheel: load and
        motor counts, speed in rad/s; accel: x, y, yaw rate in SI)."""
        p = self.protocol
        fields: list[tuple[int, Value]] = []
        for i, w in enumerate(p.wheels):
            for b, v in (
                (w.position, loads[i]),
                (w.motor_position, motors[i]),
                (w.speed, speeds[i]),
            ):
                if b is not None and b.mc is mc:
                    fields.append((b.index, v / b.factor if b.factor != 1.0 else v))
        for b, v in self._accel_values(accel[0], accel[1], accel[2]):
            if b.mc is mc:
                fields.append((b.index, v / b.factor))
        return self._encode(mc, fields, counter)

    def _accel_values(self, ax: float, ay: float, yaw: float) -> list[tuple[Bound, float]]:
        """Each bound acceleration signal with its own value: ACC_X, then ACC_Y and the yaw
        rate where bound (a profile may bind the yaw rate without ACC_Y)."""
        i = self.protocol.inputs
        pairs = ((i.accel_x, ax), (i.accel_y, ay), (i.yaw_rate, yaw))
        return [(b, v) for b, v in pairs if b is not None]

    def encode_wheel(self, wheel: int, load: int, motor: int, counter: int) -> bytes:
        """Wheel ``wheel``'s position message with its load and motor counts (the rest 0)."""
        p = self.protocol
        fields = [
            (b.index, v)
            for b, v in ((p.wheels[wheel].position, load), (p.wheels[wheel].motor_position, motor))
            if b is not None
        ]
        return self._encode(p.wheel_messages[wheel], fields, counter)

    def encode_accel(self, ax: float, ay: float, yaw: float, counter: int) -> bytes:
        """The acceleration message (ACC_Y and yaw rate where the profile binds them)."""
        p = self.protocol
        fields = [(b.index, v / b.factor) for b, v in self._accel_values(ax, ay, yaw)]
        return self._encode(p.accel_message, fields, counter)

    def encode_driver(self, torque: float, slip_target: float, enable: bool, counter: int) -> bytes:
        """The driver request message (a profile that binds one)."""
        p = self.protocol
        demand = p.inputs.driver_torque
        if demand is None:
            p.fail("inputs.driver_torque", "the profile binds no driver request")
        fields: list[tuple[int, Value]] = [(demand.index, torque / demand.factor)]
        if p.inputs.slip_target is not None:
            fields.append((p.inputs.slip_target.index, slip_target / p.inputs.slip_target.factor))
        if p.inputs.enable is not None:
            fields.append((p.inputs.enable.index, 1 if enable else 0))
        return self._encode(demand.mc, fields, counter)

    def encode_brake(self, decel: float, torque: float, slip_target: float, counter: int) -> bytes:
        """The brake request message (a profile that binds one): the deceleration
        (m/s^2) and/or torque per wheel (N m) it binds, the braking target (0: none)."""
        p = self.protocol
        if p.inputs.brake_message is None:
            p.fail("inputs.brake_decel", "the profile binds no brake request")
        fields: list[tuple[int, Value]] = [
            (b.index, v / b.factor)
            for b, v in (
                (p.inputs.brake_decel, decel),
                (p.inputs.brake_torque, torque),
                (p.inputs.brake_slip_target, slip_target),
            )
            if b is not None
        ]
        return self._encode(p.inputs.brake_message, fields, counter)

    def encode_regen(self, limit: float, counter: int) -> bytes:
        """The regenerative limit message (N m per wheel; saturates to the DBC's range)."""
        p = self.protocol
        if p.inputs.regen_limit is None:
            p.fail("inputs.regen_limit", "the profile binds no regenerative limit")
        return self._encode(
            p.inputs.regen_limit.mc,
            [(p.inputs.regen_limit.index, limit / p.inputs.regen_limit.factor)],
            counter,
        )

    def decode_friction(self, frame_id: int, data: bytes) -> dict[int, float] | None:
        """{wheel: friction brake request in N m} of a friction frame with a valid length
        and checksum, else None."""
        p = self.protocol
        tx = p.tx.get(frame_id)
        if tx is None or tx.mc not in p.outputs.friction_messages or len(data) != tx.mc.length:
            return None
        vals = tx.guard.decode(data)
        if vals is None:
            return None
        return {
            i: vals[w.friction.index] * w.friction.factor
            for i, w in enumerate(p.wheels)
            if w.friction is not None and w.friction.mc is tx.mc
        }

    def decode_torque(
        self, frame_id: int, data: bytes
    ) -> tuple[dict[int, float], Value, int | None] | None:
        """({wheel: torque in Nm} of the wheels the frame carries, mode, counter) of a
        torque frame with a valid length and checksum, else None (mode 0 if the message
        carries none)."""
        reading = self.torque_readings.get(frame_id)
        if reading is None or not reading.read(data):
            return None
        return dict(zip(reading.wheels, reading.torque, strict=True)), reading.mode, reading.counter

    def _encode(self, mc: MessageCodec, fields: Sequence[tuple[int, Value]], counter: int) -> bytes:
        values: list[Value] = [0] * len(mc.signal_names)
        for i, v in fields:
            values[i] = v
        return self.protocol.guards[mc.name].encode(values, counter)


class TorqueReading:
    """Where one torque message carries its wheels' torques, mode and counter, and its
    last reading (:meth:`read`): ``torque[j]`` is wheel ``wheels[j]``'s, in N m. Reading
    a frame allocates nothing (the replay reads every recorded torque frame)."""

    def __init__(self, protocol: Protocol, mc: MessageCodec) -> None:
        guard = protocol.guards[mc.name]
        self.length: int = mc.length
        self.decode = guard.decode
        carried = [
            (i, w.torque)
            for i, w in enumerate(protocol.wheels)
            if w.torque is not None and w.torque.mc is mc
        ]
        self.wheels: list[int] = [i for i, _ in carried]
        self.indices: list[int] = [b.index for _, b in carried]
        self.factors: list[float] = [b.factor for _, b in carried]
        #: The mode signal's index and the counter's (-1: the message carries none).
        self.i_mode: int = next((b.index for b in protocol.outputs.mode if b.mc is mc), -1)
        self.i_counter: int = -1 if guard.i_counter is None else guard.i_counter
        self.torque: list[float] = [0.0] * len(carried)
        self.mode: Value = 0
        self.counter: int | None = None

    def read(self, data: bytes) -> bool:
        """Read ``data``: True and the reading updated if its length and checksum are
        valid, else False (the reading left as it was)."""
        if len(data) != self.length:
            return False
        values = self.decode(data)
        if values is None:
            return False
        torque, indices, factors = self.torque, self.indices, self.factors
        for j in range(len(torque)):
            torque[j] = values[indices[j]] * factors[j]
        self.mode = values[self.i_mode] if self.i_mode >= 0 else 0
        self.counter = int(values[self.i_counter]) if self.i_counter >= 0 else None  # 4-bit
        return True
