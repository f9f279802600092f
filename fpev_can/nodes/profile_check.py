"""A vehicle profile checked before the car moves: every start-up check at once, and what
a log of the car says about the profile (``fpev-can vehicle check``).

:func:`check_startup` runs what ``run`` runs at start-up (:func:`~fpev_can.nodes.setup.
load_protocol`) but collects the failures instead of stopping at the first: the
profile's keys and types section by section, each ``config:`` key, every binding against
the DBC (:func:`~fpev_can.vehicles.bound.resolve_binding`), each message's integrity, then
the whole protocol (ranges, rates, encodings), going on past each wheel's cutoff. Each
:class:`Finding` names its profile key and the fix.

:mod:`fpev_can.nodes.log_check` reads a log of the car against the profile.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from fpev_can.canbus.codec import Codec
from fpev_can.config import Config
from fpev_can.dataclass_build import build_dataclass
from fpev_can.errors import ConfigError, DbcError, FpevError
from fpev_can.nodes.setup import dbc_choice
from fpev_can.vehicles.bound import BindingError, profile_bindings, resolve_binding
from fpev_can.vehicles.integrity import FrameGuard
from fpev_can.vehicles.profile import (
    DEFAULT_PROFILE,
    Binding,
    Inputs,
    MessageSpec,
    Outputs,
    VehicleProfile,
    WheelSource,
    apply_profile_config,
    profile_from_dict,
    read_profile_data,
)
from fpev_can.vehicles.protocol import Protocol

ERROR, WARNING, INFO = "error", "warning", "info"


@dataclass(frozen=True)
class Finding:
    """One result: its level, the profile key it is about, what is wrong and the fix."""

    level: str
    key: str
    message: str
    fix: str = ""

    def __str__(self) -> str:
        fix = f" -> {self.fix}" if self.fix else ""
        return f"{self.level}: {self.key}: {self.message}{fix}"


@dataclass
class StartupCheck:
    """What :func:`check_startup` found: the protocol (None if it cannot be built), the
    configuration with the profile applied, and the findings."""

    protocol: Protocol | None
    cfg: Config
    profile: VehicleProfile | None
    dbc: str
    findings: list[Finding] = field(default_factory=list)

    @property
    def errors(self) -> list[Finding]:
        return [f for f in self.findings if f.level == ERROR]


#: "<file>: <key>: <message>" of a ConfigError/DbcError, the key a dotted profile key.
_KEYED = re.compile(r"^(?:.*?\.ya?ml: )?(?:config: )?([A-Za-z_][\w.\[\]]*): (.*)$", re.S)


def _finding(exc: Exception, default_key: str, fix: str = "") -> Finding:
    text = str(exc)
    dbc = re.search(r" \(DBC: [^)]*\)$", text)
    if dbc:
        text = text[: dbc.start()]
    m = _KEYED.match(text)
    key, message = (m.group(1), m.group(2)) if m else (default_key, text)
    return Finding(ERROR, key, message, fix or _fix_for(message))


def _fix_for(message: str) -> str:
    """A short fix for the common failures, from the message."""
    if "unknown key" in message:
        return "remove or correct the key (the known ones are listed)"
    if message.startswith("missing signal"):
        return "bind one of the message's signals listed"
    if message.startswith("missing message"):
        return "bind a message of the DBC (fpev-can dbc-report lists them)"
    if "not a unit of" in message or "the profile says" in message:
        return "give the unit the DBC's signal is in, or leave unit out"
    if "cutoff" in message and "set inputs" not in message:
        return "lower the cutoff"
    return ""


def _profile_pieces(data: dict[str, Any]) -> list[tuple[str, type, Any]]:
    """(key, dataclass, data) of each section of a profile mapping, built on its own so that
    every wrong key or type is found, not only the first."""
    pieces: list[tuple[str, type, Any]] = []
    simple = {k: v for k, v in data.items() if k not in ("inputs", "outputs", "messages")}
    pieces.append(("", VehicleProfile, simple))
    for section, cls in (("inputs", Inputs), ("outputs", Outputs)):
        value = data.get(section)
        if not isinstance(value, dict):
            pieces.append((section, cls, value))
            continue
        for k, v in value.items():
            if section == "inputs" and k == "wheels" and isinstance(v, dict):
                pieces += [(f"inputs.wheels.{w}", WheelSource, src) for w, src in v.items()]
            elif isinstance(v, dict) and k in ("torque", "slip"):
                pieces += [(f"{section}.{k}.{w}", Binding, b) for w, b in v.items()]
            else:
                pieces.append((section, cls, {k: v}))
    messages = data.get("messages")
    if isinstance(messages, dict):
        pieces += [(f"messages.{m}", MessageSpec, s) for m, s in messages.items()]
    elif messages is not None:
        pieces.append(("messages", VehicleProfile, {"messages": messages}))
    return pieces


def _binding_findings(codec: Codec, cfg: Config, profile: VehicleProfile) -> list[Finding]:
    found: list[Finding] = []
    guarded: set[str] = set()
    for key, b, quantity in profile_bindings(profile, profile.wheels[: cfg.vehicle.wheels]):
        try:
            bound = resolve_binding(codec, key, b, quantity, cfg.vehicle.tire_radius_m)
        except BindingError as exc:
            found.append(Finding(ERROR, exc.key, exc.reason, _fix_for(exc.reason)))
            continue
        if bound.mc.name in guarded:
            continue
        guarded.add(bound.mc.name)
        spec_key, spec = profile.spec(bound.mc.name)
        try:
            FrameGuard(bound.mc, spec.checker, spec.checksum, spec.counter)
        except DbcError as exc:
            found.append(Finding(ERROR, spec_key, str(exc)))
    found += [
        Finding(ERROR, f"messages.{name}", f"missing message {name}", "remove the entry")
        for name in profile.messages
        if name not in codec
    ]
    return found


def _apply_config(
    result: StartupCheck, cfg: Config, profile: VehicleProfile, source: str
) -> Config:
    """``cfg`` with each of the profile's config keys that applies; a finding per other."""
    for key, value in profile.config.items():
        try:
            cfg = apply_profile_config(cfg, replace(profile, config={key: value}), source)[0]
        except ConfigError as exc:
            found = _finding(exc, key)
            fix = "docs/config.md lists the keys" if "unknown key" in found.message else found.fix
            result.findings.append(replace(found, key=f"config.{key}", fix=fix))
    result.cfg = cfg
    return cfg


def check_startup(
    cfg: Config, vehicle: str | Path | None, dbc: str | Path | None = None
) -> StartupCheck:
    """Every start-up check of ``vehicle`` on ``cfg``, all failures collected."""
    path = Path(vehicle) if vehicle is not None else DEFAULT_PROFILE
    source = str(vehicle or DEFAULT_PROFILE.name)
    result = StartupCheck(None, cfg, None, "")
    try:
        data = read_profile_data(path)
    except FpevError as exc:
        result.findings.append(_finding(exc, "(file)"))
        return result
    try:
        profile = profile_from_dict(data, source)
    except ConfigError as exc:
        for key, cls, piece in _profile_pieces(data):
            try:
                build_dataclass(cls, piece, key)
            except (ConfigError, TypeError) as piece_exc:
                result.findings.append(_finding(piece_exc, key or "(top level)"))
        if not result.findings:  # every piece builds: the whole is what is wrong
            result.findings.append(_finding(exc, "(profile)"))
        try:  # the config keys still say what they would do
            profile = build_dataclass(VehicleProfile, {"config": data.get("config")}, "")
        except (ConfigError, TypeError):
            return result
        _apply_config(result, cfg, profile, source)
        return result
    result.profile = profile
    cfg = _apply_config(result, cfg, profile, source)
    dbc_path = dbc_choice(cfg, profile, dbc, vehicle)
    result.dbc = str(dbc_path or "packaged fpev4.dbc")
    try:
        codec = Codec.from_dbc(dbc_path, strict=profile.dbc_strict)
    except FpevError as exc:
        result.findings.append(Finding(ERROR, "dbc", str(exc), "give the path of a DBC that loads"))
        return result
    for entry in codec.dropped:
        result.findings.append(
            Finding(INFO, "dbc", f"orphan entry left out of the copy loaded, {entry}")
        )
    binding = _binding_findings(codec, cfg, profile)
    result.findings += binding
    if binding:
        return result
    # the whole protocol; past each wheel's cutoff (the one check that repeats per wheel)
    for _ in range(len(profile.wheels) + 1):
        try:
            result.protocol = Protocol(
                codec, cfg, source=result.dbc, profile=profile, profile_source=source
            )
            break
        except DbcError as exc:
            finding = _finding(exc, "(protocol)")
            result.findings.append(finding)
            m = re.fullmatch(r"inputs\.wheels\.(\w+)\.cutoff_hz", finding.key)
            if not m:
                break
            wheels = dict(profile.inputs.wheels)
            wheels[m.group(1)] = replace(wheels[m.group(1)], cutoff_hz=1e-3)
            profile = replace(profile, inputs=replace(profile.inputs, wheels=wheels))
    if result.errors:
        result.protocol = None
    return result
