"""Building the nodes from a configuration and a vehicle profile: DBC, protocol, bus.

:func:`load_setup` is the one way a command gets what it runs with: the configuration
file (or the packaged default), the command's overrides, the vehicle profile's ``config``
keys over both, and the protocol built and checked from the result, as one
:class:`Setup`. :func:`emulated_config` is the configuration of a station that emulates
a coarser load-side encoder (``replay --emulate-bits``).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from fpev_can.canbus.bus import filters_for_ids, open_bus, resolve_bus_settings
from fpev_can.canbus.codec import Codec
from fpev_can.config import Config, load_config, with_overrides
from fpev_can.errors import ConfigError, FpevError
from fpev_can.estimation.differentiator import cutoff_for_bits
from fpev_can.vehicles.profile import (
    DEFAULT_PROFILE,
    VehicleProfile,
    apply_profile_config,
    load_profile,
    profile_dbc,
)
from fpev_can.vehicles.protocol import Protocol

log = logging.getLogger("fpev_can.setup")


def load_protocol(
    cfg: Config, dbc: str | Path | None = None, vehicle: str | Path | None = None
) -> Protocol:
    """The vehicle profile at ``vehicle`` (default: the packaged FPEV4 one) on its DBC,
    checked against ``cfg`` with the profile's ``config`` keys applied over it
    (:func:`~fpev_can.vehicles.profile.apply_profile_config`: the car's keys, limits only
    tighter unless ``service.profile_may_loosen`` allows; each key logged with its old
    and new value). The result's ``cfg`` is the configuration to run with. The DBC is
    ``dbc`` if given, else the profile's, else ``cfg.bus.dbc``, else the packaged
    fpev4.dbc."""
    profile = load_profile(vehicle)
    source = str(vehicle or DEFAULT_PROFILE.name)
    if profile.config:
        cfg, changes = apply_profile_config(cfg, profile, source)
        for c in changes:
            log.log(
                logging.WARNING if c.loosens else logging.INFO,
                "%s: config: %s: %r -> %r%s",
                source,
                c.key,
                c.old,
                c.new,
                " (loosens a safety limit: allowed by service.profile_may_loosen)"
                if c.loosens
                else "",
            )
    path = dbc_choice(cfg, profile, dbc, vehicle)
    return Protocol(
        Codec.from_dbc(path, strict=profile.dbc_strict),
        cfg,
        source=str(path or "packaged fpev4.dbc"),
        profile=profile,
        profile_source=source,
    )


@dataclass(frozen=True)
class Setup:
    """What a command, a station, a replay and the fleet run with: the protocol of one
    vehicle profile on its DBC, built and checked from the effective configuration, which
    it carries (:attr:`cfg`: the file's, the command's overrides, the profile's keys), and
    the station's configuration built from it (:attr:`station_cfg`: the same, or that of
    a coarser emulated load-side encoder, ``replay --emulate-bits``). Made by
    :func:`load_setup`; it takes no configuration of its own, so a station can never be
    given one that does not belong to its protocol."""

    protocol: Protocol
    #: Load-side bits the station emulates (None: the log's own resolution).
    emulate_bits: int | None = None
    #: The emulated station's differentiator cutoff (None: the paper's for those bits).
    emulate_cutoff_hz: float | None = None
    #: The configuration the station runs with: :attr:`cfg`, or its emulated one.
    station_cfg: Config = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        cfg, bits, hz = self.protocol.cfg, self.emulate_bits, self.emulate_cutoff_hz
        if hz is not None:
            _check_emulated_cutoff(cfg, bits, hz)
        if bits is None:
            object.__setattr__(self, "station_cfg", cfg)
            return
        native = cfg.encoders.load_bits
        if not 4 <= bits <= native:
            raise FpevError(
                f"--emulate-bits {bits}: must be 4 to {native} (the log's load-side resolution)"
            )
        object.__setattr__(self, "station_cfg", emulated_config(cfg, bits, self.emulate_cutoff_hz))

    @property
    def cfg(self) -> Config:
        """The effective configuration: the one the protocol was built and checked with."""
        return self.protocol.cfg

    @property
    def load_shift(self) -> int:
        """Bits the station drops from each load-side position (0: none emulated)."""
        bits = self.emulate_bits
        return 0 if bits is None else self.cfg.encoders.load_bits - bits

    def native(self) -> Setup:
        """This setup at the log's own resolution (itself when it emulates nothing)."""
        return self if self.emulate_bits is None else Setup(self.protocol)


def _check_emulated_cutoff(cfg: Config, bits: int | None, hz: float) -> None:
    """``--emulate-cutoff`` needs ``--emulate-bits`` and a frequency in (0, Nyquist)."""
    if bits is None:
        raise FpevError(f"--emulate-cutoff {hz:g}: needs --emulate-bits")
    rate = 1 / cfg.estimator.sample_time_s
    if not (math.isfinite(hz) and 0 < hz < rate / 2):
        raise FpevError(
            f"--emulate-cutoff {hz:g}: must be above 0 and below {rate / 2:g} Hz "
            f"(half the {rate:g} Hz sample rate)"
        )


def load_setup(
    config: str | Path | Config | None = None,
    *,
    vehicle: str | Path | None = None,
    dbc: str | Path | None = None,
    overrides: Mapping[str, Any] | None = None,
    overrides_source: str = "command line",
    emulate_bits: int | None = None,
    emulate_cutoff_hz: float | None = None,
) -> Setup:
    """The :class:`Setup` for a command: the configuration at ``config`` (a file, or the
    packaged fpev4_sawyer.yaml when None; a :class:`Config` is taken as it is), the
    command's ``overrides`` (dotted keys, errors naming ``overrides_source``), then the
    vehicle profile at ``vehicle`` with its ``config`` keys on its DBC (or ``dbc``):
    :func:`load_protocol`. ``emulate_bits`` (``replay --emulate-bits``) and
    ``emulate_cutoff_hz`` give the station's emulated encoder
    (:func:`emulated_config`), the bits checked against the effective load-side
    resolution here, before any work."""
    cfg = config if isinstance(config, Config) else load_config(config)
    if overrides:
        cfg = with_overrides(cfg, dict(overrides), overrides_source)
    return Setup(load_protocol(cfg, dbc, vehicle), emulate_bits, emulate_cutoff_hz)


def emulated_config(cfg: Config, bits: int, cutoff_hz: float | None = None) -> Config:
    """The configuration of a station that reads ``cfg``'s load-side positions reduced to
    ``bits`` bits: ``encoders.load_bits`` set to ``bits`` and the differentiator's
    cutoff to ``cutoff_hz`` (default: the paper's for that resolution, else scaled,
    :func:`~fpev_can.estimation.differentiator.cutoff_for_bits`)."""
    fc = cutoff_hz or cutoff_for_bits(bits, cfg.encoders.load_bits, cfg.estimator.cutoff_hz)
    overrides = {"encoders.load_bits": bits, "estimator.cutoff_hz": fc}
    return with_overrides(cfg, overrides, "--emulate-bits")


def check_lockstep(proto: Protocol, what: str = "lockstep") -> None:
    """Raise :class:`ConfigError` now if ``proto`` cannot run in lockstep: there the
    controller's cycles follow the vehicle's sensor frames (no clock), so one sensor
    message must come every control cycle; a car whose wheel speeds and acceleration
    all come slower (the RAV4's 83 Hz, a 50 Hz ABS) runs on the wall clock only."""
    if proto.sensor_ids or not proto.outputs.torque_messages:
        return
    ts = proto.cfg.estimator.sample_time_s
    rates = ", ".join(
        f"{mc.name} every {proto.periods[mc.frame_id]} cycles"
        for mc in dict.fromkeys([*proto.wheel_messages, proto.accel_message])
    )
    raise ConfigError(
        f"{proto.profile_source}: {what} needs a sensor message every control cycle "
        f"(the controller's cycles follow the simulated vehicle's frames), and this car "
        f"has none: {rates} of estimator.sample_time_s {ts:g} s. Run it on the wall clock "
        "(fpev-can run and fpev-can sim without --lockstep), or give one wheel or "
        "acceleration message the cycle rate (messages.<name>.rate_hz)"
    )


def dbc_choice(
    cfg: Config, profile: VehicleProfile, dbc: str | Path | None, vehicle: str | Path | None
) -> str | Path | None:
    """The DBC to load: ``dbc``, else the profile's, else ``cfg.bus.dbc`` (None: packaged)."""
    return dbc or profile_dbc(profile, vehicle) or cfg.bus.dbc


def dbc_path(cfg: Config, dbc: str | Path | None = None, vehicle: str | Path | None = None) -> Path:
    """The DBC file :func:`load_protocol` loads for these arguments."""
    from fpev_can.canbus import DEFAULT_DBC

    return Path(dbc_choice(cfg, load_profile(vehicle), dbc, vehicle) or DEFAULT_DBC)


def bus_settings(cfg: Config, command_line: dict[str, Any] | None = None) -> dict[str, Any]:
    """The settings of the bus to open: ``command_line`` (the bus options of
    :func:`fpev_can.commands._helpers.bus_options`), then ``cfg.bus``, then python-can's
    own configuration (:func:`~fpev_can.canbus.bus.resolve_bus_settings`)."""
    b = cfg.bus
    return resolve_bus_settings(
        command_line or {},
        {
            "interface": b.interface,
            "channel": b.channel,
            "bitrate": b.bitrate,
            "fd": b.fd,
            "data_bitrate": b.data_bitrate,
        },
    )


def bus_factory(
    cfg: Config,
    ids: list[int],
    *,
    interface: str | None = None,
    channel: str | None = None,
    settings: dict[str, Any] | None = None,
) -> Callable[[], can.BusABC]:
    """A function that opens the bus with kernel filters for ``ids``.

    ``settings`` from :func:`bus_settings`; without them, ``interface`` and ``channel``
    over the config and python-can's configuration.
    """
    if settings is None:
        settings = bus_settings(cfg, {"interface": interface, "channel": channel})
    filters = filters_for_ids(ids, extended=False) if cfg.bus.kernel_filters else None

    def factory() -> can.BusABC:
        return open_bus(can_filters=filters, **settings)

    return factory
