"""Scenario files: built-ins, mirroring, strict parsing, and the random hall generator."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from trolley_env.config import ConfigError
from trolley_env.halls import random_hall
from trolley_env.scenarios import (
    MAX_TROLLEYS,
    MIN_TROLLEYS,
    BoxObstacle,
    CylinderObstacle,
    RandomHalls,
    Scenario,
    builtin_names,
    load_scenario,
    scenario_from_dict,
    scenario_spec,
)

REPO = Path(__file__).resolve().parents[1]


def test_builtins_are_the_repo_files() -> None:
    assert builtin_names() == ["right_angle", "straight", "u_turn"]
    for name in builtin_names():
        from_file = load_scenario(REPO / "configs" / "scenarios" / f"{name}.yaml")
        assert load_scenario(name) == from_file
        assert from_file.trolleys == 5


def test_yaml_angles_are_degrees() -> None:
    s = load_scenario("u_turn")
    turn = math.degrees(s.goal[2] - s.start[2])
    assert 140 <= turn <= 160  # the paper's "about 150 deg" U-turn


def test_mirror_reflects_about_x_axis() -> None:
    s = load_scenario("right_angle")
    m = load_scenario("right_angle_mirror")
    assert m.name == "right_angle_mirror"
    assert m.goal == pytest.approx((s.goal[0], -s.goal[1], -s.goal[2]))
    assert m.map.bounds == (s.map.bounds[0], -s.map.bounds[3], s.map.bounds[2], -s.map.bounds[1])
    assert m.mirrored().map == s.map


def test_round_trip_to_dict() -> None:
    for name in ("straight", "right_angle_mirror", "u_turn"):
        s = load_scenario(name)
        assert scenario_from_dict(s.to_dict()) == s


def test_with_trolleys() -> None:
    s = load_scenario("straight").with_trolleys(8)
    assert s.trolleys == 8


@pytest.mark.parametrize(
    ("patch", "field"),
    [
        ({"trolleys": 0}, "trolleys"),
        ({"trolleys": 2.5}, "trolleys"),
        ({"start": [0, 0]}, "start"),
        ({"goal": [0, "a", 0]}, "goal"),
        ({"goal_radius": -1}, "goal_radius"),
        ({"colour": "red"}, "colour"),
        ({"map": {"bounds": [0, 0, -1, 5]}}, "map.bounds"),
        ({"map": {"obstacles": [{"type": "cone", "center": [0, 0]}]}}, r"map\.obstacles\[0\]\.type"),
        ({"map": {"obstacles": [{"type": "box", "center": [0, 0], "size": [1, 0]}]}}, r"obstacles\[0\]\.size"),
        ({"map": {"obstacles": [{"type": "cylinder", "center": [0, 0]}]}}, r"obstacles\[0\].*radius"),
        ({"map": {"walls": []}}, "walls"),
        ({"map": {"bounds": [-3, -2.5, 11, 2.5], "obstacles": [{"type": "box", "center": [4, 4], "size": [1, 1]}]}},
         r"map\.obstacles\[0\]: centred at \(4, 4\) m, it lies wholly outside map\.bounds"),
        ({"map": {"bounds": [-3, -2.5, 11, 2.5], "obstacles": [{"type": "cylinder", "center": [0, 0], "radius": 0.2},
                                                                {"type": "cylinder", "center": [11.6, 0], "radius": 0.5}]}},
         r"map\.obstacles\[1\]: centred at \(11.6, 0\) m"),
    ],
)
def test_bad_scenarios_name_the_field(patch: dict, field: str) -> None:
    data = load_scenario("straight").to_dict()
    data.update(patch)
    with pytest.raises(ConfigError, match=field):
        scenario_from_dict(data)


def test_an_obstacle_reaching_into_the_bounds_is_kept() -> None:
    """Only what lies wholly outside is refused: a wall segment centred outside but turned into the hall stays."""
    data = load_scenario("straight").to_dict()
    data["map"] = {"bounds": [-3, -2.5, 11, 2.5], "obstacles": [
        {"type": "box", "center": [4, 3.0], "size": [4, 0.5], "yaw": 90.0},  # spans y 1..5 once turned
        {"type": "cylinder", "center": [4, -2.9], "radius": 0.5}]}
    assert len(scenario_from_dict(data).map.obstacles) == 2


def test_missing_start_is_an_error() -> None:
    with pytest.raises(ConfigError, match="missing key.*start"):
        scenario_from_dict({"goal": [1, 0, 0]})


def test_unknown_name_lists_builtins(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="u_turn"):
        load_scenario("no_such_scenario")
    bad = tmp_path / "broken.yaml"
    bad.write_text(yaml.safe_dump({"start": [0, 0, 0], "goal": [1, 0, 0], "trolleys": "five"}))
    with pytest.raises(ConfigError, match=r"broken\.yaml.*trolleys"):
        load_scenario(bad)


def test_random_hall_is_seeded_and_varied() -> None:
    a = random_hall(np.random.default_rng(3))
    b = random_hall(np.random.default_rng(3))
    assert a == b
    halls = [random_hall(np.random.default_rng(seed)) for seed in range(60)]
    counts = {h.trolleys for h in halls}
    assert counts == set(range(MIN_TROLLEYS, MAX_TROLLEYS + 1))
    for h in halls:
        assert h.map.bounds is not None and len(h.map.obstacles) >= 1
        assert any(isinstance(o, CylinderObstacle) for o in h.map.obstacles)
        xmin, ymin, xmax, ymax = h.map.bounds
        for pose in (h.start, h.goal):
            assert xmin < pose[0] < xmax and ymin < pose[1] < ymax
            for o in h.map.obstacles:
                reach = o.radius if isinstance(o, CylinderObstacle) else 0.5 * math.hypot(*o.size)
                assert math.dist(pose[:2], o.center) > reach + 2.0
    assert any(isinstance(o, BoxObstacle) for h in halls for o in h.map.obstacles)
    assert scenario_from_dict(halls[0].to_dict()) == halls[0]


def test_scenario_spec_reads_every_way_a_cli_names_a_scenario() -> None:
    assert scenario_spec("random") == RandomHalls()
    assert scenario_spec("random:5") == RandomHalls(5)
    assert scenario_spec("random", trolleys=4) == RandomHalls(4)
    assert scenario_spec(RandomHalls(3), trolleys=6) == RandomHalls(6)
    straight = scenario_spec("straight")
    assert isinstance(straight, Scenario) and straight == load_scenario("straight")
    assert scenario_spec("u_turn_mirror", trolleys=7) == load_scenario("u_turn").mirrored().with_trolleys(7)
    with pytest.raises(ConfigError, match="random:N needs a trolley count"):
        scenario_spec("random:five")
    with pytest.raises(ConfigError, match="trolleys"):
        scenario_spec("random:0")
    with pytest.raises(ConfigError, match="unknown scenario 'nowhere'") as err:
        scenario_spec("nowhere")
    assert "or 'random' / 'random:N' (random halls)" in str(err.value)  # what an env's scenario also takes


@pytest.mark.parametrize("name", ["random", "random:5"])
def test_one_fixed_scenario_is_not_random_halls(name: str) -> None:
    """load_scenario (the emulator's and the preflight check's --scenario: robots standing in one place) says
    why random halls are not one scenario, instead of listing 'random' among the names it takes."""
    with pytest.raises(ConfigError, match="random halls are drawn per episode, by the env") as err:
        load_scenario(name)
    assert "a built-in (right_angle, straight, u_turn, each also as NAME_mirror) or a scenario file" in str(err.value)
    with pytest.raises(ConfigError) as err:
        load_scenario("nowhere")
    assert "random" not in str(err.value)


def test_env_takes_random_n_halls() -> None:
    import gymnasium as gym

    import trolley_env  # noqa: F401  (registers the envs)

    env = gym.make("TrolleyQueue-v0", scenario="random:4")
    _, info = env.reset(seed=3)
    assert info["scenario"].trolleys == 4
    env.close()
