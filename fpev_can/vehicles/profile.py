"""Vehicle profile: where each of the service's inputs and outputs lives on a car's bus.

A profile is a YAML file (``configs/vehicles/fpev4.yaml`` is the packaged FPEV4 bus and
the default) loaded into frozen dataclasses with the configuration's rules
(:mod:`fpev_can.config`): unknown keys, wrong types and bad values raise
:class:`~fpev_can.errors.ConfigError` naming the file and the dotted key. This module
checks the profile on its own; :class:`fpev_can.vehicles.protocol.Protocol` checks it
against the DBC and the configuration at start-up (missing messages and signals, units,
ranges, sample rates), naming the profile key and the DBC signal.

Every value is a :class:`Binding`: DBC message and signal, the unit (``null``: the DBC's)
and a ``scale`` for a car whose convention differs (``-1`` flips the sign). The service's
value is ``DBC value x unit factor x scale``, in SI units (:data:`UNITS`).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fpev_can.config import (
    LIMITS,
    PACKAGE_DATA,
    PROFILE_SECTIONS,
    WHEELS,
    Config,
    to_dict,
    with_overrides,
)
from fpev_can.dataclass_build import build_dataclass
from fpev_can.errors import ConfigError
from fpev_can.inputfiles import read_yaml
from fpev_can.vehicles.integrity import CHECKERS, NO_CHECKER

DEFAULT_PROFILE = PACKAGE_DATA / "vehicles" / "fpev4.yaml"

#: Quantity -> unit -> factor to the service's SI unit. A wheel speed in ``km/h``, ``mph``
#: or ``m/s`` is the tyre's surface speed: the factor is further divided by the tyre radius.
#: The units are canonical spellings: :func:`canonical_unit` maps every other (``kph``,
#: ``m/s2``, ``N.m``, ...) to one of them first.
UNITS: dict[str, dict[str, float]] = {
    "position": {"count": 1.0, "": 1.0},
    "wheel_speed": {
        "rad/s": 1.0,
        "rpm": math.tau / 60.0,
        "deg/s": math.pi / 180.0,
        "km/h": 1.0 / 3.6,
        "mph": 0.44704,
        "m/s": 1.0,
    },
    "acceleration": {"m/s^2": 1.0, "g": 9.80665},
    "torque": {"Nm": 1.0, "kNm": 1000.0},
    "speed": {"m/s": 1.0, "km/h": 1.0 / 3.6, "mph": 0.44704},
    "yaw_rate": {"rad/s": 1.0, "deg/s": math.pi / 180.0},
    "ratio": {"": 1.0, "%": 0.01},
    "count": {"": 1.0},
}
#: Wheel-speed units that are a surface speed (divided by the tyre radius).
SURFACE_SPEED_UNITS = frozenset({"km/h", "mph", "m/s"})

#: Canonical unit -> the spellings public DBCs use for it (opendbc, strym, Tesla, VW),
#: compared after :func:`_unit_key` (case, spaces, ``²``/``^``, ``sec``/``s``, ``·``/``*``).
UNIT_SPELLINGS: dict[str, tuple[str, ...]] = {
    "km/h": ("km/h", "kph", "kmh", "kmph", "km/hr", "km/hour", "kilometers/hour"),
    "mph": ("mph", "mi/h", "mi/hr", "miles/hour"),
    "m/s": ("m/s", "mps", "m/sec", "meters/second"),
    "rad/s": ("rad/s", "rad/sec", "radians/s", "radian/s"),
    "rpm": ("rpm", "r/min", "rev/min", "1/min", "u/min", "revs/min", "revolutions/minute"),
    "deg/s": ("deg/s", "°/s", "degrees/s", "degree/s", "dps"),
    "m/s^2": ("m/s^2", "m/s2", "m/s/s", "mps2", "mpss", "m/s**2", "meters/second^2"),
    "g": ("g", "gravity"),
    "Nm": ("Nm", "N.m", "N-m", "N*m", "N m", "newton-meter", "newton meter"),
    "kNm": ("kNm", "kN.m", "kN-m", "kN*m"),
    "count": ("count", "counts", "cnt", "ticks"),
    "%": ("%", "percent", "pct"),
    "": ("", "1", "-", "none"),
}


def _unit_key(text: str) -> str:
    """A spelling reduced for comparison: lower case, no spaces, one way to write powers,
    products and seconds."""
    key = text.strip().lower().replace(" ", "").replace("²", "^2").replace("·", "*")
    key = key.replace("/sec", "/s").replace("/seconds", "/s").replace("/second", "/s")
    return key


_CANONICAL_UNITS: dict[str, str] = {
    _unit_key(spelling): canonical
    for canonical, spellings in UNIT_SPELLINGS.items()
    for spelling in spellings
}


def canonical_unit(text: str) -> str:
    """The canonical spelling of a unit (``kph`` -> ``km/h``, ``m/s2`` -> ``m/s^2``, ``N.m``
    -> ``Nm``); a unit not in :data:`UNIT_SPELLINGS` comes back as it is."""
    return _CANONICAL_UNITS.get(_unit_key(text), text)


@dataclass(frozen=True)
class Binding:
    """One value on the bus: ``message.signal``, its unit (None: the DBC's) and a factor."""

    message: str = ""
    signal: str = ""
    unit: str | None = None
    scale: float = 1.0


@dataclass(frozen=True)
class WheelSource:
    """How one wheel's motion is measured: an n-bit ``position`` (raw counts modulo 2^n,
    the bit count is the DBC signal's), optionally a ``motor_position`` behind the gear,
    or a ``speed`` signal at whatever rate its message comes (``cutoff_hz``: the
    differentiator's cutoff for this source; default ``estimator.cutoff_hz``)."""

    position: Binding | None = None
    motor_position: Binding | None = None
    speed: Binding | None = None
    cutoff_hz: float | None = None


@dataclass(frozen=True)
class Inputs:
    """What the service reads: per-wheel motion, acceleration, the driver's request."""

    wheels: dict[str, WheelSource] = field(default_factory=dict)
    accel_x: Binding | None = None
    driver_torque: Binding | None = None
    slip_target: Binding | None = None  # absent: controller.slip_target
    enable: Binding | None = None  # absent: slip control always enabled
    reference_speed: Binding | None = None  # the car's own speed, for comparison only
    accel_y: Binding | None = None  # not used by the estimator: the simulated
    yaw_rate: Binding | None = None  # vehicle fills them in the acceleration frame
    #: The driver's brake request, as a torque per wheel or a deceleration (absent: the
    #: driver brakes only by a negative driver_torque); both in one message with the
    #: braking slip target (absent: the controller's own).
    brake_torque: Binding | None = None
    brake_decel: Binding | None = None
    brake_slip_target: Binding | None = None
    regen_limit: Binding | None = None  # the battery's limit per wheel; absent: none


@dataclass(frozen=True)
class Outputs:
    """What the service sends: torque per driven wheel (one frame for all or one per
    inverter: any messages), the mode beside it, status and slip estimates. A profile
    without torque outputs (and then without a driver request) is *observe only*: the
    service estimates and reports but commands nothing (a car it does not drive)."""

    torque: dict[str, Binding] = field(default_factory=dict)
    mode: tuple[Binding, ...] = ()
    speed_estimate: Binding | None = None
    state: Binding | None = None
    faults: Binding | None = None
    faults_ext: Binding | None = None
    deadline_misses: Binding | None = None
    slip: dict[str, Binding] = field(default_factory=dict)
    #: The friction brake torque request per wheel (absent: the car has no friction
    #: brake the service commands; a wheel that is not driven is sent 0).
    friction: dict[str, Binding] = field(default_factory=dict)
    #: Per wheel: the slip target in use, its source (0 fixed, 1 adaptive, 2 requested),
    #: the estimated peak-friction slip and peak friction (a wheel not driven: 0, fixed).
    slip_target: dict[str, Binding] = field(default_factory=dict)
    target_source: dict[str, Binding] = field(default_factory=dict)
    peak_slip: dict[str, Binding] = field(default_factory=dict)
    peak_mu: dict[str, Binding] = field(default_factory=dict)


#: The per-wheel status outputs of :class:`Outputs` beside ``slip``.
WHEEL_STATUS_OUTPUTS = ("slip_target", "target_source", "peak_slip", "peak_mu")


@dataclass(frozen=True)
class MessageSpec:
    """Integrity and rate of one message. ``checker``: a name in
    :data:`~fpev_can.vehicles.integrity.CHECKERS` or ``none``; ``checksum``/``counter``:
    the signals holding them (``null``: none); ``rate_hz``: overrides GenMsgCycleTime."""

    checker: str = NO_CHECKER
    checksum: str | None = None
    counter: str | None = None
    rate_hz: float | None = None


@dataclass(frozen=True)
class VehicleProfile:
    """A whole profile file. ``dbc`` is relative to the profile file (absent: the
    packaged fpev4.dbc), ``dbc_strict: false`` loads a DBC whose signals overlap (as
    cantools ``strict=False``); ``integrity`` applies to every message not in
    ``messages``; ``config`` sets the configuration keys the car needs."""

    name: str = ""
    dbc: str | None = None
    dbc_strict: bool = True  # false: cantools strict=False (e.g. opendbc's generated DBCs)
    wheels: tuple[str, ...] = WHEELS
    driven: tuple[str, ...] = WHEELS
    inputs: Inputs = field(default_factory=Inputs)
    outputs: Outputs = field(default_factory=Outputs)
    integrity: MessageSpec = field(default_factory=MessageSpec)
    messages: dict[str, MessageSpec] = field(default_factory=dict)
    #: Configuration keys the car needs (dotted: ``vehicle.tire_radius_m``), applied over
    #: the configuration file by :func:`fpev_can.nodes.setup.load_protocol`.
    config: dict[str, bool | int | float | str] = field(default_factory=dict)

    def spec(self, message: str) -> tuple[str, MessageSpec]:
        """(profile key, spec) of ``message``: its own entry or the ``integrity`` default."""
        if message in self.messages:
            return f"messages.{message}", self.messages[message]
        return "integrity", self.integrity


def _check_binding(b: Binding | None, key: str, required: bool = True) -> None:
    if b is None:
        if required:
            raise ConfigError(f"{key}: required (message and signal)")
        return
    for name in ("message", "signal"):
        if not getattr(b, name):
            raise ConfigError(f"{key}.{name}: required")
    if b.scale == 0.0:
        raise ConfigError(f"{key}.scale: must not be 0")


def _validate(p: VehicleProfile) -> None:
    for key, names in (("wheels", p.wheels), ("driven", p.driven)):
        bad = [w for w in names if w not in WHEELS]
        if bad or len(set(names)) != len(names) or not names:
            raise ConfigError(
                f"{key}: must be distinct wheels of {', '.join(WHEELS)}, got {list(names)}"
            )
    if not set(p.driven) <= set(p.wheels):
        raise ConfigError(f"driven: {sorted(set(p.driven) - set(p.wheels))} not in wheels")
    ins, outs = p.inputs, p.outputs
    if set(ins.wheels) != set(p.wheels):
        raise ConfigError(
            f"inputs.wheels: needs exactly the wheels {list(p.wheels)}, got {list(ins.wheels)}"
        )
    for w, src in ins.wheels.items():
        key = f"inputs.wheels.{w}"
        if (src.position is None) == (src.speed is None):
            raise ConfigError(f"{key}: give exactly one of position or speed")
        if src.motor_position is not None and src.position is None:
            raise ConfigError(f"{key}.motor_position: only beside a position")
        for name in ("position", "motor_position", "speed"):
            _check_binding(getattr(src, name), f"{key}.{name}", required=False)
        if src.cutoff_hz is not None and src.cutoff_hz <= 0:
            raise ConfigError(f"{key}.cutoff_hz: must be > 0, got {src.cutoff_hz}")
    _check_binding(ins.accel_x, "inputs.accel_x")
    observe_only = not outs.torque
    _check_binding(ins.driver_torque, "inputs.driver_torque", required=not observe_only)
    for name in (
        "slip_target",
        "enable",
        "reference_speed",
        "accel_y",
        "yaw_rate",
        "brake_torque",
        "brake_decel",
        "brake_slip_target",
        "regen_limit",
    ):
        _check_binding(getattr(ins, name), f"inputs.{name}", required=False)
    _check_brake_inputs(ins)
    if not observe_only and set(outs.torque) != set(p.driven):
        raise ConfigError(
            f"outputs.torque: needs exactly the driven wheels "
            f"{list(p.driven)}, got {list(outs.torque)} (or none at all: "
            "observe only)"
        )
    for w, b in outs.torque.items():
        _check_binding(b, f"outputs.torque.{w}")
    for i, b in enumerate(outs.mode):
        _check_binding(b, f"outputs.mode[{i}]")
    for name in ("speed_estimate", "state", "faults", "faults_ext", "deadline_misses"):
        _check_binding(getattr(outs, name), f"outputs.{name}", required=False)
    for w, b in outs.slip.items():
        if w not in p.wheels:
            raise ConfigError(f"outputs.slip.{w}: not one of the wheels {list(p.wheels)}")
        _check_binding(b, f"outputs.slip.{w}")
    for name in ("friction", *WHEEL_STATUS_OUTPUTS):
        for w, b in getattr(outs, name).items():
            if w not in p.wheels:
                raise ConfigError(f"outputs.{name}.{w}: not one of the wheels {list(p.wheels)}")
            _check_binding(b, f"outputs.{name}.{w}")
    if outs.friction and observe_only:
        raise ConfigError("outputs.friction: needs outputs.torque (an observe-only profile)")
    for key, spec in (
        ("integrity", p.integrity),
        *((f"messages.{m}", s) for m, s in p.messages.items()),
    ):
        if spec.checker != NO_CHECKER and spec.checker not in CHECKERS:
            raise ConfigError(
                f"{key}.checker: unknown checker {spec.checker!r} (known: "
                f"{', '.join([NO_CHECKER, *CHECKERS])})"
            )
        if spec.checker != NO_CHECKER and not spec.checksum:
            raise ConfigError(
                f"{key}.checksum: checker {spec.checker} needs the signal that holds the checksum"
            )
        if spec.rate_hz is not None and spec.rate_hz <= 0:
            raise ConfigError(f"{key}.rate_hz: must be > 0, got {spec.rate_hz}")


def _check_brake_inputs(ins: Inputs) -> None:
    """The brake request's bindings: one message, its braking target only beside a
    request (an observe-only profile may bind them: they are read, nothing is sent)."""
    request = [b for b in (ins.brake_torque, ins.brake_decel) if b is not None]
    braking = {
        "brake_torque": ins.brake_torque,
        "brake_decel": ins.brake_decel,
        "brake_slip_target": ins.brake_slip_target,
        "regen_limit": ins.regen_limit,
    }
    if not request:
        if ins.brake_slip_target is not None:
            raise ConfigError(
                "inputs.brake_slip_target: needs a brake request "
                "(inputs.brake_decel or inputs.brake_torque)"
            )
        return
    message = request[0].message
    for key in ("brake_torque", "brake_decel", "brake_slip_target"):
        b = braking[key]
        if b is not None and b.message != message:
            raise ConfigError(
                f"inputs.{key}: must be in the brake request's message {message}, not {b.message}"
            )


def profile_from_dict(data: object, source: str = "<dict>") -> VehicleProfile:
    """Build and validate a profile from a plain mapping; errors name ``source`` and key."""
    try:
        profile = build_dataclass(VehicleProfile, data, "")
        _validate(profile)
    except (ConfigError, TypeError) as exc:
        raise ConfigError(f"{source}: {exc}") from None
    return profile


#: Longest chain of ``extends:`` a profile may have.
MAX_EXTENDS_DEPTH = 8


def _merged(parent: dict[str, Any], child: dict[str, Any]) -> dict[str, Any]:
    """``child`` over ``parent``: mappings merge key by key, anything else (lists too) is
    replaced; a ``null`` in the child removes the parent's key (its default applies)."""
    out = dict(parent)
    for key, value in child.items():
        if value is None:
            out.pop(key, None)
        elif isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merged(out[key], value)
        else:
            out[key] = value
    return out


def read_profile_data(path: Path, _chain: tuple[Path, ...] = ()) -> dict[str, Any]:
    """A profile file's mapping with its ``extends:`` resolved.

    ``extends: FILE`` (relative to the profile's folder) takes another profile as the
    base: a model year from its sibling, the four wheel bindings written once. The file's
    own keys go over the base's (:func:`_merged`); a ``dbc:`` the base names stays
    relative to the base's folder. A missing base, a cycle and a chain longer than
    :data:`MAX_EXTENDS_DEPTH` are :class:`ConfigError` naming the files."""
    data = read_yaml(path)
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: a profile is a mapping of keys, got {type(data).__name__}")
    base_name = data.pop("extends", None)
    if base_name is None:
        return data
    if not isinstance(base_name, str) or not base_name:
        raise ConfigError(f"{path}: extends: the path of a profile file, got {base_name!r}")
    base = path.parent / base_name
    chain = (*_chain, path.resolve())
    if base.resolve() in chain:
        names = " -> ".join(str(p) for p in (*chain, base.resolve()))
        raise ConfigError(f"{path}: extends: {base_name}: a cycle ({names})")
    if len(chain) > MAX_EXTENDS_DEPTH:
        raise ConfigError(f"{path}: extends: more than {MAX_EXTENDS_DEPTH} profiles deep")
    if not base.is_file():
        raise ConfigError(f"{path}: extends: {base_name}: no such profile file ({base})")
    parent = read_profile_data(base, chain)
    if isinstance(parent.get("dbc"), str) and "dbc" not in data:
        # the base's dbc is relative to the base's folder: make it relative to this one's
        parent["dbc"] = os.path.relpath(base.parent / parent["dbc"], path.parent)
    return _merged(parent, data)


def load_profile(path: str | Path | None = None) -> VehicleProfile:
    """Load a profile file (its ``extends:`` resolved); ``None`` gives the packaged FPEV4
    profile."""
    path = Path(path) if path is not None else DEFAULT_PROFILE
    return profile_from_dict(read_profile_data(path), str(path))


def profile_dbc(profile: VehicleProfile, path: str | Path | None) -> Path | None:
    """The DBC a profile names, resolved against the profile file's folder (None: the
    packaged fpev4.dbc)."""
    if profile.dbc is None:
        return None
    base = Path(path).parent if path is not None else DEFAULT_PROFILE.parent
    return base / profile.dbc


@dataclass(frozen=True)
class KeyChange:
    """One configuration key a profile set: its value before and after, and whether the
    change loosens a safety limit (allowed by ``service.profile_may_loosen``)."""

    key: str
    old: Any
    new: Any
    loosens: bool = False


def _value(data: dict, key: str) -> Any:
    for part in key.split("."):
        data = data[part]
    return data


def _loosens(key: str, old: Any, new: Any) -> bool:
    way = LIMITS[key]
    return bool(new > old if way == "up" else new < old if way == "down" else old and not new)


def apply_profile_config(
    cfg: Config, profile: VehicleProfile, source: str
) -> tuple[Config, list[KeyChange]]:
    """``cfg`` with the profile's ``config`` keys applied, and what each changed.

    A profile describes the car: it may set the keys of
    :data:`~fpev_can.config.PROFILE_SECTIONS` and tighten any safety limit of
    :data:`~fpev_can.config.LIMITS`; loosening a limit needs the operator's consent in
    ``cfg`` (``service.profile_may_loosen``), every other key is the operator's.
    :class:`ConfigError` names the profile, the key, and the values."""
    where = f"{source}: config"
    result = with_overrides(cfg, profile.config, where)
    before, after = to_dict(cfg), to_dict(result)
    changes = []
    for key in profile.config:
        old, new = _value(before, key), _value(after, key)
        if key not in LIMITS and key.split(".")[0] not in PROFILE_SECTIONS:
            raise ConfigError(
                f"{where}: {key}: not the car's to set (a profile may set the keys of "
                f"{', '.join(PROFILE_SECTIONS)} and tighten the safety limits); set it in "
                "the operator's configuration"
            )
        loosens = key in LIMITS and _loosens(key, old, new)
        if loosens and key not in cfg.service.profile_may_loosen:
            raise ConfigError(
                f"{where}: {key}: {old!r} -> {new!r} loosens a safety limit, which a "
                "profile may only tighten; the operator's configuration can allow it "
                f"with service.profile_may_loosen: [{key}]"
            )
        changes.append(KeyChange(key, old, new, loosens))
    return result, changes
