"""Integrity of a CAN message: a checksum byte, a rolling counter, both or neither.

A *checker* computes the checksum value a frame must carry. Each is one small function
``checker(frame_id, payload, mask) -> int``: ``payload`` with the checksum's bits cleared,
``mask`` the bits the checksum signal occupies (one mask byte per payload byte), so a
checksum may have any width and position, as the bound DBC signal defines it (opendbc's
parser does the same: the signal is the authority, the function only computes). The
computed value is compared with the checksum signal's value. Checkers are registered by
name in :data:`CHECKERS` with :func:`register`; a vehicle profile names one per message
(``messages.<NAME>.checker``). Adding a car's checksum is one function here. Shipped:

* ``crc8_j1850``: this project's E2E CRC (:mod:`fpev_can.canbus.e2e`): CRC-8 SAE J1850
  over the data ID (ID low byte, high byte) and the payload without the checksum byte;
* ``toyota``: Toyota's checksum as opendbc defines it (``toyota_checksum`` in
  ``opendbc/can/common.cc``): the payload length, plus each byte of the frame ID, plus
  every payload byte but the checksum (the last one), modulo 256;
* ``honda``: Honda's nibble checksum as opendbc defines it (``honda_checksum`` in
  ``opendbc/can/common.cc``, commaai/opendbc): the sum of the frame ID's nibbles and of
  every payload nibble but the checksum's (the last byte's low nibble), then
  ``(8 - sum) & 0xF``, plus 3 for an ID above 0x7FF (extended). Honda's messages carry a
  2-bit ``COUNTER`` beside it (``61|2@0+`` in opendbc's Honda DBCs): the counter's width
  is the bound signal's, whatever it is.

A rolling counter has the width of its DBC signal: it counts modulo ``2**bits``
(:attr:`FrameGuard.counter_mask`). Senders count freely (modulo :data:`COUNTER_WRAP`, a
multiple of every counter's modulus) and the guard takes the counter modulo its width.

:class:`FrameGuard` applies a message's checker and counter: it decodes only frames whose
checksum matches and encodes frames with counter and checksum filled in. The receive
checks of :mod:`fpev_can.canbus.rx` (DLC, counter, range, age) use it for every message,
whatever its integrity.
"""

from __future__ import annotations

from collections.abc import Callable

from fpev_can.canbus.codec import COUNTER_SIGNAL, CRC_SIGNAL, MessageCodec, Value
from fpev_can.canbus.e2e import COUNTER_MODULO, e2e_crc
from fpev_can.errors import DbcError

Checker = Callable[[int, bytes, bytes], int]

#: Senders' counters wrap here: 2**16 is a multiple of every counter modulus up to 16 bits.
COUNTER_WRAP = 0xFFFF
#: Widest rolling counter a guard takes, in bits.
COUNTER_MAX_BITS = 16

#: Checker name -> function; ``none`` (no checksum) is not in it.
CHECKERS: dict[str, Checker] = {}
#: Checker name -> the width of the value it computes, in bits (the signal's must equal it).
CHECKER_BITS: dict[str, int] = {}
NO_CHECKER = "none"


def register(name: str, bits: int) -> Callable[[Checker], Checker]:
    """Decorator: make ``checker`` (computing a ``bits``-bit value) available as ``name``."""

    def add(checker: Checker) -> Checker:
        CHECKERS[name] = checker
        CHECKER_BITS[name] = bits
        return checker

    return add


@register("crc8_j1850", 8)
def crc8_j1850_checksum(frame_id: int, payload: bytes, mask: bytes) -> int:
    """This project's E2E CRC-8 SAE J1850 over data ID and payload without the CRC byte."""
    return e2e_crc(frame_id, bytes(b for b, m in zip(payload, mask, strict=True) if m != 0xFF))


@register("toyota", 8)
def toyota_checksum(frame_id: int, payload: bytes, mask: bytes) -> int:
    """Toyota: length + the ID's bytes + the payload bytes but the checksum, mod 256."""
    total = len(payload) + sum(payload)  # the checksum's bits are cleared
    while frame_id:
        total += frame_id & 0xFF
        frame_id >>= 8
    return total & 0xFF


@register("honda", 4)
def honda_checksum(frame_id: int, payload: bytes, mask: bytes) -> int:
    """Honda (opendbc ``honda_checksum``): 8 minus the sum of the ID's and the payload's
    nibbles but the checksum's, plus 3 for an extended ID, modulo 16."""
    extended = frame_id > 0x7FF
    total = 0
    while frame_id:
        total += frame_id & 0xF
        frame_id >>= 4
    for b in payload:  # the checksum's nibble is cleared: it adds 0
        total += (b & 0xF) + (b >> 4)
    total = 8 - total + (3 if extended else 0)
    return total & 0xF


def checksum_mask(mc: MessageCodec, signal: str, checker: str) -> bytes:
    """The bits of the payload that ``signal`` occupies, one mask byte per payload byte;
    :class:`DbcError` unless it is an unsigned field of the checker's width that reads its
    raw value (scale 1, offset 0), as a checksum must."""
    sig = mc.message.get_signal_by_name(signal)
    bits = CHECKER_BITS[checker]
    if sig.is_signed or sig.scale != 1 or sig.offset != 0 or sig.length != bits:
        raise DbcError(
            f"{mc.name}.{signal} cannot hold the {checker} checksum: it must be an unsigned "
            f"field of {bits} bits with scale 1 and offset 0 (it is {sig.length} bits, "
            f"{'signed' if sig.is_signed else 'unsigned'}, scale {sig.scale}, "
            f"offset {sig.offset})"
        )
    mask = bytearray(mc.length)
    bit = sig.start  # DBC bit numbering: byte * 8 + bit in byte (0: least significant)
    for _ in range(sig.length):  # from the LSB up (Intel) or the MSB down (Motorola)
        mask[bit // 8] |= 1 << (bit % 8)
        if sig.byte_order == "little_endian":
            bit += 1
        else:
            bit = bit + 15 if bit % 8 == 0 else bit - 1
    return bytes(mask)


def counter_bits(mc: MessageCodec, signal: str) -> int:
    """Width of the rolling counter ``signal``; :class:`DbcError` unless it is an unsigned
    raw field of 1 to :data:`COUNTER_MAX_BITS` bits."""
    sig = mc.message.get_signal_by_name(signal)
    if sig.is_signed or sig.scale != 1 or sig.offset != 0 or not 1 <= sig.length <= 16:
        raise DbcError(
            f"{mc.name}.{signal} cannot be a rolling counter: it must be an unsigned field of "
            f"1 to {COUNTER_MAX_BITS} bits with scale 1 and offset 0 (it is {sig.length} "
            f"bits, {'signed' if sig.is_signed else 'unsigned'}, scale {sig.scale}, "
            f"offset {sig.offset})"
        )
    return int(sig.length)


class FrameGuard:
    """Checksum and rolling counter of one message, as its profile entry names them.

    ``decode(data)`` gives the values (in ``mc.signal_names`` order) of a frame whose
    checksum matches, else None; ``i_counter`` is the counter's index in them (None: the
    message has no counter) and ``counter_mask`` its modulus minus one (``2**bits - 1`` of
    the DBC signal). The length is the caller's check (``RxCheck`` does it first).
    """

    __slots__ = (
        "mc",
        "checker",
        "mask",
        "keep",
        "i_checksum",
        "i_counter",
        "counter_mask",
        "decode",
        "_payload",
    )

    checker: Checker | None
    mask: bytes
    keep: bytes
    i_checksum: int | None
    decode: Callable[[bytes], tuple[Value, ...] | None]

    def __init__(
        self, mc: MessageCodec, checker: str, checksum: str | None, counter: str | None
    ) -> None:
        self.mc = mc
        self._payload: list[int] | None = None  # fast path: payload signals' indices
        self.i_counter = mc.signal_index(counter) if counter else None
        self.counter_mask = (1 << counter_bits(mc, counter)) - 1 if counter else COUNTER_MODULO - 1
        self.mask = self.keep = b""
        if checker == NO_CHECKER:
            self.checker, self.i_checksum = None, None
            self.decode = mc.decode
            return
        if checker not in CHECKERS:
            raise DbcError(
                f"{mc.name}: unknown checker {checker!r} (known: "
                f"{', '.join([NO_CHECKER, *CHECKERS])})"
            )
        if not checksum:
            raise DbcError(f"{mc.name}: checker {checker} needs the checksum signal")
        self.checker = CHECKERS[checker]
        self.i_checksum = mc.signal_index(checksum)
        self.mask = checksum_mask(mc, checksum, checker)
        self.keep = bytes(0xFF ^ m for m in self.mask)
        if (checker, checksum, counter) == (
            "crc8_j1850",
            CRC_SIGNAL,
            COUNTER_SIGNAL,
        ) and mc.has_e2e:
            self.decode = mc.decode_e2e  # the codec table's CRC check: the fast path
            self._payload = [mc.signal_index(n) for n in mc.payload_names]
        else:
            self.decode = self._checked_decode

    def expected(self, data: bytes) -> int:
        """The checksum ``data`` must carry (its own checksum bits are ignored)."""
        checker = self.checker
        if checker is None:
            return 0
        cleared = bytes(b & k for b, k in zip(data, self.keep, strict=True))
        return checker(self.mc.frame_id, cleared, self.mask)

    def _checked_decode(self, data: bytes) -> tuple[Value, ...] | None:
        values = self.mc.decode(data)
        i = self.i_checksum
        if i is not None and values[i] != self.expected(data):
            return None
        return values

    def encode(self, values: list[Value], counter: int) -> bytes:
        """Payload from ``values`` (``mc.signal_names`` order, modified in place) with the
        counter (modulo its width) and the checksum filled in."""
        if self._payload is not None:
            return self.mc.encode_e2e([values[i] for i in self._payload], counter)
        if self.i_counter is not None:
            values[self.i_counter] = counter & self.counter_mask
        i = self.i_checksum
        if i is None:
            return self.mc.encode(values)
        values[i] = 0
        values[i] = self.expected(self.mc.encode(values))
        return self.mc.encode(values)
