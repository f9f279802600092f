import dataclasses
import filecmp

import pytest

from fpev_can.config import Config, config_from_dict, load_config, to_dict, with_overrides
from fpev_can.errors import ConfigError


def test_shipped_configs_load(repo):
    for name in ("paper_sim", "fpev4_sawyer"):
        cfg = load_config(repo / "configs" / f"{name}.yaml")
        assert cfg.name == name
        assert cfg.vehicle.tire_radius_m == pytest.approx(0.287)
        # the package ships the same files as its embedded defaults
        assert filecmp.cmp(
            repo / "configs" / f"{name}.yaml",
            repo / "fpev_can" / "data" / f"{name}.yaml",
            shallow=False,
        )


def test_default_is_the_command_line_default():
    from fpev_can.commands._helpers import default_config
    from fpev_can.core import ControllerCore, CycleInput

    assert load_config() == default_config(None)
    assert load_config().name == "fpev4_sawyer" and load_config().vehicle.wheels == 4
    assert len(ControllerCore(load_config()).step(CycleInput(n=4)).torque) == 4


def test_table_values(paper_cfg, sawyer_cfg):
    assert paper_cfg.vehicle.mass_kg == 1300 and paper_cfg.vehicle.wheels == 1
    assert sawyer_cfg.vehicle.mass_kg == 1183 and sawyer_cfg.vehicle.wheels == 4
    assert sawyer_cfg.vehicle.wheel_inertia_kgm2 == 2.25


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("vehicle:\n  mass_kgg: 3\n", "x.yaml: vehicle.mass_kgg: unknown key"),
        ("vehicle:\n  mass_kg: heavy\n", "x.yaml: vehicle.mass_kg: must be a number"),
        ("vehicle:\n  mass_kg: -3\n", "x.yaml: vehicle.mass_kg: must be > 0"),
        ("vehicle:\n  wheels: 5\n", "x.yaml: vehicle.wheels: must be <= 4"),
        ("vehicle:\n  wheels: 2.5\n", "x.yaml: vehicle.wheels: must be an integer"),
        (
            "estimator:\n  discretization: euler\n",
            "x.yaml: estimator.discretization: must be one of",
        ),
        ("estimator:\n  cutoff_hz: 600\n", "x.yaml: estimator.cutoff_hz: 600.0 Hz is at or above"),
        (
            "scenario:\n  road:\n    - {surface: lava, from_s: 0}\n",
            "x.yaml: scenario.road[0].surface: unknown surface 'lava'",
        ),
        (
            "scenario:\n  driver:\n    - {from_s: 0, torque: 3}\n",
            "x.yaml: scenario.driver[0].torque: unknown key",
        ),
        (
            "drivetrain:\n  motor_inertia_kgm2: 0.1\n",
            "x.yaml: drivetrain.motor_inertia_kgm2: reflected",
        ),
        ("vehicle: [1, 2]\n", "x.yaml: vehicle: must be a mapping"),
        ("vehicle:\n  mass_kg: .nan\n", "x.yaml: vehicle.mass_kg: must be finite"),
        ("vehicle: {mass_kg: 3\n", "x.yaml: line"),
    ],
)
def test_bad_config_names_file_and_key(tmp_path, text, expected):
    path = tmp_path / "x.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_config(path)
    assert str(err.value).startswith(str(tmp_path / expected)) or expected.split(": ", 1)[1] in str(
        err.value
    )
    assert "x.yaml" in str(err.value)


def test_missing_file_is_config_error(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "nope.yaml")


def test_yaml_11_exponent_accepted():
    cfg = config_from_dict({"drivetrain": {"stiffness_nm_per_rad": "2.0e5"}})
    assert cfg.drivetrain.stiffness_nm_per_rad == 2.0e5


def test_frozen_and_round_trip(paper_cfg):
    with pytest.raises(dataclasses.FrozenInstanceError):
        paper_cfg.vehicle.mass_kg = 1.0  # type: ignore[misc]
    assert config_from_dict(to_dict(paper_cfg)) == paper_cfg


def test_overrides(paper_cfg):
    cfg = with_overrides(paper_cfg, {"encoders.load_bits": 12, "estimator.cutoff_hz": 12.0})
    assert cfg.encoders.load_bits == 12 and paper_cfg.encoders.load_bits == 20
    with pytest.raises(ConfigError, match=r"encoders\.bits: unknown key"):
        with_overrides(paper_cfg, {"encoders.bits": 12})
    with pytest.raises(ConfigError, match="must be >= 4"):
        with_overrides(paper_cfg, {"encoders.load_bits": 2})


def test_derived_masses():
    cfg = Config()
    assert cfg.vehicle.corner_mass_kg == pytest.approx(1183 / 4)
    assert cfg.vehicle.body_mass_kg == pytest.approx(1183)
