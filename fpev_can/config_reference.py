"""The configuration reference: every key with type, unit, default, range, users, meaning.

Built from the dataclasses of :mod:`fpev_can.config` (their field metadata holds range
and meaning), so it cannot drift from what :func:`~fpev_can.config.load_config` accepts.
``fpev-can config reference`` prints it; ``docs/config.md`` is that output.
"""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from dataclasses import dataclass
from typing import Any, Literal

from fpev_can.config import LIMITS, PROFILE_SECTIONS, Config, to_dict

#: Commands whose controller side reads a key (estimator, controller, receive path; the
#: monitor runs the replay's station on what it hears).
CONTROLLER_SIDE = ("run", "demo", "replay", "paper", "sweep", "bench", "study", "monitor")
#: Commands whose simulated vehicle reads a key (plant, sensors, scenario).
VEHICLE_SIDE = ("sim", "demo", "paper", "sweep", "bench", "study")
BOTH = ("run", "sim", "demo", "replay", "paper", "sweep", "bench", "study", "monitor")
_SECTION_USERS = {
    "name": BOTH,
    "vehicle": VEHICLE_SIDE,
    "drivetrain": VEHICLE_SIDE,
    "encoders": BOTH,
    "accelerometer": VEHICLE_SIDE,
    "tire": VEHICLE_SIDE,
    "estimator": CONTROLLER_SIDE,
    "controller": CONTROLLER_SIDE,
    "brake": BOTH,
    "adaptive_target": CONTROLLER_SIDE,
    "simulation": VEHICLE_SIDE,
    "scenario": ("sim", "demo", "paper", "sweep", "bench"),  # the study sets its own
    "bus": ("run", "sim", "monitor"),
    "service": ("run", "demo", "replay", "bench", "monitor"),
}
#: Keys both sides read, or that only some commands of a side read.
_KEY_USERS = {
    "vehicle.mass_kg": BOTH,
    "vehicle.wheel_inertia_kgm2": BOTH,
    "vehicle.tire_radius_m": BOTH,
    "vehicle.wheels": BOTH,
    "vehicle.gravity_mps2": BOTH,  # the adaptive target's normal load too
    "drivetrain.gear_ratio": BOTH,
    "drivetrain.stiffness_nm_per_rad": BOTH,
    "drivetrain.backlash_rad": BOTH,
    "tire.slip_speed_floor_mps": BOTH,
    "scenario.initial_speed_mps": ("run", "sim", "demo", "replay", "paper", "sweep", "bench"),
    "estimator.sample_time_s": BOTH,
    "bus.dbc": ("run", "sim", "demo", "replay", "bench", "monitor"),
    # the controller node's own (run; demo's in lockstep; bench's two-process loop runs
    # `fpev-can run`)
    "service.deadline_s": ("run", "bench"),
    "service.lockstep_deadline_s": ("run", "demo"),
    "service.reconnect_min_s": ("run", "demo", "bench"),
    "service.reconnect_max_s": ("run", "demo", "bench"),
    "service.realtime": ("run", "bench"),
    "service.rt_priority": ("run", "sim", "bench"),
    "service.cpu": ("run", "bench"),
}
#: Units by the end of the key's name, longest first.
_UNITS = (
    ("_nms_per_rad", "N m s/rad"),
    ("_nm_per_rad", "N m/rad"),
    ("_nm_per_s", "N m/s"),
    ("_per_s", "1/s"),
    ("_kgm2", "kg m²"),
    ("_kgm3", "kg/m³"),
    ("_mps2", "m/s²"),
    ("_radps2", "rad/s²"),
    ("_radps", "rad/s"),
    ("_mps", "m/s"),
    ("_rad", "rad"),
    ("_nm", "N m"),
    ("_m2", "m²"),
    ("_kg", "kg"),
    ("_hz", "Hz"),
    ("_bits", "bit"),
    ("_cycles", "cycles"),
    ("bitrate", "bit/s"),
    ("_s", "s"),
    ("_m", "m"),
    ("slip_target", "1"),
)


@dataclass(frozen=True)
class KeyDoc:
    """One configuration key as the reference shows it."""

    key: str
    type: str
    unit: str
    default: str
    range: str
    users: tuple[str, ...]
    doc: str
    #: What a vehicle profile's ``config:`` may do with it (empty: nothing).
    profile: str = ""


def type_text(tp: Any, names: typing.Mapping[Any, str] | None = None) -> str:
    """A field's type as a reference table gives it (``float | null``, ``list of str``,
    ``mapping of name to ...``); ``names`` spells the types it has a word for."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        return " | ".join(type_text(a, names) for a in args)
    if origin is Literal:
        return " | ".join(repr(a) for a in args)
    if origin is tuple:
        return f"list of {type_text(args[0], names)}"
    if origin is dict:
        return f"mapping of name to {type_text(args[1], names)}"
    if tp is type(None):
        return "null"
    if names and tp in names:
        return names[tp]
    return getattr(tp, "__name__", str(tp))


def unit_of(key: str) -> str:
    """The unit a configuration key's name gives (``..._hz``: Hz; ``""``: none)."""
    name = key.rsplit(".", 1)[-1]
    for suffix, unit in _UNITS:
        if name.endswith(suffix):
            return unit
    return ""


def _range_text(meta: typing.Mapping[str, Any]) -> str:
    lo, hi = meta.get("min"), meta.get("max")
    lo_open, hi_open = meta.get("lo_open"), meta.get("hi_open")
    if lo is None and hi is None:
        return ""
    if lo is None:
        return f"{'<' if hi_open else '<='} {hi:g}"
    if hi is None:
        return f"{'>' if lo_open else '>='} {lo:g}"
    return f"{'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"


def _default_text(value: Any) -> str:
    return json.dumps(to_dict(value), separators=(", ", ": "))


def _users(key: str) -> tuple[str, ...]:
    base = key.split("[")[0].split(".<")[0]
    for candidate in (base, base.split(".")[0]):
        if candidate in _KEY_USERS:
            return _KEY_USERS[candidate]
    return _SECTION_USERS[base.split(".")[0]]


_TIGHTER = {"up": "lower only", "down": "higher only", "off": "true only"}


def _profile_text(key: str) -> str:
    """What a vehicle profile may do with ``key``: set it, tighten it, or nothing."""
    if key in LIMITS:
        return _TIGHTER[LIMITS[key]]
    return "yes" if key.split(".")[0] in PROFILE_SECTIONS else ""


def reference(cls: type = Config, prefix: str = "", default: Any = None) -> list[KeyDoc]:
    """Every key of ``cls`` (the whole configuration by default), depth first."""
    rows: list[KeyDoc] = []
    hints = typing.get_type_hints(cls)
    instance = default if default is not None else cls()
    for f in dataclasses.fields(cls):
        tp, key = hints[f.name], f"{prefix}{f.name}"
        value = getattr(instance, f.name)
        if isinstance(tp, type) and dataclasses.is_dataclass(tp):
            rows += reference(tp, f"{key}.", value)
            continue
        rows.append(
            KeyDoc(
                key,
                type_text(tp),
                unit_of(key),
                _default_text(value),
                _range_text(f.metadata),
                _users(key),
                f.metadata.get("doc", ""),
                _profile_text(key),
            )
        )
        origin, args = typing.get_origin(tp), typing.get_args(tp)
        if origin is tuple and isinstance(args[0], type) and dataclasses.is_dataclass(args[0]):
            rows += reference(args[0], f"{key}[].", args[0]())
        elif origin is dict and isinstance(args[1], type) and dataclasses.is_dataclass(args[1]):
            rows += reference(args[1], f"{key}.<name>.", args[1]())
    return rows


def section_docs(cls: type = Config) -> dict[str, str]:
    """The first docstring line of each section, by section name."""
    hints = typing.get_type_hints(cls)
    return {
        f.name: (hints[f.name].__doc__ or "").strip().splitlines()[0]
        for f in dataclasses.fields(cls)
        if dataclasses.is_dataclass(hints[f.name])
    }


def reference_markdown() -> str:
    """The reference as Markdown: a table per section (what ``docs/config.md`` holds)."""
    lines = [
        "# Configuration reference",
        "",
        (
            "Generated by `fpev-can config reference` from `fpev_can/config.py`; "
            "`tests/test_config_reference.py` keeps this file equal to it. Units are SI; "
            "ranges are intervals (`(` open, `[` closed). `fpev-can config show "
            "[--config F] [--vehicle F]` prints the effective configuration with every "
            'key (and the vehicle profile\'s, as a second YAML document). "profile": what '
            "a vehicle profile's `config:` may do with the key: set it (yes), only "
            "tighten a safety limit (lower, higher or true only; "
            "`service.profile_may_loosen` lets it loosen the limits it names), or "
            "nothing (empty: the operator's configuration sets it)."
        ),
        "",
    ]
    docs = section_docs()
    section = None
    for row in reference():
        top = row.key.split(".")[0] if "." in row.key else ""
        if top != section:
            section = top
            if top:
                lines += ["", f"## {top}", "", docs.get(top, ""), ""]
            lines += [
                "| key | type | unit | default | range | used by | profile | meaning |",
                "|---|---|---|---|---|---|---|---|",
            ]
        cells = (
            f"`{row.key}`",
            row.type,
            row.unit,
            f"`{row.default}`",
            row.range,
            ", ".join(row.users),
            row.profile,
            row.doc,
        )
        lines.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    return "\n".join(lines) + "\n"
