"""Worst-case bus load of a DBC layout: frame lengths with bit stuffing, per-frame rates.

Classic CAN (ISO 11898-1), bits on the wire including the 3-bit interframe space:

* 11-bit ID: ``8n + 47`` nominal, plus at most ``floor((34 + 8n - 1) / 4)`` stuff bits;
* 29-bit ID: ``8n + 67`` nominal, plus at most ``floor((54 + 8n - 1) / 4)`` stuff bits.

CAN FD is an estimate (within about one nominal bit): the arbitration phase (SOF..BRS,
17 bits for an 11-bit ID, 36 for a 29-bit ID) and the tail (CRC delimiter, ACK, EOF,
IFS: 13 bits) run at the nominal bitrate; ESI, DLC, data, stuff count (4) and CRC (17
bits up to 16 data bytes, else 21) plus the fixed stuff bits of the CRC field (6 or 7)
run at the data bitrate when the frame uses bit rate switching. Dynamic stuff bits, at
most ``floor((L - 1) / 4)`` over the L bits from SOF to the end of data, are charged to
the phase they fall in. FD frame times are reported in nominal bit times.
"""

from __future__ import annotations

from typing import Any

#: Payload lengths a CAN FD frame can carry; others are padded up to the next one.
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)

#: The layout rule of DESIGN.md: worst-case load must stay at or below this fraction.
MAX_WORST_CASE_LOAD = 0.80


def frame_bits(data_bytes: int, extended: bool = False, worst_case: bool = True) -> int:
    """Bits of a classic CAN data frame with ``data_bytes`` (0..8), interframe space included."""
    if not 0 <= data_bytes <= 8:
        raise ValueError(f"classic CAN carries 0..8 data bytes, not {data_bytes}")
    data = 8 * data_bytes
    fixed, stuffable = (67, 54) if extended else (47, 34)
    return data + fixed + ((stuffable + data - 1) // 4 if worst_case else 0)


def fd_padded_length(data_bytes: int) -> int:
    """The CAN FD payload length that carries ``data_bytes`` (e.g. 10 -> 12)."""
    for length in FD_LENGTHS:
        if length >= data_bytes:
            return length
    raise ValueError(f"CAN FD carries at most 64 data bytes, not {data_bytes}")


def fd_frame_time(
    data_bytes: int,
    bitrate: int,
    data_bitrate: int | None = None,
    extended: bool = False,
    worst_case: bool = True,
) -> float:
    """Seconds on the wire of a CAN FD frame (estimate); ``data_bitrate=None``: no rate switch."""
    n = fd_padded_length(data_bytes)
    arbitration = 36 if extended else 17
    data_phase = 1 + 4 + 8 * n + 4 + (17 if n <= 16 else 21) + (6 if n <= 16 else 7)
    stuff_arbitration = stuff_data = 0
    if worst_case:
        stuff_arbitration = (arbitration - 1) // 4
        stuff_data = (arbitration + 5 + 8 * n - 1) // 4 - stuff_arbitration
    fast = data_bitrate or bitrate
    return (arbitration + stuff_arbitration + 13) / bitrate + (data_phase + stuff_data) / fast


def _frame_bit_times(
    message: Any, bitrate: int, data_bitrate: int | None, worst_case: bool
) -> float:
    if not message.is_fd:
        return frame_bits(message.length, message.is_extended_frame, worst_case)
    return (
        fd_frame_time(message.length, bitrate, data_bitrate, message.is_extended_frame, worst_case)
        * bitrate
    )


def bus_load(db: Any, bitrate: int = 1_000_000, data_bitrate: int | None = None) -> dict:
    """Per-frame and total bus load of a cantools database at ``bitrate`` bit/s.

    Rates come from each message's ``GenMsgCycleTime``; messages without one are listed
    under ``event_driven`` and not counted. Loads are fractions of the bus time;
    ``share`` is a frame's part of the total worst-case load.
    """
    if bitrate <= 0:
        raise ValueError(f"bitrate must be positive, not {bitrate}")
    frames, event_driven = [], []
    for message in sorted(db.messages, key=lambda m: m.frame_id):
        cycle_ms = message.cycle_time or 0
        if cycle_ms <= 0:
            event_driven.append(message.name)
            continue
        rate = 1000.0 / cycle_ms
        nominal = _frame_bit_times(message, bitrate, data_bitrate, worst_case=False)
        worst = _frame_bit_times(message, bitrate, data_bitrate, worst_case=True)
        frames.append(
            {
                "name": message.name,
                "frame_id": message.frame_id,
                "extended": message.is_extended_frame,
                "fd": bool(message.is_fd),
                "dlc": message.length,
                "cycle_time_ms": cycle_ms,
                "rate_hz": rate,
                "bits_nominal": nominal,
                "bits_worst_case": worst,
                "load_nominal": rate * nominal / bitrate,
                "load_worst_case": rate * worst / bitrate,
            }
        )
    total_worst = sum(f["load_worst_case"] for f in frames)
    for f in frames:
        f["share"] = f["load_worst_case"] / total_worst if total_worst else 0.0
    return {
        "bitrate": bitrate,
        "data_bitrate": data_bitrate,
        "frames": frames,
        "frames_per_second": sum(f["rate_hz"] for f in frames),
        "bus_load_nominal": sum(f["load_nominal"] for f in frames),
        "bus_load_worst_case": total_worst,
        "max_worst_case_load": MAX_WORST_CASE_LOAD,
        "event_driven": event_driven,
    }
