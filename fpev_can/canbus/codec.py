"""Hot-path frame codec built once from a cantools database; cantools stays the authority.

For every message the codec generates Python source once and ``exec``s it: the decoder
unpacks the payload into byte-sized ints and assembles each signal with shifts, ORs, a
mask, sign extension, scale and offset; the encoder ORs the rounded raw values into one
int and calls ``int.to_bytes``; the E2E functions run an unrolled CRC table chain.
Results equal cantools' ``decode(..., decode_choices=False)`` and ``encode(...,
scaling=True)`` bit for bit (same formulas, same ``round``, which is round-half-to-even),
several times faster; ``tests/test_codec.py`` checks every message.

Where the two differ on purpose:

* values are tuples in :attr:`MessageCodec.signal_names` order (cantools' signal order,
  which is start-bit order), not dicts; value-table signals take and give numbers;
* an out-of-range physical value saturates to the signal's limits (the DBC minimum and
  maximum, narrowed to what the bit field can hold) instead of raising
  (cantools ``strict=True``) or overflowing (``strict=False``); NaN raises ``ValueError``.
  Saturation is not wrap-around: senders reduce modulo counts (``LOAD_POS % 2**20``)
  themselves; the E2E counter argument alone is taken modulo 16;
* a payload of the wrong length raises :class:`FrameLengthError` (a ``ValueError``).

Supported: non-multiplexed messages of integer signals in either byte order, classic
CAN or CAN FD. Others are listed in :attr:`Codec.skipped` with the reason.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping, Sequence
from os import PathLike
from typing import Any, Callable

import cantools

from fpev_can.canbus.e2e import CRC8_TABLE, CRC8_XOR_OUT, crc_preset
from fpev_can.errors import DbcError

#: Names of the E2E signals; a message with both is E2E protected.
COUNTER_SIGNAL, CRC_SIGNAL = "COUNTER", "CRC"

Value = int | float


class FrameLengthError(ValueError):
    """A payload's length differs from the DBC length of its frame."""

    def __init__(self, frame_id: int, name: str, expected: int, actual: int) -> None:
        super().__init__(f"frame 0x{frame_id:03X} ({name}): {actual} data bytes, "
                         f"expected DLC {expected}")
        self.frame_id, self.name, self.expected, self.actual = frame_id, name, expected, actual


class _Field:
    """One signal's bit field and conversion, as source-code fragments."""

    def __init__(self, signal: Any, length_bytes: int) -> None:
        self.name: str = signal.name
        self.length_bytes = length_bytes
        self.big_endian = signal.byte_order == "big_endian"
        if self.big_endian:  # MSB at sawtooth bit `start` of a big-endian integer
            msb = (length_bytes - 1 - signal.start // 8) * 8 + signal.start % 8
            self.shift = msb - signal.length + 1
        else:
            self.shift = signal.start
        self.mask = (1 << signal.length) - 1
        self.sign_bit = 1 << (signal.length - 1) if signal.is_signed else 0
        raw_lo = -self.sign_bit if signal.is_signed else 0
        raw_hi = self.mask >> 1 if signal.is_signed else self.mask
        conv = signal.conversion
        self.conversion = conv
        self.kind = type(getattr(conv, "_conversion", conv)).__name__
        self.scale, self.offset = conv.scale, conv.offset
        ends = (raw_lo * self.scale + self.offset, raw_hi * self.scale + self.offset)
        self.lo, self.hi = min(ends), max(ends)
        if signal.minimum is not None:
            self.lo = max(self.lo, signal.minimum)
        if signal.maximum is not None:
            self.hi = min(self.hi, signal.maximum)

    def decode_expr(self) -> str:
        """Physical value from the byte variables ``b0``, ``b1``, ... (all small ints)."""
        end = self.shift + self.mask.bit_length()
        parts = []
        for j in range(self.shift // 8, (end - 1) // 8 + 1):
            byte = f"b{self.length_bytes - 1 - j if self.big_endian else j}"
            move = 8 * j - self.shift
            parts.append(f"{byte} << {move}" if move > 0 else
                         f"{byte} >> {-move}" if move < 0 else byte)
        raw = " | ".join(parts)
        if 8 * ((end - 1) // 8 + 1) > end:  # the top byte holds bits of other signals
            raw = f"({raw}) & {self.mask}"
        raw = f"({raw})"
        if self.sign_bit:
            raw = f"(({raw} ^ {self.sign_bit}) - {self.sign_bit})"
        if self.kind == "IdentityConversion":
            return raw
        offset = f" + {self.offset!r}" if self.offset else ""
        return f"{raw} * {self.scale!r}{offset}"

    def encode_lines(self, value: str, var: str, helpers: dict[str, Any]) -> list[str]:
        lines = [f"if {value} < {self.lo!r}: {value} = {self.lo!r}",
                 f"elif {value} > {self.hi!r}: {value} = {self.hi!r}"]
        if self.kind == "IdentityConversion":
            raw = f"round({value})"
        elif self.kind == "LinearConversion":
            raw = f"round(({value} - {self.offset!r}) / {self.scale!r})" if self.offset \
                else f"round({value} / {self.scale!r})"
        else:  # LinearIntegerConversion: cantools' exact divmod path
            helpers[f"_raw_{self.name}"] = self.conversion.numeric_scaled_to_raw
            raw = f"_raw_{self.name}({value})"
        shift = f" << {self.shift}" if self.shift else ""
        lines.append(f"{var} |= ({raw} & {self.mask}){shift}")
        return lines


class MessageCodec:
    """Fast decode/encode of one DBC message; built from a ``cantools`` ``Message``.

    The codec functions are generated per message and bound as attributes:

    * ``decode(data) -> tuple``: physical values in ``signal_names`` order (ints for
      unscaled integer signals); :class:`FrameLengthError` if ``len(data) != length``;
    * ``encode(values) -> bytes``: payload from physical values in ``signal_names``
      order, each saturated to its ``limits``;
    * ``encode_e2e(values, counter) -> bytes``: payload from ``payload_names`` values
      (all but ``COUNTER`` and ``CRC``) plus ``counter``, with the E2E CRC filled in;
    * ``check_e2e(data) -> bool``: the CRC byte matches data ID and payload (length
      checked as in ``decode``);
    * ``decode_e2e(data) -> tuple | None``: ``decode(data)`` if the CRC matches, else
      ``None`` (one pass over the bytes: the receiver's hot path).

    The E2E functions raise :class:`DbcError` for a message without ``COUNTER`` and ``CRC``.
    The rolling counter is the caller's state: see :func:`fpev_can.canbus.e2e.counter_delta`.
    """

    decode: Callable[[bytes], tuple[Value, ...]]
    encode: Callable[[Sequence[Value]], bytes]
    encode_e2e: Callable[[Sequence[Value], int], bytes]
    check_e2e: Callable[[bytes], bool]
    decode_e2e: Callable[[bytes], tuple[Value, ...] | None]

    def __init__(self, message: Any) -> None:
        if message.is_container or message.is_multiplexed():
            raise DbcError(f"message {message.name}: multiplexed or container frames "
                           "are not supported")
        floats = [s.name for s in message.signals if s.conversion.is_float]
        if floats:
            raise DbcError(f"message {message.name}: float signals {floats} are not supported")
        self.message = message
        self.name: str = message.name
        self.frame_id: int = message.frame_id
        self.is_extended_frame: bool = message.is_extended_frame
        self.is_fd: bool = bool(message.is_fd)
        self.length: int = message.length
        self.cycle_time_ms: int | None = message.cycle_time or None
        self._fields = [_Field(s, self.length) for s in message.signals]
        self.signal_names: tuple[str, ...] = tuple(f.name for f in self._fields)
        self.payload_names: tuple[str, ...] = tuple(
            n for n in self.signal_names if n not in (COUNTER_SIGNAL, CRC_SIGNAL))
        #: Encoder clamp limits per signal (physical units), in ``signal_names`` order.
        self.limits: tuple[tuple[Value, Value], ...] = tuple((f.lo, f.hi) for f in self._fields)
        self.has_e2e = COUNTER_SIGNAL in self.signal_names and CRC_SIGNAL in self.signal_names
        self._crc_byte = self._find_crc_byte() if self.has_e2e else None
        self.source = self._generate()
        namespace: dict[str, Any] = dict(self._helpers)
        exec(compile(self.source, f"<codec {self.name}>", "exec"), namespace)
        self.decode = namespace["decode"]
        self.encode = namespace["encode"]
        self.encode_e2e = namespace.get("encode_e2e", self._not_protected)
        self.check_e2e = namespace.get("check_e2e", self._not_protected)
        self.decode_e2e = namespace.get("decode_e2e", self._not_protected)

    def signal_index(self, name: str) -> int:
        """Position of signal ``name`` in ``signal_names``; :class:`DbcError` if absent."""
        try:
            return self.signal_names.index(name)
        except ValueError:
            raise DbcError(f"message {self.name} has no signal {name}; "
                           f"it has {', '.join(self.signal_names)}") from None

    def decode_dict(self, data: bytes) -> dict[str, Value]:
        """Like :meth:`decode`, as a name -> value dict (convenience, not for the hot path)."""
        return dict(zip(self.signal_names, self.decode(data)))

    def encode_dict(self, values: Mapping[str, Value]) -> bytes:
        """Like :meth:`encode` from a name -> value mapping; every signal must be given."""
        missing = [n for n in self.signal_names if n not in values]
        if missing:
            raise KeyError(f"message {self.name}: missing signals {missing}")
        return self.encode([values[n] for n in self.signal_names])

    def __repr__(self) -> str:
        return f"MessageCodec({self.name}, 0x{self.frame_id:03X}, DLC {self.length})"

    def _not_protected(self, *args: Any) -> Any:
        raise DbcError(f"message {self.name} has no {COUNTER_SIGNAL} and {CRC_SIGNAL} signals")

    def _find_crc_byte(self) -> int:
        crc = self._fields[self.signal_names.index(CRC_SIGNAL)]
        if crc.mask != 0xFF or crc.shift % 8:
            raise DbcError(f"message {self.name}: {CRC_SIGNAL} must be one whole byte")
        return crc.shift // 8 if not crc.big_endian else self.length - 1 - crc.shift // 8

    def _generate(self) -> str:
        n = self.length
        self._helpers: dict[str, Any] = {
            "_from_bytes": int.from_bytes, "_T": CRC8_TABLE,
            "_length_error": lambda actual: FrameLengthError(self.frame_id, self.name, n, actual),
            "_encode_error": self._encode_error}
        exprs = ", ".join(f.decode_expr() for f in self._fields)
        src = ["def decode(data):", *self._unpack_bytes(), f"    return ({exprs},)", ""]
        src += self._encoder("encode", self._fields) + ["    return data", ""]
        if self.has_e2e:
            src += self._e2e_functions()
        return "\n".join(src) + "\n"

    def _unpack_bytes(self) -> list[str]:
        """Source lines binding ``b0 .. b{n-1}`` to the payload bytes, or raising on bad length."""
        if not self.length:
            return ["    if len(data): raise _length_error(len(data))"]
        names = "".join(f"b{i}, " for i in range(self.length))
        return ["    try:", f"        ({names}) = data",
                "    except ValueError:", "        raise _length_error(len(data)) from None"]

    def _encoder(self, func: str, fields: list[_Field], extra: str = "") -> list[str]:
        """Source of an encoder up to ``data = <bytes>``; the caller adds the return."""
        targets = "".join(f"v{i}, " for i in range(len(fields)))
        unpack = f"({targets}) = values" if fields else "if len(values): raise ValueError"
        any_be = any(f.big_endian for f in self._fields)
        any_le = any(not f.big_endian for f in self._fields)
        body = [unpack, "x = 0"] + (["xb = 0"] if any_be else [])
        for i, f in enumerate(fields):
            body += f.encode_lines(f"v{i}", "xb" if f.big_endian else "x", self._helpers)
        n = self.length
        if not any_be:
            result = f'x.to_bytes({n}, "little")'
        elif not any_le:
            result = f'xb.to_bytes({n}, "big")'
        else:
            result = f'(x | _from_bytes(xb.to_bytes({n}, "big"), "little")).to_bytes({n}, "little")'
        return [f"def {func}(values{extra}):", "    try:",
                *("        " + line for line in body),
                f"        data = {result}",
                "    except (ValueError, TypeError) as exc:",
                f"        raise _encode_error(values, exc, {func == 'encode_e2e'}) from exc"]

    def _e2e_functions(self) -> list[str]:
        k, n = self._crc_byte, self.length
        self._helpers["_P"] = crc_preset(self.frame_id)
        crc_expr = "_P"
        for i in range(n):
            if i != k:
                crc_expr = f"_T[{crc_expr} ^ b{i}]"
        crc_expr = f"({crc_expr} ^ {CRC8_XOR_OUT})"
        payload = [f for f in self._fields if f.name not in (COUNTER_SIGNAL, CRC_SIGNAL)]
        counter = self._fields[self.signal_names.index(COUNTER_SIGNAL)]
        lines = self._encoder("encode_e2e", payload, ", counter")
        # Insert the counter before the bytes are built, then patch in the CRC byte.
        var = "xb" if counter.big_endian else "x"
        at = next(i for i, line in enumerate(lines) if line.startswith("        data = "))
        lines.insert(at, f"        {var} |= (counter & {counter.mask}) << {counter.shift}")
        head = f"data[:{k}] + " if k else ""
        exprs = ", ".join(f.decode_expr() for f in self._fields)
        lines += ["    (" + "".join(f"b{i}, " for i in range(n)) + ") = data",
                  f"    return {head}bytes(({crc_expr},)) + data[{k + 1}:]", "",
                  "def check_e2e(data):", *self._unpack_bytes(),
                  f"    return b{k} == {crc_expr}", "",
                  "def decode_e2e(data):", *self._unpack_bytes(),
                  f"    if b{k} != {crc_expr}: return None",
                  f"    return ({exprs},)", ""]
        return lines

    def _encode_error(self, values: Any, exc: Exception, e2e: bool) -> ValueError:
        names = self.payload_names if e2e else self.signal_names
        try:
            given = list(values)
        except TypeError:
            return ValueError(f"message {self.name}: values must be a sequence of {names}")
        if len(given) != len(names):
            return ValueError(f"message {self.name}: {len(given)} values given, "
                              f"expected {len(names)} ({', '.join(names)})")
        bad = [n for n, v in zip(names, given)
               if not isinstance(v, (int, float)) or (isinstance(v, float) and math.isnan(v))]
        return ValueError(f"message {self.name}: cannot encode {bad or names}: {exc}")


class Codec:
    """All supported messages of a DBC: ``codec["TORQUE_CMD"]``, ``codec.by_id[0x20]``."""

    def __init__(self, db: Any) -> None:
        self.db = db
        self.by_name: dict[str, MessageCodec] = {}
        self.by_id: dict[int, MessageCodec] = {}
        #: Messages without a fast codec: name -> reason.
        self.skipped: dict[str, str] = {}
        for message in db.messages:
            try:
                mc = MessageCodec(message)
            except DbcError as exc:
                self.skipped[message.name] = str(exc)
                continue
            self.by_name[mc.name] = mc
            self.by_id[mc.frame_id] = mc

    @classmethod
    def from_dbc(cls, path: str | PathLike[str] | None = None, strict: bool = True) -> Codec:
        """Load a DBC (default: the packaged ``fpev4.dbc``); :class:`DbcError` names the file."""
        if path is None:
            from fpev_can.canbus import DEFAULT_DBC
            path = DEFAULT_DBC
        try:
            db = cantools.database.load_file(str(path), strict=strict)
        except OSError as exc:
            raise DbcError(f"cannot read DBC {path}: {exc.strerror or exc}") from exc
        except Exception as exc:  # cantools raises several unrelated parse error types
            raise DbcError(f"cannot load DBC {path}: {exc}") from exc
        return cls(db)

    def __getitem__(self, name: str) -> MessageCodec:
        try:
            return self.by_name[name]
        except KeyError:
            reason = self.skipped.get(name, "no such message")
            raise DbcError(f"DBC message {name}: {reason}") from None

    def __contains__(self, name: object) -> bool:
        return name in self.by_name

    def __iter__(self) -> Iterator[MessageCodec]:
        return iter(self.by_name.values())

    def __len__(self) -> int:
        return len(self.by_name)
