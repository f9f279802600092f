"""Re-anchoring the speed estimate (estimation/anchor.py): when, on which wheels, how much."""

from __future__ import annotations

import math

import pytest
import yaml

from fpev_can.config import with_overrides
from fpev_can.core import ControllerCore, CycleInput, WheelSetup
from fpev_can.errors import ConfigError
from fpev_can.estimation.anchor import SpeedAnchor
from fpev_can.estimation.slip import SlipRatioEstimator
from fpev_can.vehicles.profile import DEFAULT_PROFILE, load_profile

R, TS = 0.3, 0.001


def _anchor(driven, tau=0.5, torque_max=20.0, spread=0.02) -> SpeedAnchor:
    return SpeedAnchor(R, TS, tau, driven, torque_max, spread, 0.1)


def test_undriven_wheels_anchor_whatever_the_torque():
    a = _anchor([True, True, False, False])
    assert a.anchors == [2, 3] and a.gated == []
    w = [60.0, 61.0, 50.0, 50.5]  # the driven front wheels slip
    assert a.reference(w, [400.0, 400.0, 0.0, 0.0]) == pytest.approx(R * 50.25)


def test_all_driven_wheels_anchor_only_at_low_torque():
    a = _anchor([True] * 4)
    w = [50.0, 50.2, 50.1, 50.3]
    assert a.reference(w, [10.0, -10.0, 0.0, 20.0]) == pytest.approx(R * 50.15)
    assert a.reference(w, [10.0, 25.0, 0.0, 0.0]) is None  # one wheel pulls too hard


def test_wheels_that_disagree_stop_the_anchoring():
    a = _anchor([False, False], spread=0.02)
    assert a.reference([50.0, 50.9], [0, 0]) is not None  # 1.8 % apart
    assert a.reference([50.0, 51.1], [0, 0]) is None  # 2.2 % apart: one slips
    assert a.reference([50.0, math.nan], [0, 0]) is None  # not a number: never
    assert a.reference([0.0, 0.0], [0, 0]) == 0.0  # at rest: anchored to 0


def test_the_blend_is_first_order_with_time_constant_tau():
    """At constant wheel speed and zero acceleration the error decays as exp(-t/tau)."""
    tau = 0.2
    a, sre = _anchor([False], tau=tau), SlipRatioEstimator(R, TS, 0.5, 0.1, 20.0, "speed")
    w = 15.0 / R
    for _ in range(200):  # 0.2 s = tau
        sre.step(w, 0.0, 0.0)
        lam = sre.anchor(w, a.reference([w], [0.0]), a.gain)
    assert sre.speed - 15.0 == pytest.approx(5.0 * math.exp(-1.0), rel=1e-9)
    assert lam == pytest.approx((R * w - sre.speed) / sre.speed)


def test_a_biased_accelerometer_settles_at_bias_times_tau():
    """The complementary filter's steady state: an acceleration error b leaves b * tau,
    where the paper's integration grows as b * t."""
    tau, bias = 0.5, 0.3
    a = _anchor([False], tau=tau)
    on, off = (SlipRatioEstimator(R, TS, 0.5, 0.1, 15.0, "speed") for _ in range(2))
    w = 15.0 / R
    for _ in range(10_000):  # 10 s
        on.step(w, 0.0, bias)
        on.anchor(w, R * w, a.gain)
        off.step(w, 0.0, bias)
    assert on.speed - 15.0 == pytest.approx(bias * tau, rel=0.01)
    assert off.speed - 15.0 == pytest.approx(bias * 10.0, rel=1e-6)


def test_eq10_form_keeps_speed_and_slip_consistent():
    sre = SlipRatioEstimator(R, TS, 0.5, 0.1, 10.0, "eq10")
    w = 12.0 / R
    sre.step(w, 0.0, 0.0)
    sre.step(w, 0.0, 0.0)  # now in eq. 10
    assert sre.eq10
    lam = sre.anchor(w, 11.0, 0.5)
    assert (1.0 - lam) * R * w == pytest.approx(sre.speed)
    assert sre.speed == pytest.approx(10.0 + 0.5 * (11.0 - 10.0), rel=1e-6)


def test_core_anchors_only_when_configured(sawyer_cfg):
    """Off by default (the paper's estimator, bit for bit); on, the core re-anchors on the
    undriven wheels while the driven ones spin."""
    assert sawyer_cfg.estimator.reanchor_tau_s == 0.0
    cfg = with_overrides(
        sawyer_cfg,
        {"vehicle.wheels": 2, "scenario.initial_speed_mps": 10.0, "estimator.reanchor_tau_s": 0.1},
    )
    setups = (WheelSetup("speed", False, True), WheelSetup("speed", False, False))
    assert (
        ControllerCore(with_overrides(cfg, {"estimator.reanchor_tau_s": 0.0}), setups).anchor
        is None
    )
    core = ControllerCore(cfg, setups)
    r = cfg.vehicle.tire_radius_m
    inp = CycleInput(2, accel_x=0.0)
    inp.wheel_speed[:] = [14.0 / r, 12.0 / r]  # FL spins, FR rolls at 12 m/s
    for _ in range(2000):
        out = core.step(inp)
    assert out.speed_est == pytest.approx(12.0, abs=0.01)
    assert out.slip[1] == pytest.approx(0.0, abs=1e-3)
    assert out.slip[0] == pytest.approx(2.0 / 14.0, abs=1e-3)


def test_profile_config_keys_are_checked(tmp_path, sawyer_cfg):
    from fpev_can.nodes.setup import load_protocol

    data = yaml.safe_load(DEFAULT_PROFILE.read_text())
    data["config"] = {"estimator.reanchor_tau_s": 0.25}
    path = tmp_path / "car.yaml"
    path.write_text(yaml.safe_dump(data))
    assert load_profile(path).config == {"estimator.reanchor_tau_s": 0.25}
    assert load_protocol(sawyer_cfg, vehicle=path).cfg.estimator.reanchor_tau_s == 0.25
    data["config"] = {"estimator.no_such_key": 1}
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError, match=r"car.yaml: config: estimator.no_such_key: unknown"):
        load_protocol(sawyer_cfg, vehicle=path)
