"""One setup: the configuration and the protocol built together (fpev_can.nodes.setup)."""

import ast
import dataclasses
import inspect
from pathlib import Path

import pytest

from fpev_can.config import load_config
from fpev_can.errors import FpevError
from fpev_can.nodes.setup import Setup, emulated_config, load_protocol, load_setup
from fpev_can.nodes.station import ControllerStation

REPO = Path(__file__).resolve().parents[1]
RAV4 = REPO / "configs" / "vehicles" / "rav4_2018.yaml"


def test_the_setup_carries_the_configuration_the_protocol_was_built_with():
    setup = load_setup(
        None, vehicle=RAV4, overrides={"scenario.duration_s": 3.0}, overrides_source="--duration"
    )
    assert setup.cfg is setup.protocol.cfg
    assert setup.cfg.scenario.duration_s == 3.0  # the command's override
    assert setup.cfg.vehicle.tire_radius_m == 0.362  # the profile's key, over the file's
    assert load_config().vehicle.tire_radius_m != 0.362
    with pytest.raises(FpevError, match=r"--duration: scenario\.nope: unknown key"):
        load_setup(None, overrides={"scenario.nope": 1}, overrides_source="--duration")


def test_a_station_cannot_be_built_from_a_mismatched_pair():
    """The review's example: the packaged configuration (r = 0.287) beside a RAV4
    protocol (built at r = 0.362). The station takes a Setup, which takes no
    configuration: there is no pair to hand it."""
    cfg = load_config()
    proto = load_protocol(cfg, vehicle=RAV4)  # converts at r = 0.362, the file says 0.287
    assert cfg.vehicle.tire_radius_m != proto.cfg.vehicle.tire_radius_m
    with pytest.raises(TypeError):
        ControllerStation(cfg, proto)  # type: ignore[call-arg]
    with pytest.raises(TypeError):
        Setup(proto, cfg=cfg)  # type: ignore[call-arg]
    params = inspect.signature(ControllerStation).parameters
    assert [n for n, p in params.items() if p.kind is p.POSITIONAL_OR_KEYWORD] == ["setup"]
    assert "cfg" not in params and "station_cfg" not in [
        f.name for f in dataclasses.fields(Setup) if f.init
    ]
    station = ControllerStation(Setup(proto))
    assert station.cfg is proto.cfg and station.cfg.vehicle.tire_radius_m == 0.362
    assert station.core.cfg.vehicle.tire_radius_m == 0.362  # the core estimates at 0.362


def test_an_emulated_encoder_has_one_configuration_built_with_the_setup():
    setup = load_setup(None, emulate_bits=12)
    native = setup.native()
    assert native.station_cfg is native.cfg is setup.cfg and native.load_shift == 0
    ecfg = setup.station_cfg
    assert ecfg == emulated_config(setup.cfg, 12)
    assert ecfg.encoders.load_bits == 12 and ecfg.estimator.cutoff_hz == 12.0  # the paper's
    assert load_setup(None, emulate_bits=12, emulate_cutoff_hz=30.0).station_cfg == (
        emulated_config(setup.cfg, 12, 30.0)
    )
    station = ControllerStation(setup)
    assert station.cfg is ecfg and station.load_shift == setup.cfg.encoders.load_bits - 12
    assert ControllerStation(native).load_shift == 0
    with pytest.raises(FpevError, match=r"--emulate-bits 3: must be 4 to 20"):
        load_setup(None, emulate_bits=3)
    with pytest.raises(FpevError, match=r"--emulate-cutoff 30: needs --emulate-bits"):
        load_setup(None, emulate_cutoff_hz=30.0)
    with pytest.raises(FpevError, match=r"--emulate-cutoff 600: must be above 0 and below 500"):
        load_setup(None, emulate_bits=12, emulate_cutoff_hz=600.0)


@pytest.mark.parametrize(
    "path", sorted((REPO / "fpev_can" / "commands").glob("*.py")), ids=lambda p: p.name
)
def test_no_command_builds_its_own_pair(path):
    """Commands take their configuration and protocol from load_setup: none calls
    load_protocol or reads a protocol's configuration beside its own."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    calls = {
        n.func.id if isinstance(n.func, ast.Name) else getattr(n.func, "attr", "")
        for n in ast.walk(tree)
        if isinstance(n, ast.Call)
    }
    assert "load_protocol" not in calls
    assert not [
        n.lineno
        for n in ast.walk(tree)
        if isinstance(n, ast.Attribute)
        and n.attr == "cfg"
        and getattr(n.value, "id", "") == "proto"
    ]
