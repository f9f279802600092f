"""CAN layer: DBC codec with E2E protection, receive checks, bus opening, bus load.

``DEFAULT_DBC`` is the packaged copy of ``dbc/fpev4.dbc`` (``fpev_can/data/fpev4.dbc``).
"""

from __future__ import annotations

from pathlib import Path

#: The DBC shipped with the package; ``dbc/fpev4.dbc`` in the repository is its source.
DEFAULT_DBC: Path = Path(__file__).resolve().parent.parent / "data" / "fpev4.dbc"

from fpev_can.canbus.bus import BusOpenError, filters_for_ids, open_bus  # noqa: E402
from fpev_can.canbus.busload import bus_load, frame_bits  # noqa: E402
from fpev_can.canbus.codec import Codec, FrameLengthError, MessageCodec  # noqa: E402
from fpev_can.canbus.e2e import counter_delta, crc8_j1850, e2e_crc, next_counter  # noqa: E402
from fpev_can.canbus.rx import RangeCheck, RxCheck, RxStats  # noqa: E402

__all__ = [
    "DEFAULT_DBC",
    "BusOpenError",
    "Codec",
    "FrameLengthError",
    "MessageCodec",
    "RangeCheck",
    "RxCheck",
    "RxStats",
    "bus_load",
    "counter_delta",
    "crc8_j1850",
    "e2e_crc",
    "filters_for_ids",
    "frame_bits",
    "next_counter",
    "open_bus",
]
