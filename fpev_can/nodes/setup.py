"""Building the nodes from a configuration and a vehicle profile: DBC, protocol, bus."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import can

from fpev_can.canbus.bus import filters_for_ids, open_bus
from fpev_can.canbus.codec import Codec
from fpev_can.config import Config
from fpev_can.nodes.protocol import Protocol
from fpev_can.vehicles.profile import DEFAULT_PROFILE, load_profile, profile_dbc


def load_protocol(cfg: Config, dbc: str | Path | None = None,
                  vehicle: str | Path | None = None) -> Protocol:
    """The vehicle profile at ``vehicle`` (default: the packaged FPEV4 one) on its DBC,
    checked against ``cfg``. The DBC is ``dbc`` if given, else the profile's, else
    ``cfg.bus.dbc``, else the packaged fpev4.dbc."""
    profile = load_profile(vehicle)
    path = dbc or profile_dbc(profile, vehicle) or cfg.bus.dbc
    return Protocol(Codec.from_dbc(path, strict=profile.dbc_strict), cfg,
                    source=str(path or "packaged fpev4.dbc"),
                    profile=profile, profile_source=str(vehicle or DEFAULT_PROFILE.name))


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
