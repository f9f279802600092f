"""The controller service: reads the bus itself, runs the station, sends its frames.

The loop calls ``bus.recv`` directly (no Notifier thread: behind a busy interpreter a
listener thread delays frames by milliseconds). A cycle starts with the first sensor
frame that starts a set (a burst's late rest starts none, a frame dropped as stale can:
it keeps its place in its burst, see the station); it runs
when the set is complete or at ``deadline_s`` after that first frame, and when no
frame at all arrives a timer cycle runs every period, so lost sensors are detected in
cycles. On exit (SIGINT/SIGTERM set ``stop``) a zero-torque command is sent.

Bus faults raise BUS_ERROR, which stops all torque (safe stop) and clears only after
``recovery_cycles`` clean cycles:

* an error frame is counted and logged (at most once a second, with the count);
* bus-off (an error frame with CAN_ERR_BUSOFF), a failed ``recv`` or ``send``, an
  interface gone down: the node logs, sends a best-effort zero torque, forgets every
  received value (:meth:`ControllerStation.inputs_lost`), waits, and reopens the bus
  with ``bus_factory``; a failed reopen doubles the wait, from ``service.reconnect_min_s``
  up to ``service.reconnect_max_s``. Faults that follow each other (within
  ``reconnect_max_s`` of the last reopen) keep the doubled wait, so a bus that opens but
  fails at once is not reopened in a busy loop. Without a factory the node waits the same
  way and carries on with the bus it has.

After a reopen the station starts from zero torque: nothing it received before counts, so
torque returns only once every sensor has sent valid frames for ``recovery_cycles``.
"""

from __future__ import annotations

import array
import contextlib
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import can

from fpev_can.canbus.rx import FrameAge
from fpev_can.core import MODE_OFF, MODE_SAFE_STOP
from fpev_can.logio.writer import TrafficLog
from fpev_can.nodes.latency import LatencyHistogram
from fpev_can.nodes.realtime import RateKeeper
from fpev_can.nodes.station import ControllerStation
from fpev_can.safety import BUS_ERROR
from fpev_can.vehicles.integrity import COUNTER_WRAP

log = logging.getLogger("fpev_can.controller")

#: SocketCAN error class bit of an error frame's ID: the controller went bus-off.
CAN_ERR_BUSOFF = 0x40

BusFactory = Callable[[], can.BusABC]
#: Longest time the loop goes without calling ``on_idle`` (a reconnect back-off included).
IDLE_EVERY_S = 0.05

#: Lockstep logs count simulated time from here (2026-01-01T00:00:00Z), so a lockstep log
#: replays and plays at its real pace and two runs write the same file.
LOCKSTEP_EPOCH_S = 1_767_225_600.0


def stall_gap_s(period_s: float, deadline_s: float) -> float:
    """A live node that took no frame and ran no cycle for longer than this was held (a
    stall): its timer runs a cycle at least every period, a cycle waits at most the
    deadline. :class:`~fpev_can.replay.engine.LogReplay` applies the same rule to a log."""
    return period_s + deadline_s


def to_microseconds(t: float) -> float:
    """``t`` rounded to the microsecond as a ``candump -L`` line writes it, so a time the
    node decides on is the very value its log gives back."""
    return float(f"{t:.6f}")


def ages_at(now: float) -> Callable[[float], float]:
    """How old a frame taken at ``t`` (log clock) is at ``now``."""
    return lambda t: now - t


@dataclass
class ControllerSummary:
    cycles: int
    frames_rx: int
    frames_tx: int
    deadline_misses: int
    crc_errors: int
    counter_errors: int
    dlc_errors: int
    unknown_frames: int
    tx_id_conflicts: int
    bus_errors: int
    reconnects: int
    latency_us: dict[str, float]
    fault_word: int
    range_errors: int = 0
    stale_frames: int = 0
    stalls: int = 0
    safe_stop_cycles: int = 0
    degraded_cycles: int = 0
    #: Frames that passed every receive check.
    frames_valid: int = 0
    #: Torque frames the output check refused (not sent; safe stop from the first on).
    frames_refused: int = 0

    def as_dict(self) -> dict:
        return dict(self.__dict__)


class ControllerNode:
    """Shell around a :class:`ControllerStation` on a python-can bus."""

    def __init__(
        self,
        station: ControllerStation,
        bus: can.BusABC,
        *,
        lockstep: bool,
        bus_factory: BusFactory | None = None,
        log_writer: TrafficLog | None = None,
        on_cycle: Callable[[ControllerStation], None] | None = None,
        on_idle: Callable[[], None] | None = None,
        keep_cycle_latencies: bool = False,
    ) -> None:
        self.station = station
        self.bus = bus
        self.bus_factory = bus_factory
        self.lockstep = lockstep
        svc = station.cfg.service
        self.period = station.cfg.estimator.sample_time_s
        self.deadline_s = svc.lockstep_deadline_s if lockstep else svc.deadline_s
        self.log_writer = log_writer
        #: perf_counter() + this is the host's wall clock, for the log's times
        self._wall_offset = time.time() - time.perf_counter()
        #: When (log clock) the node last took a frame or ran a cycle; None before any
        #: and after a bus fault (the stall rule's reference).
        self._last_event: float | None = None
        #: The log time of the node's last entry in order (a frame taken, a cycle run, a
        #: frame sent: each at the time :meth:`_took` last saw); None before any: a frame
        #: is dropped as stale only after one.
        self._last_logged: float | None = None
        self.on_cycle = on_cycle
        #: Called when the loop woke without a frame (at least every 50 ms when idle, and
        #: during a reconnect back-off).
        self.on_idle = on_idle
        #: Per-cycle latency (us), in constant memory whatever the run's length.
        self.latency = LatencyHistogram()
        #: Every cycle's latency in order, only if asked (benchmarks: it grows).
        self.cycle_latencies: array.array | None = (
            array.array("d") if keep_cycle_latencies else None
        )
        self.bus_errors = 0
        self.error_frames = 0
        self.reconnects = 0
        self.stop = threading.Event()
        #: Set when :meth:`run` has entered its receive loop.
        self.started = threading.Event()
        self.backoff_min = svc.reconnect_min_s
        self.backoff_max = svc.reconnect_max_s
        self._backoff = self.backoff_min
        self._last_reopen = -float("inf")
        self._error_log_at = -float("inf")
        self._error_frames_logged = 0
        self._cycle_deadline = float("inf")
        #: (monotonic time, ok) of every reopen attempt, for diagnostics and tests.
        self.reopen_attempts: list[tuple[float, bool]] = []
        #: Every back-off wait, in seconds, in order (what the node decided, for tests).
        self.backoff_waits: list[float] = []

    # ------------------------------------------------------------------ loop
    def run(self, duration_s: float | None = None) -> ControllerSummary:
        """Serve until ``stop`` is set (or ``duration_s`` passed); return the summary.

        The cycle clock runs whatever arrives: the cycle deadline and the timer are checked
        after every frame, not only when ``recv`` returns nothing, so a flood of frames
        cannot stop the cycles. Live (not lockstep), a frame older than
        ``timeout_cycles`` cycles by its receive timestamp is counted and dropped, and a
        loop that took no frame and ran no cycle for longer than :func:`stall_gap_s`
        reports a stall (:meth:`ControllerStation.stalled`): each input is as old as its
        last frame.
        """
        clock = time.perf_counter
        end = clock() + duration_s if duration_s else float("inf")
        self._cycle_deadline = float("inf")
        # timer cycles: a period plus the deadline after the last sensor cycle, then at the
        # period while no sensor frame comes (restarting from now when a period behind)
        timer = (
            None
            if self.lockstep
            else RateKeeper(
                self.period,
                start_s=clock() + self.deadline_s,
                resync_after_s=self.period,
                clock=clock,
            )
        )
        self.started.set()
        try:
            self._serve(end, timer)
        except BaseException as exc:
            if not isinstance(exc, KeyboardInterrupt):
                log.critical("controller failed: %s: %s", type(exc).__name__, exc, exc_info=True)
            raise
        finally:
            self._send_zero_torque()
        return self.summary()

    def _serve(self, end: float, timer: RateKeeper | None) -> None:
        """The receive loop of :meth:`run`, until ``stop`` or ``end``.

        Live (not lockstep) every decision that depends on time is taken on the node's
        log clock (:meth:`_clock_at`: the host's wall clock in whole microseconds, the
        times the log gets), so that a replay of the node's log takes the same ones: the
        frames' receive times are the times the node took them; a stall is a gap of more
        than :func:`stall_gap_s` since the node last took a frame or ran a cycle; a frame
        older than the timeout by its interface timestamp is dropped and logged before
        the entry it came after (:meth:`_log_stale`), which is how a replay knows it.
        """
        st, clock = self.station, time.perf_counter
        required = st.required
        ages = None if self.lockstep else FrameAge()
        max_age = st.timeout * self.period
        stall_gap = stall_gap_s(self.period, self.deadline_s)
        writer = self.log_writer
        drained = 0  # frames taken since the cycle's deadline passed
        while not self.stop.is_set():
            now = clock()
            if now >= end:
                break
            wake = min(self._due(timer), end, now + IDLE_EVERY_S)
            try:
                msg = self.bus.recv(timeout=max(0.0, wake - now))
            except (can.CanError, OSError, ValueError) as exc:
                self._bus_fault(f"receive failed: {exc}")
                self._cycle_deadline = float("inf")
                continue
            now = clock()
            taken = self._clock_at(now)  # on the log clock (lockstep: unused)
            if msg is None:
                if self.on_idle is not None:
                    self.on_idle()
            elif msg.is_error_frame:
                if msg.arbitration_id & CAN_ERR_BUSOFF:
                    self._bus_fault(f"bus-off (error frame 0x{msg.arbitration_id:X})")
                    self._cycle_deadline = float("inf")
                    continue
                self._error_frame(msg, now)
            else:
                can_id = msg.arbitration_id
                age = ages.age(msg.timestamp, taken) if ages is not None else 0.0
                idle = not st.pending
                if age > max_age and self._last_logged is not None:
                    if writer is not None:
                        writer.received(msg, self._log_stale(taken - age))
                    st.drop_stale(can_id)
                else:
                    if writer is not None:
                        writer.received(msg, self._log_time(taken))
                    if ages is not None:
                        self._took(taken, stall_gap)
                    cycles = st.stats.cycles
                    frames = st.on_frame(can_id, bytes(msg.data), None if ages is None else taken)
                    if st.stats.cycles != cycles:
                        self._cycle_done(frames, now, taken, timer, False)
                # the first frame of a set (a stale one too: it keeps its place in its
                # burst; a late rest's begins none) arms the set's own deadline
                if idle and st.pending:
                    self._cycle_deadline = now + self.deadline_s
            # the cycle clock: whatever arrived, a cycle whose deadline passed runs now,
            # once the frames already waiting are taken (at most a set's: a reader woken
            # late finds the rest of the burst in its socket; without them the set would
            # start mid-burst and every cycle after run a frame behind)
            late = now >= self._due(timer)
            if late and msg is not None and st.pending and drained < len(required):
                drained += 1
                continue
            drained = 0
            if late:
                if ages is not None:
                    self._took(taken, stall_gap)
                timer_cycle = not st.pending
                self._cycle_done(st.on_deadline(), now, taken, timer, timer_cycle)

    def _due(self, timer: RateKeeper | None) -> float:
        """When the next cycle runs if no frame runs it: a pending set's own deadline
        (``deadline_s`` after its first frame, whenever the timer is due: a set begun
        after a gap is not cut short by the timer of the cycles before), else the timer's
        (None in lockstep: never)."""
        if self.station.pending:
            return self._cycle_deadline
        return timer.next_deadline if timer is not None else float("inf")

    def _took(self, taken: float, stall_gap: float) -> None:
        """An event the log holds in order (a frame used, a cycle run) at ``taken``: a stall
        if the last one is more than ``stall_gap`` ago. Checked here and nowhere else, so
        a frame dropped as stale or an error frame (logged out of order or not at all)
        never counts one, and a replay of the log finds each stall exactly once."""
        last = self._last_event
        if last is not None and taken - last > stall_gap:
            self.station.stalled(ages_at(taken))
        self._last_event = self._last_logged = taken

    def _clock_at(self, perf: float) -> float:
        """``perf`` (a ``perf_counter`` time) on the log clock: the host's wall clock
        rounded to the microsecond, the resolution of a ``candump -L`` line, so a time
        the node decides on is the very value its log gives back."""
        return to_microseconds(self._wall_offset + perf)

    def _log_stale(self, bus_time: float) -> float:
        """The log time of a frame dropped as stale: its bus time (its interface timestamp
        on the log clock), and before the node's last entry in any case, so the log goes
        back in time there (which only a dropped frame does). There is a last entry: the
        first frame of a run is taken whatever its age, since a replay could not tell it
        from the first entry of the log (the station is in safe stop then anyway)."""
        last = self._last_logged
        assert last is not None
        t = to_microseconds(bus_time)  # (compared once rounded: half a microsecond under
        return t if t < last else to_microseconds(last - 1e-6)  # the last rounds to it)

    def _cycle_done(
        self, frames, now: float, taken: float, timer: RateKeeper | None, timer_cycle: bool
    ) -> None:
        """After a cycle ran at ``now`` (``taken`` on the log clock): send its frames (an
        observe-only profile's are often none), record its latency, re-arm the clocks."""
        st = self.station
        self._send(frames, taken)
        us = (time.perf_counter() - now) * 1e6
        self.latency.add(us)
        if self.cycle_latencies is not None:
            self.cycle_latencies.append(us)
        self._cycle_deadline = now + self.deadline_s if st.pending else float("inf")
        if timer is not None:
            if timer_cycle:  # no sensors at all: keep cycling at the period
                timer.monitor_time(now)
            else:
                timer.reset(now + self.deadline_s)
        if self.on_cycle is not None:
            self.on_cycle(st)

    def _send(self, frames, taken: float | None = None) -> None:
        """Send a cycle's frames; the log gets them at ``taken`` (the cycle's time)."""
        writer = self.log_writer
        for can_id, data in frames:
            msg = can.Message(arbitration_id=can_id, data=data, is_extended_id=False)
            try:
                self.bus.send(msg, timeout=0.01)
            except (can.CanError, OSError, ValueError) as exc:
                self._bus_fault(f"send of 0x{can_id:03X} failed: {exc}")
                return
            if writer is not None:
                writer.sent(msg, self._log_time(taken, sent=True))

    def _log_time(self, taken: float | None = None, *, sent: bool = False) -> float:
        """A logged frame's time: in lockstep simulated time (the cycle's start, from
        :data:`LOCKSTEP_EPOCH_S`; answers half a period after their inputs), else the
        log clock's time when the node took the frame from the bus or ran the cycle that
        sent it (``taken``; None: now). So the log holds the frames in the order the node
        processed them, each at the time it did, on one clock whatever the interface's
        timestamps; its times go back only where the node dropped a stale frame."""
        if self.lockstep:
            cycle = (
                max(self.station.stats.cycles - 1, 0) + 0.5 if sent else self.station.stats.cycles
            )
            return LOCKSTEP_EPOCH_S + cycle * self.period
        return self._clock_at(time.perf_counter()) if taken is None else taken

    def _zero_frames(self, mode: int) -> list[tuple[int, bytes]]:
        """Zero-torque frames (the next counter), if they pass the output check."""
        st = self.station
        frames = st.proto.torque_frames([0.0] * st.n, mode, st.tx_counter)
        st.tx_counter = (st.tx_counter + 1) & COUNTER_WRAP
        refused = st.proto.output_check.check(frames, 0.0, True)
        if refused is not None:
            log.error("output check: %s: zero-torque frame not sent", refused)
            return []
        return frames

    def _send_zero_torque(self) -> None:
        """On the way out, whatever the way: a zero-torque command, logged."""
        frames = self._zero_frames(MODE_OFF)
        writer = self.log_writer
        try:
            for can_id, data in frames:
                msg = can.Message(arbitration_id=can_id, data=data, is_extended_id=False)
                self.bus.send(msg, timeout=0.01)
                if writer is not None:
                    writer.sent(msg, self._log_time(sent=True))
        except Exception as exc:  # noqa: BLE001 - the bus may be gone: nothing more to do
            log.error("could not send zero torque on exit: %s", exc)
            return
        if frames:
            log.info("sent zero torque on exit")

    def _error_frame(self, msg: can.Message, now: float) -> None:
        """Count an error frame, raise BUS_ERROR, log at most once a second."""
        self.bus_errors += 1
        self.error_frames += 1
        self.station.raised |= 1 << BUS_ERROR
        if now - self._error_log_at >= 1.0:
            n = self.error_frames - self._error_frames_logged
            log.warning(
                "error frame on the bus (0x%X, data %s)%s",
                msg.arbitration_id,
                bytes(msg.data).hex() or "-",
                f"; {n - 1} more since the last report" if n > 1 else "",
            )
            self._error_log_at = now
            self._error_frames_logged = self.error_frames

    def _bus_fault(self, what: str) -> None:
        """Log, mark BUS_ERROR, forget the inputs, wait and reopen the bus with back-off."""
        clock = time.monotonic
        self.bus_errors += 1
        st = self.station
        st.raised |= 1 << BUS_ERROR
        st.inputs_lost()
        self._last_event = None  # the wait that follows is no stall
        if clock() - self._last_reopen > self.backoff_max:
            self._backoff = self.backoff_min  # the last fault is long past: start low again
        delay = self._backoff
        log.error(
            "CAN bus fault: %s; torque stopped, %s in %.2f s",
            what,
            "reopening the bus" if self.bus_factory else "retrying",
            delay,
        )
        self._try_zero_torque()
        while True:
            self.backoff_waits.append(delay)
            if self._wait(delay):
                break
            if self.bus_factory is None:
                break
            with contextlib.suppress(Exception):  # a broken bus may fail to close
                self.bus.shutdown()
            try:
                self.bus = self.bus_factory()
            except Exception as exc:  # noqa: BLE001
                self.reopen_attempts.append((clock(), False))
                delay = min(self.backoff_max, delay * 2.0)
                log.error("reopening the CAN bus failed: %s; retry in %.2f s", exc, delay)
                continue
            self.reopen_attempts.append((clock(), True))
            self.reconnects += 1
            log.warning(
                "CAN bus reopened after fault (reconnect %d); zero torque until "
                "the sensors are valid for %d cycles",
                self.reconnects,
                st.cfg.service.recovery_cycles,
            )
            break
        self._backoff = min(self.backoff_max, delay * 2.0)
        self._last_reopen = clock()

    def _try_zero_torque(self) -> None:
        """Best effort on a failing bus: tell the inverters zero torque, ignore errors."""
        try:
            for can_id, data in self._zero_frames(MODE_SAFE_STOP):
                self.bus.send(
                    can.Message(arbitration_id=can_id, data=data, is_extended_id=False),
                    timeout=0.005,
                )
        except Exception:  # noqa: BLE001 - the bus is failing; the reopen follows
            pass

    def _wait(self, delay: float) -> bool:
        """Wait ``delay`` s (True: ``stop`` was set), calling ``on_idle`` at least every
        :data:`IDLE_EVERY_S` meanwhile: the service report pets the watchdog from it."""
        end = time.monotonic() + delay
        while True:
            left = end - time.monotonic()
            if self.stop.wait(max(0.0, min(left, IDLE_EVERY_S))):
                return True
            if self.on_idle is not None:
                self.on_idle()
            if left <= IDLE_EVERY_S:
                return False

    # ------------------------------------------------------------------ report
    def summary(self) -> ControllerSummary:
        st = self.station
        err = st.error_counts()
        pct = self.latency.summary()
        return ControllerSummary(
            cycles=st.stats.cycles,
            frames_rx=st.stats.frames_rx,
            frames_tx=st.stats.frames_tx,
            deadline_misses=st.stats.deadline_cycles,
            crc_errors=err["crc_errors"],
            counter_errors=err["counter_repeated"] + err["counter_jumps"] + err["counter_wrong"],
            dlc_errors=err["dlc_errors"],
            unknown_frames=st.stats.unknown_frames,
            tx_id_conflicts=st.stats.tx_id_conflicts,
            bus_errors=self.bus_errors,
            reconnects=self.reconnects,
            latency_us=pct,
            fault_word=st.fault_word,
            range_errors=err["range_errors"],
            stale_frames=err["stale_frames"],
            stalls=st.stats.stalls,
            safe_stop_cycles=st.stats.safe_stop_cycles,
            degraded_cycles=st.stats.degraded_cycles,
            frames_valid=sum(check.stats.accepted for check in st.checks.values()),
            frames_refused=st.stats.frames_refused,
        )
