"""The controller's frame-level core: frames in, frames out, no bus and no clock.

:class:`ControllerStation` is what the live controller node, the lockstep test and the
log replay share, so a replay of a recorded run reproduces its torque frames bit for bit.

A cycle runs when the cycle's sensor set (every wheel frame and ACCEL) is complete, when
a frame of the next cycle arrives before the set was complete (the pending cycle runs
first, with what it has), or when the shell calls :meth:`on_deadline`. All ages are
counted in cycles, never in seconds, so the behaviour does not depend on the CPU.

Each frame passes the receive checks of :mod:`fpev_can.canbus.rx` (DLC, CRC, counter,
range); each cycle adds the age checks and the load/motor-side encoder check, latches
the fault bits, and gives the core validity flags taken from the *latched* fault word,
so every degraded mode lasts until its fault has been clean for ``recovery_cycles``.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from typing import Callable

from fpev_can.canbus.rx import NEVER, RangeCheck, RxCheck
from fpev_can.config import SLIP_TARGET_MAX, Config, with_overrides
from fpev_can.core import MODE_DEGRADED, MODE_SAFE_STOP, ControllerCore, CycleInput
from fpev_can.estimation.plausibility import GATE_LOAD, GATE_MOTOR, WheelSampleGate
from fpev_can.nodes.protocol import Protocol
from fpev_can.safety import (ACCEL_LOST, COUNTER_ERROR, DEADLINE_MISS, DEGRADED_BITS,
                             DRIVER_LOST, LOAD_ENC, RX_FAULT_BIT, SAFE_STOP_BITS,
                             SENSOR_IMPLAUSIBLE, STALL, TX_ID_CONFLICT, WHEEL_LOST, EncoderCheck,
                             FaultMonitor, encoder_tolerance_rad)

Frame = tuple[int, bytes]


@dataclass
class StationStats:
    cycles: int = 0
    frames_rx: int = 0
    frames_tx: int = 0
    deadline_cycles: int = 0
    tx_id_conflicts: int = 0
    unknown_frames: int = 0
    safe_stop_cycles: int = 0
    degraded_cycles: int = 0
    stalls: int = 0


class ControllerStation:
    """Receive checks, cycle assembly, estimation and control, frame encoding."""

    def __init__(self, cfg: Config, protocol: Protocol, *,
                 emulate_load_bits: int | None = None) -> None:
        self.proto = protocol
        self.load_shift = 0
        if emulate_load_bits is not None:
            self.load_shift = cfg.encoders.load_bits - emulate_load_bits
            if self.load_shift < 0:
                raise ValueError(f"cannot emulate {emulate_load_bits} bits from "
                                 f"{cfg.encoders.load_bits}-bit positions")
            cfg = with_overrides(cfg, {"encoders.load_bits": emulate_load_bits},
                                 "--emulate-bits")
        self.cfg = cfg
        ts = cfg.estimator.sample_time_s
        svc, ctl, drv = cfg.service, cfg.controller, cfg.drivetrain
        self.n = n = protocol.n
        self.core = ControllerCore(cfg)
        self.inp = CycleInput(n)
        p = protocol
        md = svc.max_counter_delta
        self.wheel_checks = [RxCheck(mc, max_delta=md) for mc in p.wheels]
        self.accel_check = RxCheck(p.accel, (
            RangeCheck(p.i_acc_x, -svc.accel_max_mps2, svc.accel_max_mps2, name="ACC_X"),),
            max_delta=md)
        self.driver_check = RxCheck(p.driver, (
            RangeCheck(p.i_demand, -ctl.torque_max_nm, ctl.torque_max_nm,
                       name="TORQUE_DEMAND"),
            RangeCheck(p.i_target, 0.0, SLIP_TARGET_MAX, lo_open=True, name="SLIP_TARGET")),
            max_delta=md)
        self.checks: dict[int, RxCheck] = {c.mc.frame_id: c for c in
                                           (*self.wheel_checks, self.accel_check,
                                            self.driver_check)}
        self.required = frozenset(p.sensor_ids)
        self.tx_ids = frozenset(p.tx_ids)
        self.pending: set[int] = set()
        self.timeout = svc.timeout_cycles
        self.driver_timeout = max(1, math.ceil(svc.driver_timeout_s / ts - 1e-9))
        self.accel_hold_max = int(round(svc.accel_hold_max_s / ts))
        self.status_every = max(1, int(round(svc.status_period_s / ts)))
        self.faults = FaultMonitor(svc.recovery_cycles)
        tol = encoder_tolerance_rad(drv.backlash_rad, ctl.torque_max_nm,
                                    drv.stiffness_nm_per_rad, svc.encoder_margin_rad)
        self.encoder_checks = [EncoderCheck(cfg.encoders.load_bits, cfg.encoders.motor_bits,
                                            drv.gear_ratio, tol, svc.encoder_confirm_cycles)
                               for _ in range(n)] if svc.encoder_check else None
        #: Physical plausibility of every wheel sample, judged before any estimator sees it.
        self.gates = [WheelSampleGate(cfg.encoders.load_bits, cfg.encoders.motor_bits,
                                      drv.gear_ratio, ts, svc.wheel_speed_max_radps,
                                      svc.wheel_accel_max_radps2,
                                      tol if svc.encoder_check else None) for _ in range(n)]
        self.enc_gap = [False] * n       # wheel i's last load side was dropped by its gate
        self.gate_dropped = [0] * n      # sender periods of wheel i's samples the gate dropped
        #: Per wheel, whether its input faults (LOAD_ENC, WHEEL_LOST) were latched last cycle.
        self.input_faulted = [False] * n
        self.raised = 0
        self.stats = StationStats()
        self.unknown_ids: Counter[int] = Counter()
        self.tx_counter = 0
        self.status_counter = 0
        self.fault_word = 0
        self.mode = 0
        self.last_out = self.core.out
        self.forced_zero = [False] * n
        self.missed = [0] * n            # consecutive cycles without wheel i's frame
        self.wheel_was_lost = [False] * n
        self.accel_held = 0              # cycles the resistance estimate has been held
        self.hold_expired = False
        self.degraded_inputs = False
        lost_mask = 0
        for i in range(n):
            lost_mask |= 1 << (WHEEL_LOST + i)
        self.all_sensors_lost = lost_mask | (1 << ACCEL_LOST)
        self.inputs_lost_bits = self.all_sensors_lost | (1 << DRIVER_LOST)
        #: After :meth:`inputs_lost`: cycles every input must still be valid before torque.
        self.restart_wait = 0

    # ------------------------------------------------------------------ receive
    def on_frame(self, can_id: int, data: bytes, t: float | None = None) -> list[Frame]:
        """Take one received frame (``t``: its receive timestamp, if the shell has one);
        return the frames to send now (often none)."""
        self.stats.frames_rx += 1
        if can_id in self.tx_ids:  # another node sends on our ID: spoofing or misconfig
            self.stats.tx_id_conflicts += 1
            self.raised |= 1 << TX_ID_CONFLICT
            return []
        chk = self.checks.get(can_id)
        if chk is None:
            self.stats.unknown_frames += 1
            self.unknown_ids[can_id] += 1
            return []
        verdict, values = chk.verify(data, t)
        if verdict:
            self.raised |= 1 << RX_FAULT_BIT[verdict]
            return []
        if chk.jump:
            self.raised |= 1 << COUNTER_ERROR
        out: list[Frame] = []
        if can_id in self.pending:  # next cycle's frame before the set was complete
            out = self.run_cycle(late=True)
        chk.accept(values, t)
        if can_id in self.required:
            self.pending.add(can_id)
            if len(self.pending) == len(self.required):
                out += self.run_cycle()
        return out

    def drop_stale(self, can_id: int) -> None:
        """A frame older than the timeout by its receive timestamp: counted, dropped."""
        self.stats.frames_rx += 1
        chk = self.checks.get(can_id)
        if chk is not None:
            chk.drop_stale()

    def stalled(self, frame_age_s: Callable[[float], float]) -> None:
        """The shell was held past a deadline (STALL). ``frame_age_s(t)`` is how old a frame
        received at ``t`` is now: each input's age (in cycles) is brought up to its last
        frame's, so one whose sender went silent during the stall is lost at the next
        cycle, while frames that queued meanwhile (not older than the timeout) renew it."""
        self.raised |= 1 << STALL
        self.stats.stalls += 1
        ts = self.cfg.estimator.sample_time_s
        for chk in self.checks.values():  # (a frame not yet used by a cycle stays fresh)
            if 0 < chk.age < NEVER and chk.last_t is not None:
                chk.age = max(chk.age, int(frame_age_s(chk.last_t) / ts))

    def on_deadline(self) -> list[Frame]:
        """The cycle's deadline passed: run it with what arrived (or nothing)."""
        return self.run_cycle(late=True)

    def inputs_lost(self) -> None:
        """Forget every received value (the bus failed): nothing counts as valid until
        fresh frames arrive, and the station stays in safe stop until every wheel, the
        accelerometer and the driver request have been valid for ``recovery_cycles``
        cycles in a row (the wheels restart their unwrapping from the first new reading)."""
        for chk in self.checks.values():
            chk.invalidate()
        self.pending.clear()
        for i in range(self.n):
            self.wheel_was_lost[i] = True
        self.restart_wait = self.faults.recovery_cycles

    # ------------------------------------------------------------------ cycle
    def run_cycle(self, late: bool = False) -> list[Frame]:
        st = self.stats
        st.cycles += 1
        raised = self.raised
        if late:
            st.deadline_cycles += 1
            raised |= 1 << DEADLINE_MISS
        raised = self._take_wheels(raised)
        inp, p, core, timeout = self.inp, self.proto, self.core, self.timeout
        acc = self.accel_check
        if acc.age == 0:
            inp.accel_x = acc.values[p.i_acc_x]
        elif acc.age > timeout:
            raised |= 1 << ACCEL_LOST
        drv = self.driver_check
        if drv.age == 0:
            v = drv.values
            inp.driver_torque = v[p.i_demand]
            inp.slip_target = v[p.i_target]
            inp.slip_enable = bool(v[p.i_enable])
        elif drv.age > self.driver_timeout:
            raised |= 1 << DRIVER_LOST
        fault_word = self.faults.update(raised)
        if fault_word or any(self.input_faulted):
            self._resync_cleared_wheels(fault_word)
        # validity from the latched word: a degraded mode lasts until its fault clears
        forced = self.forced_zero
        if fault_word & DEGRADED_BITS:
            self.degraded_inputs = True
            for i in range(self.n):
                inp.load_valid[i] = not fault_word >> (LOAD_ENC + i) & 1
                forced[i] = bool(fault_word >> (WHEEL_LOST + i) & 1)
            if fault_word >> ACCEL_LOST & 1:
                inp.accel_valid = False
                self.accel_held += 1
                if self.accel_held > self.accel_hold_max:
                    self.hold_expired = True  # slip control ran long enough on a held Fdr
                if self.hold_expired:
                    for i in range(self.n):
                        forced[i] = True
            else:
                inp.accel_valid = True
                self.accel_held = 0
                self.hold_expired = False
        elif self.degraded_inputs:  # the last degraded fault cleared: all back in use
            self.degraded_inputs = False
            for i in range(self.n):
                inp.load_valid[i] = True
                forced[i] = False
            inp.accel_valid = True
            self.accel_held = 0
            self.hold_expired = False
        inp.driver_valid = not fault_word >> DRIVER_LOST & 1
        safe_stop = bool(fault_word & SAFE_STOP_BITS) or \
            fault_word & self.all_sensors_lost == self.all_sensors_lost
        if self.restart_wait:  # restarted: zero torque until every input was valid for Nr
            self.restart_wait = self.faults.recovery_cycles \
                if raised & self.inputs_lost_bits else self.restart_wait - 1
            safe_stop = True
        out = core.step(inp, forced_zero=forced, safe_stop=safe_stop)
        mode = out.mode
        if safe_stop:
            mode = MODE_SAFE_STOP
            st.safe_stop_cycles += 1
        elif fault_word & DEGRADED_BITS:
            mode = MODE_DEGRADED
            st.degraded_cycles += 1
        self.fault_word = fault_word
        frames = [(p.torque.frame_id, p.encode_torque(out.torque, mode, self.tx_counter))]
        self.tx_counter = (self.tx_counter + 1) & 0xF
        if st.cycles % self.status_every == 0:
            c = self.status_counter
            frames.append((p.status.frame_id, p.encode_status(
                out.speed_est, mode, fault_word, st.deadline_cycles, c)))
            frames.append((p.slip.frame_id, p.encode_slip(out.slip, c)))
            self.status_counter = (c + 1) & 0xF
        st.frames_tx += len(frames)
        # end of cycle: age every input, resynchronise counters of lost ones
        for chk in self.checks.values():
            if chk.age < NEVER:
                chk.age += 1
                if chk.age > timeout and chk is not drv:
                    chk.resync()
        if drv.age > self.driver_timeout:
            drv.resync()
        self.pending.clear()
        self.raised = 0
        self.mode = mode
        return frames

    def _take_wheels(self, raised: int) -> int:
        """This cycle's wheel samples into the core's inputs, through the plausibility gate
        and the encoder check; returns ``raised`` with the wheels' fault bits added."""
        inp, p, core = self.inp, self.proto, self.core
        shift = self.load_shift
        timeout = self.timeout
        enc = self.encoder_checks
        missed, was_lost = self.missed, self.wheel_was_lost
        i_load, i_motor = p.i_load, p.i_motor
        fresh, loads, motors = inp.wheel_fresh, inp.load_counts, inp.motor_counts
        gates, enc_gap, dropped = self.gates, self.enc_gap, self.gate_dropped
        samples = inp.wheel_samples
        for i, chk in enumerate(self.wheel_checks):
            age = chk.age
            verdict = 0
            if age == 0:
                v = chk.values
                load = v[i_load] >> shift
                motor = v[i_motor]
                if was_lost[i]:
                    gates[i].restart()
                step = chk.step or 1  # sender periods since the frame before (its counter)
                verdict = gates[i].check(load, motor, step)
                if verdict:
                    raised |= 1 << SENSOR_IMPLAUSIBLE
                if verdict & GATE_MOTOR:
                    dropped[i] += step  # the core catches up over it with the next one
                else:
                    samples[i] = dropped[i] + step
                    dropped[i] = 0
            if age == 0 and not verdict & GATE_MOTOR:
                fresh[i] = True
                loads[i] = load
                motors[i] = motor
                if verdict & GATE_LOAD:  # impossible load side: this cycle on the motor side
                    raised |= 1 << (LOAD_ENC + i)
                    enc_gap[i] = True  # the encoder check restarts after it, as after a gap
                elif was_lost[i]:  # back after a loss: restart from this reading
                    was_lost[i] = False
                    core.restart_wheel(i)
                    if enc is not None:
                        enc[i].reset()
                        enc[i].step(load, motor)
                    missed[i] = 0
                else:
                    if enc is not None:
                        if missed[i] or enc_gap[i]:  # a gap: the motor side may alias
                            enc[i].skip(load, motor)
                        elif enc[i].step(load, motor):
                            raised |= 1 << (LOAD_ENC + i)
                    missed[i] = 0
                    enc_gap[i] = False
            else:  # no frame, or an impossible motor side: hold, catch up on the next
                fresh[i] = False
                missed[i] += 1
                if age > timeout or missed[i] > timeout:
                    raised |= (1 << (WHEEL_LOST + i)) | (1 << (LOAD_ENC + i))
                    was_lost[i] = True
        return raised

    def _resync_cleared_wheels(self, fault_word: int) -> None:
        """A wheel whose input faults (LOAD_ENC, WHEEL_LOST) just cleared restarts its slip
        estimate from the wheels that stayed healthy."""
        faulted = [bool(fault_word >> (LOAD_ENC + i) & 1 or fault_word >> (WHEEL_LOST + i) & 1)
                   for i in range(self.n)]
        for i in range(self.n):
            if self.input_faulted[i] and not faulted[i]:
                self.core.resync_slip(i, [not f for f in faulted])
        self.input_faulted = faulted

    # ------------------------------------------------------------------ reporting
    def error_counts(self) -> dict[str, int]:
        """Receive errors summed over all checked messages."""
        keys = ("dlc_errors", "crc_errors", "counter_repeated", "counter_jumps", "counter_wrong",
                "frames_lost", "range_errors", "stale_frames")
        return {k: sum(getattr(c.stats, k) for c in self.checks.values()) for k in keys}
