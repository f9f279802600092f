"""Physical plausibility of one wheel's raw encoder pair, before any estimator sees it.

A frame with a valid CRC and counter can still carry a position no wheel can reach: a
glitching encoder, a sender with a corrupt buffer. :class:`WheelSampleGate` judges each
new (load, motor) reading against the last reading it accepted, on the integer counts:

* speed: the step implies a wheel speed above ``speed_max`` (rad/s);
* acceleration: the implied speed differs from the last accepted step's by more than
  ``accel_max`` times the time between them (rad/s^2);
* mismatch: the load-side step and the motor-side step / gear ratio differ by more than
  ``mismatch_max`` (rad): the change of twist plus backlash in one step cannot exceed
  its whole range, backlash + 2 T_max / k + margin (the encoder check's bound).

Each bound adds two counts of the encoder's quantization. A motor side that fails its own
speed or acceleration check makes the whole sample implausible (:data:`GATE_MOTOR`); a
load side that fails its own check, or the mismatch, only the load side
(:data:`GATE_LOAD`). Time is counted in the sender's samples (the frame counter's step),
not in the receiver's cycles, so a frame that arrives late, after a deadline cycle, is
judged over the time it really covers. A rejected motor side keeps its last accepted reading as the
reference (the motor-side estimator's reference), so the next genuine reading is judged
over the gap and passes. A rejected load side becomes the reference itself, its speed
unknown: the station takes that wheel off its load side (LOAD_ENC) at once, so the load
estimator restarts anyway, and a load side that returns from a stuck or offset state
passes from its second consistent reading on. Over a gap in which the
motor side may have wrapped by half a revolution the motor and mismatch checks cannot
judge and are skipped.
"""

from __future__ import annotations

import math
from typing import Final

#: Verdict bits of :meth:`WheelSampleGate.check`.
GATE_OK: Final = 0
GATE_LOAD: Final = 1
GATE_MOTOR: Final = 2


class _Side:
    """One encoder's unwrapping and last accepted step, in wheel radians."""

    __slots__ = ("half", "mask", "rad", "last", "speed", "speed_known")

    def __init__(self, bits: int, scale: float) -> None:
        self.half, self.mask = 1 << (bits - 1), (1 << bits) - 1
        self.rad = math.tau / (1 << bits) * scale  # wheel radians per count
        self.last: int | None = None
        self.speed = 0.0
        self.speed_known = False

    def step_rad(self, reading: int) -> float:
        """Wrapped step since the last accepted reading (0 without one)."""
        if self.last is None:
            return 0.0
        h = self.half
        return (((reading - self.last + h) & self.mask) - h) * self.rad

    def take(self, reading: int, speed: float | None) -> None:
        self.last = reading
        self.speed_known = speed is not None
        self.speed = speed or 0.0


class WheelSampleGate:
    """Speed, acceleration and load/motor-mismatch bounds on one wheel's raw readings."""

    __slots__ = (
        "load",
        "motor",
        "ts",
        "speed_max",
        "accel_max",
        "mismatch_max",
        "gear_ratio",
        "load_age",
        "motor_age",
        "motor_at_load",
        "rejected",
    )

    def __init__(
        self,
        load_bits: int,
        motor_bits: int,
        gear_ratio: float,
        sample_time_s: float,
        speed_max_radps: float,
        accel_max_radps2: float,
        mismatch_max_rad: float | None,
    ) -> None:
        self.load = _Side(load_bits, 1.0)
        self.motor = _Side(motor_bits, 1.0 / gear_ratio)
        self.gear_ratio = gear_ratio
        self.ts = sample_time_s
        self.speed_max = speed_max_radps
        self.accel_max = accel_max_radps2
        #: None: no mismatch check (``service.encoder_check: false``).
        self.mismatch_max = mismatch_max_rad
        #: Samples between each side's last accepted reading and the last one judged.
        self.load_age = self.motor_age = 0
        self.motor_at_load = 0  # motor reading when the load side was last taken
        #: Samples rejected so far (load or motor side).
        self.rejected = 0

    def restart(self) -> None:
        """Forget the readings (after a loss): the next pair is taken as the reference."""
        self.load.last = self.motor.last = None
        self.load.speed_known = self.motor.speed_known = False
        self.load_age = self.motor_age = 0

    def _side_ok(self, side: _Side, step: float, samples: int) -> tuple[bool, float | None]:
        """Speed and acceleration check of one side's step over ``samples`` samples."""
        if side.last is None:
            return True, None
        dt = samples * self.ts
        quant = 2.0 * side.rad / self.ts
        speed = step / dt
        if abs(speed) > self.speed_max + quant:
            return False, None
        if side.speed_known and abs(speed - side.speed) > self.accel_max * dt + quant:
            return False, None
        return True, speed

    def check(self, load: int, motor: int, samples: int = 1) -> int:
        """Judge one new pair, ``samples`` sender periods after the pair before it (the
        frame counter's step: 1 plus the frames lost); take the plausible sides.

        Returns :data:`GATE_OK`, or :data:`GATE_LOAD` / :data:`GATE_MOTOR` bits naming the
        implausible side (GATE_MOTOR: the whole sample is to be dropped).
        """
        ld, mt = self.load, self.motor
        k_motor, k_load = self.motor_age + samples, self.load_age + samples
        # the motor side may have wrapped over the gap: its checks cannot judge then
        motor_judged = (
            mt.last is not None and self.speed_max * k_motor * self.ts * self.gear_ratio < math.pi
        )
        m_step = mt.step_rad(motor)
        m_ok, m_speed = self._side_ok(mt, m_step, k_motor) if motor_judged else (True, None)
        if not m_ok:
            self.motor_age, self.load_age = k_motor, k_load
            self.rejected += 1
            return GATE_MOTOR | GATE_LOAD
        l_step = ld.step_rad(load)
        l_ok, l_speed = self._side_ok(ld, l_step, k_load)
        if (
            l_ok
            and self.mismatch_max is not None
            and ld.last is not None
            and self.speed_max * k_load * self.ts * self.gear_ratio < math.pi
        ):
            h = mt.half
            m_span = (((motor - self.motor_at_load + h) & mt.mask) - h) * mt.rad
            l_ok = abs(m_span - l_step) <= self.mismatch_max + 2.0 * (ld.rad + mt.rad)
        mt.take(motor, m_speed)
        self.motor_at_load = motor
        self.motor_age = self.load_age = 0
        if not l_ok:
            ld.take(load, None)
            self.rejected += 1
            return GATE_LOAD
        ld.take(load, l_speed)
        return GATE_OK


class SpeedSampleGate:
    """Speed and acceleration bounds on one wheel's wheel-speed samples (a car's ABS
    speeds, no position): a sample above ``speed_max`` (rad/s), or one differing from the
    last accepted sample by more than ``accel_max`` times the time between them, is
    implausible (:data:`GATE_MOTOR` | :data:`GATE_LOAD`: the whole sample is dropped).
    Each bound adds two steps of the signal's ``resolution`` (rad/s). A rejected sample
    keeps the last accepted one as the reference, so the next genuine sample is judged
    over the gap and passes."""

    __slots__ = ("ts", "speed_max", "accel_max", "resolution", "last", "rejected")

    def __init__(
        self,
        sample_time_s: float,
        speed_max_radps: float,
        accel_max_radps2: float,
        resolution_radps: float,
    ) -> None:
        self.ts = sample_time_s
        self.speed_max, self.accel_max = speed_max_radps, accel_max_radps2
        self.resolution = resolution_radps
        self.last: float | None = None
        #: Samples rejected so far.
        self.rejected = 0

    def restart(self) -> None:
        """Forget the last sample (after a loss): the next plausible one is the reference."""
        self.last = None

    def check(self, speed: float, cycles: int = 1) -> int:
        """Judge one sample taken ``cycles`` control cycles after the last accepted one;
        take it if plausible. Returns :data:`GATE_OK` or ``GATE_MOTOR | GATE_LOAD``."""
        quant = 2.0 * self.resolution
        ok = math.isfinite(speed) and abs(speed) <= self.speed_max + quant
        if ok and self.last is not None:
            ok = abs(speed - self.last) <= self.accel_max * cycles * self.ts + quant
        if not ok:
            self.rejected += 1
            return GATE_MOTOR | GATE_LOAD
        self.last = speed
        return GATE_OK
