"""What the dashboard shows, computed from the frames on the bus: pure, no clock, no Textual.

:class:`MonitorModel` takes every frame (``feed``) with its timestamp and gives the
figures at an input time (``figures(now)``). It knows the bus through the vehicle
profile's :class:`~fpev_can.vehicles.protocol.Protocol`: the profile's wheels, messages and
signals (any names, any DBC), each message checked as the controller checks it (DLC, the
profile's checksum and rolling counter: :class:`~fpev_can.canbus.rx.RxCheck` with the
message's guard); values come only from frames that pass.

* per wheel (the profile's): slip estimate and target, driver torque (driven wheels),
  commanded torque (wheels with a torque output), wheel speed from the profile's source
  (a speed signal, in its DBC unit, or the position steps over the last
  :data:`SPEED_WINDOW` frames, one message period apart each as its counter says), the
  faults named for it;
* for the vehicle: mode and state by the DBC's value tables (else the service's names
  of its state numbers), the fault word (``faults`` bits 0-15, ``faults_ext`` above) by
  name, speed estimate, deadline misses, per message frames, rate, checksum / counter /
  DLC errors, frames lost (by the counter) and gaps (no good frame for
  :data:`GAP_PERIODS` periods), and the bus load of the last second (no stuffing)
  beside the DBC's worst case (``dbc-report``; None: the DBC gives no cycle times);
* without slip outputs in the profile, slip and speed estimate come from the estimator
  run here, listen-only, on the frames heard (:mod:`~fpev_can.monitor.estimate`);
* the last :attr:`MonitorModel.history_s` seconds of slip per wheel and target, for the plot;
* "no frames from the controller since ...": when none of the controller's frames came
  for :data:`SILENCE_S` seconds. An observe-only profile has no controller output: the
  figures say so (``controller_outputs`` false) and show the sensor figures.
"""

from __future__ import annotations

import math
from collections import deque

from fpev_can.canbus.busload import bus_load, fd_frame_time, frame_bits
from fpev_can.canbus.codec import MessageCodec
from fpev_can.canbus.rx import RxCheck
from fpev_can.config import SLIP_TARGET_MAX
from fpev_can.monitor.estimate import LiveEstimate
from fpev_can.monitor.figures import TARGET_SOURCES, Figures, MessageFigures, WheelFigures
from fpev_can.nodes.events import MODE_NAMES
from fpev_can.nodes.setup import Setup
from fpev_can.safety import fault_names
from fpev_can.vehicles.bound import Bound, period_cycles
from fpev_can.vehicles.integrity import FrameGuard
from fpev_can.vehicles.profile import UNITS, WHEEL_STATUS_OUTPUTS
from fpev_can.vehicles.protocol import Protocol

#: Seconds without a controller frame after which the controller counts as silent.
SILENCE_S = 0.5
#: Window of the frame rates and the live bus load, seconds.
RATE_WINDOW_S = 1.0
#: Encoder frames the wheel speed is averaged over.
SPEED_WINDOW = 10
#: No good frame for more than this many cycle times of a message is a gap.
GAP_PERIODS = 10
#: Frames the estimator may wait for before it runs (it runs at every figures() too).
ESTIMATE_BATCH = 4096


def _value_names(b: Bound | None) -> dict[int, str]:
    """The DBC's value table of a bound mode or state signal, else the service's own
    names of its state numbers (which that signal carries)."""
    if b is None:
        return {}
    choices = b.mc.message.get_signal_by_name(b.signal).choices or MODE_NAMES
    return {int(k): str(v) for k, v in choices.items()}


def _speed_unit(p: Protocol) -> str:
    """The unit of the profile's first speed in km/h or m/s (speed estimate output,
    reference speed, a wheel's surface speed), else m/s."""
    ref = p.inputs.reference_speed if isinstance(p.inputs.reference_speed, Bound) else None
    for b in (p.outputs.status.get("speed_estimate"), ref, *(w.speed for w in p.wheels)):
        if b is not None and b.unit in UNITS["speed"]:
            return b.unit
    return "m/s"


def _wire_bits(
    length: int, extended: bool, fd: bool, bitrate: int, data_bitrate: int | None
) -> float:
    """Bits on the wire of one frame (no stuffing), in nominal bit times."""
    if fd or length > 8:
        return fd_frame_time(length, bitrate, data_bitrate, extended, worst_case=False) * bitrate
    return frame_bits(length, extended, worst_case=False)


class _Track:
    """Receive state of one message of the profile."""

    __slots__ = ("mc", "guard", "check", "times", "frames", "period", "t_ok", "gaps", "resynced")

    def __init__(self, mc: MessageCodec, guard: FrameGuard, period_s: float | None) -> None:
        self.mc, self.guard = mc, guard
        self.check = RxCheck(mc, guard=guard)
        self.period = period_s
        self.times: deque[float] = deque()
        self.frames = self.gaps = 0
        self.t_ok: float | None = None  # time of the last frame that passed
        self.resynced = False  # the last good frame came after a gap

    def take(self, t: float, data: bytes) -> tuple | None:
        """Values of a frame that passes the receive checks, else None (and counted).

        A frame more than :data:`GAP_PERIODS` periods after the last good one ends a gap
        (counted): the rolling counter, which wraps at 16, cannot say what was lost in
        it, so it is forgotten, as the controller does after a timeout.
        """
        gap = (
            self.period is not None
            and self.t_ok is not None
            and t - self.t_ok > GAP_PERIODS * self.period
        )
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
        self.frames = self.gaps = 0
        self.check = RxCheck(self.mc, guard=self.guard)
        self.t_ok = None


class _WheelSpeed:
    """Encoder position (counts x ``factor``) to wheel speed over the last few frames."""

    def __init__(self, bits: int, factor: float, period_s: float | None) -> None:
        self.rad_per_count = 2 * math.pi / (1 << bits) * factor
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
    """Frames in, :class:`Figures` out, for the wheels and messages of ``setup``'s protocol.

    Every value the profile binds lands in one table keyed by what it is (``("slip", i)``,
    ``("torque", i)``, ``"state"``, ...) in the service's SI units, from the latest frame
    of its message that passed the checks.
    """

    def __init__(
        self,
        setup: Setup,
        bitrate: int = 1_000_000,
        history_s: float = 3.0,
        data_bitrate: int | None = None,
        estimate: bool | None = None,
    ) -> None:
        p = self.protocol = setup.protocol
        self.bitrate, self.data_bitrate = bitrate, data_bitrate
        self.history_s = history_s
        self.wheel_names = tuple(p.wheel_names)
        load = bus_load(p.codec.db, bitrate, data_bitrate)
        self.worst_case_load = load["bus_load_worst_case"] if load["frames"] else None
        self.speed_unit = _speed_unit(p)
        #: The estimator run here: by default when the profile has no slip outputs.
        self.estimate = (
            LiveEstimate(setup, history_s)
            if (all(w.slip is None for w in p.wheels) if estimate is None else estimate)
            else None
        )
        self._pending: tuple[list, list, list, list, list] = ([], [], [], [], [])
        messages = [
            *p.rx_messages,
            *p.outputs.torque_messages,
            *p.outputs.friction_messages,
            *p.outputs.report_messages,
            *([p.inputs.reference_speed.mc] if isinstance(p.inputs.reference_speed, Bound) else []),
        ]
        self.tracks = {
            mc.frame_id: _Track(mc, p.guards[mc.name], self._period_s(mc))
            for mc in sorted(set(messages), key=lambda m: m.frame_id)
        }
        self.controller_ids = frozenset(p.tx_ids)
        self._mode_names = _value_names(p.outputs.mode[0] if p.outputs.mode else None)
        self._state_names = _value_names(p.outputs.status.get("state"))
        #: frame ID -> [(key, signal index, factor)] of the values it carries.
        self._sinks: dict[int, list[tuple[object, int, float]]] = {}
        bindings: list[tuple[object, object]] = [
            *((("torque", i), w.torque) for i, w in enumerate(p.wheels)),
            *(("mode", b) for b in p.outputs.mode),
            *p.outputs.status.items(),
            *((("slip", i), w.slip) for i, w in enumerate(p.wheels)),
            *((("wheel_speed", i), w.speed) for i, w in enumerate(p.wheels)),
            *(
                ((name, i), w.status.get(name))
                for name in WHEEL_STATUS_OUTPUTS
                for i, w in enumerate(p.wheels)
            ),
            *((("friction", i), w.friction) for i, w in enumerate(p.wheels)),
            ("demand", p.inputs.driver_torque),
            ("target", p.inputs.slip_target),
            ("enable", p.inputs.enable),
            ("reference_speed", p.inputs.reference_speed),
        ]
        for key, b in bindings:
            if isinstance(b, Bound):  # None: the profile does not bind it
                self._sinks.setdefault(b.mc.frame_id, []).append((key, b.index, b.factor))
        self._slip_ids = frozenset(w.slip.mc.frame_id for w in p.wheels if w.slip is not None)
        #: frame ID -> [(wheel, position signal index)] of the position sources.
        self._positions: dict[int, list[tuple[int, int]]] = {}
        self._speeds: list[_WheelSpeed | None] = []
        for i, b in enumerate(w.position for w in p.wheels):
            if b is None:
                self._speeds.append(None)
                continue
            bits = b.mc.message.get_signal_by_name(b.signal).length
            self._speeds.append(_WheelSpeed(bits, b.factor, self._period_s(b.mc)))
            self._positions.setdefault(b.mc.frame_id, []).append((i, b.index))
        #: (t, slip per wheel (NaN: none), slip target) of every accepted slip frame.
        self.history: deque[tuple[float, tuple[float, ...], float | None]] = deque()
        self.slip_wheels = (
            tuple(range(p.n))
            if self.estimate is not None
            else tuple(i for i, w in enumerate(p.wheels) if w.slip is not None)
        )
        self._values: dict[object, float] = {}
        self.t_first: float | None = None
        #: Input time the watching began (first frame, or first figures asked for).
        self.t_origin: float | None = None
        self.t_last: float | None = None
        self.t_controller: float | None = None
        self._load: deque[tuple[float, float]] = deque()
        self._pruned_at = -math.inf
        self.frames_total = self.frames_other = 0

    def _period_s(self, mc: MessageCodec) -> float | None:
        """Seconds between two frames of ``mc`` (profile rate, else GenMsgCycleTime)."""
        ts = self.protocol.cfg.estimator.sample_time_s
        cycles = period_cycles(self.protocol.profile, ts, mc)
        return None if cycles is None else cycles * ts

    # ------------------------------------------------------------------ input
    def feed(
        self, t: float, can_id: int, data: bytes, is_extended: bool = False, is_fd: bool = False
    ) -> None:
        """Take one frame received at ``t`` (seconds)."""
        if self.t_first is None:
            self.t_first = t
        self.t_last = t
        self.frames_total += 1
        if t - self._pruned_at > RATE_WINDOW_S:  # bounded memory even if nobody looks
            self._prune(t)
        self._load.append(
            (t, _wire_bits(len(data), is_extended, is_fd, self.bitrate, self.data_bitrate))
        )
        if self.estimate is not None:  # every frame, as replay takes them
            for column, value in zip(
                self._pending, (t, can_id, data, is_extended, is_fd), strict=True
            ):
                column.append(value)
            if len(self._pending[0]) >= ESTIMATE_BATCH:
                self._run_estimate()
        track = self.tracks.get(can_id) if not is_extended else None
        if track is None:
            self.frames_other += 1
            return
        track.frames += 1
        track.times.append(t)
        if can_id in self.controller_ids:
            self.t_controller = t
        values = track.take(t, data)
        if values is None:
            return
        for wheel, index in self._positions.get(can_id, ()):
            speed = self._speeds[wheel]
            assert speed is not None
            speed.add(t, values[index], 1 + track.check.jump, restart=track.resynced)
        got = self._values
        for key, index, factor in self._sinks.get(can_id, ()):
            got[key] = values[index] * factor
        if can_id in self._slip_ids:
            nan = math.nan
            slips = tuple(got.get(("slip", i), nan) for i in range(len(self.wheel_names)))
            self.history.append((t, slips, self._slip_target()))
            while self.history and self.history[0][0] < t - self.history_s:
                self.history.popleft()

    def _run_estimate(self) -> None:
        """Run the estimator over the frames received since it last ran; its slip
        history becomes the plot's."""
        est = self.estimate
        if est is None or not self._pending[0]:
            return
        est.feed(*self._pending)
        self._pending = ([], [], [], [], [])
        self.history = deque((t, slips, None) for t, slips in est.sink.history)

    def reset_counters(self) -> None:
        """Zero the frame, error and rate counts (the latest values stay)."""
        for track in self.tracks.values():
            track.reset()
        self._load.clear()
        self.frames_total = self.frames_other = 0

    # ------------------------------------------------------------------ output
    def _slip_target(self, i: int = 0) -> float | None:
        """Wheel i's target: the controller's status where it is bound and has come,
        else the driver's request where it is one (0: none), else the fixed target."""
        if self.protocol.inputs.driver_torque is None:
            return None  # observe only: nothing is controlled
        status = self._values.get(("slip_target", i))
        if status is not None:
            return status
        requested = self._values.get("target")
        if requested is not None and 0.0 < requested <= SLIP_TARGET_MAX:
            return requested
        return self.protocol.cfg.controller.slip_target

    def _target_source(self, i: int) -> str | None:
        if self.protocol.inputs.driver_torque is None:
            return None
        source = self._values.get(("target_source", i))
        if source is not None:
            return TARGET_SOURCES.get(int(source), f"source {source:g}")
        requested = self._values.get("target")
        return "requested" if requested and 0.0 < requested <= SLIP_TARGET_MAX else "fixed"

    def fault_word(self) -> int | None:
        """The faults output plus faults_ext << 16, or None before the first status."""
        faults = self._values.get("faults")
        if faults is None:
            return None
        return int(faults) | int(self._values.get("faults_ext", 0)) << 16

    def figures(self, now: float | None = None) -> Figures:
        """The figures at input time ``now`` (default: the last frame's time); frames
        received before ``now`` minus the rate window no longer count in the rates."""
        now = self.t_last if now is None else now
        self._run_estimate()
        if self.t_origin is None:  # the start of watching: the first frame or figure
            self.t_origin = self.t_first if self.t_first is not None else now
        got, est = self._values, self.estimate
        word = self.fault_word()
        names = tuple(fault_names(word)) if word is not None else ()
        mode, state = got.get("mode"), got.get("state")
        enable = got.get("enable", None if self.protocol.inputs.driver_torque is None else 1.0)
        misses = got.get("deadline_misses")
        outputs = bool(self.controller_ids)
        silent = outputs and (
            self.t_controller is None or (now is not None and now - self.t_controller > SILENCE_S)
        )
        span = self._window(now)
        if now is not None:
            self._prune(now)
        load_bits = sum(b for _, b in self._load)
        return Figures(
            t=now,
            t_first=self.t_first,
            controller_silent_since=(
                self.t_controller if self.t_controller is not None else self.t_origin
            )
            if silent
            else None,
            controller_ever_seen=self.t_controller is not None,
            controller_outputs=outputs,
            mode=None if mode is None else self._mode_names.get(int(mode), f"{mode:g}"),
            state=None if state is None else self._state_names.get(int(state), f"{state:g}"),
            faults=names,
            fault_word=word,
            speed_est_mps=got.get("speed_estimate", est.speed_mps() if est else None),
            reference_speed_mps=got.get("reference_speed"),
            deadline_misses=None if misses is None else int(misses),
            slip_control_enabled=None if enable is None else bool(enable),
            bus_load=load_bits / (span * self.bitrate) if span else 0.0,
            bus_load_worst_case=self.worst_case_load,
            bitrate=self.bitrate,
            frames_total=self.frames_total,
            frames_other=self.frames_other,
            wheels=tuple(self._wheel(i, w, names) for i, w in enumerate(self.wheel_names)),
            messages=tuple(self._message(track, span) for track in self.tracks.values()),
            estimated_here=self.estimate is not None,
            speed_unit=self.speed_unit,
        )

    def _window(self, now: float | None) -> float:
        """Length of the rate window at ``now``: one second, less right after the start."""
        if now is None or self.t_first is None:
            return 0.0
        return min(RATE_WINDOW_S, max(now - self.t_first, 1e-3))

    def _wheel(self, i: int, w: str, faults: tuple[str, ...]) -> WheelFigures:
        p, got = self.protocol, self._values
        position = self._speeds[i]
        driven, commanded = p.wheels[i].driven, p.wheels[i].torque is not None
        radps = position.speed() if position is not None else got.get(("wheel_speed", i))
        bound = p.wheels[i].speed
        speed, unit = radps, "rad/s"
        if position is None and bound is not None:  # the signal's value, in the DBC's unit
            speed, unit = None if radps is None else radps / bound.factor, bound.unit
        est = self.estimate
        return WheelFigures(
            name=w,
            slip=got.get(("slip", i)) if est is None else est.slip(i),
            slip_target=self._slip_target(i) if driven else None,
            target_source=self._target_source(i) if driven else None,
            peak_slip=got.get(("peak_slip", i)),
            peak_mu=got.get(("peak_mu", i)),
            friction_cmd_nm=got.get(("friction", i)),
            speed_radps=radps,
            driver_torque_nm=got.get("demand") if driven else None,
            torque_cmd_nm=got.get(("torque", i)),
            faults=tuple(f for f in faults if f.endswith(f"_{w}")),
            driven=driven,
            commanded=commanded,
            speed=speed,
            speed_unit=unit,
        )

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
        st = track.check.stats
        return MessageFigures(
            name=track.mc.name,
            frame_id=track.mc.frame_id,
            frames=track.frames,
            rate_hz=len(times) / span if span else 0.0,
            crc_errors=st.crc_errors,
            counter_errors=st.counter_repeated + st.counter_wrong + st.counter_jumps,
            dlc_errors=st.dlc_errors,
            frames_lost=st.frames_lost,
            gaps=track.gaps,
        )
