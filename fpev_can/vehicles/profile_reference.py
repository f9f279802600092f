"""The vehicle profile reference: every key with type, default, unit, an example, meaning.

Built from the dataclasses of :mod:`fpev_can.vehicles.profile` (their fields give key,
type and default; :data:`MEANINGS` the meaning, one entry per key, which
``tests/test_profile_reference.py`` requires of every field), the units from
:data:`~fpev_can.vehicles.profile.UNITS` by each binding's quantity, the examples from
the shipped profiles. ``fpev-can vehicle reference`` prints it; ``docs/profile.md`` is
that output.
"""

from __future__ import annotations

import dataclasses
import json
import typing
from dataclasses import dataclass
from typing import Any

from fpev_can.config_reference import type_text
from fpev_can.inputfiles import read_yaml
from fpev_can.vehicles.profile import DEFAULT_PROFILE, UNITS, Binding, VehicleProfile

#: Binding key -> the quantity of :data:`UNITS` its value is.
QUANTITIES = {
    "inputs.wheels.<W>.position": "position",
    "inputs.wheels.<W>.motor_position": "position",
    "inputs.wheels.<W>.speed": "wheel_speed",
    "inputs.accel_x": "acceleration",
    "inputs.accel_y": "acceleration",
    "inputs.yaw_rate": "yaw_rate",
    "inputs.driver_torque": "torque",
    "inputs.slip_target": "ratio",
    "inputs.enable": "count",
    "inputs.reference_speed": "speed",
    "outputs.torque.<W>": "torque",
    "outputs.mode[i]": "count",
    "outputs.speed_estimate": "speed",
    "outputs.state": "count",
    "outputs.faults": "count",
    "outputs.faults_ext": "count",
    "outputs.deadline_misses": "count",
    "outputs.slip.<W>": "ratio",
    "inputs.brake_torque": "torque",
    "inputs.brake_decel": "acceleration",
    "inputs.brake_slip_target": "ratio",
    "inputs.regen_limit": "torque",
    "outputs.friction.<W>": "torque",
    "outputs.slip_target.<W>": "ratio",
    "outputs.target_source.<W>": "count",
    "outputs.peak_slip.<W>": "ratio",
    "outputs.peak_mu.<W>": "ratio",
}

#: Key -> meaning. ``<W>``: a wheel (FL, FR, RL, RR); ``<MESSAGE>``: a DBC message name.
MEANINGS = {
    "extends": "another profile file (relative to this one) this one goes over: mappings "
    "merge key by key, lists are replaced, `null` removes the base's key",
    "name": "the car's name, in reports",
    "dbc": "the DBC, relative to the profile file (absent: the packaged fpev4.dbc)",
    "dbc_strict": "false: load a DBC whose signals overlap (cantools strict=False)",
    "wheels": "the wheels the car has, in the order of every per-wheel list",
    "driven": "the wheels that get torque (the others are measured only)",
    "inputs": "what the service reads",
    "outputs": "what the service sends (no torque at all: observe only)",
    "inputs.wheels.<W>": "how wheel W's motion is measured: one of position or speed",
    "inputs.wheels.<W>.position": "an n-bit load-side position (raw counts mod 2^n; n is "
    "the signal's length and must equal encoders.load_bits)",
    "inputs.wheels.<W>.motor_position": "a motor-side position behind the gear, beside "
    "position: the load/motor cross-check and its fallback (LOAD_ENC)",
    "inputs.wheels.<W>.speed": "a wheel-speed signal at its message's rate (a surface "
    "speed is divided by vehicle.tire_radius_m)",
    "inputs.wheels.<W>.cutoff_hz": "the differentiator's cutoff for this source "
    "(absent: estimator.cutoff_hz); below half its sample rate",
    "inputs.accel_x": "longitudinal acceleration, positive forward (`scale: -1` for a "
    "sensor that counts backward)",
    "inputs.accel_y": "lateral acceleration (the simulated vehicle fills it in)",
    "inputs.yaw_rate": "yaw rate (the simulated vehicle fills it in)",
    "inputs.driver_torque": "the driver's torque request (required unless observe only)",
    "inputs.slip_target": "the slip target, in the driver request's message (absent: "
    "controller.slip_target)",
    "inputs.enable": "slip control on/off, in the driver request's message (absent: on)",
    "inputs.reference_speed": "the car's own speed, for comparison only (replay's speed_ref_*)",
    "inputs.brake_torque": "the driver's brake request as a torque per wheel (N m, >= 0; "
    "one of brake_torque or brake_decel)",
    "inputs.brake_decel": "the driver's brake request as a deceleration (m/s^2, >= 0; one of "
    "brake_torque or brake_decel)",
    "inputs.brake_slip_target": "the braking slip target, in the brake request's message "
    "(0: none; absent: controller.brake_slip_target or the adaptive target)",
    "inputs.regen_limit": "the battery's regenerative torque limit per wheel (N m; absent: "
    "none; lost or not yet received: 0)",
    "outputs.torque.<W>": "the torque command of driven wheel W (none at all: observe only)",
    "outputs.mode[i]": "the mode beside the torque, one per torque message",
    "outputs.speed_estimate": "the speed estimate",
    "outputs.state": "the controller state (0..4)",
    "outputs.faults": "the fault word (16 bits)",
    "outputs.faults_ext": "the fault bits above 15",
    "outputs.deadline_misses": "the count of cycles that ran at their deadline",
    "outputs.slip.<W>": "wheel W's slip estimate",
    "outputs.friction.<W>": "the friction brake torque request of wheel W (N m, a "
    "magnitude; absent: the service commands no friction brake)",
    "outputs.slip_target.<W>": "the slip target wheel W is held at (negative in braking)",
    "outputs.target_source.<W>": "where that target comes from: 0 fixed, 1 adaptive, 2 requested",
    "outputs.peak_slip.<W>": "the adaptive target's estimate of wheel W's peak-friction slip",
    "outputs.peak_mu.<W>": "the adaptive target's estimate of wheel W's peak friction",
    "integrity": "checksum and counter of every message not in `messages`",
    "integrity.checker": "the checksum: crc8_j1850, toyota, honda or none",
    "integrity.checksum": "the signal that holds the checksum (of the checker's width)",
    "integrity.counter": "the rolling counter signal (1 to 16 bits; null: none)",
    "integrity.rate_hz": "the message rate (absent: GenMsgCycleTime, else every cycle)",
    "messages.<MESSAGE>": "integrity and rate of one message, over `integrity`",
    "messages.<MESSAGE>.checker": "as integrity.checker, for this message",
    "messages.<MESSAGE>.checksum": "as integrity.checksum, for this message",
    "messages.<MESSAGE>.counter": "as integrity.counter, for this message",
    "messages.<MESSAGE>.rate_hz": "this message's rate, over its GenMsgCycleTime",
    "config": "configuration keys the car needs, dotted (`vehicle.tire_radius_m: 0.362`): "
    "the car's sections and tighter safety limits only (docs/config.md, column profile)",
}

#: The fields of a binding (every binding key above is one).
BINDING_MEANINGS = {
    "message": "the DBC message",
    "signal": "the signal in it",
    "unit": "its unit (absent: the DBC's; any common spelling: kph is km/h)",
    "scale": "a factor on the value (-1 flips a sign convention; not 0)",
}

_PLACEHOLDER = {
    "wheels": "<W>",
    "torque": "<W>",
    "slip": "<W>",
    "friction": "<W>",
    "slip_target": "<W>",
    "target_source": "<W>",
    "peak_slip": "<W>",
    "peak_mu": "<W>",
    "messages": "<MESSAGE>",
}


@dataclass(frozen=True)
class ProfileKey:
    """One row of the reference."""

    key: str
    type: str
    default: str
    unit: str
    example: str
    meaning: str


#: The types the reference has a word of its own for.
_TYPE_NAMES = {Binding: "binding"}


def _inner(tp: Any) -> type | None:
    """The dataclass a field holds (``X | None``, ``dict[str, X]``, ``tuple[X, ...]``)."""
    for candidate in (tp, *typing.get_args(tp)):
        if isinstance(candidate, type) and dataclasses.is_dataclass(candidate):
            return candidate
    return None


def _default(value: Any) -> str:
    if dataclasses.is_dataclass(value) or value in ({}, ()):
        return ""
    return json.dumps(list(value) if isinstance(value, tuple) else value)


def _examples() -> list[dict[str, Any]]:
    return [read_yaml(p) or {} for p in sorted(DEFAULT_PROFILE.parent.glob("*.yaml"))]


def _example(key: str, shipped: list[dict[str, Any]]) -> str:
    """The first value the shipped profiles give ``key`` (placeholders: any name)."""
    for data in shipped:
        nodes: list[Any] = [data]
        for part in key.replace("[i]", ".[i]").split("."):
            nxt: list[Any] = []
            for node in nodes:
                if part == "[i]" and isinstance(node, list):
                    nxt += node
                elif part.startswith("<") and isinstance(node, dict):
                    nxt += list(node.values())
                elif isinstance(node, dict) and part in node:
                    nxt.append(node[part])
            nodes = nxt
        if nodes:
            return json.dumps(nodes[0], separators=(", ", ": "))
    return ""


def _rows(cls: type, prefix: str, shipped: list[dict[str, Any]]) -> list[ProfileKey]:
    rows: list[ProfileKey] = []
    hints = typing.get_type_hints(cls)
    instance = cls()
    for f in dataclasses.fields(cls):
        tp, key = hints[f.name], f"{prefix}{f.name}"
        inner = _inner(tp)
        if typing.get_origin(tp) is dict:
            key += f".{_PLACEHOLDER.get(f.name, '<key>')}" if inner is not None else ""
        elif typing.get_origin(tp) is tuple and inner is not None:
            key += "[i]"
        quantity = QUANTITIES.get(key)
        unit = ", ".join(u or "(none)" for u in UNITS[quantity]) if quantity else ""
        if inner is None or inner is Binding:
            rows.append(
                ProfileKey(
                    key,
                    type_text(tp if inner is None else inner, _TYPE_NAMES),
                    _default(getattr(instance, f.name)),
                    unit,
                    _example(key, shipped),
                    MEANINGS.get(key, ""),
                )
            )
        else:
            rows.append(ProfileKey(key, inner.__name__, "", "", "", MEANINGS.get(key, "")))
            rows += _rows(inner, f"{key}.", shipped)
    return rows


def reference() -> list[ProfileKey]:
    """Every key of a vehicle profile, depth first, ``extends`` first."""
    shipped = _examples()
    first = ProfileKey("extends", "str", "", "", _example("extends", shipped), MEANINGS["extends"])
    return [first, *_rows(VehicleProfile, "", shipped)]


def reference_markdown() -> str:
    """The reference as Markdown (what ``docs/profile.md`` holds)."""
    lines = [
        "# Vehicle profile reference",
        "",
        (
            "Generated by `fpev-can vehicle reference` from `fpev_can/vehicles/profile.py`; "
            "`tests/test_profile_reference.py` keeps this file equal to it. A profile is a "
            "YAML file (`--vehicle FILE`); the README's section 'Your car' is the short "
            "version, `fpev-can vehicle check --vehicle FILE [LOG]` checks one. Examples "
            "are from the shipped profiles (`configs/vehicles/`). `<W>` is a wheel (FL, FR, "
            "RL, RR), `<MESSAGE>` a DBC message name."
        ),
        "",
        "| key | type | default | unit | example | meaning |",
        "|---|---|---|---|---|---|",
    ]
    for row in reference():
        cells = (f"`{row.key}`", row.type, row.default, row.unit, row.example, row.meaning)
        lines.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    lines += [
        "",
        "## A binding",
        "",
        (
            "Every key of type binding is a mapping of these; the service's value is the "
            "DBC's physical value times the unit's factor to SI times `scale`."
        ),
        "",
        "| key | type | default | meaning |",
        "|---|---|---|---|",
    ]
    hints = typing.get_type_hints(Binding)
    for f in dataclasses.fields(Binding):
        default = _default(getattr(Binding(), f.name))
        lines.append(
            f"| `{f.name}` | {type_text(hints[f.name], _TYPE_NAMES).replace('|', chr(92) + '|')} | "
            f"{default} | {BINDING_MEANINGS[f.name]} |"
        )
    return "\n".join(lines) + "\n"
