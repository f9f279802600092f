"""Table-driven frame codec: every message a list of bit fields, each a handful of numbers.

A :class:`BitField` holds one signal as numbers only (its shift in the payload read as one
integer, mask, sign bit, scale, offset and limits); a :class:`FrameTable` reads a payload
as one integer (``int.from_bytes``, both ways if a field is big endian) and takes each
field's value from it with a shift and a mask, encodes values into a payload the same way,
and checks or fills the project's E2E CRC (:mod:`fpev_can.canbus.e2e`). Nothing is
generated or compiled at run time: the same code serves every message, and mypyc compiles
it to native integer and float arithmetic (``fpev_can/compiled.py`` lists it).
:mod:`fpev_can.canbus.codec` builds the tables from a cantools database and keeps
cantools the authority: decode equals cantools' ``raw * scale + offset``, encode its
``round((value - offset) / scale)``.

Conversions, by :attr:`BitField.kind`:

* :data:`RAW`: scale 1, offset 0 (ints): the raw integer;
* :data:`DOUBLE`: a float scale or offset on a field of at most 53 bits: double arithmetic,
  equal to Python's ``raw * scale + offset`` since the raw value is exact in a double;
* :data:`EXACT`: anything else (integer scales, wider fields): the same expression on the
  database's own numbers, as Python evaluates it.

Encoding saturates each value to the field's limits (NaN raises ``ValueError``) and rounds
half to even like ``round``: in doubles (:data:`ROUNDING_BIAS`) for fields of up to 50
bits, else with ``round`` itself, or with cantools' own integer conversion
(:attr:`BitField.to_raw`) for an integer scale.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Final

Value = int | float

#: :attr:`BitField.kind`: the raw integer is the value.
RAW: Final = 0
#: :attr:`BitField.kind`: ``raw * scale + offset`` in doubles.
DOUBLE: Final = 1
#: :attr:`BitField.kind`: ``raw * scale + offset`` on the database's numbers (ints stay exact).
EXACT: Final = 2

#: ``(f + ROUNDING_BIAS) - ROUNDING_BIAS`` is ``round(f)`` (half to even) for ``|f| < 2**51``:
#: the sum is a double in [2**52, 2**53), whose unit is 1, and the bias is even.
ROUNDING_BIAS: Final = 1.5 * 2.0**52
#: Widest field rounded with :data:`ROUNDING_BIAS` (a margin below 2**51).
MAX_BIAS_BITS: Final = 50

#: ``int.from_bytes``, looked up once: compiled, a direct call rather than a method looked
#: up by name on every frame.
FROM_BYTES: Final = int.from_bytes

#: The E2E CRC's final XOR (CRC-8 SAE J1850, :mod:`fpev_can.canbus.e2e`).
CRC_XOR_OUT: Final = 0xFF


class BitField:
    """One signal: where its bits are in the payload and how they become a value.

    ``shift`` is the position of the field's least significant bit in the payload read as
    one integer, little endian for a little-endian field, big endian for a big-endian one
    (``big_endian``): the field is then ``(payload >> shift) & mask`` of that integer.
    ``first`` is the payload byte holding that bit and ``bit`` its position in it.
    """

    def __init__(
        self,
        shift: int,
        big_endian: bool,
        payload_length: int,
        length: int,
        signed: bool,
        scale: Value,
        offset: Value,
        lo: Value,
        hi: Value,
        to_raw: Callable[[Value], int] | None,
    ) -> None:
        self.shift = shift
        self.big_endian = big_endian
        self.payload_length = payload_length
        self.first = payload_length - 1 - shift // 8 if big_endian else shift // 8
        self.bit = shift % 8
        self.length = length
        self.mask = (1 << length) - 1
        self.sign_bit = 1 << (length - 1) if signed else 0
        self.scale_value: Value = scale
        self.offset_value: Value = offset
        self.scale = float(scale)
        self.offset = float(offset)
        if isinstance(scale, int) and isinstance(offset, int) and scale == 1 and offset == 0:
            self.kind = RAW
        elif (isinstance(scale, float) or isinstance(offset, float)) and length <= 53:
            self.kind = DOUBLE
        else:
            self.kind = EXACT
        #: The limits, exact and as doubles (the encoder saturates to them).
        self.lo_value: Value = lo
        self.hi_value: Value = hi
        self.lo = float(lo)
        self.hi = float(hi)
        #: cantools' integer-scale conversion (exact ``divmod``), or None.
        self.to_raw = to_raw
        self.rounds_in_doubles = to_raw is None and length <= MAX_BIAS_BITS

    def value(self, payload: int) -> Value:
        """The field's physical value in ``payload``: the payload read as one integer in
        the field's byte order (whose length the caller checked)."""
        raw = (payload >> self.shift) & self.mask
        sign = self.sign_bit
        if sign:
            raw = (raw ^ sign) - sign
        kind = self.kind
        if kind == RAW:
            return raw
        if kind == DOUBLE:
            return float(raw) * self.scale + self.offset
        return _exact_scaled(raw, self.scale_value, self.offset_value)

    def encode(self, value: object) -> int:
        """The raw bits of ``value`` saturated to the limits (two's complement, masked);
        ``ValueError`` for NaN, ``TypeError`` for a value that is not a number."""
        if self.rounds_in_doubles:
            x = value if isinstance(value, float) else _as_double(value)
            if not self.lo <= x <= self.hi:
                x = _saturate(x, self.lo, self.hi)
            if self.kind != RAW:
                x = (x - self.offset) / self.scale
            return int((x + ROUNDING_BIAS) - ROUNDING_BIAS) & self.mask
        exact = _as_number(value)
        if not self.lo_value <= exact <= self.hi_value:
            exact = _saturate_exact(exact, self.lo_value, self.hi_value)
        to_raw = self.to_raw
        if to_raw is not None:
            return to_raw(exact) & self.mask
        if self.kind == RAW:
            return round(exact) & self.mask
        return round((exact - self.offset_value) / self.scale_value) & self.mask

    def place(self, raw: int) -> int:
        """``raw`` at its bits of the payload read as a little-endian integer."""
        if not self.big_endian:
            return raw << self.shift
        n = self.payload_length
        return FROM_BYTES((raw << self.shift).to_bytes(n, "big"), "little")


class FrameTable:
    """Decode and encode one message with its :class:`BitField` list, and the E2E functions
    if it has them: ``crc_byte`` is the CRC's payload byte, ``crc_index`` and
    ``counter_index`` the CRC's and the rolling counter's fields (-1: none) and ``preset``
    the CRC register after the data ID.

    ``length_error(actual)`` and ``encode_error(values, exc, e2e)`` make the exceptions
    raised for a payload of the wrong length and for values that cannot be encoded.
    """

    def __init__(
        self,
        length: int,
        fields: list[BitField],
        crc_table: bytes,
        crc_byte: int,
        crc_index: int,
        counter_index: int,
        preset: int,
        length_error: Callable[[int], Exception],
        encode_error: Callable[[object, Exception, bool], Exception],
    ) -> None:
        self.length = length
        self.fields = fields
        self.crc_table = crc_table
        self.crc_byte = crc_byte
        self.preset = preset
        self.length_error = length_error
        self.encode_error = encode_error
        #: The fields encode_e2e takes values for: all but the counter and the CRC.
        self.payload_fields = [
            f for i, f in enumerate(fields) if i not in (counter_index, crc_index)
        ]
        self.counter: BitField | None = fields[counter_index] if counter_index >= 0 else None
        #: Whether any field is big endian (decode then reads the payload both ways).
        self.any_big_endian = any(f.big_endian for f in fields)
        #: A message of unsigned little-endian integers only (a wheel's encoder frame):
        #: each field's (shift, mask), decoded in one comprehension; else None.
        self.plain: list[tuple[int, int]] | None = (
            [(f.shift, f.mask) for f in fields]
            if all(f.kind == RAW and not f.sign_bit and not f.big_endian for f in fields)
            else None
        )

    def _checked(self, data: object) -> bytes:
        """``data`` as bytes of the message's length, else the length error."""
        payload = data if isinstance(data, bytes) else bytes(data)  # type: ignore[call-overload]
        if len(payload) != self.length:
            raise self.length_error(len(payload))
        return payload

    def _values(self, data: bytes) -> tuple[Value, ...]:
        little = FROM_BYTES(data, "little")
        plain = self.plain
        if plain is not None:
            return tuple([(little >> shift) & mask for shift, mask in plain])
        if not self.any_big_endian:
            return tuple([f.value(little) for f in self.fields])
        big = FROM_BYTES(data, "big")
        return tuple([f.value(big if f.big_endian else little) for f in self.fields])

    def _crc(self, data: bytes) -> int:
        """The E2E CRC of ``data`` (its CRC byte left out)."""
        table = self.crc_table
        skip = self.crc_byte
        reg = self.preset
        for k in range(self.length):
            if k != skip:
                reg = table[reg ^ data[k]]
        return reg ^ CRC_XOR_OUT

    def decode(self, data: object) -> tuple[Value, ...]:
        """Physical values of ``data`` (bytes, bytearray or memoryview), in field order."""
        return self._values(self._checked(data))

    def check_e2e(self, data: object) -> bool:
        """Whether the CRC byte of ``data`` matches its data ID and payload."""
        payload = self._checked(data)
        return payload[self.crc_byte] == self._crc(payload)

    def decode_e2e(self, data: object) -> tuple[Value, ...] | None:
        """:meth:`decode` if the CRC matches, else None."""
        payload = self._checked(data)
        if payload[self.crc_byte] != self._crc(payload):
            return None
        return self._values(payload)

    def encode(self, values: Sequence[object]) -> bytes:
        """Payload from one value per field, each saturated to its limits."""
        return self._pack(self.fields, values, False).to_bytes(self.length, "little")

    def encode_e2e(self, values: Sequence[object], counter: int) -> bytes:
        """Payload from one value per payload field, the counter (modulo its width) and
        the CRC filled in."""
        bits = self._pack(self.payload_fields, values, True)
        field = self.counter
        if field is not None:
            bits |= field.place(counter & field.mask)
        crc = self._crc(bits.to_bytes(self.length, "little"))
        return (bits | crc << (8 * self.crc_byte)).to_bytes(self.length, "little")

    def _pack(self, fields: list[BitField], values: Sequence[object], e2e: bool) -> int:
        """The payload as a little-endian integer; ``encode_error`` on bad values."""
        try:
            if len(values) != len(fields):
                raise ValueError(f"{len(values)} values for {len(fields)} signals")
            little = big = 0  # the payload read both ways
            for i, field in enumerate(fields):
                if field.big_endian:
                    big |= field.encode(values[i]) << field.shift
                else:
                    little |= field.encode(values[i]) << field.shift
            if big:
                little |= FROM_BYTES(big.to_bytes(self.length, "big"), "little")
            return little
        except (ValueError, TypeError, OverflowError) as exc:
            raise self.encode_error(values, exc, e2e) from exc


def _as_double(value: object) -> float:
    if isinstance(value, float):
        return value
    if isinstance(value, int):
        return float(value)
    return float(_as_number(value))


def _as_number(value: object) -> Value:
    """An int or float from ``value`` (a number, or a NumPy scalar); ``TypeError`` for
    text, bytes and other objects."""
    if isinstance(value, (int, float)):
        return value
    if isinstance(value, (str, bytes, bytearray)):
        raise TypeError(f"{type(value).__name__} is not a number")
    return float(value)  # type: ignore[arg-type]


def _saturate(x: float, lo: float, hi: float) -> float:
    if x != x:
        raise ValueError("NaN cannot be encoded")
    return lo if x < lo else hi


def _saturate_exact(x: Value, lo: Value, hi: Value) -> Value:
    if x != x:
        raise ValueError("NaN cannot be encoded")
    return lo if x < lo else hi


def _exact_scaled(raw: int, scale: Value, offset: Value) -> Value:
    return raw * scale + offset
