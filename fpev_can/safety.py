"""The fault state that decides the safe reaction: fault bits, encoder check, output rule.

The receive checks of each input frame (DLC, CRC, rolling counter, range, age) live in the
CAN layer, :mod:`fpev_can.canbus.rx`; each failure raises the fault bit
:data:`RX_FAULT_BIT` gives it. On top of them, per wheel and cycle, load side against
motor side (:class:`EncoderCheck`): the motor-side angle divided by the gear ratio may
differ from the load-side angle by the gear's backlash plus the shaft's twist, T/k, plus
``service.encoder_margin_rad``; beyond that for ``service.encoder_confirm_cycles`` cycles
the load side is flagged.

Fault bits (bits 0-15 are the ``FAULTS`` signal of ``CTRL_STATUS``; bits 16 and up are
kept by the station and sent in ``FAULTS_EXT`` where the DBC has that signal) and
reactions. Times in
cycles (1 ms) with the defaults Nt = ``timeout_cycles`` = 5, Nr = ``recovery_cycles``
= 50, Nc = ``encoder_confirm_cycles`` = 3; "+k" counts from the first faulty frame:

====  =================  ===================================  ==============================
bit   fault              detected                             reaction
====  =================  ===================================  ==============================
0-3   LOAD_ENC_<wheel>   load/motor side beyond the bound     that wheel runs on its motor-
                         for Nc cycles: +Nc-1 after a jump,   side encoder / gear ratio;
                         +0 for one no wheel can make (with   torque carries on (DEGRADED)
                         SENSOR_IMPLAUSIBLE), +Nc + tol/(w Ts)
                         for a stuck load side; with
                         WHEEL_LOST on frame loss
4-7   WHEEL_LOST_<w>     no valid frame for Nt cycles: +Nt    that wheel's torque ramps to
                                                              0 at the rate limit (DEGRADED)
8     ACCEL_LOST         no valid ACCEL for Nt cycles: +Nt    resistance estimate held;
                                                              after accel_hold_max_s of it
                                                              every torque ramps to 0
9     DRIVER_LOST        no valid DRIVER_REQ for              every torque 0 at once
                         driver_timeout_s: in the 9th cycle   (SAFE_STOP)
                         after the last valid request's
--    all sensors lost   every WHEEL_LOST and ACCEL_LOST:     every torque 0 at once
                         +Nt (the 6th cycle after the last    (SAFE_STOP)
                         frames'; live: 6.8 ms + wake-up)
10    CRC_ERROR          the frame                            frame dropped
11    COUNTER_ERROR      the frame: repeated, jumped, or      repeated or out of sequence
                         out of sequence (step >              (a stale copy): dropped;
                         max_counter_delta)                   jumped: taken, losses counted
12    DLC_ERROR          the frame                            frame dropped
13    TX_ID_CONFLICT     the frame (another node on our IDs)  SAFE_STOP from the next cycle
14    DEADLINE_MISS      the cycle ran on its deadline        run with the last values
15    BUS_ERROR          error frame: the next cycle;         SAFE_STOP; on bus-off / down
                         bus-off, recv/send failure: at once  also: zero torque sent (best
                                                              effort), inputs forgotten,
                                                              bus reopened with back-off,
                                                              torque only once every input
                                                              was valid for Nr cycles
16    RANGE_ERROR        the frame (valid CRC, implausible)   values dropped: the message
                                                              ages on towards its timeout
17    SENSOR_IMPLAUSIBLE the cycle: an encoder step implies   the sample never reaches an
                         a wheel speed or acceleration, or a  estimator: load side bad ->
                         load/motor mismatch, that is         LOAD_ENC_<wheel> at once (runs
                         physically impossible                on its motor side); motor side
                         (:mod:`~fpev_can.estimation.         bad -> the sample is dropped
                         plausibility`)                       as if lost (DEGRADED)
18    STALL              the loop was held longer than the    every input is as old as its
                         deadline (``recv`` blocked, process  last frame by its receive
                         stopped): at its first cycle after   timestamp; frames older than
                                                              Nt cycles by it are dropped,
                                                              so an input silent through a
                                                              stall past Nt is lost
====  =================  ===================================  ==============================

Every bit stays set until ``recovery_cycles`` clean cycles (cycles in which its condition
was not detected) have passed, and so does its reaction: the station derives the
validity flags it gives the core from the latched fault word, not from the ages. A
wheel, the accelerometer or the driver request is therefore back in use only after Nr
cycles of valid frames. Degraded modes (bits 0-8) report MODE/STATE 3 (DEGRADED), the
safe stop 4 (SAFE_STOP).

Output rule (enforced by :class:`~fpev_can.control.limits.TorqueLimiter`, checked on the
bytes of every torque frame before it is sent by :mod:`fpev_can.canbus.tx_check`, whose
:func:`~fpev_can.canbus.tx_check.torque_window` holds the driver's cap, and by the
property and fuzz tests): per wheel and cycle the torque T is finite, |T| <= T_max,
T <= max(D, 0) with D the driver's request (0 if lost or not finite), while the driver
brakes (D < 0) D <= T <= the re-spin cap (``controller.respin_torque_max_nm``, 0 by
default: no drive torque at all), and |T - T_prev| <= rate * Ts -- except a cut: a step
towards zero that does not cross it (the safe stop's T = 0, the driver cap's T = D) is
always allowed, a cut of torque being always safe.
"""

from __future__ import annotations

import math
from typing import Final

from fpev_can.canbus.rx import RX_COUNTER, RX_CRC, RX_DLC, RX_RANGE
from fpev_can.canbus.tx_check import torque_window
from fpev_can.config import WHEELS

LOAD_ENC: Final = 0
WHEEL_LOST: Final = 4
ACCEL_LOST: Final = 8
DRIVER_LOST: Final = 9
CRC_ERROR: Final = 10
COUNTER_ERROR: Final = 11
DLC_ERROR: Final = 12
TX_ID_CONFLICT: Final = 13
DEADLINE_MISS: Final = 14
BUS_ERROR: Final = 15
RANGE_ERROR: Final = 16
SENSOR_IMPLAUSIBLE: Final = 17
STALL: Final = 18

#: Fault bits the station keeps; the low 16 are CTRL_STATUS.FAULTS.
FAULT_BITS: Final = 19

FAULT_NAMES = {LOAD_ENC + i: f"LOAD_ENC_{w}" for i, w in enumerate(WHEELS)}
FAULT_NAMES.update({WHEEL_LOST + i: f"WHEEL_LOST_{w}" for i, w in enumerate(WHEELS)})
FAULT_NAMES.update(
    {
        ACCEL_LOST: "ACCEL_LOST",
        DRIVER_LOST: "DRIVER_LOST",
        CRC_ERROR: "CRC_ERROR",
        COUNTER_ERROR: "COUNTER_ERROR",
        DLC_ERROR: "DLC_ERROR",
        TX_ID_CONFLICT: "TX_ID_CONFLICT",
        DEADLINE_MISS: "DEADLINE_MISS",
        BUS_ERROR: "BUS_ERROR",
        RANGE_ERROR: "RANGE_ERROR",
        SENSOR_IMPLAUSIBLE: "SENSOR_IMPLAUSIBLE",
        STALL: "STALL",
    }
)

#: The fault bit each failed receive check (:meth:`~fpev_can.canbus.rx.RxCheck.verify`) raises.
RX_FAULT_BIT = {
    RX_DLC: DLC_ERROR,
    RX_CRC: CRC_ERROR,
    RX_COUNTER: COUNTER_ERROR,
    RX_RANGE: RANGE_ERROR,
}

#: Bits whose presence stops all torque at once.
SAFE_STOP_BITS: Final = (1 << DRIVER_LOST) | (1 << TX_ID_CONFLICT) | (1 << BUS_ERROR)
#: Bits of the degraded modes (a wheel on its motor side, a wheel ramped out, accel held,
#: an estimator that held over a dropped, physically impossible sample).
DEGRADED_BITS: Final = 0x1FF | (1 << SENSOR_IMPLAUSIBLE)


def fault_names(bits: int) -> list[str]:
    """Names of the set bits, lowest first."""
    return [name for bit, name in sorted(FAULT_NAMES.items()) if bits >> bit & 1]


def encoder_tolerance_rad(
    backlash_rad: float, torque_max_nm: float, stiffness_nm_per_rad: float, margin_rad: float
) -> float:
    """The physical part of :class:`EncoderCheck`'s bound: backlash + 2 T_max / k + margin.

    The shaft's twist is T/k on either side of the backlash; the check compares against a
    reference taken at an unknown twist, so the twist may move over the whole range
    [-gap/2 - T_max/k, gap/2 + T_max/k]. The margin covers the shaft torque's transient
    excess over the command (the rotor's inertia when the wheel speed changes fast).
    """
    return backlash_rad + 2.0 * torque_max_nm / stiffness_nm_per_rad + margin_rad


class EncoderCheck:
    """Load-side against motor-side encoder of one wheel, on the raw counts.

    Both readings are unwrapped here (integer wrapped differences, independent of the
    estimators, so the check goes on while the wheel runs on its motor side) and the
    difference of their wheel-side angles is accumulated: ``error`` is the change of
    (motor angle / N - load angle) since the reference, i.e. the change of shaft twist
    plus backlash. Its bound is ``tol_rad`` plus one count of each encoder (quantization).
    :meth:`step` returns True when the bound was exceeded ``confirm`` cycles in a row; the
    check then takes the present state as its new reference, so a load side that tracks
    the motor side again (after a glitch, or a stall that ended) passes and its fault can
    clear. A load side that stays wrong exceeds the bound again within
    ``tol / (w Ts) + confirm`` cycles at wheel speed w.
    """

    __slots__ = (
        "l_half",
        "l_mask",
        "m_half",
        "m_mask",
        "k_load",
        "k_motor",
        "tol",
        "confirm",
        "last_load",
        "last_motor",
        "error",
        "count",
        "peak",
    )

    def __init__(
        self, load_bits: int, motor_bits: int, gear_ratio: float, tol_rad: float, confirm: int
    ) -> None:
        self.l_half, self.l_mask = 1 << (load_bits - 1), (1 << load_bits) - 1
        self.m_half, self.m_mask = 1 << (motor_bits - 1), (1 << motor_bits) - 1
        self.k_load = math.tau / (1 << load_bits)
        self.k_motor = math.tau / ((1 << motor_bits) * gear_ratio)
        self.tol = tol_rad + self.k_load + self.k_motor
        self.confirm = confirm
        self.last_load: int | None = None
        self.last_motor = 0
        self.error = 0.0
        self.count = 0
        #: Largest |error| seen (for margin studies).
        self.peak = 0.0

    def reset(self) -> None:
        """Forget the readings: the next pair is the new reference."""
        self.last_load = None
        self.error = 0.0
        self.count = 0

    def skip(self, load: int, motor: int) -> None:
        """Take a pair as the new last readings without comparing (after a gap in the
        frames, whose increments may alias on the coarser encoder)."""
        self.last_load, self.last_motor = load, motor

    def step(self, load: int, motor: int) -> bool:
        """Compare one pair of raw readings; True when the mismatch is confirmed."""
        ll = self.last_load
        if ll is None:
            self.last_load, self.last_motor = load, motor
            return False
        h = self.l_half
        h2 = self.m_half
        e = (
            self.error
            + (((motor - self.last_motor + h2) & self.m_mask) - h2) * self.k_motor
            - (((load - ll + h) & self.l_mask) - h) * self.k_load
        )
        self.last_load, self.last_motor = load, motor
        a = -e if e < 0.0 else e
        if a > self.peak:
            self.peak = a
        if a <= self.tol:
            self.error = e
            self.count = 0
            return False
        self.count += 1
        if self.count >= self.confirm:
            self.error = 0.0
            self.count = 0
            return True
        self.error = e
        return False


class FaultMonitor:
    """Latches fault bits and releases each after ``recovery_cycles`` clean cycles."""

    __slots__ = ("recovery_cycles", "active", "clean")

    def __init__(self, recovery_cycles: int, bits: int = FAULT_BITS) -> None:
        self.recovery_cycles = recovery_cycles
        self.active = 0
        #: Clean cycles so far of each active bit.
        self.clean = [0] * bits

    def update(self, raised: int) -> int:
        """Raise the bits in ``raised`` this cycle; return the latched fault word."""
        active = self.active
        if not active and not raised:
            return 0
        clean = self.clean
        waiting = active & ~raised
        while waiting:
            low = waiting & -waiting
            waiting ^= low
            bit = low.bit_length() - 1
            n = clean[bit] + 1
            if n >= self.recovery_cycles:
                active &= ~low
                n = 0
            clean[bit] = n
        fresh = raised
        while fresh:
            low = fresh & -fresh
            fresh ^= low
            clean[low.bit_length() - 1] = 0
        active |= raised
        self.active = active
        return active

    def clean_cycles(self, bit: int) -> int:
        """Clean cycles counted so far towards clearing ``bit`` (0 if it is not set)."""
        return self.clean[bit] if self.active >> bit & 1 else 0


def output_rule_violation(
    prev: float,
    torque: float,
    driver: float,
    torque_max: float,
    step_max: float,
    tol: float = 0.0,
    respin_max: float = 0.0,
) -> str | None:
    """Check one wheel's torque against the output rule; a description if broken, else None.

    ``prev`` is the torque of the cycle before, ``driver`` the request the cycle ran
    with (not finite or not valid: pass 0; negative: the driver brakes), ``respin_max``
    the re-spin cap while braking. ``tol`` absorbs quantization when the values come from
    decoded frames (one torque scale step: each value is rounded by half of it).
    """
    if not -math.inf < torque < math.inf:
        return f"torque {torque!r} is not finite"
    if abs(torque) > torque_max + tol:
        return f"|{torque:g}| Nm above torque_max {torque_max:g}"
    braking = -math.inf < driver < 0.0
    lo, cap = torque_window(driver, torque_max, respin_max)
    if torque > cap + tol:
        if braking:
            return f"drive {torque:g} Nm while the driver brakes (re-spin cap {cap:g})"
        return f"traction {torque:g} Nm above the driver's {cap:g}"
    if braking and torque < lo - tol:
        return f"braking {torque:g} Nm beyond the driver's {driver:g}"
    if abs(torque - prev) > step_max + tol + 1e-9 * step_max:
        cut = torque * prev >= 0.0 and abs(torque) <= abs(prev) + tol
        if not cut:
            return f"step {prev:g} -> {torque:g} Nm beyond the rate limit {step_max:g}"
        bound = driver if braking and torque < 0.0 else cap
        if tol == 0.0 and torque != 0.0 and torque != bound:
            return f"cut {prev:g} -> {torque:g} Nm to neither 0 nor the driver's {bound:g}"
    return None
