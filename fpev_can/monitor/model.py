"""What the dashboard shows, computed from the frames on the bus: pure, no clock, no Textual.

:class:`MonitorModel` takes every frame (``feed``) with its timestamp and gives the
figures at an input time (``figures(now)``). It decodes with the project's codec and
checks each E2E-protected message as the controller does (DLC, CRC, rolling counter:
:class:`~fpev_can.canbus.rx.RxCheck`); values come only from frames that pass.

* per wheel: slip estimate (``CTRL_SLIP``), slip target and driver torque
  (``DRIVER_REQ``), commanded torque (``TORQUE_CMD``), wheel speed from the load-side
  encoder (position steps over the last :data:`SPEED_WINDOW` frames, each frame one DBC
  cycle time apart as its counter says: the frame period, not the receive timestamps,
  which jitter and in lockstep logs run faster than the cycle), the faults named for it;
* for the vehicle: mode (``TORQUE_CMD.MODE``) and state (``CTRL_STATUS.STATE``) by the
  DBC's value table, the fault word (``FAULTS`` bits 0-15, ``FAULTS_EXT`` above) by name,
  speed estimate, deadline misses, per message frames, rate, CRC / counter / DLC errors,
  frames lost (by the counter) and gaps (no good frame for :data:`GAP_PERIODS` cycles),
  and the bus load of the last second (frame bits without stuffing) beside the DBC's
  worst case (``fpev-can dbc-report``);
* the last :attr:`MonitorModel.history_s` seconds of slip per wheel and target, for the plot;
* "no frames from the controller since ...": when none of the controller's frames came
  for :data:`SILENCE_S` seconds.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import asdict, dataclass

from fpev_can.canbus.busload import bus_load, fd_frame_time, frame_bits
from fpev_can.canbus.codec import MessageCodec
from fpev_can.canbus.rx import RxCheck
from fpev_can.config import WHEELS
from fpev_can.nodes.protocol import Protocol
from fpev_can.safety import fault_names

#: Seconds without a controller frame after which the controller counts as silent.
SILENCE_S = 0.5
#: Window of the frame rates and the live bus load, seconds.
RATE_WINDOW_S = 1.0
#: Encoder frames the wheel speed is averaged over.
SPEED_WINDOW = 10
#: No good frame for more than this many cycle times of a message is a gap.
GAP_PERIODS = 10


@dataclass(frozen=True)
class WheelFigures:
    """One wheel's figures; None where no valid frame carried the value yet."""

    name: str
    slip: float | None
    slip_target: float | None
    speed_radps: float | None
    driver_torque_nm: float | None
    torque_cmd_nm: float | None
    faults: tuple[str, ...]


@dataclass(frozen=True)
class MessageFigures:
    """Receive counts of one message since start (or the last reset)."""

    name: str
    frame_id: int
    frames: int
    rate_hz: float
    crc_errors: int
    counter_errors: int
    dlc_errors: int
    frames_lost: int
    gaps: int


@dataclass(frozen=True)
class Figures:
    """Everything the dashboard shows at input time ``t`` (seconds, the frames' clock)."""

    t: float | None
    t_first: float | None
    controller_silent_since: float | None  # None: the controller is sending
    controller_ever_seen: bool
    mode: str | None
    state: str | None
    faults: tuple[str, ...]
    fault_word: int | None
    speed_est_mps: float | None
    deadline_misses: int | None
    slip_control_enabled: bool | None
    bus_load: float
    bus_load_worst_case: float
    bitrate: int
    frames_total: int
    frames_unknown: int
    wheels: tuple[WheelFigures, ...]
    messages: tuple[MessageFigures, ...]

    def as_dict(self) -> dict:
        """The figures as plain JSON-ready data (NaN becomes None)."""
        return _finite(asdict(self))


def _finite(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value


def _value_names(mc: MessageCodec, signal: str) -> dict[int, str]:
    choices = mc.message.get_signal_by_name(signal).choices or {}
    return {int(k): str(v) for k, v in choices.items()}


def _wire_bits(length: int, extended: bool, fd: bool, bitrate: int) -> float:
    """Bits on the wire of one frame (no stuffing), in nominal bit times."""
    if fd or length > 8:
        return fd_frame_time(length, bitrate, None, extended, worst_case=False) * bitrate
    return frame_bits(length, extended, worst_case=False)


class _Track:
    """Receive state of one DBC message."""

    __slots__ = ("mc", "check", "times", "frames", "dlc_errors", "period", "t_ok", "gaps",
                 "resynced")

    def __init__(self, mc: MessageCodec) -> None:
        self.mc = mc
        self.check = RxCheck(mc) if mc.has_e2e else None
        self.period = (mc.cycle_time_ms or 0) * 1e-3 or None
        self.times: deque[float] = deque()
        self.frames = self.dlc_errors = self.gaps = 0
        self.t_ok: float | None = None  # time of the last frame that passed
        self.resynced = False  # the last good frame came after a gap

    def take(self, t: float, data: bytes) -> tuple | None:
        """Values of a frame that passes the receive checks, else None (and counted).

        A frame more than :data:`GAP_PERIODS` cycle times after the last good one ends a
        gap (counted): the rolling counter, which wraps at 16, cannot say what was lost
        in it, so it is forgotten, as the controller does after a timeout.
        """
        gap = self.period is not None and self.t_ok is not None and \
            t - self.t_ok > GAP_PERIODS * self.period
        values: tuple | None
        if self.check is None:
            if len(data) != self.mc.length:
                self.dlc_errors += 1
                return None
            values = self.mc.decode(data)
        else:
            if gap:
                self.check.resync()
            values = self.check.verify(data)[1]
            if values is None:
                return None
            self.check.accept(values)
        self.gaps += gap
        self.resynced = gap
        self.t_ok = t
        return values

    def reset(self) -> None:
        self.times.clear()
        self.frames = self.dlc_errors = self.gaps = 0
        if self.check is not None:
            self.check = RxCheck(self.mc)
        self.t_ok = None


class _WheelSpeed:
    """Load-side encoder position to wheel speed over the last few frames."""

    def __init__(self, bits: int, period_s: float | None) -> None:
        self.rad_per_count = 2 * math.pi / (1 << bits)
        self.modulo = 1 << bits
        self.period_s = period_s
        self.last: tuple[float, int] | None = None  # (timestamp, position)
        self.steps: deque[tuple[int, float]] = deque(maxlen=SPEED_WINDOW)

    def add(self, t: float, position: int, frames_since: int, restart: bool = False) -> None:
        """Take a position ``frames_since`` frames after the last (``restart``: after a gap)."""
        if restart:
            self.steps.clear()
        elif self.last is not None:
            counts = (position - self.last[1] + self.modulo // 2) % self.modulo - self.modulo // 2
            dt = frames_since * self.period_s if self.period_s else t - self.last[0]
            if dt > 0:
                self.steps.append((counts, dt))
        self.last = (t, position)

    def speed(self) -> float | None:
        if not self.steps:
            return None
        counts = sum(c for c, _ in self.steps)
        return counts * self.rad_per_count / sum(dt for _, dt in self.steps)


class MonitorModel:
    """Frames in, :class:`Figures` out, for the wheels and messages of ``protocol``."""

    def __init__(self, protocol: Protocol, bitrate: int = 1_000_000,
                 history_s: float = 3.0) -> None:
        p = self.protocol = protocol
        self.bitrate = bitrate
        self.history_s = history_s
        self.wheel_names = WHEELS[:p.n]
        self.worst_case_load = bus_load(p.codec.db, bitrate)["bus_load_worst_case"]
        self.tracks = {mc.frame_id: _Track(mc) for mc in sorted(p.codec, key=lambda m: m.frame_id)}
        self.controller_ids = frozenset(p.tx_ids)
        self._mode_names = _value_names(p.torque, "MODE")
        self._state_names = _value_names(p.status, "STATE")
        self._i = {name: {s: mc.signal_index(s) for s in mc.signal_names}
                   for name, mc in (("torque", p.torque), ("status", p.status),
                                    ("slip", p.slip), ("driver", p.driver))}
        self._i_load = p.wheels[0].signal_index("LOAD_POS")
        load_bits = p.wheels[0].message.get_signal_by_name("LOAD_POS").length
        self._wheel_index = {mc.frame_id: i for i, mc in enumerate(p.wheels)}
        self._speeds = [_WheelSpeed(load_bits, (mc.cycle_time_ms or 0) * 1e-3 or None)
                        for mc in p.wheels]
        #: (t, slip per wheel, slip target) of every accepted CTRL_SLIP frame.
        self.history: deque[tuple[float, tuple[float, ...], float | None]] = deque()
        self._values: dict[str, tuple | None] = dict.fromkeys(self._i)
        self._by_id = {p.torque.frame_id: "torque", p.status.frame_id: "status",
                       p.slip.frame_id: "slip", p.driver.frame_id: "driver"}
        self.t_first: float | None = None
        #: Input time the watching began (first frame, or first figures asked for).
        self.t_origin: float | None = None
        self.t_last: float | None = None
        self.t_controller: float | None = None
        self._load: deque[tuple[float, float]] = deque()
        self._pruned_at = -math.inf
        self.frames_total = self.frames_unknown = 0

    # ------------------------------------------------------------------ input
    def feed(self, t: float, can_id: int, data: bytes, is_extended: bool = False,
             is_fd: bool = False) -> None:
        """Take one frame received at ``t`` (seconds)."""
        if self.t_first is None:
            self.t_first = t
        self.t_last = t
        self.frames_total += 1
        if t - self._pruned_at > RATE_WINDOW_S:  # bounded memory even if nobody looks
            self._prune(t)
        self._load.append((t, _wire_bits(len(data), is_extended, is_fd, self.bitrate)))
        track = self.tracks.get(can_id) if not is_extended else None
        if track is None:
            self.frames_unknown += 1
            return
        track.frames += 1
        track.times.append(t)
        if can_id in self.controller_ids:
            self.t_controller = t
        values = track.take(t, data)
        if values is None:
            return
        wheel = self._wheel_index.get(can_id)
        if wheel is not None:
            steps = 1 + track.check.jump if track.check is not None else 1
            self._speeds[wheel].add(t, values[self._i_load], steps, restart=track.resynced)
            return
        kind = self._by_id.get(can_id)
        if kind is None:
            return
        self._values[kind] = values
        if kind == "slip":
            i = self._i["slip"]
            slips = tuple(values[i[f"SLIP_{w}"]] for w in self.wheel_names)
            self.history.append((t, slips, self._slip_target()))
            while self.history and self.history[0][0] < t - self.history_s:
                self.history.popleft()

    def reset_counters(self) -> None:
        """Zero the frame, error and rate counts (the latest values stay)."""
        for track in self.tracks.values():
            track.reset()
        self._load.clear()
        self.frames_total = self.frames_unknown = 0

    # ------------------------------------------------------------------ output
    def _get(self, kind: str, signal: str):
        values = self._values[kind]
        return None if values is None else values[self._i[kind][signal]]

    def _slip_target(self) -> float | None:
        return self._get("driver", "SLIP_TARGET")

    def fault_word(self) -> int | None:
        """CTRL_STATUS FAULTS plus FAULTS_EXT << 16, or None before the first status."""
        faults = self._get("status", "FAULTS")
        if faults is None:
            return None
        ext = self._get("status", "FAULTS_EXT") if "FAULTS_EXT" in self._i["status"] else 0
        return int(faults) | int(ext or 0) << 16

    def figures(self, now: float | None = None) -> Figures:
        """The figures at input time ``now`` (default: the last frame's time); frames
        received before ``now`` minus the rate window no longer count in the rates."""
        now = self.t_last if now is None else now
        if self.t_origin is None:  # the start of watching: the first frame or figure
            self.t_origin = self.t_first if self.t_first is not None else now
        word = self.fault_word()
        names = tuple(fault_names(word)) if word is not None else ()
        mode, state = self._get("torque", "MODE"), self._get("status", "STATE")
        enable = self._get("driver", "ENABLE")
        misses = self._get("status", "DEADLINE_MISSES")
        silent = self.t_controller is None or (now is not None
                                               and now - self.t_controller > SILENCE_S)
        span = self._window(now)
        if now is not None:
            self._prune(now)
        load_bits = sum(b for _, b in self._load)
        return Figures(
            t=now, t_first=self.t_first,
            controller_silent_since=(self.t_controller if self.t_controller is not None
                                     else self.t_origin) if silent else None,
            controller_ever_seen=self.t_controller is not None,
            mode=None if mode is None else self._mode_names.get(int(mode), str(mode)),
            state=None if state is None else self._state_names.get(int(state), str(state)),
            faults=names, fault_word=word,
            speed_est_mps=self._get("status", "SPEED_EST"),
            deadline_misses=None if misses is None else int(misses),
            slip_control_enabled=None if enable is None else bool(enable),
            bus_load=load_bits / (span * self.bitrate) if span else 0.0,
            bus_load_worst_case=self.worst_case_load, bitrate=self.bitrate,
            frames_total=self.frames_total, frames_unknown=self.frames_unknown,
            wheels=tuple(self._wheel(i, w, names) for i, w in enumerate(self.wheel_names)),
            messages=tuple(self._message(track, span) for track in self.tracks.values()))

    def _window(self, now: float | None) -> float:
        """Length of the rate window at ``now``: one second, less right after the start."""
        if now is None or self.t_first is None:
            return 0.0
        return min(RATE_WINDOW_S, max(now - self.t_first, 1e-3))

    def _wheel(self, i: int, w: str, faults: tuple[str, ...]) -> WheelFigures:
        return WheelFigures(
            name=w, slip=self._get("slip", f"SLIP_{w}"), slip_target=self._slip_target(),
            speed_radps=self._speeds[i].speed(),
            driver_torque_nm=self._get("driver", "TORQUE_DEMAND"),
            torque_cmd_nm=self._get("torque", f"TQ_{w}"),
            faults=tuple(f for f in faults if f.endswith(f"_{w}")))

    def _prune(self, now: float) -> None:
        """Drop the receive times that fell out of the rate window at ``now``."""
        self._pruned_at = now
        edge = now - RATE_WINDOW_S
        load = self._load
        while load and load[0][0] <= edge:
            load.popleft()
        for track in self.tracks.values():
            times = track.times
            while times and times[0] <= edge:
                times.popleft()

    @staticmethod
    def _message(track: _Track, span: float) -> MessageFigures:
        times = track.times
        st = track.check.stats if track.check is not None else None
        return MessageFigures(
            name=track.mc.name, frame_id=track.mc.frame_id, frames=track.frames,
            rate_hz=len(times) / span if span else 0.0,
            crc_errors=st.crc_errors if st else 0,
            counter_errors=st.counter_repeated + st.counter_wrong + st.counter_jumps if st else 0,
            dlc_errors=st.dlc_errors if st else track.dlc_errors,
            frames_lost=st.frames_lost if st else 0, gaps=track.gaps)
