"""AUTOSAR-E2E-style frame protection: CRC-8 SAE J1850 over data ID + payload, 4-bit counter.

Layout used by every frame of ``fpev4.dbc`` (the codec finds the signals by name, so
another DBC may place them elsewhere as long as ``CRC`` is one whole byte):

* byte 0 is ``CRC``: CRC-8 SAE J1850 (poly 0x1D, init 0xFF, xor-out 0xFF) over the
  *data ID* -- the frame ID's low byte, then its high byte -- followed by the payload
  with the CRC byte left out (bytes 1 .. DLC-1). A frame replayed under another ID,
  or cut short, fails the check;
* bits 8-11 (low nibble of byte 1) are ``COUNTER``, incremented by one (mod 16) per
  transmission of that frame.
"""

from __future__ import annotations

CRC8_POLY = 0x1D
CRC8_INIT = 0xFF
CRC8_XOR_OUT = 0xFF
COUNTER_MODULO = 16


def _make_table(poly: int) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        reg = byte
        for _ in range(8):
            reg = ((reg << 1) ^ poly) & 0xFF if reg & 0x80 else (reg << 1) & 0xFF
        table.append(reg)
    return tuple(table)


CRC8_TABLE = _make_table(CRC8_POLY)


def crc8_j1850(data: bytes, init: int = CRC8_INIT) -> int:
    """CRC-8 SAE J1850 of ``data``; ``crc8_j1850(b"123456789") == 0x4B``.

    ``init`` is the register preset. To continue a CRC over more data, pass the previous
    result XOR :data:`CRC8_XOR_OUT`: ``crc8_j1850(b, crc8_j1850(a) ^ 0xFF) == crc8_j1850(a + b)``.
    """
    table = CRC8_TABLE
    reg = init
    for byte in data:
        reg = table[reg ^ byte]
    return reg ^ CRC8_XOR_OUT


def data_id(frame_id: int) -> bytes:
    """The two data-ID bytes of a frame: the ID's low byte, then its high byte."""
    return bytes((frame_id & 0xFF, (frame_id >> 8) & 0xFF))


def crc_preset(frame_id: int) -> int:
    """CRC register after the data ID of ``frame_id``: the ``init`` for the payload bytes."""
    return crc8_j1850(data_id(frame_id)) ^ CRC8_XOR_OUT


def e2e_crc(frame_id: int, payload_without_crc: bytes) -> int:
    """E2E CRC of a frame: CRC-8 SAE J1850 over its data ID, then the payload minus the CRC byte."""
    return crc8_j1850(payload_without_crc, crc_preset(frame_id))


def next_counter(counter: int) -> int:
    """The rolling counter value that follows ``counter`` (0..15, wraps to 0)."""
    return (counter + 1) % COUNTER_MODULO


def counter_delta(previous: int, current: int) -> int:
    """Counter steps from ``previous`` to ``current``, 0..15.

    0: the frame repeats the previous one (stuck sender or duplicate); 1: in sequence;
    more than 1: ``delta - 1`` frames were lost (or the sender restarted).
    """
    return (current - previous) % COUNTER_MODULO
