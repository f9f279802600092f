"""Source fragments of the generated codec: bit fields, unpack layout, bulk rounding.

Everything here turns numbers into source text (integers only, through :func:`lit`) and
positional names (``v0``, ``r0``, ``b3``, ``h4``, ``_s0``); no name or text from the
database reaches a fragment. See :mod:`fpev_can.canbus.codec`.
"""

from __future__ import annotations

import math
import operator
import struct
from collections.abc import Callable
from typing import Any

from fpev_can.canbus.e2e import CRC8_TABLE, CRC8_XOR_OUT

Value = int | float

#: CRC-8 over two bytes at once: ``CRC16_STEP[c ^ (lo | hi << 8)]`` equals
#: ``CRC8_TABLE[CRC8_TABLE[c ^ lo] ^ hi]`` for a register ``c`` (a little-endian word).
#: A ``bytes`` of 64 KiB, not a tuple of 512 KiB of pointers: the lookups are random, and
#: the smaller table stays in the CPU cache between frames (indexing gives the same ints).
CRC16_STEP: bytes = bytes(CRC8_TABLE[CRC8_TABLE[i & 0xFF] ^ (i >> 8)] for i in range(1 << 16))
#: The last step of a CRC with the final XOR folded in: ``CRC8_LAST[i] == CRC8_TABLE[i] ^
#: CRC8_XOR_OUT``, ``CRC16_LAST[i] == CRC16_STEP[i] ^ CRC8_XOR_OUT`` (one ``^`` less a frame).
CRC8_LAST: tuple[int, ...] = tuple(t ^ CRC8_XOR_OUT for t in CRC8_TABLE)
CRC16_LAST: bytes = bytes(t ^ CRC8_XOR_OUT for t in CRC16_STEP)


def crc8_first_step(preset: int, last: bool) -> tuple[int, ...]:
    """``CRC8_TABLE[preset ^ b]`` for every byte ``b`` (and ``^ CRC8_XOR_OUT`` if it is the
    ``last`` step too): a message's first CRC step with its preset folded in."""
    out = CRC8_XOR_OUT if last else 0
    return tuple(CRC8_TABLE[preset ^ b] ^ out for b in range(256))


#: The only builtins the generated code can reach.
BUILTINS = {
    "round": round,
    "len": len,
    "bytes": bytes,
    "ValueError": ValueError,
    "TypeError": TypeError,
}

Piece = tuple[int, int]  # (first payload byte, width in bytes: 1 or 2)


def lit(value: int) -> str:
    """Decimal text of an int this module computed; anything else is refused."""
    return str(operator.index(value))


class Field:
    """One signal's bit field (in the message's little- or big-endian integer) and
    conversion; source fragments refer to it by its position ``i`` only."""

    def __init__(self, i: int, signal: Any, length_bytes: int) -> None:
        self.i = i
        self.name: str = signal.name
        self.big_endian = signal.byte_order == "big_endian"
        start, length = operator.index(signal.start), operator.index(signal.length)
        if self.big_endian:  # MSB at sawtooth bit `start` of a big-endian integer
            msb = (length_bytes - 1 - start // 8) * 8 + start % 8
            self.shift = msb - length + 1
        else:
            self.shift = start
        self.length = length
        self.mask = (1 << length) - 1
        self.sign_bit = 1 << (length - 1) if signal.is_signed else 0
        raw_lo = -self.sign_bit if signal.is_signed else 0
        raw_hi = self.mask >> 1 if signal.is_signed else self.mask
        conv = signal.conversion
        self.conversion = conv
        self.kind = type(getattr(conv, "_conversion", conv)).__name__
        self.scale, self.offset = conv.scale, conv.offset
        self.inverse = (
            1.0 / self.scale
            if isinstance(self.scale, float) and self.scale > 0 and math.frexp(self.scale)[0] == 0.5
            else None
        )
        ends = (raw_lo * self.scale + self.offset, raw_hi * self.scale + self.offset)
        self.lo, self.hi = min(ends), max(ends)
        if signal.minimum is not None:
            self.lo = max(self.lo, signal.minimum)
        if signal.maximum is not None:
            self.hi = min(self.hi, signal.maximum)

    def bind(self, values: dict[str, Any]) -> None:
        """Add this field's constants (by positional name) to the factory's arguments."""
        i = self.i
        values[f"_s{i}"], values[f"_o{i}"] = self.scale, self.offset
        values[f"_lo{i}"], values[f"_hi{i}"] = self.lo, self.hi
        values[f"_m{i}"] = self.inverse
        if self.kind == "LinearIntegerConversion":
            values[f"_raw{i}"] = self.conversion.numeric_scaled_to_raw

    def raw_parts(self, spans: list[tuple[str, int, int]]) -> tuple[list[str], bool]:
        """OR-terms of the raw value from ``(variable, first bit, bits)`` spans, and
        whether a mask is needed (a span reaches past the field)."""
        end = self.shift + self.length
        parts, top = [], 0
        for var, lo, width in spans:
            if lo + width <= self.shift or lo >= end:
                continue
            move = lo - self.shift
            parts.append(
                f"{var} << {lit(move)}"
                if move > 0
                else f"{var} >> {lit(-move)}"
                if move < 0
                else var
            )
            top = max(top, lo + width)
        return parts, top > end

    def decode_expr(self, spans: list[tuple[str, int, int]]) -> str:
        """Physical value from the unpacked payload variables."""
        parts, masked = self.raw_parts(spans)
        raw = " | ".join(parts)
        raw = f"(({raw}) & {lit(self.mask)})" if masked else f"({raw})"
        if self.sign_bit:
            raw = f"(({raw} ^ {lit(self.sign_bit)}) - {lit(self.sign_bit)})"
        if self.kind == "IdentityConversion":
            return raw
        i = self.i
        return f"{raw} * _s{i} + _o{i}" if self.offset else f"{raw} * _s{i}"

    @property
    def rounds_in_bulk(self) -> bool:
        """Rounded with the others by :data:`ROUNDING_BIAS` (see ``Rounding``)."""
        return self.kind != "LinearIntegerConversion" and self.length <= 50

    def encode_lines(self, value: str) -> list[str]:
        """Saturate ``value`` (NaN raises); bind the raw field to ``r<i>`` unless it is
        rounded in bulk (then :meth:`scaled` gives what to round)."""
        i = self.i
        lines = [f"if not _lo{i} <= {value} <= _hi{i}: {value} = _clamp({value}, _lo{i}, _hi{i})"]
        if self.kind == "LinearIntegerConversion":  # cantools' exact divmod path
            lines.append(f"r{i} = _raw{i}({value}) & {lit(self.mask)}")
        elif not self.rounds_in_bulk:
            lines.append(f"r{i} = round({self.scaled(value)}) & {lit(self.mask)}")
        return lines

    def scaled(self, value: str) -> str:
        """The float cantools rounds: ``(value - offset) / scale``."""
        i = self.i
        if self.kind == "IdentityConversion":
            return value
        # dividing by a power of two is exact, so multiplying by its inverse is equal
        op = f"* _m{i}" if self.inverse is not None else f"/ _s{i}"
        return f"({value} - _o{i}) {op}" if self.offset else f"{value} {op}"

    def piece_term(self, raw: str, lo: int, width: int) -> str | None:
        """This field's bits inside the piece at bits ``lo .. lo + width`` (None if none)."""
        end = self.shift + self.length
        if lo + width <= self.shift or lo >= end:
            return None
        move = self.shift - lo
        term = (
            f"{raw} << {lit(move)}" if move > 0 else f"{raw} >> {lit(-move)}" if move < 0 else raw
        )
        if end > lo + width:  # the field goes on in the next piece
            term = f"({term}) & {lit((1 << width) - 1)}"
        return term


#: ``f + ROUNDING_BIAS`` is a double in [2**52, 2**53) whose 52-bit significand holds
#: ``2**51 + round(f)`` for ``|f| < 2**51``: the addition rounds to an integer, half to
#: even, exactly as ``round(f)`` does (the bias is even).
ROUNDING_BIAS = 1.5 * 2.0**52


class Rounding:
    """``round()`` of all of an encoder's scaled values with two struct calls.

    Each value plus :data:`ROUNDING_BIAS` is packed as a little-endian double; the low 16,
    32 or 64 bits of each are read back as an unsigned int, which is ``round(f)`` modulo
    2**16, 2**32 or 2**64 (2**51 divides the bias); the field mask then leaves the field's
    two's complement bits. Fields of up to 50 bits only (a margin below 2**51); equal to
    ``round(f) & mask`` for every finite ``f`` the saturation lets through.
    """

    def __init__(self, fields: list[Field]) -> None:
        self.fields = fields
        self.formats = [
            "H6x" if f.length <= 16 else "I4x" if f.length <= 32 else "Q" for f in fields
        ]

    def structs(self) -> tuple[Callable[..., bytes], Callable[[bytes], tuple[int, ...]]]:
        n = len(self.fields)
        return (
            struct.Struct("<" + "d" * n).pack,
            struct.Struct("<" + "".join(self.formats)).unpack,
        )

    def lines(self, pack: str, unpack: str) -> list[str]:
        doubles = ", ".join(f"{f.scaled(f'v{f.i}')} + _BIAS" for f in self.fields)
        targets = "".join(f"r{f.i}, " for f in self.fields)
        lines = [f"({targets}) = {unpack}({pack}({doubles}))"]
        for f, fmt in zip(self.fields, self.formats, strict=False):
            if f.length not in (16, 32) or fmt == "Q":
                lines.append(f"r{f.i} &= {lit(f.mask)}")
        return lines


def clamp(value: Value, lo: Value, hi: Value) -> Value:
    """``value`` saturated to ``lo .. hi``; NaN raises ``ValueError``."""
    if value != value:
        raise ValueError("NaN cannot be encoded")
    return lo if value < lo else hi


class Layout:
    """How the payload is unpacked: one struct call into 1- and 2-byte pieces."""

    def __init__(self, pieces: list[Piece], length: int, big_endian: bool) -> None:
        self.pieces = pieces
        self.length = length
        self.fmt = "<" + "".join("B" if w == 1 else "H" for _, w in pieces)
        self.names = [f"{'b' if w == 1 else 'h'}{s}" for s, w in pieces]
        le = [(name, 8 * s, 8 * w) for name, (s, w) in zip(self.names, pieces, strict=False)]
        # a big-endian field reads byte s at bit 8 (n-1-s) of the big-endian integer
        be = (
            [
                (name, 8 * (length - 1 - s), 8)
                for name, (s, w) in zip(self.names, pieces, strict=False)
                if w == 1
            ]
            if big_endian
            else []
        )
        self.spans = {False: le, True: be}

    @classmethod
    def best(cls, fields: list[Field], length: int, crc_byte: int | None) -> Layout:
        """Bytes only if a field is big-endian, else the word pairing with fewest terms."""
        if any(f.big_endian for f in fields):
            return cls([(s, 1) for s in range(length)], length, True)
        options = [cls(cls._pair(length, crc_byte, parity), length, False) for parity in (0, 1)]
        return min(options, key=lambda lay: (lay.cost(fields), len(lay.pieces)))

    @staticmethod
    def _pair(length: int, crc_byte: int | None, parity: int) -> list[Piece]:
        pieces, s = [], 0
        while s < length:
            if s != crc_byte and s % 2 == parity and s + 1 < length and s + 1 != crc_byte:
                pieces.append((s, 2))
                s += 2
            else:
                pieces.append((s, 1))
                s += 1
        return pieces

    def cost(self, fields: list[Field]) -> int:
        total = len(self.pieces)
        for f in fields:
            parts, masked = f.raw_parts(self.spans[f.big_endian])
            total += len(parts) + masked
        return total

    def targets(self) -> str:
        return "(" + "".join(f"{n}, " for n in self.names) + ")"

    def crc_steps(self, crc_byte: int) -> list[tuple[str, int]]:
        """``(variable, width)`` of every piece but the CRC byte, in CRC order."""
        return [(n, w) for n, (s, w) in zip(self.names, self.pieces, strict=False) if s != crc_byte]

    def crc_expr(self, crc_byte: int) -> str:
        """The E2E CRC over every piece but the CRC byte, from the preset ``_P``.

        A first byte-wide step looks up ``_F`` (:func:`crc8_first_step` of the preset); the
        last step looks up a table with the final XOR folded in (``_TX``, ``_UX``)."""
        steps = self.crc_steps(crc_byte)
        if not steps:
            return f"(_P ^ {lit(CRC8_XOR_OUT)})"
        expr = "_P"
        for k, (name, w) in enumerate(steps):
            last = k == len(steps) - 1
            if k == 0 and w == 1:
                expr = f"_F[{name}]"
                continue
            table = ("_TX" if w == 1 else "_UX") if last else ("_T" if w == 1 else "_U")
            expr = f"{table}[{expr} ^ {name}]"
        return expr

    def crc_first_table(self, crc_byte: int, preset: int) -> tuple[int, ...] | None:
        """The ``_F`` table of :meth:`crc_expr` (None if the first step is a word)."""
        steps = self.crc_steps(crc_byte)
        if not steps or steps[0][1] != 1:
            return None
        return crc8_first_step(preset, last=len(steps) == 1)
