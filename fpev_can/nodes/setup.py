"""Building the nodes from a configuration: DBC, protocol, bus."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import can

from fpev_can.canbus.bus import filters_for_ids, open_bus
from fpev_can.canbus.codec import Codec
from fpev_can.config import Config
from fpev_can.nodes.protocol import Protocol


def load_protocol(cfg: Config, dbc: str | Path | None = None) -> Protocol:
    """The DBC (``dbc`` or ``cfg.bus.dbc`` or the packaged one), checked against ``cfg``."""
    path = dbc or cfg.bus.dbc
    return Protocol(Codec.from_dbc(path), cfg, source=str(path or "packaged fpev4.dbc"))


def bus_factory(cfg: Config, ids: list[int], *, interface: str | None = None,
                channel: str | None = None) -> Callable[[], can.BusABC]:
    """A function that opens the configured bus with kernel filters for ``ids``."""
    b = cfg.bus
    iface = interface or b.interface
    chan = channel or b.channel
    filters = filters_for_ids(ids, extended=False) if b.kernel_filters else None

    def factory() -> can.BusABC:
        return open_bus(iface, chan, bitrate=b.bitrate, fd=b.fd, data_bitrate=b.data_bitrate,
                        can_filters=filters)
    return factory
