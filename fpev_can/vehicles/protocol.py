"""The controller's frames, built on a vehicle profile bound onto one DBC.

Nothing here names a message or signal: :class:`Protocol` binds a
:class:`~fpev_can.vehicles.profile.VehicleProfile` (the packaged FPEV4 one by default)
onto the DBC with :func:`~fpev_can.vehicles.bound.bind_vehicle` (per wheel a
:class:`~fpev_can.vehicles.bound.BoundWheel`; the car's inputs and outputs; each
message's :class:`~fpev_can.vehicles.integrity.FrameGuard` and period), encodes the torque,
report and friction brake frames from them, and checks the lot against the configuration
at start-up (:func:`check_protocol`, then the proof of the output encoding,
:func:`check_encoding`; both at the end of this module): a wrong profile or DBC fails
before the first cycle with a :class:`~fpev_can.errors.DbcError` naming the profile key
and the DBC signal.

Wheels: the profile's first ``vehicle.wheels`` wheels; only the driven ones get torque.
A wheel's motion comes from an n-bit position (and optionally a motor-side one) or a
wheel-speed signal. A message comes every :attr:`Protocol.periods` control cycles (its
``rate_hz`` in the profile, else GenMsgCycleTime, else every cycle:
:func:`~fpev_can.vehicles.bound.period_cycles`); a cycle waits for the sensor messages
that come every cycle (:attr:`Protocol.sensor_ids`), the slower ones are used whenever
they arrive. A message counts as lost after ``service.timeout_cycles`` of its own periods.
"""

from __future__ import annotations

import math
from typing import Any, NoReturn

from fpev_can.canbus.codec import Codec, MessageCodec
from fpev_can.canbus.tx_check import (
    FrictionOutputCheck,
    SignalBits,
    TorqueMessageCheck,
    TorqueOutputCheck,
)
from fpev_can.config import Config
from fpev_can.vehicles.bound import (
    Bound,
    Frame,
    TxMessage,
    bind_vehicle,
    binding_error,
    period_cycles,
    profile_bindings,
)
from fpev_can.vehicles.dbc_checks import check_frames
from fpev_can.vehicles.profile import (
    WHEEL_STATUS_OUTPUTS,
    VehicleProfile,
    load_profile,
)


class Protocol:
    """The controller's frames of one profile bound on one DBC (:attr:`wheels`,
    :attr:`inputs`, :attr:`outputs`: the records of
    :func:`~fpev_can.vehicles.bound.bind_vehicle`), checked at start-up."""

    output_check: TorqueOutputCheck

    def __init__(
        self,
        codec: Codec,
        cfg: Config,
        source: str = "DBC",
        profile: VehicleProfile | None = None,
        profile_source: str = "packaged fpev4.yaml",
    ) -> None:
        self.codec, self.cfg, self.source = codec, cfg, source
        self.profile = p = profile if profile is not None else load_profile()
        self.profile_source = profile_source
        n = self.n = cfg.vehicle.wheels
        if n > len(p.wheels):
            self.fail(
                "wheels",
                f"the configuration's vehicle.wheels is {n}, the profile "
                f"has {len(p.wheels)} wheels",
            )
        #: The names of the wheels in use: the profile's first ``vehicle.wheels``.
        self.wheel_names = p.wheels[:n]
        if not any(w in p.driven for w in self.wheel_names):
            self.fail("driven", f"none of the wheels in use ({list(self.wheel_names)}) is driven")
        required = (b.message for _, b, _ in profile_bindings(p, self.wheel_names))
        check_frames(codec, dict.fromkeys(required), source)
        for name in p.messages:
            if name not in self.codec:
                self.fail(f"messages.{name}", f"missing message {name}")
        bound = bind_vehicle(codec, p, cfg, profile_source, source)
        #: Per wheel in use: its sources and outputs.
        self.wheels = bound.wheels
        #: The car's inputs and outputs besides the wheels'.
        self.inputs, self.outputs = bound.inputs, bound.outputs
        #: Each bound message's guard, by message name.
        self.guards = bound.guards
        #: Every binding resolved, in :func:`~fpev_can.vehicles.bound.profile_bindings`'
        #: order.
        self.bound = bound.bound
        #: Control cycles between two frames of each message received or sent
        #: (:func:`~fpev_can.vehicles.bound.period_cycles`, else every cycle).
        self.periods = bound.periods
        self.rx_messages = list(bound.rx_messages)
        self.rx_ids = [mc.frame_id for mc in self.rx_messages]
        #: Per wheel: the message its motion comes from, and that message's ID.
        self.wheel_messages = [w.source.mc for w in self.wheels]
        self.wheel_ids = [mc.frame_id for mc in self.wheel_messages]
        #: The acceleration message.
        self.accel_message = self.inputs.accel_x.mc
        #: The sensor messages that come every cycle: a cycle waits for them.
        self.sensor_ids = list(
            dict.fromkeys(
                mc.frame_id
                for mc in (*self.wheel_messages, self.accel_message)
                if self.periods[mc.frame_id] == 1
            )
        )
        outs = self.outputs
        tx = [*outs.torque_messages, *outs.friction_messages, *outs.report_messages]
        self.tx = {mc.frame_id: TxMessage(mc, self.guards[mc.name]) for mc in tx}
        self.tx_ids = list(self.tx)
        #: Per torque message: (tx, [(wheel, signal index, factor)], [mode signal indices]).
        self._torque_plan = [
            (
                self.tx[mc.frame_id],
                [
                    (i, w.torque.index, w.torque.factor)
                    for i, w in enumerate(self.wheels)
                    if w.torque is not None and w.torque.mc is mc
                ],
                [b.index for b in outs.mode if b.mc is mc],
            )
            for mc in outs.torque_messages
        ]
        check_protocol(self, cfg)
        #: The output rule on the bytes of every torque frame (a reader of its own).
        self.output_check = output_check(self)
        check_encoding(self, cfg)

    def fail(self, key: str, msg: str) -> NoReturn:
        """Raise :class:`DbcError` naming the profile file and key, then the DBC file."""
        raise binding_error(self.profile_source, self.source, key, msg)

    # ------------------------------------------------------------------ required messages
    @property
    def torque_message(self) -> MessageCodec:
        """The (first) torque command message; :class:`DbcError` for an observe-only
        profile (one that binds no ``outputs.torque``)."""
        if not self.outputs.torque_messages:
            self.fail("outputs.torque", "the profile binds no torque command (observe only)")
        return self.outputs.torque_messages[0]

    @property
    def driver_message(self) -> MessageCodec:
        """The driver request message; :class:`DbcError` if the profile binds no
        ``inputs.driver_torque``."""
        demand = self.inputs.driver_torque
        if demand is None:
            self.fail("inputs.driver_torque", "the profile binds no driver request")
        return demand.mc

    # ------------------------------------------------------------------ the controller's frames
    def torque_frames(self, torques: list[float], mode: int, counter: int) -> list[Frame]:
        """The torque command frames (one per torque message) for the driven wheels; a
        NaN torque is sent as 0 (values saturate to the DBC)."""
        frames = []
        for tx, slots, modes in self._torque_plan:  # the 1 kHz path: plain lists
            values = list(tx.template)
            for i, index, factor in slots:
                t = torques[i]
                values[index] = (t if factor == 1.0 else t / factor) if t == t else 0.0
            for index in modes:
                values[index] = mode
            frames.append((tx.frame_id, tx.guard.encode(values, counter)))
        return frames

    def report_frames(
        self,
        speed: float,
        state: int,
        faults: int,
        misses: int,
        slips: list[float],
        counter: int,
        wheel_status: dict[str, list[float]] | None = None,
        due: dict[int, int] | None = None,
    ) -> list[Frame]:
        """Status and slip frames: ``faults`` bits 0-15 go to the faults signal, the bits
        above to faults_ext; a speed that is not finite is sent as 0. ``wheel_status``:
        per name of WHEEL_STATUS_OUTPUTS the wheels' values (absent: 0). ``due``: only
        these messages, frame ID -> its counter (None: every one, with ``counter``)."""
        values = {
            "speed_estimate": speed if 0.0 < speed < math.inf else 0.0,
            "state": state,
            "faults": faults & 0xFFFF,
            "faults_ext": faults >> 16,
            "deadline_misses": min(misses, 255),
        }
        fields: dict[int, list[tuple[int, float]]] = {
            mc.frame_id: [] for mc in self.outputs.report_messages
        }
        for name, b in self.outputs.status.items():
            fields[b.mc.frame_id].append((b.index, values[name] / b.factor))
        for i, w in enumerate(self.wheels):
            sb = w.slip
            if sb is not None:
                fields[sb.mc.frame_id].append((sb.index, slips[i] / sb.factor))
        if wheel_status is not None:
            for name in WHEEL_STATUS_OUTPUTS:
                got = wheel_status[name]
                for i, w in enumerate(self.wheels):
                    ws = w.status.get(name)
                    if ws is not None:
                        fields[ws.mc.frame_id].append((ws.index, got[i] / ws.factor))
        if due is None:
            return [(fid, self.tx[fid].encode(f, counter)) for fid, f in fields.items()]
        return [(fid, self.tx[fid].encode(f, due[fid])) for fid, f in fields.items() if fid in due]

    def friction_frames(self, friction: list[float], counters: dict[int, int]) -> list[Frame]:
        """The friction brake frames of the messages in ``counters`` (frame ID -> its
        counter): each wheel's request (N m, a magnitude), clamped to
        [0, brake.friction_torque_max_nm]; NaN is sent as 0."""
        fmax = self.cfg.brake.friction_torque_max_nm
        fields: dict[int, list[tuple[int, float]]] = {fid: [] for fid in counters}
        for i, w in enumerate(self.wheels):
            b = w.friction
            if b is not None and b.mc.frame_id in fields:
                f = friction[i]
                f = 0.0 if not f > 0.0 else fmax if f > fmax else f
                fields[b.mc.frame_id].append((b.index, f / b.factor))
        return [(fid, self.tx[fid].encode(f, counters[fid])) for fid, f in fields.items()]


# ---------------------------------------------------------------- start-up checks


def _range(b: Bound) -> tuple[float, float]:
    """The SI range a bound signal can carry (DBC limits times the factor)."""
    lo, hi = b.mc.limits[b.index]
    return min(lo * b.factor, hi * b.factor), max(lo * b.factor, hi * b.factor)


def _field_range(b: Bound) -> tuple[float, float]:
    """The SI range a received signal's bit field can carry: what the sender's saturation
    can reach, whatever the DBC's minimum and maximum attributes say."""
    s = b.mc.message.get_signal_by_name(b.signal)
    raw_lo, raw_hi = (
        (-(1 << (s.length - 1)), (1 << (s.length - 1)) - 1)
        if s.is_signed
        else (0, (1 << s.length) - 1)
    )
    ends = [(raw * s.scale + s.offset) * b.factor for raw in (raw_lo, raw_hi)]
    return min(ends), max(ends)


def _step(b: Bound) -> float:
    return abs(b.mc.message.get_signal_by_name(b.signal).scale * b.factor)


def _name(b: Bound) -> str:
    return f"{b.mc.name}.{b.signal}"


def check_protocol(p: Protocol, cfg: Config) -> None:
    """Start-up checks of a profile's bindings against the DBC and the configuration.

    Run at the end of :class:`Protocol`'s build (which has already checked that every
    bound message and signal exists, that each unit fits its quantity and that each
    checker exists). Each failure is a :class:`~fpev_can.errors.DbcError` naming the
    profile key and the DBC signal:

    * positions: raw unsigned counts (scale 1, offset 0, profile scale 1), bit widths equal
      ``encoders.load_bits`` / ``encoders.motor_bits``;
    * torque outputs cover +-``controller.torque_max_nm`` with a step finer than one cycle's
      rate limit; the driver torque covers 0..torque_max_nm;
    * the slip target covers ``controller.slip_target``, slip outputs -1..1, both with a step
      of at most 0.01; the acceleration's bit field covers +-``service.accel_max_mps2`` (else
      implausible readings saturate into the plausible range);
    * the mode and state hold 0..4, the faults signal has at least 16 bits;
    * the driver request's period is below ``service.driver_timeout_s``;
    * wheel sources: each source's differentiator cutoff is below half its sample rate (the
      profile's ``rate_hz`` or GenMsgCycleTime; a wheel-speed message must state one).
    """
    _check_positions(p, cfg)
    _check_ranges(p, cfg)
    _check_rates(p, cfg)


def _covers(
    p: Protocol, b: Bound, lo: float, hi: float, unit: str, why: str, received: bool = False
) -> None:
    have_lo, have_hi = _field_range(b) if received else _range(b)
    if have_lo > lo + 1e-9 or have_hi < hi - 1e-9:
        p.fail(b.key, f"{_name(b)} covers {have_lo:g} to {have_hi:g}{unit}, but {why}")


def _check_positions(p: Protocol, cfg: Config) -> None:
    enc = cfg.encoders
    for bound, bits, key in (
        ([w.position for w in p.wheels], enc.load_bits, "encoders.load_bits"),
        ([w.motor_position for w in p.wheels], enc.motor_bits, "encoders.motor_bits"),
    ):
        for b in bound:
            if b is None:
                continue
            s = b.mc.message.get_signal_by_name(b.signal)
            if s.is_signed or s.scale != 1 or s.offset != 0 or b.factor != 1.0:
                p.fail(
                    b.key,
                    f"{_name(b)} must be raw unsigned counts (scale 1, offset 0, "
                    f"profile scale 1), got {'signed' if s.is_signed else 'unsigned'} "
                    f"scale {s.scale:g} offset {s.offset:g}",
                )
            if s.length != bits:
                p.fail(
                    b.key, f"{_name(b)} has {s.length} bits but the configuration's {key} is {bits}"
                )


def _check_ranges(p: Protocol, cfg: Config) -> None:
    ctl, svc, ts = cfg.controller, cfg.service, cfg.estimator.sample_time_s
    tmax, step = ctl.torque_max_nm, ctl.torque_rate_max_nm_per_s * ts
    for b in (w.torque for w in p.wheels):
        if b is None:
            continue
        _covers(
            p,
            b,
            -tmax,
            tmax,
            " Nm",
            f"controller.torque_max_nm is {tmax:g}: the command could not carry it",
        )
        if _step(b) > step:
            p.fail(
                b.key,
                f"{_name(b)} scale {_step(b):g} Nm is coarser than one cycle's rate "
                f"limit ({step:g} Nm, controller.torque_rate_max_nm_per_s)",
            )
    if p.inputs.driver_torque is not None:
        _covers(
            p,
            p.inputs.driver_torque,
            0.0,
            tmax,
            " Nm",
            f"controller.torque_max_nm is {tmax:g}: the driver could not request it",
        )
    if p.inputs.slip_target is not None and p.inputs.slip_target.factor <= 0:
        p.fail(
            p.inputs.slip_target.key,
            f"{_name(p.inputs.slip_target)}: the slip target's scale must be positive",
        )
    if p.inputs.slip_target is not None:
        _covers(
            p,
            p.inputs.slip_target,
            ctl.slip_target,
            ctl.slip_target,
            "",
            f"controller.slip_target is {ctl.slip_target:g}",
        )
    _check_braking_ranges(p, cfg)
    slips = [w.slip for w in p.wheels if w.slip is not None]
    for b in ([p.inputs.slip_target] if p.inputs.slip_target is not None else []) + slips:
        if _step(b) > 0.01:
            p.fail(b.key, f"{_name(b)} scale {_step(b):g} is coarser than 0.01 of slip")
    for b in slips:
        _covers(p, b, -1.0, 1.0, "", "slip ratio estimates span -1 to 1")
    amax = svc.accel_max_mps2
    _covers(
        p,
        p.inputs.accel_x,
        -amax,
        amax,
        " m/s^2",
        f"service.accel_max_mps2 is {amax:g}: "
        "implausible readings would saturate into the plausible range",
        received=True,
    )
    for b in [*p.outputs.mode, p.outputs.status.get("state")]:
        if b is not None and _range(b)[1] < 4:
            p.fail(b.key, f"{_name(b)} cannot hold the modes 0..4 (up to {_range(b)[1]:g})")
    faults = p.outputs.status.get("faults")
    if faults is not None:
        bits = faults.mc.message.get_signal_by_name(faults.signal).length
        if bits < 16:
            p.fail(faults.key, f"{_name(faults)} has {bits} bits; the fault word has 16")


def _check_braking_ranges(p: Protocol, cfg: Config) -> None:
    """The braking target's sign, the friction brake outputs' reach."""
    target = p.inputs.brake_slip_target
    if target is not None and target.factor <= 0:
        p.fail(
            target.key,
            f"{_name(target)}: the braking slip target's scale must be positive "
            "(the target is negative)",
        )
    fmax = cfg.brake.friction_torque_max_nm
    for b in (w.friction for w in p.wheels):
        if b is not None:
            _covers(
                p,
                b,
                0.0,
                fmax,
                " Nm",
                f"brake.friction_torque_max_nm is {fmax:g}: the brake could not be given it",
            )


def _check_rates(p: Protocol, cfg: Config) -> None:
    svc, ts = cfg.service, cfg.estimator.sample_time_s
    demand = p.inputs.driver_torque  # the driver request message is demand.mc
    drv_cycles = period_cycles(p.profile, ts, demand.mc) if demand is not None else None
    if demand is not None and drv_cycles and drv_cycles * ts >= svc.driver_timeout_s:
        p.fail(
            demand.key,
            f"{demand.mc.name} is sent every {drv_cycles * ts * 1e3:g} ms, "
            f"not less than service.driver_timeout_s ({svc.driver_timeout_s:g} s): it "
            "would always be lost",
        )
    src = p.profile.inputs.wheels
    for i, w in enumerate(p.wheel_names):
        b = p.wheels[i].source
        cycles = period_cycles(p.profile, ts, b.mc)
        where = f"messages.{b.mc.name}.rate_hz"
        if cycles is None:
            if p.wheels[i].speed is not None:
                p.fail(b.key, f"{b.mc.name} has no GenMsgCycleTime: give its rate in {where}")
            cycles = 1
        fs = 1.0 / (cycles * ts)
        fc = p.wheels[i].cutoff_hz
        if fc >= fs / 2:
            given = "" if src[w].cutoff_hz is not None else " (estimator.cutoff_hz, not set here)"
            p.fail(
                f"inputs.wheels.{w}.cutoff_hz",
                f"{fc:g} Hz{given} is at or above half the sample rate of {_name(b)} "
                f"({fs:g} Hz, one frame every {cycles} cycles of {ts:g} s; {where} or "
                f"GenMsgCycleTime): set inputs.wheels.{w}.cutoff_hz below {fs / 2:g} Hz",
            )


# ------------------------------------------------- start-up proof of the output encoding

#: The mode and state values the service sends (``fpev_can.core``: OFF .. SAFE_STOP).
MODES = range(5)
#: Steps of the torque grid tried on either side of 0.
STEPS_NEAR_ZERO = 8
#: Points across the commandable range, ends included.
RANGE_POINTS = 41


def output_check(p: Protocol) -> TorqueOutputCheck:
    """The run-time output check of the protocol's torque messages: a reader per bound
    torque signal (with the binding's factor to Nm) and per mode signal."""

    def reader(b: Bound, factor: float) -> SignalBits:
        return SignalBits.of(_sig(b), factor)

    return TorqueOutputCheck(
        [
            TorqueMessageCheck(
                mc.frame_id,
                mc.length,
                [
                    (i, reader(w.torque, w.torque.factor))
                    for i, w in enumerate(p.wheels)
                    if w.torque is not None and w.torque.mc is mc
                ],
                [reader(b, 1.0) for b in p.outputs.mode if b.mc is mc],
            )
            for mc in p.outputs.torque_messages
        ],
        p.cfg.controller.torque_max_nm,
        p.cfg.controller.respin_torque_max_nm,
    )


def friction_check(p: Protocol) -> FrictionOutputCheck:
    """The run-time check of the protocol's friction brake messages: a reader per bound
    friction signal (with the binding's factor to N m)."""
    return FrictionOutputCheck(
        {
            mc.frame_id: (
                mc.length,
                [
                    (i, SignalBits.of(_sig(w.friction), w.friction.factor))
                    for i, w in enumerate(p.wheels)
                    if w.friction is not None and w.friction.mc is mc
                ],
            )
            for mc in p.outputs.friction_messages
        },
        p.cfg.brake.friction_torque_max_nm,
    )


def check_encoding(p: Protocol, cfg: Config) -> None:
    """Start-up proof of the output encoding: what the service means is what the bytes say.

    :func:`output_check` builds the run-time check of the torque frames
    (:class:`~fpev_can.canbus.tx_check.TorqueOutputCheck`) from the protocol's bindings;
    this, run last in :class:`Protocol`'s build, proves the encoding with it. It refuses,
    with a :class:`~fpev_can.errors.DbcError` naming the profile key, the DBC signal and
    the value that came back:

    * a bound signal whose DBC minimum is above its maximum (the encoder would saturate
      every value to one end);
    * bound signals whose bits overlap each other, or the counter or checksum of their
      message; one torque signal bound to two wheels;
    * any output in a message the profile binds as an input (its frames would go out on an
      ID the car sends); a status or slip output in a torque message (its frames would go
      out on the torque ID with a second counter), a mode output outside the torque
      messages;
    * any value of the commandable range that does not come back from the bytes: every
      bound torque output is encoded by the real encoder (:meth:`Protocol.torque_frames`)
      at 0, every step near 0, across the range and at +-``controller.torque_max_nm``, with
      each mode value, and read back by the output check's own reader
      (:class:`~fpev_can.canbus.tx_check.SignalBits`): 0 must come back exactly 0, no
      value beyond torque_max, every other value within half a step, each wheel its own
      (no crosstalk), the mode exactly. The state and fault word of the status message
      likewise. Each frame is decoded by cantools too, and the reader must agree with it;
      * a friction brake output in a torque or status message (it has its own rate and
        counter), or one whose values do not come back: 0 exactly, nothing above
        ``brake.friction_torque_max_nm`` (a request above it is sent as at most it), every
        value of 0 .. friction_torque_max_nm within half a step, each wheel its own;
      * a target source (fixed, adaptive, requested) that does not come back exactly, or a
        target in use (either sign) more than half a step off.
    """
    _check_limits(p, p.bound)
    _check_placement(p)
    _check_overlaps(p, p.bound)
    _check_torque_round_trip(p, cfg.controller.torque_max_nm)
    _check_status_round_trip(p)
    _check_target_round_trip(p)
    _check_friction_round_trip(p, cfg.brake.friction_torque_max_nm)


def _check_limits(p: Protocol, bound: list[Bound]) -> None:
    for b in bound:
        s = b.mc.message.get_signal_by_name(b.signal)
        if s.minimum is not None and s.maximum is not None and s.minimum > s.maximum:
            p.fail(
                b.key,
                f"{_name(b)} has minimum {s.minimum:g} above maximum {s.maximum:g}: every "
                "value would be sent as one of them",
            )


def _bits(b: Bound, signal: str) -> set[int]:
    return set(SignalBits.of(b.mc.message.get_signal_by_name(signal)).positions)


def _check_overlaps(p: Protocol, bound: list[Bound]) -> None:
    """Bound signals clear of each other and of their message's counter and checksum."""
    claimed: dict[tuple[str, str], str] = {}  # (message, signal) -> the key bound to it
    for b in bound:
        other = claimed.setdefault((b.mc.name, b.signal), b.key)
        if other != b.key and b.key.startswith("outputs."):
            p.fail(b.key, f"{_name(b)} is bound to {other} too: one signal, two outputs")
    for b in bound:
        guard, names = p.guards[b.mc.name], b.mc.signal_names
        others = [
            (names[i], f"the {what}")
            for i, what in ((guard.i_checksum, "checksum"), (guard.i_counter, "counter"))
            if i is not None
        ]
        if b.signal in (name for name, _ in others):
            p.fail(b.key, f"{_name(b)} is {dict(others)[b.signal]} of {b.mc.name}")
        others += [(c.signal, c.key) for c in bound if c.mc is b.mc and c.signal != b.signal]
        mine = _bits(b, b.signal)
        for signal, what in others:
            if mine & _bits(b, signal):
                p.fail(b.key, f"{_name(b)} overlaps {what} ({b.mc.name}.{signal}) in its bits")


def _check_placement(p: Protocol) -> None:
    received = {b.mc.name: b.key for b in p.bound if not b.key.startswith("outputs.")}
    for b in p.bound:
        if b.key.startswith("outputs.") and b.mc.name in received:
            p.fail(
                b.key,
                f"{_name(b)} is in {b.mc.name}, which the controller receives "
                f"({received[b.mc.name]}): its frames would go out on an ID the car sends; "
                "bind it to a message of the controller's own",
            )
    torque = set(p.outputs.torque_messages)
    for b in [*p.outputs.status.values(), *(w.slip for w in p.wheels if w.slip is not None)]:
        if b.mc in torque:
            p.fail(
                b.key,
                f"{_name(b)} is in the torque message {b.mc.name}: its frames would go out "
                "on the torque command's ID beside the commands; bind it to another message",
            )
    report = set(p.outputs.report_messages)
    for fb in (w.friction for w in p.wheels):
        if fb is not None and (fb.mc in torque or fb.mc in report):
            p.fail(
                fb.key,
                f"{_name(fb)} is in the {'torque' if fb.mc in torque else 'status'} message "
                f"{fb.mc.name}: the friction brake's frames have their own rate and counter; "
                "bind it to a message of its own",
            )
    for b in p.outputs.mode:
        if b.mc not in torque:
            p.fail(
                b.key, f"{_name(b)} is not in a torque message (the mode goes beside the torque)"
            )


def _torque_values(step: float, torque_max: float) -> list[float]:
    """0, steps and half steps near 0, points across the range, +-torque_max."""
    near = [k * step for k in range(1, STEPS_NEAR_ZERO + 1)] + [0.5 * step]
    across = [torque_max * (2 * k / (RANGE_POINTS - 1) - 1) for k in range(RANGE_POINTS)]
    values = [0.0, *near, *(-v for v in near), *across, torque_max, -torque_max]
    return [v for v in values if abs(v) <= torque_max]


def _check_torque_round_trip(p: Protocol, torque_max: float) -> None:
    """Encode the commandable range with the real encoder, read it back from the bytes."""
    check = p.output_check
    wheels = [i for i, w in enumerate(p.wheels) if w.torque is not None]
    if not wheels:
        return
    step = min(r.half_step * 2 for m in check.messages.values() for _, r in m.wheels)
    values = _torque_values(step, torque_max)
    for j in range(len(values)):
        for shift, with_cantools in ((0, True), (7, False)):  # all alike; each its own
            torques = [0.0] * p.n
            for k, i in enumerate(wheels):
                torques[i] = values[(j + shift * k) % len(values)]
            mode = MODES[j % len(MODES)]
            for frame_id, data in p.torque_frames(torques, mode, j):
                m = check.messages[frame_id]
                modes = [b for b in p.outputs.mode if b.mc.frame_id == frame_id]
                for mb, reader in zip(modes, m.modes, strict=True):
                    _expect_exact(p, mb, reader, data, mode)
                for i, reader in m.wheels:
                    tb = p.wheels[i].torque
                    assert tb is not None
                    _expect_torque(p, tb, reader, data, torques[i], torque_max)
                    if with_cantools:
                        _agree_with_cantools(p, tb, reader, data)


def _sig(b: Bound) -> Any:  # a cantools Signal
    return b.mc.message.get_signal_by_name(b.signal)


def _expect_torque(
    p: Protocol, b: Bound, reader: SignalBits, data: bytes, meant: float, torque_max: float
) -> None:
    got = reader.value(data)
    if meant == 0.0 and got != 0.0:
        why = "not exactly 0 (the signal's scale and offset give no exact 0)"
    elif abs(got) > torque_max * (1 + 1e-12):
        why = f"above controller.torque_max_nm {torque_max:g} (the grid rounds above the limit)"
    elif abs(got - meant) > reader.slack:
        why = f"more than half a step ({reader.half_step:g} Nm) off"
    else:
        return
    p.fail(b.key, f"{_name(b)}: {meant:g} Nm is sent as {got:g} Nm, {why}")


def _expect_exact(p: Protocol, b: Bound, reader: SignalBits, data: bytes, meant: int) -> None:
    got = reader.value(data)
    if got != meant:
        p.fail(b.key, f"{_name(b)}: {meant} is sent as {got:g}")


def _agree_with_cantools(p: Protocol, b: Bound, reader: SignalBits, data: bytes) -> None:
    theirs = b.mc.message.decode(data, decode_choices=False)[b.signal] * b.factor
    ours = reader.value(data)
    if abs(theirs - ours) > 1e-9 * max(1.0, abs(theirs)):
        p.fail(
            b.key,
            f"{_name(b)}: the output check reads {ours:g} from {data.hex()}, cantools "
            f"{theirs:g}: the bit layout is not understood alike",
        )


def _check_target_round_trip(p: Protocol) -> None:
    """Each wheel's target source (fixed, adaptive, requested) comes back exactly, each
    its own; a target of either sign within half a step."""
    if not any("target_source" in w.status or "slip_target" in w.status for w in p.wheels):
        return
    for k in range(3):
        status = {
            "slip_target": [(-0.15, 0.2, -0.3, 0.1)[(i + k) % 4] for i in range(p.n)],
            "target_source": [float((i + k) % 3) for i in range(p.n)],
            "peak_slip": [0.0] * p.n,
            "peak_mu": [0.0] * p.n,
        }
        frames = dict(p.report_frames(0.0, 0, 0, 0, [0.0] * p.n, k, wheel_status=status))
        for name, exact in (("target_source", True), ("slip_target", False)):
            for i, b in ((i, w.status[name]) for i, w in enumerate(p.wheels) if name in w.status):
                reader = SignalBits.of(_sig(b), b.factor)
                meant, got = status[name][i], reader.value(frames[b.mc.frame_id])
                if got != meant if exact else abs(got - meant) > reader.slack:
                    p.fail(b.key, f"{_name(b)}: {meant:g} is sent as {got:g}")


def _check_status_round_trip(p: Protocol) -> None:
    """The state (each mode value) and the fault word come back exactly."""
    state = p.outputs.status.get("state")
    faults = p.outputs.status.get("faults")
    if state is None and faults is None:
        return
    for k, mode in enumerate(MODES):
        word = (1 << (3 * k)) | (1 << 15 - k)
        for frame_id, data in p.report_frames(0.0, mode, word, 0, [0.0] * p.n, k):
            for b, meant in ((state, mode), (faults, word & 0xFFFF)):
                if b is not None and b.mc.frame_id == frame_id:
                    _expect_exact(p, b, SignalBits.of(_sig(b), b.factor), data, meant)


def _check_friction_round_trip(p: Protocol, friction_max: float) -> None:
    """Encode 0 .. friction_max (and beyond it) with the real encoder, read it back."""
    wheels = [i for i, w in enumerate(p.wheels) if w.friction is not None]
    if not wheels:
        return
    check = friction_check(p)
    step = min(r.half_step * 2 for _, rs in check.messages.values() for _, r in rs)
    near = [k * step for k in range(1, STEPS_NEAR_ZERO + 1)] + [0.5 * step]
    across = [friction_max * k / (RANGE_POINTS - 1) for k in range(RANGE_POINTS)]
    values = [v for v in [0.0, *near, *across, friction_max] if v <= friction_max]
    values += [friction_max + step, 2.0 * friction_max + 1.0]  # sent as at most the max
    counters = dict.fromkeys(check.messages, 0)
    for j in range(len(values)):
        for shift in (0, 7):
            friction = [0.0] * p.n
            for k, i in enumerate(wheels):
                friction[i] = values[(j + shift * k) % len(values)]
            for frame_id, data in p.friction_frames(friction, counters):
                for i, reader in check.messages[frame_id][1]:
                    b = p.wheels[i].friction
                    assert b is not None
                    meant = min(friction[i], friction_max)
                    got = reader.value(data)
                    if meant == 0.0 and got != 0.0:
                        why = "not exactly 0 (the signal's scale and offset give no exact 0)"
                    elif got > friction_max * (1 + 1e-12) or got < 0.0:
                        why = (
                            f"outside 0..brake.friction_torque_max_nm {friction_max:g} (the "
                            "grid rounds above the limit)"
                        )
                    elif abs(got - meant) > reader.slack:
                        why = f"more than half a step ({reader.half_step:g} Nm) off"
                    else:
                        if shift == 0:
                            _agree_with_cantools(p, b, reader, data)
                        continue
                    p.fail(b.key, f"{_name(b)}: {friction[i]:g} Nm is sent as {got:g} Nm, {why}")
