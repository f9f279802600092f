"""The output check: every torque frame read back from its bytes before it is sent.

As panda checks what openpilot sends, the controller does not trust the encoder that
wrote a torque frame (:mod:`fpev_can.canbus.codec`, a table built from the DBC). Before a
frame leaves, :class:`TorqueOutputCheck` reads each bound torque signal and the mode
straight from the payload with :class:`SignalBits`, a second, independent reader: it
walks the signal's bits as the DBC format defines them (start bit, length, byte order,
sign) and applies scale, offset and the profile's factor. The decoded values must obey
the output rule (:func:`torque_window`):

* every torque finite and |T| <= ``controller.torque_max_nm``;
* T within the driver's window: today traction only, T <= max(D, 0) (D the request the
  cycle ran with, 0 when lost), plus half a step of the signal's grid (the encoder
  rounds to the nearest step) and a billionth of it (float rounding);
* exactly 0 on every wheel when the station is in safe stop or the frame's mode says so.

A frame that fails is not sent (:meth:`TorqueOutputCheck.check` names why); the station
then stays in safe stop. The reader is checked against cantools at start-up
(:func:`fpev_can.vehicles.protocol.check_encoding`), where the whole commandable range is encoded
and read back too.
"""

from __future__ import annotations

import math
from typing import Any

#: The mode value of the safe stop (``fpev_can.core.MODE_SAFE_STOP``; the protocol layer
#: does not import the core).
SAFE_STOP_MODE = 4


def torque_window(
    request: float, torque_max: float, respin_max: float = 0.0
) -> tuple[float, float]:
    """The torques (lo, hi) the output rule allows for the driver's ``request`` (not
    finite or not valid: pass 0), |T| <= torque_max: while the driver drives, traction
    never above the request; while the driver brakes (``request`` < 0), no braking beyond
    the request and no drive torque above ``respin_max`` (the re-spin cap, 0 by default).

    The one place of the rule's driver cap: :func:`fpev_can.safety.output_rule_violation`
    and :class:`TorqueOutputCheck` both use it."""
    if -math.inf < request < 0.0:
        lo = request if request > -torque_max else -torque_max
        return lo, respin_max if respin_max < torque_max else torque_max
    cap = request if 0.0 < request < math.inf else 0.0
    return -torque_max, cap if cap < torque_max else torque_max


def bit_positions(start: int, length: int, big_endian: bool) -> list[int]:
    """The payload bit (8 * byte + bit in byte) of each raw bit of a signal, least
    significant first, as the DBC format numbers them: a little-endian signal's start is
    its least significant bit and it runs up through the bytes; a big-endian (Motorola)
    signal's start is its most significant bit and it runs down through a byte, then on
    at bit 7 of the next byte."""
    if not big_endian:
        return [start + k for k in range(length)]
    msb_first: list[int] = []
    p = start
    for _ in range(length):
        msb_first.append(p)
        p = p - 1 if p % 8 else p + 15  # bit 0 of a byte: on to bit 7 of the next
    return msb_first[::-1]


class SignalBits:
    """One signal's field read from a payload, byte by byte: ``value(data)`` is the
    physical value times ``factor`` (the profile's unit and scale)."""

    __slots__ = (
        "pieces",
        "sign_bit",
        "scale",
        "offset",
        "factor",
        "positions",
        "half_step",
        "slack",
    )

    def __init__(
        self,
        start: int,
        length: int,
        big_endian: bool,
        signed: bool,
        scale: float,
        offset: float,
        factor: float,
    ) -> None:
        self.positions = bit_positions(start, length, big_endian)
        #: (byte, shift in the byte, mask, shift in the raw value) per run of bits: in
        #: either byte order the raw bits within one byte lie in ascending positions, so
        #: a run goes on to the byte's end (or the field's)
        self.pieces: list[tuple[int, int, int, int]] = []
        k = 0
        while k < length:
            first = self.positions[k]
            n = min(8 - first % 8, length - k)
            self.pieces.append((first // 8, first % 8, (1 << n) - 1, k))
            k += n
        self.sign_bit = 1 << (length - 1) if signed else 0
        self.scale, self.offset, self.factor = float(scale), float(offset), factor
        #: Half a raw step in the service's unit: what the encoder's rounding may add.
        self.half_step = abs(self.scale * factor) * 0.5
        #: Half a step and a billionth of it: a value rounded to exactly half a step comes
        #: back off by a few ulps (e.g. 5 Nm on a 2 Nm grid in kNm reads 6.000000000000005)
        self.slack = self.half_step * (1.0 + 1e-9)

    @classmethod
    def of(cls, signal: Any, factor: float = 1.0) -> SignalBits:
        """The reader of a cantools ``Signal``."""
        return cls(
            int(signal.start),
            int(signal.length),
            signal.byte_order == "big_endian",
            bool(signal.is_signed),
            signal.scale,
            signal.offset,
            factor,
        )

    def raw(self, data: bytes) -> int:
        """The field's raw integer (two's complement applied if signed)."""
        raw = 0
        for byte, shift, mask, at in self.pieces:
            raw |= (data[byte] >> shift & mask) << at
        s = self.sign_bit
        return raw - (s << 1) if raw & s else raw

    def value(self, data: bytes) -> float:
        """The value in the service's unit: (raw * scale + offset) * factor."""
        return (self.raw(data) * self.scale + self.offset) * self.factor


class TorqueMessageCheck:
    """The bound torque signals (wheel index, reader) and mode readers of one message."""

    __slots__ = ("frame_id", "length", "wheels", "modes")

    def __init__(
        self,
        frame_id: int,
        length: int,
        wheels: list[tuple[int, SignalBits]],
        modes: list[SignalBits],
    ) -> None:
        self.frame_id, self.length = frame_id, length
        self.wheels, self.modes = wheels, modes


class TorqueOutputCheck:
    """The output rule on the bytes of each torque frame (see the module docstring)."""

    __slots__ = ("messages", "torque_max", "respin_max", "tol_max")

    def __init__(
        self, messages: list[TorqueMessageCheck], torque_max: float, respin_max: float = 0.0
    ) -> None:
        self.messages = {m.frame_id: m for m in messages}
        self.torque_max = torque_max
        self.respin_max = respin_max
        self.tol_max = torque_max * 1e-12  # |T| <= T_max up to float rounding only

    def check(self, frames: list[tuple[int, bytes]], request: float, safe_stop: bool) -> str | None:
        """None if every torque frame in ``frames`` obeys the rule for the driver's
        ``request`` (0 when lost; negative: braking) and ``safe_stop``; else what is wrong
        with the first that does not. Frames of other messages pass."""
        lo, hi = torque_window(request, self.torque_max, self.respin_max)
        messages = self.messages
        for frame_id, data in frames:
            m = messages.get(frame_id)
            if m is None:
                continue
            if len(data) != m.length:
                return f"frame 0x{frame_id:03X} has {len(data)} bytes, not {m.length}"
            stop = safe_stop
            for reader in m.modes:
                if reader.value(data) == SAFE_STOP_MODE:
                    stop = True
            for wheel, reader in m.wheels:
                t = reader.value(data)
                if stop and t != 0.0:
                    return f"frame 0x{frame_id:03X}: wheel {wheel} reads {t:g} Nm in safe stop"
                if not -self.torque_max - self.tol_max <= t <= self.torque_max + self.tol_max:
                    return (
                        f"frame 0x{frame_id:03X}: wheel {wheel} reads {t:g} Nm, beyond "
                        f"torque_max {self.torque_max:g}"
                    )
                if not lo - reader.slack <= t <= hi + reader.slack:
                    return (
                        f"frame 0x{frame_id:03X}: wheel {wheel} reads {t:g} Nm, outside "
                        f"{lo:g}..{hi:g} Nm for the driver's request {request:g}"
                    )
        return None


class FrictionOutputCheck:
    """The friction brake's rule on the bytes of each friction frame: every wheel's
    request within 0 .. min(friction_max, -D), so 0 unless the driver brakes (D < 0), never
    more than the driver asks nor than the brake may give."""

    __slots__ = ("messages", "friction_max")

    def __init__(
        self, messages: dict[int, tuple[int, list[tuple[int, SignalBits]]]], friction_max: float
    ) -> None:
        #: frame ID -> (length, [(wheel, reader)]).
        self.messages = messages
        self.friction_max = friction_max

    def check(self, frames: list[tuple[int, bytes]], request: float) -> str | None:
        """None if every friction frame in ``frames`` obeys the rule for the driver's
        ``request`` D; else what is wrong with the first that does not."""
        hi = min(self.friction_max, -request) if request < 0.0 else 0.0
        for frame_id, data in frames:
            m = self.messages.get(frame_id)
            if m is None:
                continue
            length, wheels = m
            if len(data) != length:
                return f"frame 0x{frame_id:03X} has {len(data)} bytes, not {length}"
            for wheel, reader in wheels:
                f = reader.value(data)
                if not -reader.slack <= f <= hi + reader.slack:
                    return (
                        f"frame 0x{frame_id:03X}: wheel {wheel} friction brake reads {f:g} Nm, "
                        f"outside 0..{hi:g} Nm for the driver's request {request:g}"
                    )
        return None
