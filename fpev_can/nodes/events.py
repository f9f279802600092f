"""What the controller service says about itself: state changes, faults, silence, status.

:func:`fault_events` and :func:`mode_event` are pure: they turn two cycles' fault words
and modes into events. :class:`ServiceReport` is the shell around them that the controller
node calls each cycle (and when idle): it logs each event once at its level (journald
priorities through :mod:`fpev_can.cli`), warns when no valid frame has arrived, keeps a
status line on a terminal and pets the systemd watchdog (:mod:`fpev_can.nodes.notify`).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TextIO

from fpev_can.config import WHEELS
from fpev_can.core import (
    MODE_DEGRADED,
    MODE_OFF,
    MODE_PASS_THROUGH,
    MODE_SAFE_STOP,
    MODE_SLIP_CONTROL,
)
from fpev_can.nodes.station import ControllerStation
from fpev_can.safety import (
    ACCEL_LOST,
    BUS_ERROR,
    COUNTER_ERROR,
    CRC_ERROR,
    DEADLINE_MISS,
    DLC_ERROR,
    DRIVER_LOST,
    FAULT_BITS,
    FAULT_NAMES,
    LOAD_ENC,
    RANGE_ERROR,
    SENSOR_IMPLAUSIBLE,
    STALL,
    TX_ID_CONFLICT,
    WHEEL_LOST,
    fault_names,
)
from fpev_can.vehicles.protocol import Protocol

log = logging.getLogger("fpev_can.controller")

MODE_NAMES = {
    MODE_OFF: "OFF",
    MODE_PASS_THROUGH: "PASS_THROUGH",
    MODE_SLIP_CONTROL: "SLIP_CONTROL",
    MODE_DEGRADED: "DEGRADED",
    MODE_SAFE_STOP: "SAFE_STOP",
}
_MODE_LEVEL = {
    MODE_OFF: logging.INFO,
    MODE_PASS_THROUGH: logging.INFO,
    MODE_SLIP_CONTROL: logging.INFO,
    MODE_DEGRADED: logging.WARNING,
    MODE_SAFE_STOP: logging.ERROR,
}
_MODE_MEANING = {
    MODE_OFF: "no torque requested",
    MODE_PASS_THROUGH: "driver torque passed on",
    MODE_SLIP_CONTROL: "slip ratio control holds the target",
    MODE_DEGRADED: "running on reduced inputs",
    MODE_SAFE_STOP: "zero torque on every wheel",
}

#: Per fault bit kind: (level when raised, what it means and what the service does).
_FAULT_INFO: dict[int, tuple[int, str]] = {
    LOAD_ENC: (
        logging.WARNING,
        (
            "load-side encoder disagrees with the motor side beyond "
            "backlash and twist; the wheel runs on its motor-side encoder"
        ),
    ),
    WHEEL_LOST: (
        logging.ERROR,
        ("no valid encoder frame for service.timeout_cycles cycles; the wheel's torque ramps to 0"),
    ),
    ACCEL_LOST: (
        logging.WARNING,
        (
            "no valid ACCEL frame; resistance estimate held, torque "
            "ramps to 0 after service.accel_hold_max_s"
        ),
    ),
    DRIVER_LOST: (
        logging.ERROR,
        ("no valid DRIVER_REQ within service.driver_timeout_s; zero torque on every wheel"),
    ),
    CRC_ERROR: (logging.WARNING, "a frame with a wrong CRC was dropped"),
    COUNTER_ERROR: (logging.WARNING, "a frame with a wrong rolling counter was dropped"),
    DLC_ERROR: (logging.WARNING, "a frame with a wrong length was dropped"),
    TX_ID_CONFLICT: (logging.ERROR, "another node sends on this service's IDs; zero torque"),
    DEADLINE_MISS: (logging.WARNING, "a cycle ran at its deadline with the last values"),
    BUS_ERROR: (logging.ERROR, "CAN bus error; zero torque until the bus is back"),
    RANGE_ERROR: (logging.WARNING, "a value out of its plausible range was dropped"),
    SENSOR_IMPLAUSIBLE: (
        logging.WARNING,
        (
            "a wheel sample implying an impossible speed, "
            "acceleration or load/motor mismatch was dropped "
            "before the estimators"
        ),
    ),
    STALL: (
        logging.ERROR,
        (
            "the control loop was held longer than its deadline; inputs "
            "aged by their last frame's receive time"
        ),
    ),
}


@dataclass(frozen=True)
class Event:
    """One thing worth a log line: a fault raised or cleared, or a mode change."""

    level: int
    kind: str  # "fault raised", "fault cleared", "state"
    name: str  # fault or mode name
    wheel: str | None
    reason: str

    @property
    def name_key(self) -> str:
        """What the rate limit counts by: the fault's name, or "state" for mode changes."""
        return "state" if self.kind == "state" else self.name

    def message(self) -> str:
        """The log line's text."""
        wheel = f" wheel {self.wheel}:" if self.wheel else ""
        return f"{self.kind} {self.name}:{wheel} {self.reason}"


def _fault_kind(bit: int) -> tuple[int, str | None]:
    """(the bit's kind, the wheel it belongs to) for per-wheel bits, else (bit, None)."""
    for base in (LOAD_ENC, WHEEL_LOST):
        if base <= bit < base + len(WHEELS):
            return base, WHEELS[bit - base]
    return bit, None


def fault_reasons(proto: Protocol) -> dict[int, str]:
    """Per fault bit, its meaning in the words of the profile: the messages and signals it
    binds (WHEEL_SPEEDS.WHEEL_SPEED_FL, IMU_LONG, VCU_TORQUE_REQ), not the FPEV4 bus's."""
    svc = "service.timeout_cycles"
    reasons: dict[int, str] = {}
    for i, w in enumerate(proto.wheel_names):
        bit = WHEELS.index(w)
        pos, motor, source = (
            proto.wheels[i].position,
            proto.wheels[i].motor_position,
            proto.wheels[i].source,
        )
        reasons[WHEEL_LOST + bit] = (
            f"no valid {source.mc.name} frame ({source.mc.name}.{source.signal}) for {svc} "
            "of its periods; the wheel's torque ramps to 0"
        )
        if pos is not None and motor is not None:
            reasons[LOAD_ENC + bit] = (
                f"load-side encoder {pos.mc.name}.{pos.signal} disagrees with the motor side "
                f"{motor.mc.name}.{motor.signal} beyond backlash and twist; the wheel runs on "
                "its motor-side encoder"
            )
        elif pos is not None:
            reasons[LOAD_ENC + bit] = (
                f"encoder {pos.mc.name}.{pos.signal} gave an impossible sample or was lost; "
                "its load side is not trusted until it is back"
            )
    acc = proto.inputs.accel_x
    reasons[ACCEL_LOST] = (
        f"no valid {acc.mc.name} frame ({acc.mc.name}.{acc.signal}); resistance estimate held, "
        "torque ramps to 0 after service.accel_hold_max_s"
    )
    if proto.inputs.driver_torque is not None:
        d = proto.inputs.driver_torque
        reasons[DRIVER_LOST] = (
            f"no valid {d.mc.name} frame ({d.mc.name}.{d.signal}) within "
            "service.driver_timeout_s; zero torque on every wheel"
        )
    return reasons


def fault_events(
    before: int, after: int, recovery_cycles: int, reasons: dict[int, str] | None = None
) -> list[Event]:
    """The faults raised and cleared between two latched fault words, lowest bit first;
    ``reasons`` (:func:`fault_reasons`) words them for the profile's bus."""
    events = []
    changed = before ^ after
    for bit in range(FAULT_BITS):
        if not changed >> bit & 1:
            continue
        kind, wheel = _fault_kind(bit)
        level, reason = _FAULT_INFO[kind]
        if reasons is not None:
            reason = reasons.get(bit, reason)
        name = FAULT_NAMES[bit]
        if after >> bit & 1:
            events.append(Event(level, "fault raised", name, wheel, reason))
        else:
            events.append(
                Event(
                    logging.INFO, "fault cleared", name, wheel, f"gone for {recovery_cycles} cycles"
                )
            )
    return events


def mode_event(before: int, after: int, fault_word: int) -> Event | None:
    """The state change between two cycles' modes (None if the mode stayed)."""
    if before == after:
        return None
    reason = _MODE_MEANING[after]
    if after in (MODE_DEGRADED, MODE_SAFE_STOP) and fault_word:
        reason += f" ({', '.join(fault_names(fault_word))})"
    return Event(
        _MODE_LEVEL[after], "state", f"{MODE_NAMES[before]} -> {MODE_NAMES[after]}", None, reason
    )


class ServiceReport:
    """Logs what the station does, cycle to cycle, from the controller node's loop.

    ``cycle`` after every cycle, ``idle`` when the node woke without a frame. A fault (or
    the state) that keeps changing is logged at most once per ``repeat_s``: the changes in
    between are counted, and the latest is logged when the time is over. Without a valid
    frame it warns after ``silence_s`` and then every ``repeat_silence_s``. ``status`` (a
    terminal) gets a one-line status every second; ``watchdog`` is called at most every
    ``watchdog_every_s``.
    """

    def __init__(
        self,
        station: ControllerStation,
        *,
        clock: Callable[[], float] = time.monotonic,
        status: TextIO | None = None,
        watchdog: Callable[[], None] | None = None,
        watchdog_every_s: float = 1.0,
        silence_s: float = 1.0,
        repeat_silence_s: float = 10.0,
        repeat_s: float = 1.0,
    ) -> None:
        self.station = station
        #: Fault texts in the profile's words (its messages and signals).
        self.reasons = fault_reasons(station.proto)
        self.clock = clock
        self.status = status
        self.watchdog = watchdog
        self.watchdog_every_s = watchdog_every_s
        self.silence_s, self.repeat_silence_s, self.repeat_s = silence_s, repeat_silence_s, repeat_s
        self.started = clock()
        self.mode = MODE_OFF
        self.fault_word = 0
        #: Whether a valid frame has arrived (checked from ``silence_s`` on).
        self.heard = False
        self._silence_warned_at: float | None = None
        #: When each fault's (or the state's) last line was written.
        self._last_logged: dict[str, float] = {}
        #: The latest held-back event of each fault and how many were held.
        self._held: dict[str, tuple[Event, int]] = {}
        self._status_at = -float("inf")
        self._petted_at = -float("inf")
        self._status_shown = False

    def valid_frames(self) -> int:
        """Frames that passed every receive check so far."""
        return sum(check.stats.accepted for check in self.station.checks.values())

    def cycle(self, station: ControllerStation) -> None:
        """Compare this cycle's mode and fault word with the last; log what changed."""
        if station.fault_word != self.fault_word:
            for event in fault_events(
                self.fault_word, station.fault_word, station.faults.recovery_cycles, self.reasons
            ):
                self._emit(event)
            self.fault_word = station.fault_word
        if station.mode != self.mode:
            changed = mode_event(self.mode, station.mode, station.fault_word)
            self.mode = station.mode
            if changed is not None:
                self._emit(changed)
        self.idle()

    def idle(self) -> None:
        """Time-driven reports: held-back changes, watchdog, silence warning, status line."""
        now = self.clock()
        if self._held:
            self._flush_held(now)
        if self.watchdog is not None and now - self._petted_at >= self.watchdog_every_s:
            self.watchdog()
            self._petted_at = now
        if not self.heard and now - self.started >= self.silence_s:
            self._check_silence(now)
        if self.status is not None and now - self._status_at >= 1.0:
            self._show_status(self.status)
            self._status_at = now

    def close(self) -> None:
        """End the status line (the terminal's next output starts on a new line)."""
        if self.status is not None and self._status_shown:
            self.status.write("\n")
            self.status.flush()
            self._status_shown = False

    # ---------------------------------------------------------------- internals
    def _check_silence(self, now: float) -> None:
        if self.valid_frames():
            if self._silence_warned_at is not None:
                self._log(logging.INFO, f"first valid frame after {now - self.started:.1f} s")
            self.heard = True
            return
        if (
            self._silence_warned_at is None
            or now - self._silence_warned_at >= self.repeat_silence_s
        ):
            st = self.station.stats
            self._log(
                logging.WARNING,
                f"no valid frame received in {now - self.started:.1f} s "
                f"({st.frames_rx} frames seen, {st.unknown_frames} unknown): check the "
                "interface, the channel and that the vehicle's ECUs are sending",
            )
            self._silence_warned_at = now

    def _emit(self, event: Event) -> None:
        """Log ``event`` now, or hold it back if its fault (or the state) was logged less
        than ``repeat_s`` ago; :meth:`_flush_held` logs the latest held one later."""
        now = self.clock()
        if now - self._last_logged.get(event.name_key, -float("inf")) < self.repeat_s:
            _, count = self._held.get(event.name_key, (event, 0))
            self._held[event.name_key] = (event, count + 1)
            return
        _, held = self._held.pop(event.name_key, (None, 0))
        self._write(event, now, held)

    def _flush_held(self, now: float) -> None:
        """Log the latest held-back change of each fault whose quiet time is over, so the
        last line about a fault always tells its present state."""
        for key, (event, count) in list(self._held.items()):
            if now - self._last_logged[key] >= self.repeat_s:
                del self._held[key]
                self._write(event, now, count - 1)

    def _write(self, event: Event, now: float, earlier_changes: int) -> None:
        more = f" ({earlier_changes} more changes since the last report)" if earlier_changes else ""
        self._last_logged[event.name_key] = now
        self._log(event.level, event.message() + more)

    def _log(self, level: int, text: str) -> None:
        if self._status_shown and self.status is not None:  # not inside the status line
            self.status.write("\r\x1b[K")
            self._status_shown = False
        log.log(level, "%s", text)

    def _show_status(self, status: TextIO) -> None:
        st = self.station
        faults = ",".join(fault_names(st.fault_word)) or "-"
        line = (
            f"cycles {st.stats.cycles:,}  rx {st.stats.frames_rx:,}  "
            f"tx {st.stats.frames_tx:,}  {MODE_NAMES.get(st.mode, st.mode)}  "
            f"misses {st.stats.deadline_cycles:,}  faults {faults}"
        )
        status.write("\r\x1b[K" + line)
        status.flush()
        self._status_shown = True
