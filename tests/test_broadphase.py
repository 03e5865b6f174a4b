"""``physics.broadphase``: Bullet's simple broadphase and its tree (dbvt) give the same contacts and the same
episodes bit for bit, and ``auto`` picks the simple one for worlds of few static bodies (it is faster there:
``benchmarks/bench_broadphase.py``)."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import gymnasium as gym
import numpy as np
import pybullet
import pytest

import trolley_env  # noqa: F401  (registers the envs)
from tests.backend_helpers import OBSTACLES, assert_same_traces, bits, drive_trace, random_commands, scenario_named
from trolley_env.backends import pybullet_scene as scene
from trolley_env.backends.pybullet_sim import PyBulletBackend
from trolley_env.config import ConfigError, EnvConfig, load_config
from trolley_env.halls import random_hall
from trolley_env.scenarios import CylinderObstacle, MapSpec, Scenario, builtin_names, load_scenario


def config(kind: str) -> EnvConfig:
    return load_config({"physics": {"broadphase": kind}})


def pillars(n: int) -> MapSpec:
    """``n`` pillars in a row 3 m beside the x axis, walls around."""
    return MapSpec((-3.0, -2.0, 40.0, 4.0), tuple(CylinderObstacle((1.0 * i, 3.0), 0.2) for i in range(n)))


def test_an_unknown_broadphase_is_rejected_by_name() -> None:
    with pytest.raises(ConfigError, match="broadphase.*'octree'"):
        config("octree")


def test_auto_picks_simple_for_few_static_bodies_and_the_tree_for_many() -> None:
    assert EnvConfig().physics.broadphase == "auto"
    rng = np.random.default_rng(0)
    maps = [load_scenario(name).map for name in builtin_names()] + [random_hall(rng).map for _ in range(20)]
    assert {scene.broadphase("auto", spec) for spec in maps} == {"simple"}
    limit = scene.SIMPLE_BROADPHASE_MAX_STATIC
    assert scene.broadphase("auto", pillars(limit - 4)) == "simple"  # the four walls count
    assert scene.broadphase("auto", pillars(limit - 3)) == "dbvt"
    assert scene.broadphase("simple", pillars(40)) == "simple" and scene.broadphase("dbvt", MapSpec()) == "dbvt"


#: ``resetSimulation``'s flags for each broadphase: what PyBullet is really told (the label alone proves nothing)
FLAGS = {"simple": pybullet.RESET_USE_SIMPLE_BROADPHASE, "dbvt": 0}


def spy_on_resets(backend: PyBulletBackend) -> list[int]:
    """The flags of every ``resetSimulation`` ``backend`` makes from now on (a world build), in order."""
    client, flags = backend.client, []
    reset = client.resetSimulation

    def recording(*args: Any, **kwargs: Any) -> Any:
        flags.append(args[0] if args else kwargs.get("flags", 0))
        return reset(*args, **kwargs)

    client.resetSimulation = recording  # an instance attribute: BulletClient's __getattr__ is not asked
    return flags


def test_the_backend_builds_the_world_with_the_broadphase_it_reports() -> None:
    assert FLAGS["simple"] != 0
    backend = PyBulletBackend(EnvConfig())
    flags = spy_on_resets(backend)
    try:
        for spec, expected in ((MapSpec(), "simple"), (pillars(30), "dbvt")):
            scenario = Scenario("row", 5, (0.0, 0.0, 0.0), (9.0, 0.0, 0.0), map=spec)
            drive_trace(backend, scenario, np.zeros((1, 4)), (0.0, 0.0))
            assert backend.broadphase == expected and flags[-1] == FLAGS[expected], flags
        assert flags == [FLAGS["simple"], FLAGS["dbvt"]]  # one build per map, each with its own broadphase
    finally:
        backend.close()


@pytest.fixture(scope="module")
def backends() -> Iterator[dict[str, PyBulletBackend]]:
    made = {kind: PyBulletBackend(config(kind)) for kind in ("dbvt", "simple")}
    every_step = {f"{kind}_every_step": PyBulletBackend(config(kind)) for kind in ("dbvt", "simple")}
    for backend in every_step.values():
        backend.contact_slack = np.inf  # a contact query at every physics step: every contact seen
    resets = {name: spy_on_resets(backend) for name, backend in (made | every_step).items()}
    yield made | every_step
    for name, flags in resets.items():  # the comparisons really were between the two broadphases
        assert flags and set(flags) == {FLAGS[name.removesuffix("_every_step")]}, (name, flags)
    for backend in (made | every_step).values():
        backend.close()


@pytest.mark.parametrize("where", ["u_turn", "right_angle", *OBSTACLES])
def test_both_broadphases_give_the_same_trace_into_obstacles(backends: dict[str, PyBulletBackend], where: str) -> None:
    """Every state, velocity, internal force and collision flag, at every step, bit for bit, and on into the
    obstacle after the first contact (the contact solver's steps too)."""
    scenario = scenario_named(where)
    rng = np.random.default_rng(sum(map(ord, where)) + 7)
    contact_steps = 0
    for _ in range(3):
        commands, phi = random_commands(rng, 120, where in OBSTACLES), tuple(rng.uniform(-0.3, 0.3, 2))
        for suffix in ("", "_every_step"):
            dbvt = drive_trace(backends["dbvt" + suffix], scenario, commands, phi)
            simple = drive_trace(backends["simple" + suffix], scenario, commands, phi)
            assert_same_traces(dbvt, simple)
        contact_steps += sum(step[2] for step in simple)
    assert {b.broadphase for b in backends.values()} == {"dbvt", "simple"}
    if where in OBSTACLES:
        assert contact_steps > 10, "these commands drive into the obstacle and on against it"


def test_both_broadphases_report_the_same_contact_points(backends: dict[str, PyBulletBackend]) -> None:
    """Pressed against the wall, PyBullet's contact points themselves (bodies, links, positions, normals,
    distances, forces) agree bit for bit, in the same order."""
    scenario = scenario_named("walls")
    commands = np.tile([0.5, 0.0, 0.5, 0.0], (60, 1))
    points = {}
    for kind in ("dbvt", "simple"):
        backend = backends[kind]
        drive_trace(backend, scenario, commands, (0.0, 0.0))
        points[kind] = backend.client.getContactPoints(backend.body)
    assert len(points["simple"]) > 0
    assert [p[1:5] for p in points["dbvt"]] == [p[1:5] for p in points["simple"]]
    floats = {kind: [np.hstack(p[5:]) for p in found] for kind, found in points.items()}  # positions, normals, ...
    np.testing.assert_array_equal(bits(floats["dbvt"]), bits(floats["simple"]))


def test_env_episodes_are_the_same_with_either_broadphase() -> None:
    """Random halls under noisy commands: observations, rewards, terminations and info the same bit for bit."""
    envs = {kind: gym.make("TrolleyQueue-v0", scenario="random", config={"physics": {"broadphase": kind}})
            for kind in ("dbvt", "simple")}
    resets = {kind: spy_on_resets(env.unwrapped.backend) for kind, env in envs.items()}
    endings = []
    try:
        for seed in range(4):
            rng = np.random.default_rng(seed)
            actions = np.clip(rng.normal([0.6, 0.0, 0.6, 0.0], 0.4, (150, 4)), -1, 1).astype(np.float32)
            runs = {}
            for kind, env in envs.items():
                obs, _ = env.reset(seed=seed)
                trace = [obs]
                for a in actions:
                    obs, reward, terminated, truncated, info = env.step(a)
                    trace += [obs, np.float64(reward), info["state"], info["phi"]]
                    if terminated or truncated:
                        break
                runs[kind] = (trace, info.get("termination"))
            assert runs["dbvt"][1] == runs["simple"][1]
            assert len(runs["dbvt"][0]) == len(runs["simple"][0])
            for a, b in zip(runs["dbvt"][0], runs["simple"][0]):
                np.testing.assert_array_equal(bits(a), bits(b))
            endings.append(runs["simple"][1])
        assert {kind: set(flags) for kind, flags in resets.items()} == {k: {FLAGS[k]} for k in resets}  # each its own
    finally:
        for env in envs.values():
            env.close()
    assert "collision" in endings or "distance_break" in endings
