"""The controller's frame-level core: frames in, frames out, no bus and no clock.

:class:`ControllerStation` is what the live controller node, the lockstep test and the
log replay share, so a replay of a recorded run reproduces its torque frames bit for bit.

The frames are those of the protocol's vehicle profile. A cycle runs when the cycle's
sensor set (every wheel and acceleration message that comes every cycle; slower ones, such
as a car's wheel speeds, are used whenever they arrive) is complete, when a frame of the
next cycle arrives before the set was complete (the pending cycle runs first, with what
it has), or when the shell calls :meth:`on_deadline`. After a cycle on a partial set,
the rest of that burst (the IDs it lacked that came after all of its IDs last time) is
taken without starting a set, so a burst cut by a stall does not put the cycles a frame
behind (:meth:`_end_set`); for the same reason a frame dropped as stale still takes its
place in its burst's set (:meth:`drop_stale`). All ages are
counted in cycles, never in seconds, so the behaviour does not depend on the CPU.

Each frame passes the receive checks of :mod:`fpev_can.canbus.rx` (DLC, CRC, counter,
range); each cycle adds the age checks and the load/motor-side encoder check, latches
the fault bits, and gives the core validity flags taken from the *latched* fault word,
so every degraded mode lasts until its fault has been clean for ``recovery_cycles``.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from collections.abc import Callable

from fpev_can.canbus.rx import ERROR_COUNTS, NEVER, RxCheck
from fpev_can.core import (
    MODE_DEGRADED,
    MODE_SAFE_STOP,
    ControllerCore,
    CycleInput,
    WheelSetup,
)
from fpev_can.nodes.setup import Setup
from fpev_can.nodes.station_checks import WheelChannel, wheel_channels
from fpev_can.nodes.station_io import StationIO, StationStats
from fpev_can.safety import (
    ACCEL_LOST,
    COUNTER_ERROR,
    DEADLINE_MISS,
    DEGRADED_BITS,
    DRIVER_LOST,
    RX_FAULT_BIT,
    SAFE_STOP_BITS,
    STALL,
    TX_ID_CONFLICT,
    FaultMonitor,
    encoder_tolerance_rad,
)
from fpev_can.vehicles.integrity import COUNTER_WRAP
from fpev_can.vehicles.protocol import Protocol
from fpev_can.vehicles.receive import receive_checks

Frame = tuple[int, bytes]
log = logging.getLogger("fpev_can.station")


class ControllerStation(StationIO):
    """Receive checks, cycle assembly, estimation and control, frame encoding."""

    def __init__(self, setup: Setup, *, encode_outputs: bool = True) -> None:
        """The station of ``setup``'s protocol, run with its :attr:`~Setup.station_cfg`
        (an emulated encoder's when the setup emulates one; ``encode_outputs`` False: no
        frames encoded, replay's estimate mode)."""
        protocol = setup.protocol
        cfg = self.cfg = setup.station_cfg
        self.proto = protocol
        self._init_outputs(protocol, encode_outputs, cfg)
        #: Bits dropped from each load-side position (an emulated coarser encoder).
        self.load_shift = setup.load_shift
        ts = cfg.estimator.sample_time_s
        svc, ctl, drv = cfg.service, cfg.controller, cfg.drivetrain
        self.n = n = protocol.n
        self.core = ControllerCore(cfg, core_wheels(protocol))
        self.inp = CycleInput(n)  # no signal carries a target: none, the core's own in use
        p = protocol
        self.checks: dict[int, RxCheck] = receive_checks(
            cfg, p.profile, p.inputs, p.rx_messages, p.guards
        )
        self.accel_check = self.checks[p.accel_message.frame_id]
        #: None for an observe-only profile: no request, so never any torque.
        self.driver_check = (
            self.checks[p.driver_message.frame_id] if p.inputs.driver_torque is not None else None
        )
        self.required = frozenset(p.sensor_ids)
        self.tx_ids = frozenset(p.tx_ids)
        self.pending: set[int] = set()
        #: Each required ID's place in the last set it joined (its order in the burst).
        self.slot: dict[int, int] = {}
        #: After a cycle on a partial set: the IDs still to come of that burst (they came
        #: after the set's frames last time), taken without starting a set.
        self.remainder: set[int] = set()
        #: The number (``stats.frames_rx``) of the frame that began the pending set.
        self.set_began = 0
        #: The set the last cycle ran on: its first frame's number (as ``set_began``) and
        #: how many frames it had (0: none), for the cycle notes.
        self.ran_set_began = 0
        self.ran_set_size = 0
        #: A message is lost after timeout_cycles of its own periods.
        self.timeout = svc.timeout_cycles
        self.timeouts = {fid: svc.timeout_cycles * p.periods[fid] for fid in self.checks}
        self.accel_timeout = self.timeouts[p.accel_message.frame_id]
        self.driver_timeout = max(1, math.ceil(svc.driver_timeout_s / ts - 1e-9))
        self._init_brake_inputs(p)
        #: Each check aged at the end of a cycle, with the age past which its counter is
        #: forgotten (never, for the driver's and the brake request's: their own timeouts).
        own_timeout = (self.driver_check, self.brake_check)
        self.aging: list[tuple[RxCheck, int]] = [
            (chk, NEVER if chk in own_timeout else self.timeouts[fid])
            for fid, chk in self.checks.items()
        ]
        self.accel_hold_max = int(round(svc.accel_hold_max_s / ts))
        self.faults = FaultMonitor(svc.recovery_cycles)
        tol = encoder_tolerance_rad(
            drv.backlash_rad, ctl.torque_max_nm, drv.stiffness_nm_per_rad, svc.encoder_margin_rad
        )
        #: Each wheel's receive check, gate, encoder check, fault bits and sample counters.
        self.wheels: list[WheelChannel] = wheel_channels(cfg, p, self.checks, tol)
        self.raised = 0
        self.stats = StationStats()
        self.unknown_ids: Counter[int] = Counter()
        self.fault_word = 0
        self.mode = 0
        self.forced_zero = [False] * n
        self.accel_held = 0  # cycles the resistance estimate has been held
        self.hold_expired = False
        self.degraded_inputs = False
        self.all_sensors_lost = _all_sensors_lost_bits(self.wheels)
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
        assert values is not None  # RX_OK comes with the values
        chk.accept(values, t)
        if can_id in self.required and self._take_place(can_id):
            out += self.run_cycle()
        return out

    def _take_place(self, can_id: int) -> bool:
        """A required frame came (its values taken, or dropped as stale): the late rest of
        the burst a partial cycle ran on (in no set), or the next place in the pending
        set. True if that completed the set."""
        rem = self.remainder
        if rem:
            if can_id in rem:  # the late rest of the burst a partial cycle ran on
                rem.discard(can_id)
                self.slot[can_id] = -1  # it came before the next set
                return False
            rem.clear()  # a frame of the next burst: sets start again
        pending = self.pending
        if not pending:
            self.set_began = self.stats.frames_rx
        self.slot[can_id] = len(pending)
        pending.add(can_id)
        return len(pending) == len(self.required)

    def drop_stale(self, can_id: int) -> None:
        """A frame older than the timeout by its receive timestamp: counted, its values
        dropped. A required one still takes its place in the burst (:meth:`_take_place`;
        unless its ID is in the pending set already): it is that burst's, come late (the
        sender held mid-burst, the reader woken late), so the rest of the burst does not
        begin a set that the next burst's first frames complete, a frame out of step
        from then on. It never runs a cycle: a set it completes runs on the next frame
        (the next burst's) or at the deadline."""
        self.stats.frames_rx += 1
        chk = self.checks.get(can_id)
        if chk is not None:
            chk.drop_stale()
            if can_id in self.required and can_id not in self.pending:
                self._take_place(can_id)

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
        """The cycle's deadline passed: run it with what arrived (or nothing). Without any
        sensor message at the cycle rate (all slower, e.g. a car's wheel speeds) every
        cycle runs on the clock, which is no deadline miss."""
        return self.run_cycle(late=bool(self.required))

    def inputs_lost(self) -> None:
        """Forget every received value (the bus failed): nothing counts as valid until
        fresh frames arrive, and the station stays in safe stop until every wheel, the
        accelerometer and the driver request have been valid for ``recovery_cycles``
        cycles in a row (the wheels restart their unwrapping from the first new reading)."""
        for chk in self.checks.values():
            chk.invalidate()
        self.pending.clear()
        self.remainder.clear()
        for w in self.wheels:
            w.was_lost = True
        self.restart_wait = self.faults.recovery_cycles

    # ------------------------------------------------------------------ cycle
    def run_cycle(self, late: bool = False) -> list[Frame]:
        """One control cycle on the inputs received so far: the frames to send."""
        st = self.stats
        st.cycles += 1
        raised = self.raised
        if late:
            st.deadline_cycles += 1
            raised |= 1 << DEADLINE_MISS
        raised = self._take_inputs(raised)
        inp, p, core = self.inp, self.proto, self.core
        drv = self.driver_check
        fault_word = self.faults.update(raised)
        if fault_word or any(w.input_faulted for w in self.wheels):
            self._resync_cleared_wheels(fault_word)
        self._apply_degraded(fault_word)
        forced = self.forced_zero
        inp.driver_valid = not fault_word >> DRIVER_LOST & 1
        safe_stop = (
            bool(fault_word & SAFE_STOP_BITS)
            or fault_word & self.all_sensors_lost == self.all_sensors_lost
            or self.output_refused is not None
        )
        if self.restart_wait:  # restarted: zero torque until every input was valid for Nr
            self.restart_wait = (
                self.faults.recovery_cycles
                if raised & self.inputs_lost_bits
                else self.restart_wait - 1
            )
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
        encode = self.encode_outputs
        friction = self._friction_frames(out.friction_torque, out.driver_request, st.cycles - 1)
        if encode:
            frames = p.torque_frames(out.torque, mode, self.tx_counter)
            request = core.driver_request(inp)  # negative: the driver brakes
            refused = p.output_check.check(frames, request, safe_stop)
            if refused is not None:
                frames = self._refuse_output(refused)
                mode = MODE_SAFE_STOP
        else:
            frames = self.unencoded_torque[:]
        if friction:  # before the torque: the inverters' frame closes the cycle
            frames = friction + frames
        self.tx_counter = (self.tx_counter + 1) & COUNTER_WRAP
        if st.cycles % self.status_every == 0:
            frames += self._report_frames(mode, fault_word)
        st.frames_tx += len(frames)
        # end of cycle: age every input, resynchronise counters of lost ones
        for chk, timeout in self.aging:
            if chk.age < NEVER:
                chk.age += 1
                if chk.age > timeout:
                    chk.resync()
        if drv is not None and drv.age > self.driver_timeout:
            drv.resync()
        brk = self.brake_check
        if brk is not None and brk.age > self.brake_timeout:
            brk.resync()
        self._end_set()
        self.raised = 0
        self.mode = mode
        return frames

    def _end_set(self) -> None:
        """The set rule, by the order of frames only (a replay decides as the run did):
        after a cycle on a partial set, the missing IDs that came after all of the set's
        IDs in their last set are the burst's late rest; the rule ends when each has come
        or at the first frame of an ID in the set (the next burst). A message lost for
        good, or one that came first (its place before the set's), is no remainder. A
        cycle on no set at all leaves the rule as it was. The set is cleared."""
        ran_on = self.pending
        self.ran_set_began, self.ran_set_size = self.set_began, len(ran_on)
        if not ran_on:
            return
        rem = self.remainder
        rem.clear()
        required = self.required
        if len(ran_on) < len(required):
            slot = self.slot
            last = max(slot[fid] for fid in ran_on)
            for fid in required:
                if fid not in ran_on and slot.get(fid, -1) > last:
                    rem.add(fid)
        ran_on.clear()

    def _take_inputs(self, raised: int) -> int:
        """Copy the fresh inputs into the core's input, check the encoders; ``raised`` plus
        the faults found (lost wheels, accelerometer, driver; encoder disagreement)."""
        raised = self._take_wheels(raised)
        inp, p = self.inp, self.proto
        acc = self.accel_check
        if acc.age == 0:
            inp.accel_x = acc.values[p.inputs.accel_x.index] * p.inputs.accel_x.factor
        elif acc.age > self.accel_timeout:
            raised |= 1 << ACCEL_LOST
        drv = self.driver_check
        if (
            drv is None or p.inputs.driver_torque is None
        ):  # observe only: no request, no torque, no fault
            inp.driver_torque = 0.0
        elif drv.age == 0:
            v = drv.values
            inp.driver_torque = v[p.inputs.driver_torque.index] * p.inputs.driver_torque.factor
            if p.inputs.slip_target is not None:
                inp.slip_target = v[p.inputs.slip_target.index] * p.inputs.slip_target.factor
            if p.inputs.enable is not None:
                inp.slip_enable = bool(v[p.inputs.enable.index])
        elif drv.age > self.driver_timeout:
            raised |= 1 << DRIVER_LOST
        if self.brake_check is not None:
            raised = self._take_brake(raised)
        if self.regen_check is not None:
            self._take_regen()
        return raised

    def _apply_degraded(self, fault_word: int) -> None:
        """Input validity and forced-zero wheels from the latched fault word: a degraded
        mode lasts until its fault clears."""
        inp = self.inp
        forced = self.forced_zero
        if fault_word & DEGRADED_BITS:
            self.degraded_inputs = True
            for w in self.wheels:
                inp.load_valid[w.index] = not fault_word & w.enc_bit
                forced[w.index] = bool(fault_word & w.lost_bit)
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

    def _take_wheels(self, raised: int) -> int:
        """This cycle's wheel samples into the core's inputs (each through its channel's
        gate and encoder check); returns ``raised`` with the wheels' fault bits added."""
        inp, core, shift = self.inp, self.core, self.load_shift
        for w in self.wheels:
            raised |= w.take(inp, core, shift)
        return raised

    def _resync_cleared_wheels(self, fault_word: int) -> None:
        """A wheel whose input faults (LOAD_ENC, WHEEL_LOST) just cleared restarts its slip
        estimate from the wheels that stayed healthy."""
        wheels = self.wheels
        faulted = [w.faulted(fault_word) for w in wheels]
        for w in wheels:
            if w.input_faulted and not faulted[w.index]:
                self.core.resync_slip(w.index, [not f for f in faulted])
        for w in wheels:
            w.input_faulted = faulted[w.index]

    # ------------------------------------------------------------------ reporting
    def error_counts(self) -> dict[str, int]:
        """Receive errors summed over all checked messages."""
        return {k: sum(getattr(c.stats, k) for c in self.checks.values()) for k in ERROR_COUNTS}


def core_wheels(p: Protocol) -> tuple[WheelSetup, ...]:
    """The core's setup of each of ``p``'s wheels: its source (position or speed), whether
    it has a motor-side encoder, whether it is driven, and the profile's cutoff (None:
    the configuration's ``estimator.cutoff_hz``)."""
    sources = p.profile.inputs.wheels
    return tuple(
        WheelSetup(
            "speed" if w.speed is not None else "position",
            w.motor_position is not None,
            w.driven,
            sources[w.name].cutoff_hz,
        )
        for w in p.wheels
    )


def _all_sensors_lost_bits(wheels: list[WheelChannel]) -> int:
    """The fault word with every wheel's WHEEL_LOST bit and ACCEL_LOST set."""
    lost_mask = 0
    for w in wheels:
        lost_mask |= w.lost_bit
    return lost_mask | (1 << ACCEL_LOST)
