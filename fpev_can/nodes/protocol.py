"""The frames the nodes exchange, bound to one DBC and one configuration.

:class:`Protocol` checks at start-up that the DBC has every message and signal the
service needs and that the encoder bit widths agree with the configuration, so a wrong
DBC fails before the first cycle with a :class:`~fpev_can.errors.DbcError` naming it.
"""

from __future__ import annotations

from fpev_can.canbus.codec import Codec, MessageCodec
from fpev_can.config import Config
from fpev_can.errors import DbcError

WHEELS = ("FL", "FR", "RL", "RR")

#: message -> the signals the service reads or writes in it.
REQUIRED = {
    **{f"WHEEL_{w}_ENC": ("LOAD_POS", "MOTOR_POS", "COUNTER", "CRC") for w in WHEELS},
    "ACCEL": ("ACC_X", "COUNTER", "CRC"),
    "DRIVER_REQ": ("TORQUE_DEMAND", "SLIP_TARGET", "ENABLE", "COUNTER", "CRC"),
    "TORQUE_CMD": tuple(f"TQ_{w}" for w in WHEELS) + ("MODE", "COUNTER", "CRC"),
    "CTRL_STATUS": ("SPEED_EST", "STATE", "FAULTS", "DEADLINE_MISSES", "COUNTER", "CRC"),
    "CTRL_SLIP": tuple(f"SLIP_{w}" for w in WHEELS) + ("COUNTER", "CRC"),
}


def _signal_bits(mc: MessageCodec, name: str) -> int:
    return mc.message.get_signal_by_name(name).length


class Protocol:
    """Message codecs and signal positions for ``cfg.vehicle.wheels`` wheels."""

    def __init__(self, codec: Codec, cfg: Config, source: str = "DBC") -> None:
        missing = []
        for msg, signals in REQUIRED.items():
            if msg not in codec:
                missing.append(f"message {msg}")
                continue
            missing += [f"{msg}.{s}" for s in signals if s not in codec[msg].signal_names]
        if missing:
            raise DbcError(f"{source}: missing {', '.join(missing)}")
        n = self.n = cfg.vehicle.wheels
        self.codec = codec
        self.wheels = [codec[f"WHEEL_{w}_ENC"] for w in WHEELS[:n]]
        for mc in self.wheels:
            for sig, bits, key in (("LOAD_POS", cfg.encoders.load_bits, "encoders.load_bits"),
                                   ("MOTOR_POS", cfg.encoders.motor_bits,
                                    "encoders.motor_bits")):
                if _signal_bits(mc, sig) != bits:
                    raise DbcError(f"{source}: {mc.name}.{sig} has {_signal_bits(mc, sig)} bits "
                                   f"but the configuration's {key} is {bits}")
        self.accel = codec["ACCEL"]
        self.driver = codec["DRIVER_REQ"]
        self.torque = codec["TORQUE_CMD"]
        self.status = codec["CTRL_STATUS"]
        self.slip = codec["CTRL_SLIP"]
        for mc in (*self.wheels, self.accel, self.driver, self.torque, self.status, self.slip):
            if not mc.has_e2e:
                raise DbcError(f"{source}: {mc.name} lacks COUNTER/CRC protection")
        w0 = self.wheels[0]
        self.i_load, self.i_motor = w0.signal_index("LOAD_POS"), w0.signal_index("MOTOR_POS")
        self.i_counter = w0.signal_index("COUNTER")
        self.i_acc_x = self.accel.signal_index("ACC_X")
        self.i_acc_counter = self.accel.signal_index("COUNTER")
        d = self.driver
        self.i_demand, self.i_target = d.signal_index("TORQUE_DEMAND"), d.signal_index("SLIP_TARGET")
        self.i_enable, self.i_drv_counter = d.signal_index("ENABLE"), d.signal_index("COUNTER")
        self.wheel_ids = [mc.frame_id for mc in self.wheels]
        self.sensor_ids = self.wheel_ids + [self.accel.frame_id]
        self.rx_ids = self.sensor_ids + [self.driver.frame_id]
        self.tx_ids = [self.torque.frame_id, self.status.frame_id, self.slip.frame_id]
        # payload templates (all signals but COUNTER/CRC) and where each value goes
        pn = self.torque.payload_names
        self.tq_pos = [pn.index(f"TQ_{w}") for w in WHEELS]
        self.tq_mode_pos = pn.index("MODE")
        pn = self.status.payload_names
        self.st_pos = {s: pn.index(s) for s in ("SPEED_EST", "STATE", "FAULTS",
                                                 "DEADLINE_MISSES")}
        pn = self.slip.payload_names
        self.slip_pos = [pn.index(f"SLIP_{w}") for w in WHEELS]
        pn = self.driver.payload_names
        self.drv_pos = [pn.index(s) for s in ("TORQUE_DEMAND", "SLIP_TARGET", "ENABLE")]
        pn = self.wheels[0].payload_names
        self.enc_pos = [pn.index("LOAD_POS"), pn.index("MOTOR_POS")]
        pn = self.accel.payload_names
        self.acc_pos = {s: pn.index(s) for s in pn}
        self.i_tq = [self.torque.signal_index(f"TQ_{w}") for w in WHEELS[:n]]

    # ------------------------------------------------------------------ encoders
    def encode_torque(self, torques: list[float], mode: int, counter: int) -> bytes:
        values = [0.0] * len(self.torque.payload_names)
        for i, t in enumerate(torques):
            values[self.tq_pos[i]] = t
        values[self.tq_mode_pos] = mode
        return self.torque.encode_e2e(values, counter)

    def encode_status(self, speed: float, state: int, faults: int, misses: int,
                      counter: int) -> bytes:
        values = [0] * len(self.status.payload_names)
        p = self.st_pos
        values[p["SPEED_EST"]] = max(0.0, speed)
        values[p["STATE"]], values[p["FAULTS"]] = state, faults
        values[p["DEADLINE_MISSES"]] = min(misses, 255)
        return self.status.encode_e2e(values, counter)

    def encode_slip(self, slips: list[float], counter: int) -> bytes:
        values = [0.0] * len(self.slip.payload_names)
        for i, s in enumerate(slips):
            values[self.slip_pos[i]] = s
        return self.slip.encode_e2e(values, counter)

    def encode_wheel(self, wheel: int, load: int, motor: int, counter: int) -> bytes:
        values = [0] * 2
        values[self.enc_pos[0]], values[self.enc_pos[1]] = load, motor
        return self.wheels[wheel].encode_e2e(values, counter)

    def encode_accel(self, ax: float, ay: float, yaw: float, counter: int) -> bytes:
        values = [0.0] * len(self.accel.payload_names)
        p = self.acc_pos
        values[p["ACC_X"]] = ax
        if "ACC_Y" in p:
            values[p["ACC_Y"]] = ay
        if "YAW_RATE" in p:
            values[p["YAW_RATE"]] = yaw
        return self.accel.encode_e2e(values, counter)

    def encode_driver(self, torque: float, slip_target: float, enable: bool,
                      counter: int) -> bytes:
        values = [0.0] * 3
        values[self.drv_pos[0]], values[self.drv_pos[1]] = torque, slip_target
        values[self.drv_pos[2]] = 1 if enable else 0
        return self.driver.encode_e2e(values, counter)

    def decode_torque(self, data: bytes) -> tuple[list[float], int, int] | None:
        """(torques, mode, counter) of a TORQUE_CMD payload with a valid CRC, else None."""
        vals = self.torque.decode_e2e(data)
        if vals is None:
            return None
        return ([vals[i] for i in self.i_tq], vals[self.torque.signal_index("MODE")],
                vals[self.torque.signal_index("COUNTER")])
