"""A profile's bindings resolved against one DBC: what each is, where it sits, its factor.

:func:`resolve_binding` resolves one :class:`~fpev_can.vehicles.profile.Binding` (message,
signal, unit, factor to SI) into a :class:`Bound`; the protocol
(:class:`fpev_can.vehicles.protocol.Protocol`) does it for each binding at start-up, and
``fpev-can vehicle check`` for every binding of a profile, reporting each failure
(:mod:`fpev_can.nodes.profile_check`). :class:`TxMessage` is one message a node sends:
a value template and the guard that seals it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NoReturn

from fpev_can.canbus.codec import Codec, MessageCodec, Value
from fpev_can.config import Config
from fpev_can.errors import DbcError
from fpev_can.vehicles.integrity import FrameGuard
from fpev_can.vehicles.profile import (
    SURFACE_SPEED_UNITS,
    UNITS,
    WHEEL_STATUS_OUTPUTS,
    Binding,
    Inputs,
    VehicleProfile,
    canonical_unit,
)

#: One CAN frame: its ID and payload.
Frame = tuple[int, bytes]


@dataclass(frozen=True)
class Bound:
    """A resolved binding: its profile key, message, signal index, the factor from the
    DBC's physical value to the service's SI value, and that physical value's unit (the
    DBC's, else the profile's, in its canonical spelling)."""

    key: str
    mc: MessageCodec
    signal: str
    index: int
    factor: float
    unit: str = ""


class TxMessage:
    """One message a node sends: a value template and the guard that seals it."""

    __slots__ = ("mc", "guard", "frame_id", "template")

    def __init__(self, mc: MessageCodec, guard: FrameGuard) -> None:
        self.mc, self.guard, self.frame_id = mc, guard, mc.frame_id
        self.template: list[Value] = [0] * len(mc.signal_names)

    def encode(self, fields: list[tuple[int, float]], counter: int) -> bytes:
        """Payload with ``(index, DBC value)`` fields set, the rest 0; NaN is sent as 0."""
        values = list(self.template)
        for i, v in fields:
            values[i] = v if v == v else 0.0
        return self.guard.encode(values, counter)


class BindingError(DbcError):
    """A binding that does not fit the DBC: its profile ``key`` and the ``reason``."""

    def __init__(self, key: str, reason: str) -> None:
        super().__init__(f"{key}: {reason}")
        self.key, self.reason = key, reason


def resolve_binding(
    codec: Codec, key: str, b: Binding, quantity: str, tire_radius_m: float
) -> Bound:
    """Resolve ``b`` (profile key ``key``) for ``quantity`` (a key of
    :data:`~fpev_can.vehicles.profile.UNITS`): the message and signal exist, the unit
    fits the quantity and agrees with the DBC's (by meaning: ``kph`` is ``km/h``); a
    surface speed is divided by the tyre radius. :class:`BindingError` says why not."""
    if b.message not in codec:
        reason = codec.skipped.get(b.message)
        raise BindingError(key, f"missing message {b.message}" + (f" ({reason})" if reason else ""))
    mc = codec[b.message]
    if b.signal not in mc.signal_names:
        raise BindingError(
            key,
            f"missing signal {b.message}.{b.signal} (the message has {', '.join(mc.signal_names)})",
        )
    dbc_spelling = mc.message.get_signal_by_name(b.signal).unit or ""
    dbc_unit = canonical_unit(dbc_spelling)
    unit = dbc_unit if b.unit is None else canonical_unit(b.unit)
    units = UNITS[quantity]
    if unit not in units:
        given = dbc_spelling if b.unit is None else b.unit
        raise BindingError(
            key,
            f"unit {given!r} of {b.message}.{b.signal} is not a unit of "
            f"{quantity.replace('_', ' ')} (use one of {', '.join(map(repr, units))}, "
            "or a spelling of one)",
        )
    if b.unit is not None and dbc_unit and dbc_unit != unit:
        raise BindingError(
            key,
            f"the profile says {b.unit!r}, the DBC gives {b.message}.{b.signal} in {dbc_unit!r}",
        )
    factor = units[unit] * b.scale
    if quantity == "wheel_speed" and unit in SURFACE_SPEED_UNITS:
        factor /= tire_radius_m
    return Bound(key, mc, b.signal, mc.signal_index(b.signal), factor, unit)


def period_cycles(profile: VehicleProfile, sample_time_s: float, mc: MessageCodec) -> int | None:
    """Control cycles between two frames of ``mc``: the profile's ``rate_hz``, else the
    DBC's GenMsgCycleTime, in whole cycles (at least one); None if neither says."""
    rate = profile.spec(mc.name)[1].rate_hz
    period_s = 1.0 / rate if rate else (mc.cycle_time_ms or 0) * 1e-3
    return max(1, round(period_s / sample_time_s)) if period_s else None


@dataclass(frozen=True)
class BoundWheel:
    """One wheel in use, bound: its sources, its outputs, whether it is driven."""

    name: str
    driven: bool
    #: Its n-bit load-side position, motor-side position, wheel speed (None: not bound).
    position: Bound | None
    motor_position: Bound | None
    speed: Bound | None
    #: The source its motion comes from: the position, else the speed.
    source: Bound
    #: Its differentiator cutoff (the profile's, else ``estimator.cutoff_hz``).
    cutoff_hz: float
    #: Its torque command (a driven wheel the profile binds one for), friction brake
    #: request and slip estimate outputs.
    torque: Bound | None
    friction: Bound | None
    slip: Bound | None
    #: Its status outputs by name of WHEEL_STATUS_OUTPUTS (the ones the profile binds).
    status: dict[str, Bound]


@dataclass(frozen=True)
class BoundInputs:
    """The car's inputs besides the wheels, bound (None: the profile binds none)."""

    accel_x: Bound
    accel_y: Bound | None
    yaw_rate: Bound | None
    driver_torque: Bound | None
    slip_target: Bound | None
    enable: Bound | None
    reference_speed: Bound | None
    brake_torque: Bound | None
    brake_decel: Bound | None
    brake_slip_target: Bound | None
    regen_limit: Bound | None
    #: The brake request's message (its torque's or deceleration's; None: none bound).
    brake_message: MessageCodec | None

    @property
    def accel_signals(self) -> list[Bound]:
        """ACC_X, then ACC_Y and the yaw rate where bound (in that order, as sent)."""
        return [self.accel_x, *(b for b in (self.accel_y, self.yaw_rate) if b is not None)]


@dataclass(frozen=True)
class BoundOutputs:
    """The car's outputs besides the wheels' own, bound."""

    #: The messages the torque commands go in (none: an observe-only profile).
    torque_messages: tuple[MessageCodec, ...]
    #: The mode signals (each in a torque message).
    mode: tuple[Bound, ...]
    #: speed_estimate, state, faults, faults_ext, deadline_misses: those bound.
    status: dict[str, Bound]
    friction_messages: tuple[MessageCodec, ...]
    #: The messages of the status, slip and per-wheel status outputs.
    report_messages: tuple[MessageCodec, ...]


@dataclass(frozen=True)
class BoundVehicle:
    """A vehicle profile bound onto a DBC: per wheel, per car, each message's guard and
    rate. Made by :func:`bind_vehicle`."""

    wheels: tuple[BoundWheel, ...]
    inputs: BoundInputs
    outputs: BoundOutputs
    #: Each bound message's guard (checksum, counter), by message name.
    guards: dict[str, FrameGuard]
    #: The messages received: the wheels', the acceleration's, the driver's, brake's,
    #: regenerative limit's (each once, in that order).
    rx_messages: tuple[MessageCodec, ...]
    #: Control cycles between two frames of each message received or sent
    #: (:func:`period_cycles`; every cycle where neither the profile nor the DBC says).
    periods: dict[int, int]
    #: Every binding resolved, in :func:`profile_bindings`' order.
    bound: list[Bound]


def binding_error(profile_source: str, dbc_source: str, key: str, msg: str) -> DbcError:
    """The error of a profile ``key`` that does not fit: the profile file and key, then
    the DBC file."""
    return DbcError(f"{profile_source}: {key}: {msg} (DBC: {dbc_source})")


class _Binder:
    """Resolves a profile's bindings one by one, by profile key, building each message's
    guard once."""

    def __init__(
        self, codec: Codec, profile: VehicleProfile, cfg: Config, profile_source: str, dbc: str
    ) -> None:
        self.codec, self.profile, self.cfg = codec, profile, cfg
        self.profile_source, self.dbc = profile_source, dbc
        self.guards: dict[str, FrameGuard] = {}
        #: The profile's bindings for the wheels in use, with their quantities, by key.
        self.bindings = {
            key: (b, quantity)
            for key, b, quantity in profile_bindings(profile, profile.wheels[: cfg.vehicle.wheels])
        }
        #: Every binding resolved so far, by its profile key.
        self.bound: dict[str, Bound] = {}

    def fail(self, key: str, msg: str) -> NoReturn:
        raise binding_error(self.profile_source, self.dbc, key, msg)

    def bind(self, key: str) -> Bound:
        """The binding at ``key`` resolved (the profile binds one there)."""
        b, quantity = self.bindings[key]
        try:
            bound = resolve_binding(self.codec, key, b, quantity, self.cfg.vehicle.tire_radius_m)
        except BindingError as exc:
            self.fail(exc.key, exc.reason)
        mc = bound.mc
        if mc.name not in self.guards:
            spec_key, spec = self.profile.spec(mc.name)
            try:
                self.guards[mc.name] = FrameGuard(mc, spec.checker, spec.checksum, spec.counter)
            except DbcError as guard_error:  # (a name of its own: mypyc types each name once)
                self.fail(spec_key, str(guard_error))
        self.bound[key] = bound
        return bound

    def optional(self, key: str) -> Bound | None:
        """The binding at ``key`` resolved; None where the profile binds none."""
        return self.bind(key) if key in self.bindings else None

    def resolved(self) -> list[Bound]:
        """Every binding resolved, in :func:`profile_bindings`' order."""
        return [self.bound[key] for key in self.bindings if key in self.bound]


#: The quantity of each per-wheel status output (WHEEL_STATUS_OUTPUTS).
_WHEEL_STATUS_QUANTITIES = dict(
    zip(WHEEL_STATUS_OUTPUTS, ("ratio", "count", "ratio", "ratio"), strict=True)
)
#: The car's status outputs, in order.
CAR_STATUS_OUTPUTS = ("speed_estimate", "state", "faults", "faults_ext", "deadline_misses")


#: The car's inputs besides the wheels' and the braking ones, each with its quantity.
_CAR_INPUTS = (
    ("accel_x", "acceleration"),
    ("accel_y", "acceleration"),
    ("yaw_rate", "yaw_rate"),
    ("driver_torque", "torque"),
    ("slip_target", "ratio"),
    ("enable", "count"),
    ("reference_speed", "speed"),
)
_BRAKE_INPUTS = (
    ("brake_torque", "torque"),
    ("brake_decel", "acceleration"),
    ("brake_slip_target", "ratio"),
    ("regen_limit", "torque"),
)
_WHEEL_SOURCES = (
    ("position", "position"),
    ("motor_position", "position"),
    ("speed", "wheel_speed"),
)


def profile_bindings(
    profile: VehicleProfile, wheels: tuple[str, ...]
) -> list[tuple[str, Binding, str]]:
    """(profile key, binding, quantity) of each binding of ``profile`` for ``wheels`` (the
    ones in use), in the order the start-up checks take them: the wheels' sources, the
    car's inputs, the torque, mode, status and slip outputs, the braking inputs, then the
    friction and per-wheel status outputs. A per-wheel output comes for every wheel of the
    profile, so that the DBC's checks and ``vehicle check`` see it; :func:`bind_vehicle`
    binds the ones of the wheels in use."""
    ins, outs = profile.inputs, profile.outputs

    def per_wheel(output: str, quantity: str) -> list[tuple[str, Binding | None, str]]:
        bindings: dict[str, Binding] = getattr(outs, output)
        return [
            (f"outputs.{output}.{w}", bindings[w], quantity)
            for w in profile.wheels
            if w in bindings
        ]

    sources = [(w, ins.wheels[w]) for w in wheels if w in ins.wheels]
    found: list[tuple[str, Binding | None, str]] = [
        *(
            (f"inputs.wheels.{w}.{name}", getattr(src, name), q)
            for name, q in _WHEEL_SOURCES
            for w, src in sources
        ),
        *((f"inputs.{name}", getattr(ins, name), q) for name, q in _CAR_INPUTS),
        *per_wheel("torque", "torque"),
        *((f"outputs.mode[{i}]", b, "count") for i, b in enumerate(outs.mode)),
        *(
            (
                f"outputs.{name}",
                getattr(outs, name),
                "speed" if name == "speed_estimate" else "count",
            )
            for name in CAR_STATUS_OUTPUTS
        ),
        *per_wheel("slip", "ratio"),
        *((f"inputs.{name}", getattr(ins, name), q) for name, q in _BRAKE_INPUTS),
        *per_wheel("friction", "torque"),
        *(kbq for name, q in _WHEEL_STATUS_QUANTITIES.items() for kbq in per_wheel(name, q)),
    ]
    return [(key, b, q) for key, b, q in found if b is not None]


def bind_vehicle(
    codec: Codec, profile: VehicleProfile, cfg: Config, profile_source: str, dbc_source: str
) -> BoundVehicle:
    """Bind ``profile``'s first ``cfg.vehicle.wheels`` wheels and the car's inputs and
    outputs onto ``codec``: each binding resolved (:func:`resolve_binding`), each
    message's guard built, the messages' placement checked (the slip target and enable
    in the driver's message, the brake request and the regenerative limit each in its
    own), each message's period. A binding that does not fit raises
    :class:`~fpev_can.errors.DbcError` naming the profile key and the DBC signal."""
    bd = _Binder(codec, profile, cfg, profile_source, dbc_source)
    names = profile.wheels[: cfg.vehicle.wheels]
    ins, outs = profile.inputs, profile.outputs
    sources = []
    for w in names:
        src, key = ins.wheels[w], f"inputs.wheels.{w}"
        pos = bd.optional(f"{key}.position")
        spd = bd.optional(f"{key}.speed")
        mot = bd.optional(f"{key}.motor_position")
        source = pos if pos is not None else spd
        if source is None:
            bd.fail(key, "give exactly one of position or speed")
        sources.append((pos, mot, spd, source, src.cutoff_hz or cfg.estimator.cutoff_hz))
    inputs = _bind_inputs(bd, ins)
    driven = [w in profile.driven for w in names]
    torque = [
        bd.optional(f"outputs.torque.{w}") if drv else None
        for w, drv in zip(names, driven, strict=True)
    ]
    mode = tuple(bd.bind(f"outputs.mode[{i}]") for i in range(len(outs.mode)))
    status: dict[str, Bound] = {}
    for name in CAR_STATUS_OUTPUTS:
        b = bd.optional(f"outputs.{name}")
        if b is not None:
            status[name] = b
    slip = [bd.optional(f"outputs.slip.{w}") for w in names]
    wheel_status: list[dict[str, Bound]] = [{} for _ in names]
    for name in WHEEL_STATUS_OUTPUTS:
        for i, w in enumerate(names):
            b = bd.optional(f"outputs.{name}.{w}")
            if b is not None:
                wheel_status[i][name] = b
    friction = [bd.optional(f"outputs.friction.{w}") for w in names]
    wheels = tuple(
        BoundWheel(w, drv, pos, mot, spd, source, fc, tq, fr, sl, st)
        for w, drv, (pos, mot, spd, source, fc), tq, fr, sl, st in zip(
            names, driven, sources, torque, friction, slip, wheel_status, strict=True
        )
    )
    reported = [
        *status.values(),
        *(b for b in slip if b is not None),
        *(ws[name] for name in WHEEL_STATUS_OUTPUTS for ws in wheel_status if name in ws),
    ]
    outputs = BoundOutputs(
        _messages(torque),
        mode,
        status,
        _messages(friction),
        _messages(reported),
    )
    driver = inputs.driver_torque
    regen = inputs.regen_limit
    rx = tuple(
        dict.fromkeys(
            [
                *(s.mc for *_, s, _ in sources),
                inputs.accel_x.mc,
                *(
                    mc
                    for mc in (
                        driver.mc if driver is not None else None,
                        inputs.brake_message,
                        regen.mc if regen is not None else None,
                    )
                    if mc is not None
                ),
            ]
        )
    )
    ts = cfg.estimator.sample_time_s
    tx = (*outputs.torque_messages, *outputs.friction_messages, *outputs.report_messages)
    periods = {mc.frame_id: period_cycles(profile, ts, mc) or 1 for mc in (*rx, *tx)}
    return BoundVehicle(wheels, inputs, outputs, bd.guards, rx, periods, bd.resolved())


def _messages(bound: list[Bound | None] | list[Bound]) -> tuple[MessageCodec, ...]:
    """The messages of ``bound`` (None left out), each once, in order."""
    return tuple(dict.fromkeys(b.mc for b in bound if b is not None))


def _bind_inputs(bd: _Binder, ins: Inputs) -> BoundInputs:
    """The car's inputs; the slip target and enable in the driver's message, the brake
    request and the regenerative limit each in its own."""
    if ins.accel_x is None:
        bd.fail("inputs.accel_x", "required (message and signal)")
    accel_x = bd.bind("inputs.accel_x")
    accel_y = bd.optional("inputs.accel_y")
    yaw_rate = bd.optional("inputs.yaw_rate")
    demand = bd.optional("inputs.driver_torque")
    driver = demand.mc if demand is not None else None
    target = bd.optional("inputs.slip_target")
    enable = bd.optional("inputs.enable")
    for b in (target, enable):
        if b is not None and b.mc is not driver:
            where = (
                driver.name
                if driver is not None
                else "(none: the profile binds no inputs.driver_torque)"
            )
            bd.fail(b.key, f"must be in the driver torque's message {where}, not {b.mc.name}")
    reference = bd.optional("inputs.reference_speed")
    brake_torque = bd.optional("inputs.brake_torque")
    brake_decel = bd.optional("inputs.brake_decel")
    brake_target = bd.optional("inputs.brake_slip_target")
    request = brake_torque or brake_decel
    brake = request.mc if request is not None else None
    if brake is not None and brake is driver:
        bd.fail(
            request.key if request is not None else "inputs",
            f"the brake request must have its own message, not the driver torque's "
            f"{brake.name} (its loss has a reaction of its own)",
        )
    regen = bd.optional("inputs.regen_limit")
    if regen is not None and regen.mc in (driver, brake):
        bd.fail(
            "inputs.regen_limit",
            f"the regenerative limit must have its own message, not {regen.mc.name}",
        )
    return BoundInputs(
        accel_x,
        accel_y,
        yaw_rate,
        demand,
        target,
        enable,
        reference,
        brake_torque,
        brake_decel,
        brake_target,
        regen,
        brake,
    )
