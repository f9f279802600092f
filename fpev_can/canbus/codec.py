"""Hot-path frame codec built once from a cantools database; cantools stays the authority.

Every message becomes a table of numbers (:mod:`fpev_can.canbus.frame_table`): per
signal its payload bytes, bit offset, mask, sign bit, scale, offset and limits, built here
from the cantools ``Message``. One decoder and one encoder, the same for every message,
walk the table; mypyc compiles them (``make fast``) to native integer and float
arithmetic. The E2E functions check or fill the CRC in the same pass over the bytes.
Results equal cantools' ``decode(..., decode_choices=False)`` and ``encode(...,
scaling=True)`` bit for bit (same formulas, same round-half-to-even rounding);
``tests/test_codec.py`` and ``tests/test_codec_fast_paths.py`` check every message of the
packaged and the real DBCs, and property tests random payloads and values.

Nothing read from the database becomes code: no source is generated, nothing is
compiled or evaluated at run time. A signal or message name, whatever the
DBC/KCD/SYM/ARXML file holds, only ever appears in Python strings (error messages,
``signal_names``).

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

import io
import logging
import math
import operator
import os
from collections.abc import Callable, Iterator, Sequence
from os import PathLike
from pathlib import Path
from typing import Any

import cantools

from fpev_can.canbus.dbc_repair import DroppedEntry, drop_orphans
from fpev_can.canbus.e2e import CRC8_TABLE, crc_preset
from fpev_can.canbus.frame_table import BitField, FrameTable, Value
from fpev_can.errors import DbcError
from fpev_can.inputfiles import MAX_DBC_BYTES, read_bounded

log = logging.getLogger("fpev_can.dbc")

#: The DBC shipped with the package; ``dbc/fpev4.dbc`` in the repository is its source.
DEFAULT_DBC: Path = Path(__file__).resolve().parent.parent / "data" / "fpev4.dbc"

#: Names of the E2E signals; a message with both is E2E protected.
COUNTER_SIGNAL, CRC_SIGNAL = "COUNTER", "CRC"

#: The CRC-8 table as ``bytes`` (indexing gives the same ints, natively when compiled).
CRC8_BYTES = bytes(CRC8_TABLE)


class FrameLengthError(ValueError):
    """A payload's length differs from the DBC length of its frame."""

    def __init__(self, frame_id: int, name: str, expected: int, actual: int) -> None:
        super().__init__(
            f"frame 0x{frame_id:03X} ({name}): {actual} data bytes, expected DLC {expected}"
        )
        self.frame_id, self.name, self.expected, self.actual = frame_id, name, expected, actual


class MessageCodec:
    """Fast decode/encode of one DBC message; built from a ``cantools`` ``Message``.

    The codec functions are the methods of the message's :class:`FrameTable`, bound as
    attributes:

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
            raise DbcError(
                f"message {message.name}: multiplexed or container frames are not supported"
            )
        floats = [s.name for s in message.signals if s.conversion.is_float]
        if floats:
            raise DbcError(f"message {message.name}: float signals {floats} are not supported")
        self.message = message
        self.name: str = message.name
        self.frame_id: int = operator.index(message.frame_id)
        self.is_extended_frame: bool = message.is_extended_frame
        self.is_fd: bool = bool(message.is_fd)
        self.length: int = operator.index(message.length)
        self.cycle_time_ms: int | None = message.cycle_time or None
        self.signal_names: tuple[str, ...] = tuple(s.name for s in message.signals)
        self.payload_names: tuple[str, ...] = tuple(
            n for n in self.signal_names if n not in (COUNTER_SIGNAL, CRC_SIGNAL)
        )
        fields = [bit_field(s, self.length) for s in message.signals]
        #: Encoder clamp limits per signal (physical units), in ``signal_names`` order.
        self.limits: tuple[tuple[Value, Value], ...] = tuple(
            (f.lo_value, f.hi_value) for f in fields
        )
        #: The project's E2E layout: a 4-bit COUNTER and a one-byte CRC (another car's
        #: CRC or COUNTER of any width is its profile's, checked by a FrameGuard).
        crc_byte = self._find_crc_byte(fields)
        self.has_e2e = crc_byte is not None
        names = self.signal_names
        table = FrameTable(
            self.length,
            fields,
            CRC8_BYTES,
            -1 if crc_byte is None else crc_byte,
            names.index(CRC_SIGNAL) if self.has_e2e else -1,
            names.index(COUNTER_SIGNAL) if self.has_e2e else -1,
            crc_preset(self.frame_id) if self.has_e2e else 0,
            self._length_error,
            self._encode_error,
        )
        #: The message's table (:mod:`fpev_can.canbus.frame_table`).
        self.table = table
        self.decode, self.encode = table.decode, table.encode
        self.encode_e2e = table.encode_e2e if self.has_e2e else self._not_protected
        self.check_e2e = table.check_e2e if self.has_e2e else self._not_protected
        self.decode_e2e = table.decode_e2e if self.has_e2e else self._not_protected

    def signal_index(self, name: str) -> int:
        """Position of signal ``name`` in ``signal_names``; :class:`DbcError` if absent."""
        try:
            return self.signal_names.index(name)
        except ValueError:
            raise DbcError(
                f"message {self.name} has no signal {name}; it has {', '.join(self.signal_names)}"
            ) from None

    def decode_dict(self, data: bytes) -> dict[str, Value]:
        """Like :meth:`decode`, as a name -> value dict (convenience, not for the hot path)."""
        return dict(zip(self.signal_names, self.decode(data), strict=False))

    def __repr__(self) -> str:
        return f"MessageCodec({self.name}, 0x{self.frame_id:03X}, DLC {self.length})"

    def _not_protected(self, *args: Any) -> Any:
        raise DbcError(f"message {self.name} has no {COUNTER_SIGNAL} and {CRC_SIGNAL} signals")

    def _length_error(self, actual: int) -> FrameLengthError:
        return FrameLengthError(self.frame_id, self.name, self.length, actual)

    def _find_crc_byte(self, fields: list[BitField]) -> int | None:
        """The E2E CRC's byte, or None if the message has no one-byte CRC and 4-bit COUNTER."""
        names = self.signal_names
        if COUNTER_SIGNAL not in names or CRC_SIGNAL not in names:
            return None
        crc = fields[names.index(CRC_SIGNAL)]
        counter = fields[names.index(COUNTER_SIGNAL)]
        if crc.length != 8 or crc.bit != 0 or crc.sign_bit or counter.length != 4:
            return None
        return crc.first

    def _encode_error(self, values: Any, exc: Exception, e2e: bool) -> ValueError:
        names = self.payload_names if e2e else self.signal_names
        try:
            given = list(values)
        except TypeError:
            return ValueError(f"message {self.name}: values must be a sequence of {names}")
        if len(given) != len(names):
            return ValueError(
                f"message {self.name}: {len(given)} values given, "
                f"expected {len(names)} ({', '.join(names)})"
            )
        bad = [
            n
            for n, v in zip(names, given, strict=False)
            if not isinstance(v, (int, float)) or (isinstance(v, float) and math.isnan(v))
        ]
        return ValueError(f"message {self.name}: cannot encode {bad or names}: {exc}")


def bit_field(signal: Any, length_bytes: int) -> BitField:
    """The :class:`BitField` of a cantools ``Signal`` in a payload of ``length_bytes``."""
    start, length = operator.index(signal.start), operator.index(signal.length)
    if length < 1:
        raise DbcError(f"signal {signal.name}: length {length} bits")
    big_endian = signal.byte_order == "big_endian"
    if big_endian:
        # cantools' sawtooth numbering: the MSB is bit `start % 8` of byte `start // 8`;
        # in the payload read as a big-endian integer it is bit `msb`
        msb = (length_bytes - 1 - start // 8) * 8 + start % 8
        lsb = msb - length + 1
    else:
        lsb = start
    conversion = getattr(signal.conversion, "_conversion", signal.conversion)  # choices off
    scale, offset = conversion.scale, conversion.offset
    mask = (1 << length) - 1
    raw_lo = -(1 << (length - 1)) if signal.is_signed else 0
    raw_hi = mask >> 1 if signal.is_signed else mask
    ends = (raw_lo * scale + offset, raw_hi * scale + offset)
    lo, hi = min(ends), max(ends)
    if signal.minimum is not None:
        lo = max(lo, signal.minimum)
    if signal.maximum is not None:
        hi = min(hi, signal.maximum)
    integer = type(conversion).__name__ == "LinearIntegerConversion"
    return BitField(
        lsb,
        big_endian,
        length_bytes,
        length,
        bool(signal.is_signed),
        scale,
        offset,
        lo,
        hi,
        conversion.numeric_scaled_to_raw if integer else None,  # cantools' exact divmod
    )


class Codec:
    """All supported messages of a DBC: ``codec["TORQUE_CMD"]``, ``codec.by_id[0x20]``."""

    def __init__(self, db: Any) -> None:
        self.db = db
        self.by_name: dict[str, MessageCodec] = {}
        self.by_id: dict[int, MessageCodec] = {}
        #: Messages without a fast codec: name -> reason.
        self.skipped: dict[str, str] = {}
        #: Orphan entries left out of the DBC text to load it (:mod:`.dbc_repair`).
        self.dropped: list[DroppedEntry] = []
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
        """Load a DBC (default: the packaged ``fpev4.dbc``), read bounded (a regular file of
        at most :data:`~fpev_can.inputfiles.MAX_DBC_BYTES`); :class:`DbcError` names the
        file. A file cantools refuses is loaded again without its orphan entries (value
        tables and comments of signals it does not define, :func:`.dbc_repair.drop_orphans`)
        from a copy in memory, with a warning naming the lines left out
        (:attr:`dropped`)."""
        if path is None:
            path = DEFAULT_DBC
        raw = read_bounded(path, MAX_DBC_BYTES, DbcError)
        fmt = os.path.splitext(str(path))[1][1:].lower()  # as cantools.database.load_file
        text = raw.decode("cp1252" if fmt in ("dbc", "sym") else "utf-8", errors="replace")
        dropped: list[DroppedEntry] = []
        try:
            db = cantools.database.load(io.StringIO(text), fmt, strict=strict)
        except Exception as exc:  # cantools raises several unrelated parse error types
            cleaned, dropped = drop_orphans(text) if fmt == "dbc" else (text, [])
            if not dropped:
                raise DbcError(f"cannot load DBC {path}: {exc}") from exc
            try:
                db = cantools.database.load(io.StringIO(cleaned), fmt, strict=strict)
            except Exception as again:  # noqa: BLE001 (as above)
                raise DbcError(
                    f"cannot load DBC {path}: {exc} (and without its {len(dropped)} orphan "
                    f"entries: {again})"
                ) from exc
            log.warning(
                "%s: loaded without %d orphan entries (the file is unchanged): %s",
                path,
                len(dropped),
                "; ".join(map(str, dropped)),
            )
        codec = cls(db)
        codec.dropped = dropped
        return codec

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
