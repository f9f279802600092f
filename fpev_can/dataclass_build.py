"""Frozen dataclasses built from plain data (YAML): the checks behind every config file.

:func:`build_dataclass` checks each key against the dataclass's fields, each value
against the field's type (unions, literals, tuples, mappings, nested dataclasses, bool,
int, float, str) and its range (``field(metadata={"min": ..., "max": ...})``, see
:func:`fpev_can.config.num`), and raises :class:`~fpev_can.errors.ConfigError` naming
the dotted key.
"""

from __future__ import annotations

import dataclasses
import functools
import re
import types
import typing
from typing import Any, Literal

from fpev_can.errors import ConfigError

_FLOAT_RE = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?")


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp))


def _convert(tp: Any, value: Any, where: str) -> Any:
    """Check ``value`` against type ``tp`` and convert it; raise with ``where`` on error."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(arg, value, where)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(errors[0] if errors else f"{where}: unexpected value {value!r}")
    if origin is Literal:
        allowed = typing.get_args(tp)
        if value not in allowed:
            raise ConfigError(
                f"{where}: must be one of {', '.join(map(repr, allowed))}, got {value!r}"
            )
        return value
    if origin is tuple:
        (item,) = typing.get_args(tp)[:1]
        if not isinstance(value, list):
            raise ConfigError(f"{where}: must be a list, got {type(value).__name__}")
        return tuple(_convert(item, v, f"{where}[{i}]") for i, v in enumerate(value))
    if origin is dict:
        _, val_tp = typing.get_args(tp)
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: must be a mapping, got {type(value).__name__}")
        return {str(k): _convert(val_tp, v, f"{where}.{k}") for k, v in value.items()}
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        return build_dataclass(tp, value, where)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: must be true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: must be an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, str) and _FLOAT_RE.fullmatch(value.strip()):
            value = float(value)  # PyYAML (YAML 1.1) reads 2.0e5 as a string
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: must be a number, got {value!r}")
        if value != value or value in (float("inf"), float("-inf")):
            raise ConfigError(f"{where}: must be finite, got {value!r}")
        try:
            return float(value)
        except OverflowError:  # an integer of hundreds of digits
            raise ConfigError(
                f"{where}: must be a finite number, got an integer of {len(str(abs(value)))} digits"
            ) from None
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: must be a string, got {value!r}")
        return value
    raise ConfigError(f"{where}: unsupported type {_type_name(tp)}")


def _check_range(f: dataclasses.Field, value: Any, where: str) -> None:
    meta = f.metadata
    if value is None or not meta:
        return
    lo, hi = meta.get("min"), meta.get("max")
    shown = (
        f"an integer of {len(str(abs(value)))} digits"
        if isinstance(value, int) and abs(value) >= 10**20
        else repr(value)
    )
    if lo is not None and (value <= lo if meta.get("lo_open") else value < lo):
        raise ConfigError(
            f"{where}: must be {'>' if meta.get('lo_open') else '>='} {lo}, got {shown}"
        )
    if hi is not None and (value >= hi if meta.get("hi_open") else value > hi):
        raise ConfigError(
            f"{where}: must be {'<' if meta.get('hi_open') else '<='} {hi}, got {shown}"
        )


@functools.cache
def _schema(cls: type) -> tuple[dict[str, Any], dict[str, dataclasses.Field]]:
    """Type hints and fields of a config dataclass (resolving hints is slow: cached)."""
    return typing.get_type_hints(cls), {f.name: f for f in dataclasses.fields(cls)}


def build_dataclass(cls: type, data: Any, where: str) -> Any:
    """``cls`` built from plain data (a mapping, as YAML gives it): every key known, every
    value of its field's type and in its range; :class:`ConfigError` names the dotted key
    under ``where`` (the top level if empty) on the first failure."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{where or 'top level'}: must be a mapping, got {type(data).__name__}")
    hints, fields = _schema(cls)
    unknown = sorted(set(data) - set(fields))
    if unknown:
        prefix = f"{where}." if where else ""
        raise ConfigError(f"{prefix}{unknown[0]}: unknown key (known: {', '.join(fields)})")
    kwargs = {}
    for name, value in data.items():
        key = f"{where}.{name}" if where else name
        converted = _convert(hints[name], value, key)
        _check_range(fields[name], converted, key)
        kwargs[name] = converted
    return cls(**kwargs)
