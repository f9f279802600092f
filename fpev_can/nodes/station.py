"""The controller's frame-level core: frames in, frames out, no bus and no clock.

:class:`ControllerStation` is what the live controller node, the lockstep test and the
log replay share, so a replay of a recorded run reproduces its torque frames bit for bit.

A cycle runs when the cycle's sensor set (every wheel frame and ACCEL) is complete, when
a frame of the next cycle arrives before the set was complete (the pending cycle runs
first, with what it has), or when the shell calls :meth:`on_deadline`. All ages are
counted in cycles, never in seconds, so the behaviour does not depend on the CPU.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

from fpev_can.config import Config, with_overrides
from fpev_can.core import MODE_DEGRADED, MODE_SAFE_STOP, ControllerCore, CycleInput
from fpev_can.nodes.protocol import Protocol
from fpev_can.safety import (ACCEL_LOST, DEADLINE_MISS, DRIVER_LOST, LOAD_ENC, SAFE_STOP_BITS,
                             TX_ID_CONFLICT, WHEEL_LOST, FaultMonitor, RxCheck)

Frame = tuple[int, bytes]


@dataclass
class StationStats:
    cycles: int = 0
    frames_rx: int = 0
    frames_tx: int = 0
    deadline_cycles: int = 0
    tx_id_conflicts: int = 0
    unknown_frames: int = 0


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
        svc = cfg.service
        self.n = n = protocol.n
        self.core = ControllerCore(cfg)
        self.inp = CycleInput(n)
        self.slip_target = cfg.controller.slip_target
        self.wheel_checks = [RxCheck(mc) for mc in protocol.wheels]
        self.accel_check = RxCheck(protocol.accel)
        self.driver_check = RxCheck(protocol.driver)
        self.checks: dict[int, RxCheck] = {c.mc.frame_id: c for c in
                                           (*self.wheel_checks, self.accel_check,
                                            self.driver_check)}
        self.required = frozenset(protocol.sensor_ids)
        self.tx_ids = frozenset(protocol.tx_ids)
        self.pending: set[int] = set()
        self.timeout = svc.timeout_cycles
        self.driver_timeout = max(1, math.ceil(svc.driver_timeout_s / ts - 1e-9))
        self.accel_hold_max = int(round(svc.accel_hold_max_s / ts))
        self.status_every = max(1, int(round(svc.status_period_s / ts)))
        self.faults = FaultMonitor(svc.recovery_cycles)
        self.raised = 0
        self.stats = StationStats()
        self.unknown_ids: Counter[int] = Counter()
        self.tx_counter = 0
        self.status_counter = 0
        self.fault_word = 0
        self.last_out = self.core.out
        self.forced_zero = [False] * n

    # ------------------------------------------------------------------ receive
    def on_frame(self, can_id: int, data: bytes) -> list[Frame]:
        """Take one received frame; return the frames to send now (often none)."""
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
        bit, values = chk.verify(data)
        if bit:
            self.raised |= 1 << bit
            return []
        out: list[Frame] = []
        if can_id in self.pending:  # next cycle's frame before the set was complete
            out = self.run_cycle(late=True)
        chk.accept(values)
        if can_id in self.required:
            self.pending.add(can_id)
            if len(self.pending) == len(self.required):
                out += self.run_cycle()
        return out

    def on_deadline(self) -> list[Frame]:
        """The cycle's deadline passed: run it with what arrived (or nothing)."""
        return self.run_cycle(late=True)

    # ------------------------------------------------------------------ cycle
    def run_cycle(self, late: bool = False) -> list[Frame]:
        st = self.stats
        st.cycles += 1
        raised = self.raised
        if late:
            st.deadline_cycles += 1
            raised |= 1 << DEADLINE_MISS
        inp, p, n = self.inp, self.proto, self.n
        shift = self.load_shift
        forced = self.forced_zero
        for i, chk in enumerate(self.wheel_checks):
            fresh = chk.age == 0
            inp.wheel_fresh[i] = fresh
            if fresh:
                v = chk.values
                inp.load_counts[i] = v[p.i_load] >> shift
                inp.motor_counts[i] = v[p.i_motor]
            lost = chk.age > self.timeout
            forced[i] = lost
            if lost:
                raised |= (1 << (WHEEL_LOST + i)) | (1 << (LOAD_ENC + i))
        acc = self.accel_check
        inp.accel_valid = acc.age <= self.timeout
        if acc.age == 0:
            inp.accel_x = acc.values[p.i_acc_x]
        if not inp.accel_valid:
            raised |= 1 << ACCEL_LOST
            if acc.age > self.timeout + self.accel_hold_max:
                forced = [True] * n  # slip control ran long enough on a held resistance
        drv = self.driver_check
        inp.driver_valid = drv.age <= self.driver_timeout
        if drv.values is not None and drv.age == 0:
            v = drv.values
            inp.driver_torque = v[p.i_demand]
            inp.slip_target = v[p.i_target]
            inp.slip_enable = bool(v[p.i_enable])
        if not inp.driver_valid:
            raised |= 1 << DRIVER_LOST
        fault_word = self.faults.update(raised)
        all_lost = not inp.accel_valid and all(c.age > self.timeout for c in self.wheel_checks)
        safe_stop = all_lost or bool(fault_word & SAFE_STOP_BITS)
        out = self.core.step(inp, forced_zero=forced, safe_stop=safe_stop)
        mode = out.mode
        if safe_stop:
            mode = MODE_SAFE_STOP
        elif any(forced) or fault_word & 0xFF:
            mode = MODE_DEGRADED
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
            if chk.age < (1 << 30):
                chk.age += 1
                if chk.age > self.timeout and chk is not drv:
                    chk.resync()
        if drv.age > self.driver_timeout:
            drv.resync()
        self.pending.clear()
        self.raised = 0
        self.mode = mode
        return frames

    # ------------------------------------------------------------------ reporting
    def error_counts(self) -> dict[str, int]:
        """Receive errors summed over all checked messages."""
        keys = ("dlc_errors", "crc_errors", "counter_repeated", "counter_jumps", "frames_lost")
        return {k: sum(getattr(c.stats, k) for c in self.checks.values()) for k in keys}
