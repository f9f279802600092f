"""Integrity of a CAN message: a checksum byte, a rolling counter, both or neither.

A *checker* computes the checksum byte a frame must carry. Each is one small function
``checker(frame_id, payload, byte) -> int`` (``byte``: the index of the checksum byte in
the payload), registered by name in :data:`CHECKERS` with :func:`register`; a vehicle
profile names it per message (``messages.<NAME>.checker``). Adding a car's checksum is
one function here. Shipped:

* ``crc8_j1850``: this project's E2E CRC (:mod:`fpev_can.canbus.e2e`): CRC-8 SAE J1850
  over the data ID (ID low byte, high byte) and the payload without the checksum byte;
* ``toyota``: Toyota's checksum as opendbc defines it (``toyota_checksum`` in
  ``opendbc/can/common.cc``): the payload length, plus each byte of the frame ID, plus
  every payload byte but the checksum (the last one), modulo 256.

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

Checker = Callable[[int, bytes, int], int]

#: Checker name -> function; ``none`` (no checksum) is not in it.
CHECKERS: dict[str, Checker] = {}
NO_CHECKER = "none"


def register(name: str) -> Callable[[Checker], Checker]:
    """Decorator: make ``checker`` available to profiles as ``name``."""

    def add(checker: Checker) -> Checker:
        CHECKERS[name] = checker
        return checker

    return add


@register("crc8_j1850")
def crc8_j1850_checksum(frame_id: int, payload: bytes, byte: int) -> int:
    """This project's E2E CRC-8 SAE J1850 over data ID and payload without the CRC byte."""
    return e2e_crc(frame_id, payload[:byte] + payload[byte + 1 :])


@register("toyota")
def toyota_checksum(frame_id: int, payload: bytes, byte: int) -> int:
    """Toyota: length + the ID's bytes + the payload bytes but the checksum, mod 256."""
    total = len(payload) + sum(payload) - payload[byte]
    while frame_id:
        total += frame_id & 0xFF
        frame_id >>= 8
    return total & 0xFF


def checksum_byte(mc: MessageCodec, signal: str) -> int:
    """Index of the payload byte that ``signal`` fills; :class:`DbcError` unless it is one
    whole, byte-aligned byte."""
    sig = mc.message.get_signal_by_name(signal)
    if sig.length != 8 or sig.start % 8 != (7 if sig.byte_order == "big_endian" else 0):
        raise DbcError(
            f"{mc.name}.{signal} must be one whole byte to hold a checksum "
            f"(it is {sig.length} bits from bit {sig.start})"
        )
    return sig.start // 8


class FrameGuard:
    """Checksum and rolling counter of one message, as its profile entry names them.

    ``decode(data)`` gives the values (in ``mc.signal_names`` order) of a frame whose
    checksum matches, else None; ``i_counter`` is the counter's index in them (None: the
    message has no counter). The length is the caller's check (``RxCheck`` does it first).
    """

    __slots__ = ("mc", "checker", "byte", "i_checksum", "i_counter", "decode", "_payload")

    checker: Checker | None
    byte: int | None
    i_checksum: int | None
    decode: Callable[[bytes], tuple[Value, ...] | None]

    def __init__(
        self, mc: MessageCodec, checker: str, checksum: str | None, counter: str | None
    ) -> None:
        self.mc = mc
        self._payload: list[int] | None = None  # fast path: payload signals' indices
        self.i_counter = mc.signal_index(counter) if counter else None
        if counter and mc.message.get_signal_by_name(counter).length != 4:
            raise DbcError(
                f"{mc.name}.{counter} has "
                f"{mc.message.get_signal_by_name(counter).length} bits; the rolling "
                f"counter is 4 bits (0..{COUNTER_MODULO - 1})"
            )
        if checker == NO_CHECKER:
            self.checker, self.byte, self.i_checksum = None, None, None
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
        self.byte = checksum_byte(mc, checksum)
        if (checker, checksum, counter) == (
            "crc8_j1850",
            CRC_SIGNAL,
            COUNTER_SIGNAL,
        ) and mc.has_e2e:
            self.decode = mc.decode_e2e  # the codec's generated CRC check: the fast path
            self._payload = [mc.signal_index(n) for n in mc.payload_names]
        else:
            self.decode = self._checked_decode

    def _checked_decode(self, data: bytes) -> tuple[Value, ...] | None:
        checker, b = self.checker, self.byte
        if checker is not None and b is not None and data[b] != checker(self.mc.frame_id, data, b):
            return None
        return self.mc.decode(data)

    def encode(self, values: list[Value], counter: int) -> bytes:
        """Payload from ``values`` (``mc.signal_names`` order, modified in place) with the
        counter (mod 16) and the checksum filled in."""
        if self._payload is not None:
            return self.mc.encode_e2e([values[i] for i in self._payload], counter)
        if self.i_counter is not None:
            values[self.i_counter] = counter % COUNTER_MODULO
        if self.checker is None or self.byte is None or self.i_checksum is None:
            return self.mc.encode(values)  # no checker: the three are None together
        values[self.i_checksum] = 0
        data = self.mc.encode(values)
        b = self.byte
        return data[:b] + bytes((self.checker(self.mc.frame_id, data, b),)) + data[b + 1 :]
