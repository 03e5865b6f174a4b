"""Helpers of the PyBullet backend's tests: an open-floor scenario, its aligned start state, a held command,
random joint states over every regime of the force model, floats as their bits, and whole traces of random
commands (into obstacles too) compared bit for bit."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from trolley_env import model
from trolley_env.backends.base import Measurement
from trolley_env.backends.pybullet_sim import PyBulletBackend
from trolley_env.scenarios import BoxObstacle, CylinderObstacle, MapSpec, Scenario, load_scenario

#: A box, a pillar and walls, each in the way of a queue that starts at the origin heading along +x.
OBSTACLE_MAPS = [
    MapSpec(obstacles=(BoxObstacle((3.2, 0.0), (0.6, 2.0), 0.3),)),
    MapSpec(obstacles=(CylinderObstacle((3.2, 0.3), 0.3),)),
    MapSpec(bounds=(-3.0, -2.0, 3.5, 2.0)),
]
OBSTACLES = ("box", "cylinder", "walls")  #: the names of :data:`OBSTACLE_MAPS`, in order


def scenario_named(where: str) -> Scenario:
    """One of :data:`OBSTACLES` (5 trolleys from the origin toward (9, 0) m, the obstacle in the way), or a
    built-in by name."""
    if where in OBSTACLES:
        return Scenario(where, 5, (0.0, 0.0, 0.0), (9.0, 0.0, 0.0), map=OBSTACLE_MAPS[OBSTACLES.index(where)])
    return load_scenario(where)


def open_floor(n: int = 5, start: tuple[float, float, float] = (0.0, 0.0, 0.0), **kwargs: object) -> Scenario:
    """``n`` trolleys from ``start`` toward a goal 20 m along x on an open floor (``kwargs``: the map, ...)."""
    return Scenario("open", n, start, (20.0, 0.0, 0.0), **kwargs)  # type: ignore[arg-type]


def start_state(scenario: Scenario, phi: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """The scenario's start pose with the reference distance and steering angles ``phi`` (rad)."""
    return model.state_from_pose(scenario.start, model.reference_distance(scenario.trolleys), phi)


def drive(backend: PyBulletBackend, u: Sequence[float], seconds: float) -> list[Measurement]:
    """Hold travel-frame command ``u`` for ``seconds`` (10 Hz control steps)."""
    return [backend.step(np.asarray(u, dtype=float)) for _ in range(round(seconds * 10))]


def bits(values: Any) -> np.ndarray:
    """``values`` as float64, viewed as int64: equal bits compare equal, and a difference shows in every bit."""
    return np.asarray(values, dtype=np.float64).view(np.int64)


def random_state(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Joint coordinates and rates of N trolleys, over every regime of the force model.

    Rates of 1e-4 keep every trolley below ``rolling_speed_eps`` (the rolling resistance fades); 0.05 to 2
    m/s and sideways rates drive the wheel loops into saturation and the tyres into sliding; coupling
    displacements of 2 mm to 3 cm cover the free play (5 mm), the spring and the fastener's slipping.
    """
    rate, play = rng.choice([1e-4, 0.05, 0.5, 2.0]), rng.choice([0.002, 0.01, 0.03])
    q = np.concatenate([rng.uniform(-10.0, 10.0, 2), rng.uniform(-math.pi, math.pi, 1), rng.uniform(-1.2, 1.2, 1),
                        rng.normal(size=n - 1) * play, rng.uniform(-1.2, 1.2, 1)])
    qd = rng.normal(size=n + 4) * rate
    return q, qd


def drive_trace(backend: PyBulletBackend, scenario: Scenario, commands: np.ndarray, phi: tuple[float, float]) -> list:
    m = backend.reset(scenario, model.state_from_pose(scenario.start, model.reference_distance(scenario.trolleys), phi))
    trace = [(m.state, m.velocity, m.collision, backend.diagnostics())]
    for u in commands:
        m = backend.step(u)
        trace.append((m.state, m.velocity, m.collision, backend.diagnostics()))
    return trace


def assert_same_traces(a: list, b: list) -> None:
    assert len(a) == len(b)
    for k, ((sa, va, ca, da), (sb, vb, cb, db)) in enumerate(zip(a, b)):
        assert ca == cb, f"collision differs at step {k}"
        np.testing.assert_array_equal(bits(sa), bits(sb), err_msg=f"state at step {k}")
        np.testing.assert_array_equal(bits(va), bits(vb), err_msg=f"velocity at step {k}")
        for key in da:
            np.testing.assert_array_equal(da[key], db[key], err_msg=f"{key} at step {k}")


def random_commands(rng: np.random.Generator, steps: int, ahead: bool = False) -> np.ndarray:
    """A noisy command sequence (m/s, rad/s); ``ahead``: mostly forward, toward what lies ahead."""
    low, high = ([0.3, -0.3, 0.3, -0.3], [0.6, 0.3, 0.6, 0.3]) if ahead else ([-0.3, -1.0, -0.3, -1.0], [0.6, 1.0] * 2)
    base = rng.uniform(low, high)
    noise = rng.normal(size=(steps, 4)) * [0.1, 0.3, 0.1, 0.3]
    return np.clip(base + noise, [-0.6, -1.0, -0.6, -1.0], [0.6, 1.0, 0.6, 1.0])
