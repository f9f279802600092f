"""A profile's bindings resolved against one DBC: what each is, where it sits, its factor.

:func:`resolve_binding` resolves one :class:`~fpev_can.vehicles.profile.Binding` (message,
signal, unit, factor to SI) into a :class:`Bound`; the protocol
(:class:`fpev_can.nodes.protocol.Protocol`) does it for each binding at start-up, and
``fpev-can vehicle check`` for every binding of a profile, reporting each failure
(:mod:`fpev_can.nodes.profile_check`). :class:`TxMessage` is one message a node sends:
a value template and the guard that seals it.
"""

from __future__ import annotations

from dataclasses import dataclass

from fpev_can.canbus.codec import Codec, MessageCodec, Value
from fpev_can.errors import DbcError
from fpev_can.vehicles.integrity import FrameGuard
from fpev_can.vehicles.profile import SURFACE_SPEED_UNITS, UNITS, Binding, canonical_unit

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
