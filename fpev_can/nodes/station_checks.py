"""What a :class:`~fpev_can.nodes.station.ControllerStation` builds at start from the
configuration and the protocol, beside its receive checks
(:func:`fpev_can.vehicles.receive.receive_checks`): a :class:`WheelChannel` per wheel
(its receive check, plausibility gate, load/motor-side encoder check, fault bits and the
counters of its samples), which takes that wheel's sample into the core's input each
cycle."""

from __future__ import annotations

from typing import cast

from fpev_can.canbus.rx import RxCheck
from fpev_can.config import WHEELS, Config
from fpev_can.core import ControllerCore, CycleInput
from fpev_can.estimation.plausibility import (
    GATE_LOAD,
    GATE_MOTOR,
    SpeedSampleGate,
    WheelSampleGate,
)
from fpev_can.safety import LOAD_ENC, SENSOR_IMPLAUSIBLE, WHEEL_LOST, EncoderCheck
from fpev_can.vehicles.protocol import Protocol


class WheelChannel:
    """One wheel's input path: its message's receive check, the plausibility gate of its
    samples, its encoder check, its fault bits and the state between cycles."""

    def __init__(
        self,
        index: int,
        check: RxCheck,
        corner: int,
        timeout: int,
        period: int,
        i_load: int,
        i_motor: int | None,
        speed: tuple[int, float] | None,
        gate: WheelSampleGate | SpeedSampleGate,
        encoder: EncoderCheck | None,
    ) -> None:
        self.index = index  #: the wheel's index in the core's inputs
        self.check = check
        #: Fault bits of the wheel's corner (LOAD_ENC_FL is bit 0 whichever wheels the
        #: profile lists, in whichever order).
        self.lost_bit = 1 << (WHEEL_LOST + corner)
        self.enc_bit = 1 << (LOAD_ENC + corner)
        #: Cycles without a usable sample before the wheel is lost.
        self.timeout = timeout
        #: Control cycles per sender period of the wheel's message.
        self.period = period
        #: The position signal's index (a speed wheel's is never read), the motor side's.
        self.i_load = i_load
        self.i_motor = i_motor
        #: A wheel-speed wheel's signal index and factor (rad/s).
        self.speed = speed
        self.gate = gate
        self.encoder = encoder  #: None without a motor side or with the check off
        self.missed = 0  #: consecutive cycles without a usable sample
        self.was_lost = False
        self.enc_gap = False  #: the last load side was dropped by the gate
        self.dropped = 0  #: sender periods of samples the gate dropped
        #: Whether its input faults (LOAD_ENC, WHEEL_LOST) were latched last cycle.
        self.input_faulted = False

    def faulted(self, fault_word: int) -> bool:
        """Whether the wheel's input faults (LOAD_ENC, WHEEL_LOST) are in ``fault_word``."""
        return bool(fault_word & (self.lost_bit | self.enc_bit))

    def take(self, inp: CycleInput, core: ControllerCore, load_shift: int) -> int:
        """This cycle's sample into the core's input, through the plausibility gate and the
        encoder check (``load_shift``: bits dropped from the load side); the fault bits
        found."""
        chk = self.check
        age = chk.age
        speed = self.speed
        if age == 0 and speed is not None:  # a wheel-speed signal
            return self._take_speed(inp, core, chk.values[speed[0]] * speed[1])
        if age != 0:  # no frame: hold, catch up on the next
            return self.hold(inp, age, 0)
        i = self.index
        raised = 0
        v = chk.values
        position: int = v[self.i_load]  # (encoder counts: raw integers)
        load = position >> load_shift
        mi = self.i_motor
        motor: int = v[mi] if mi is not None else 0
        gate = cast(WheelSampleGate, self.gate)
        if self.was_lost:
            gate.restart()
        # sender periods since the frame before: its counter's step, else the cycles
        step = (
            (chk.step or 1)
            if chk.i_counter is not None
            else max(1, round((self.missed + 1) / self.period))
        )
        verdict = gate.check(load, motor, step)
        if verdict:
            raised |= 1 << SENSOR_IMPLAUSIBLE
            if mi is None:  # no motor side to run on: drop the sample
                verdict |= GATE_MOTOR
        if verdict & GATE_MOTOR:  # an impossible sample: hold, catch up on the next
            self.dropped += step  # the core catches up over it with the next one
            return self.hold(inp, age, raised)
        inp.wheel_samples[i] = (self.dropped + step) * self.period
        self.dropped = 0
        inp.wheel_fresh[i] = True
        inp.load_counts[i] = load
        inp.motor_counts[i] = motor
        enc = self.encoder
        if verdict & GATE_LOAD:  # impossible load side: this cycle on the motor side
            raised |= self.enc_bit
            self.enc_gap = True  # the encoder check restarts after it, as after a gap
        elif self.was_lost:  # back after a loss: restart from this reading
            self.was_lost = False
            core.restart_wheel(i)
            if enc is not None:
                enc.reset()
                enc.step(load, motor)
            self.missed = 0
        else:
            if enc is not None:
                if self.missed or self.enc_gap:  # a gap: the motor side may alias
                    enc.skip(load, motor)
                elif enc.step(load, motor):
                    raised |= self.enc_bit
            self.missed = 0
            self.enc_gap = False
        return raised

    def _take_speed(self, inp: CycleInput, core: ControllerCore, speed: float) -> int:
        """A wheel-speed sample (rad/s) through its gate (speed and acceleration bounds)
        into the core's input; an implausible one is held like a lost frame."""
        gate = cast(SpeedSampleGate, self.gate)
        if self.was_lost:
            gate.restart()
        if gate.check(speed, self.missed + 1):
            return self.hold(inp, 0, 1 << SENSOR_IMPLAUSIBLE)
        i = self.index
        inp.wheel_fresh[i] = True
        inp.wheel_speed[i] = speed
        inp.wheel_samples[i] = 0  # not aligned to the cycle: the core counts cycles
        if self.was_lost:
            self.was_lost = False
            core.restart_wheel(i)
        self.missed = 0
        return 0

    def hold(self, inp: CycleInput, age: int, raised: int) -> int:
        """No usable sample this cycle: hold the input; lost after the timeout. ``raised``
        plus the wheel's loss bits."""
        inp.wheel_fresh[self.index] = False
        self.missed += 1
        if age > self.timeout or self.missed > self.timeout:
            raised |= self.lost_bit | (0 if self.speed is not None else self.enc_bit)
            self.was_lost = True
        return raised


def wheel_channels(
    cfg: Config, p: Protocol, checks: dict[int, RxCheck], mismatch_max_rad: float
) -> list[WheelChannel]:
    """The channel of each wheel of the protocol, on its message's receive check in
    ``checks``; ``mismatch_max_rad`` bounds the load/motor-side disagreement (the gate's
    and the encoder check's)."""
    timeout = cfg.service.timeout_cycles
    periods = [p.periods[fid] for fid in p.wheel_ids]
    gates = sample_gates(cfg, p, periods, mismatch_max_rad)
    encoders = encoder_checks(cfg, p, mismatch_max_rad)
    channels = []
    for i, fid in enumerate(p.wheel_ids):
        motor, spd = p.wheels[i].motor_position, p.wheels[i].speed
        channels.append(
            WheelChannel(
                i,
                checks[fid],
                WHEELS.index(p.wheel_names[i]),
                timeout * periods[i],
                periods[i],
                p.wheels[i].source.index,
                None if motor is None else motor.index,
                None if spd is None else (spd.index, spd.factor),
                gates[i],
                None if encoders is None else encoders[i],
            )
        )
    return channels


def sample_gates(
    cfg: Config, p: Protocol, periods: list[int], mismatch_max_rad: float
) -> list[WheelSampleGate | SpeedSampleGate]:
    """The plausibility gate of each wheel's samples, judged before any estimator sees
    them: position encoders (load side, motor side if bound; the mismatch bound only with
    both and ``service.encoder_check``) or wheel-speed samples, each at its period."""
    svc, enc = cfg.service, cfg.encoders
    ts = cfg.estimator.sample_time_s
    gates: list[WheelSampleGate | SpeedSampleGate] = []
    for i in range(p.n):
        spd = p.wheels[i].speed
        if spd is not None:
            scale = spd.mc.message.get_signal_by_name(spd.signal).scale
            gates.append(
                SpeedSampleGate(
                    ts,
                    svc.wheel_speed_max_radps,
                    svc.wheel_accel_max_radps2,
                    abs(scale * spd.factor),
                )
            )
            continue
        has_motor = p.wheels[i].motor_position is not None
        gates.append(
            WheelSampleGate(
                enc.load_bits,
                enc.motor_bits,
                cfg.drivetrain.gear_ratio,
                ts * periods[i],
                svc.wheel_speed_max_radps,
                svc.wheel_accel_max_radps2,
                mismatch_max_rad if svc.encoder_check and has_motor else None,
            )
        )
    return gates


def encoder_checks(
    cfg: Config, p: Protocol, tolerance_rad: float
) -> list[EncoderCheck | None] | None:
    """The load/motor-side encoder check of each wheel (None for a wheel without a motor-side
    encoder); None when ``service.encoder_check`` is off."""
    svc, drv = cfg.service, cfg.drivetrain
    if not svc.encoder_check:
        return None
    return [
        EncoderCheck(
            cfg.encoders.load_bits,
            cfg.encoders.motor_bits,
            drv.gear_ratio,
            tolerance_rad,
            svc.encoder_confirm_cycles,
        )
        if p.wheels[i].motor_position is not None
        else None
        for i in range(p.n)
    ]
