"""Strict config loading: defaults, round trips, and errors that name the field."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import yaml

from trolley_env.config import ConfigError, EnvConfig, config_to_dict, from_dict, load_config

REPO = Path(__file__).resolve().parents[1]


def test_defaults_match_design() -> None:
    cfg = EnvConfig()
    assert cfg.dt == pytest.approx(0.1)
    assert cfg.substeps * cfg.control_hz == cfg.physics.rate_hz
    assert cfg.limits.v_max == 0.6 and cfg.limits.w_max == 1.0
    assert cfg.termination.distance_tolerance == 0.05 and cfg.termination.angle_limit_deg == 60.0


def test_config_is_frozen() -> None:
    with pytest.raises(dataclasses.FrozenInstanceError):
        EnvConfig().robot.mass = 1.0  # type: ignore[misc]


def test_round_trip_through_dict() -> None:
    cfg = load_config({"robot": {"mass": 55}, "termination": {"time_limit_s": 30}})
    assert cfg.robot.mass == 55.0 and isinstance(cfg.robot.mass, float)
    assert from_dict(EnvConfig, config_to_dict(cfg)) == cfg


def test_shipped_env_yaml_is_the_defaults() -> None:
    assert load_config(REPO / "configs" / "env.yaml") == EnvConfig()


@pytest.mark.parametrize(
    ("data", "field"),
    [
        ({"robot": {"mas": 40}}, "robot.mas"),
        ({"bogus": 1}, "bogus"),
        ({"robot": {"mass": -1}}, "robot.mass"),
        ({"robot": {"mass": "heavy"}}, "robot.mass"),
        ({"physics": {"rate_hz": 125}}, "physics.rate_hz"),
        ({"physics": {"rate_hz": 120.5}}, "physics.rate_hz"),
        ({"planner": {"forward_only": "yes"}}, "planner.forward_only"),
        ({"termination": {"angle_limit_deg": 200}}, "angle_limit_deg"),
        ({"limits": []}, "limits"),
        ({"robot": {"lateral_gain": 500}}, "robot.lateral_gain"),
        ({"cost": {"safe_angle_deg": 70}}, "cost.safe_angle_deg"),
        ({"cost": {"safe_distance": 0.08}}, "cost.safe_distance"),
        ({"termination": {"angle_limit_deg": 35}, "cost": {"safe_angle_deg": 30}}, "planner.steer_deg"),
    ],
)
def test_bad_values_name_the_field(data: dict, field: str) -> None:
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        load_config(data)


def test_bad_yaml_file_names_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("robot: {mass: [1, 2\n")
    with pytest.raises(ConfigError, match="bad.yaml"):
        load_config(bad)
    unknown = tmp_path / "unknown.yaml"
    unknown.write_text(yaml.safe_dump({"coupling": {"stifness": 1.0}}))
    with pytest.raises(ConfigError, match=r"unknown\.yaml.*coupling\.stifness"):
        load_config(unknown)
    with pytest.raises(ConfigError, match="no such file") as err:
        load_config(tmp_path / "missing.yaml")
    assert str(err.value).count("missing.yaml") == 1  # the path is named once
