"""Strict config loading: defaults, round trips, and errors that name the field."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import yaml

from trolley_env.config import ConfigError, EnvConfig, config_to_dict, from_dict, load_config, read_yaml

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


def test_one_defaults_rule_for_every_shipped_config(tmp_path: Path) -> None:
    """The shipped YAML is the default; a mapping or a file overrides its keys (nested ones key by key)."""
    import gymnasium as gym

    from baselines.policy import load_controller_config
    from trolley_env.config import read_yaml
    from trolley_env.real.config import load_link_config
    from trolley_env.wrappers import shield_config

    env = gym.make("TrolleyQueue-v0", scenario="straight")
    cases = {  # loader, an override, what the shipped file says about another key, that key's value
        "env": (load_config, {"limits": {"v_max": 0.4}}, lambda c: c.limits.w_max,
                read_yaml(REPO / "configs" / "env.yaml")["limits"]["w_max"]),
        "controller": (load_controller_config, {"safety": {"gamma": 2.0}}, lambda c: c.safety.r_cbf,
                       tuple(read_yaml(REPO / "configs" / "controller.yaml")["safety"]["r_cbf"])),
        "link": (load_link_config, {"mode": "rmw_zenoh"}, lambda c: c.pose_topics,
                 tuple(read_yaml(REPO / "configs" / "real_robot.yaml")["pose_topics"])),
        "shield": (lambda s: shield_config(s, env), {"gamma": 2.0}, lambda c: c.mode,
                   read_yaml(REPO / "configs" / "shield.yaml")["mode"]),
    }
    for name, (load, override, other, shipped) in cases.items():
        path = tmp_path / f"{name}.yaml"
        path.write_text(yaml.safe_dump(override))
        from_mapping, from_file, default = load(override), load(str(path)), load(None)
        assert from_mapping == from_file != default, name
        assert other(from_mapping) == other(default) == shipped, name  # the shipped file beneath
    env.close()


@pytest.mark.parametrize(
    "endpoint", ["tcp/127.0.0.1", "tcp/:7447", "http/10.0.0.1:80", "tcp/10.0.0.1:port", "127.0.0.1:7447", "",
                 "tcp/10.0.0.1:99999"]
)
def test_a_link_endpoint_without_a_locator_and_port_is_refused_when_loaded(endpoint: str) -> None:
    from trolley_env.real.config import load_link_config

    with pytest.raises(ConfigError, match=r"endpoint: must be a Zenoh endpoint like 'tcp/127.0.0.1:7447'"):
        load_link_config({"endpoint": endpoint})


@pytest.mark.parametrize(
    "endpoint", ["tcp/127.0.0.1:7447", "tcp/[::1]:7447", "tcp/robot0.local:7447", "udp/10.0.0.1:7447#iface=eth0",
                 "unixsock-stream//tmp/zenoh.sock", "tcp/localhost:7447", "tcp/robot-0.lab:7447",
                 "tcp/[fe80::1%eth0]:7447", "tcp/[fe80::1%2]:7447"]
)
def test_zenoh_locators_with_a_port_or_a_socket_path_load(endpoint: str) -> None:
    from trolley_env.real.config import load_link_config

    assert load_link_config({"endpoint": endpoint}).endpoint == endpoint


def test_a_key_written_twice_in_a_yaml_file_is_refused_naming_both_lines(tmp_path: Path) -> None:
    """PyYAML keeps the last of two equal keys silently, so an edit lower in a file would undo one above it;
    a YAML merge (``<<``) still lets a key override the merged ones."""
    twice = tmp_path / "twice.yaml"
    twice.write_text("robot:\n  mass: 40.0\n  mass: 80.0\n")
    with pytest.raises(ConfigError, match=r"(?s)twice.yaml: invalid YAML: .*line 2.*found the key 'mass' twice.*line 3"):
        load_config(twice)
    merged = tmp_path / "merged.yaml"
    merged.write_text("base: &b {mass: 40.0}\nrobot:\n  <<: *b\n  mass: 45.0\n")
    assert read_yaml(merged)["robot"] == {"mass": 45.0}
