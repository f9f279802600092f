"""The frames the nodes exchange, bound to one DBC and one configuration.

:class:`Protocol` checks at start-up that the DBC has every message and signal the
service needs and that it agrees with the configuration, so a wrong DBC fails before the
first cycle with a :class:`~fpev_can.errors.DbcError` naming the file and the signal:

* encoder positions: bit widths equal ``encoders.*_bits``, raw unsigned counts;
* E2E: every message has COUNTER (4 bits) and CRC (one byte);
* TORQUE_CMD.TQ_*: the range covers +-``controller.torque_max_nm`` and the scale is finer
  than one cycle's rate limit; DRIVER_REQ.TORQUE_DEMAND covers 0..torque_max_nm;
* DRIVER_REQ.SLIP_TARGET covers ``controller.slip_target`` with a scale of at most 0.01;
  CTRL_SLIP.SLIP_* cover -1..1 with a scale of at most 0.01;
* ACCEL.ACC_X covers +-``service.accel_max_mps2`` (else implausible readings saturate
  into the plausible range);
* MODE and STATE hold 0..4, FAULTS has at least 16 bits;
* cycle times (GenMsgCycleTime): DRIVER_REQ's below ``service.driver_timeout_s``, the
  sensors' at most ``service.timeout_cycles`` cycles (else they would always be lost).
"""

from __future__ import annotations

import math

from fpev_can.canbus.codec import Codec, MessageCodec
from fpev_can.config import WHEELS, Config
from fpev_can.errors import DbcError
from fpev_can.nodes.dbc_checks import check_frames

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


def _limits(mc: MessageCodec, name: str) -> tuple[float, float]:
    return mc.limits[mc.signal_index(name)]


def _scale(mc: MessageCodec, name: str) -> float:
    return abs(mc.message.get_signal_by_name(name).scale)


def _check_signals(source: str, p: "Protocol", cfg: Config) -> None:
    """The configuration-dependent checks listed in the module docstring."""
    ctl, svc, ts = cfg.controller, cfg.service, cfg.estimator.sample_time_s

    def fail(msg: str) -> None:
        raise DbcError(f"{source}: {msg}")

    def covers(mc: MessageCodec, sig: str, lo: float, hi: float, unit: str, why: str) -> None:
        have_lo, have_hi = _limits(mc, sig)
        if have_lo > lo + 1e-9 or have_hi < hi - 1e-9:
            fail(f"{mc.name}.{sig} covers {have_lo:g} to {have_hi:g}{unit}, but {why}")

    for mc in (*p.wheels, p.accel, p.driver, p.torque, p.status, p.slip):
        if _signal_bits(mc, "COUNTER") != 4:
            fail(f"{mc.name}.COUNTER has {_signal_bits(mc, 'COUNTER')} bits; the E2E "
                 "rolling counter is 4 bits")
    for mc in p.wheels:
        for sig in ("LOAD_POS", "MOTOR_POS"):
            s = mc.message.get_signal_by_name(sig)
            if s.is_signed or s.scale != 1 or s.offset != 0:
                fail(f"{mc.name}.{sig} must be raw unsigned counts (scale 1, offset 0), "
                     f"got {'signed' if s.is_signed else 'unsigned'} scale {s.scale:g} "
                     f"offset {s.offset:g}")
    tmax, step = ctl.torque_max_nm, ctl.torque_rate_max_nm_per_s * ts
    for sig in (f"TQ_{w}" for w in WHEELS):
        covers(p.torque, sig, -tmax, tmax, " Nm",
               f"controller.torque_max_nm is {tmax:g}: the command could not carry it")
        if _scale(p.torque, sig) > step:
            fail(f"TORQUE_CMD.{sig} scale {_scale(p.torque, sig):g} Nm is coarser than one "
                 f"cycle's rate limit ({step:g} Nm, controller.torque_rate_max_nm_per_s)")
    covers(p.driver, "TORQUE_DEMAND", 0.0, tmax, " Nm",
           f"controller.torque_max_nm is {tmax:g}: the driver could not request it")
    covers(p.driver, "SLIP_TARGET", ctl.slip_target, ctl.slip_target, "",
           f"controller.slip_target is {ctl.slip_target:g}")
    for mc, sig in ((p.driver, "SLIP_TARGET"), *((p.slip, f"SLIP_{w}") for w in WHEELS)):
        if _scale(mc, sig) > 0.01:
            fail(f"{mc.name}.{sig} scale {_scale(mc, sig):g} is coarser than 0.01 of slip")
    for sig in (f"SLIP_{w}" for w in WHEELS):
        covers(p.slip, sig, -1.0, 1.0, "", "slip ratio estimates span -1 to 1")
    amax = svc.accel_max_mps2
    covers(p.accel, "ACC_X", -amax, amax, " m/s^2",
           f"service.accel_max_mps2 is {amax:g}: implausible readings would saturate "
           "into the plausible range")
    for mc, sig in ((p.torque, "MODE"), (p.status, "STATE")):
        if _limits(mc, sig)[1] < 4:
            fail(f"{mc.name}.{sig} cannot hold the modes 0..4 (up to {_limits(mc, sig)[1]:g})")
    if _signal_bits(p.status, "FAULTS") < 16:
        fail(f"CTRL_STATUS.FAULTS has {_signal_bits(p.status, 'FAULTS')} bits; the fault "
             "word has 16")
    drv_ms = p.driver.cycle_time_ms
    if drv_ms and drv_ms * 1e-3 >= svc.driver_timeout_s:
        fail(f"DRIVER_REQ is sent every {drv_ms} ms (GenMsgCycleTime), not less than "
             f"service.driver_timeout_s ({svc.driver_timeout_s:g} s): it would always be lost")
    for mc in (*p.wheels, p.accel):
        ms = mc.cycle_time_ms
        if ms and ms * 1e-3 > svc.timeout_cycles * ts + 1e-12:
            fail(f"{mc.name} is sent every {ms} ms (GenMsgCycleTime), more than "
                 f"service.timeout_cycles ({svc.timeout_cycles}) cycles of {ts:g} s: it "
                 "would always be lost")


class Protocol:
    """Message codecs and signal positions for ``cfg.vehicle.wheels`` wheels."""

    def __init__(self, codec: Codec, cfg: Config, source: str = "DBC") -> None:
        check_frames(codec, REQUIRED, source)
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
        #: Optional CTRL_STATUS signal for the fault bits above 15 (RANGE_ERROR).
        pn = self.status.payload_names
        self.st_faults_ext = pn.index("FAULTS_EXT") if "FAULTS_EXT" in pn else None
        pn = self.driver.payload_names
        self.drv_pos = [pn.index(s) for s in ("TORQUE_DEMAND", "SLIP_TARGET", "ENABLE")]
        pn = self.wheels[0].payload_names
        self.enc_pos = [pn.index("LOAD_POS"), pn.index("MOTOR_POS")]
        pn = self.accel.payload_names
        self.acc_pos = {s: pn.index(s) for s in pn}
        self.i_tq = [self.torque.signal_index(f"TQ_{w}") for w in WHEELS[:n]]
        _check_signals(source, self, cfg)

    # ------------------------------------------------------------------ encoders
    def encode_torque(self, torques: list[float], mode: int, counter: int) -> bytes:
        """TORQUE_CMD payload; a NaN torque is sent as 0 (values saturate to the DBC)."""
        values = [0.0] * len(self.torque.payload_names)
        for i, t in enumerate(torques):
            values[self.tq_pos[i]] = t if t == t else 0.0
        values[self.tq_mode_pos] = mode
        return self.torque.encode_e2e(values, counter)

    def encode_status(self, speed: float, state: int, faults: int, misses: int,
                      counter: int) -> bytes:
        """CTRL_STATUS payload: FAULTS takes fault bits 0-15, FAULTS_EXT (if the DBC has
        it) the bits above; a speed that is not finite is sent as 0."""
        values = [0] * len(self.status.payload_names)
        p = self.st_pos
        values[p["SPEED_EST"]] = speed if 0.0 < speed < math.inf else 0.0
        values[p["STATE"]], values[p["FAULTS"]] = state, faults & 0xFFFF
        if self.st_faults_ext is not None:
            values[self.st_faults_ext] = faults >> 16
        values[p["DEADLINE_MISSES"]] = min(misses, 255)
        return self.status.encode_e2e(values, counter)

    def encode_slip(self, slips: list[float], counter: int) -> bytes:
        """CTRL_SLIP payload; a NaN slip is sent as 0 (values saturate to the DBC)."""
        values = [0.0] * len(self.slip.payload_names)
        for i, s in enumerate(slips):
            values[self.slip_pos[i]] = s if s == s else 0.0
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
