"""The compiled force model and the contact gate give the reference's results.

* Forces: :class:`CompiledQueueDynamics` against the scalar :class:`QueueDynamics` on thousands of random
  states in every regime (a line trace of the reference proves each branch ran), bit for bit (the brief's
  bar is 1e-9 relative; the kernel repeats the reference's operations in order, so they are equal).
* Episodes: the compiled backend against ``PyBulletBackend(compiled=False)`` (the Python forces and a contact
  query every physics step, as before) on the built-ins and their mirrors, with fixed command sequences and
  with the reference controller: measured tolerance 0, every state, metric and collision is the same.
* The contact gate: its distance bound never exceeds PyBullet's own closest-point distance, and the same
  collisions are found at the same step as with a query every physics step.

The compiled code on other CPUs and from a fresh process (no fused multiply-adds, a generic compile's bits,
silence while compiling): ``tests/test_compile_cache.py``.
"""

from __future__ import annotations

import inspect
import math
import sys
from collections.abc import Iterator
from typing import Any

import gymnasium as gym
import numpy as np
import pybullet
import pytest

import trolley_env  # noqa: F401  (registers the envs)
from trolley_env import model
from trolley_env.backends import compiled_forces as cf
from trolley_env.backends import physics_loop
from trolley_env.backends import pybullet_scene as scene
from trolley_env.backends import queue_dynamics
from trolley_env.backends.physics_loop import CONTACT_SLACK, CompiledQueueDynamics
from trolley_env.backends.pybullet_sim import PyBulletBackend
from trolley_env.backends.queue_dynamics import ChainGeometry, QueueDynamics
from trolley_env.backends.quiet import BulletClient, silenced
from trolley_env.config import EnvConfig
from tests.backend_helpers import (
    OBSTACLE_MAPS, OBSTACLES, assert_same_traces, bits, drive_trace, random_commands, random_state, scenario_named,
)
from trolley_env.scenarios import MapSpec, Scenario, load_scenario

BUILTINS = ["straight", "right_angle", "u_turn", "straight_mirror", "right_angle_mirror", "u_turn_mirror"]


# ------------------------------------------------------------------------------------------- forces
def run_both(n: int, trials: int, substeps: int, seed: int) -> int:
    """Step the reference and the compiled model through the same random states; assert equal; count states."""
    config = EnvConfig()
    geometry = ChainGeometry.build(n, config.trolley.length)
    reference = QueueDynamics(config, geometry)
    compiled = CompiledQueueDynamics(config, geometry)
    rng = np.random.default_rng(seed)
    count = 0
    for _ in range(trials):
        q0 = geometry.joint_positions(model.state_from_pose(rng.uniform(-3, 3, 3), model.reference_distance(n)))
        q0[4 : 4 + geometry.n_couplings] += rng.normal(size=geometry.n_couplings) * 0.01
        reference.reset(q0)
        compiled.reset(q0)
        u = rng.uniform(-1.0, 1.0, 4) * [0.6, 1.0, 0.6, 1.0]
        reference.set_command(u)
        compiled.set_command(u)
        for _ in range(substeps):  # the internal state (integrals, bristles, slips) evolves
            q, qd = random_state(rng, n)
            expected = np.array(reference.generalized_forces(q.tolist(), qd.tolist()))
            got = np.array(compiled.generalized_forces(q, qd))
            np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-12)  # the brief's bar
            np.testing.assert_array_equal(bits(got), bits(expected))  # and what the kernel promises
            for key, value in reference.diagnostics().items():
                np.testing.assert_array_equal(compiled.diagnostics()[key], value, err_msg=key)
            count += 1
    return count


#: A line of each regime's branch in queue_dynamics.py, and the regime it proves ran.
REGIME_LINES = {
    "f_long = math.copysign(self.force_max, f_long)": "drive force saturation",
    "self.integral[i] = integral": "wheel loop integrating",
    "scale = self.grip / total": "tyre sliding",
    "f_lat += side\n": "tyre sticking",
    "tension = self.stiffness * (elastic - self.half_play)": "spring, stretched",
    "tension = self.stiffness * (elastic + self.half_play)": "spring, compressed",
    "tension = 0.0": "free play",
    "self.slip[j] = slip + (tension - self.holding) / self.stiffness": "fastener slipping",
    "back = min(slip, (-self.holding - tension) / self.stiffness)": "fastener re-nesting",
}


def regime_line_numbers() -> dict[int, str]:
    source = inspect.getsource(queue_dynamics)
    numbers = {}
    for text, regime in REGIME_LINES.items():
        offset = source.index(text)
        numbers[source.count("\n", 0, offset) + 1] = regime
    return numbers


def test_forces_equal_the_reference_in_every_regime() -> None:
    lines = regime_line_numbers()
    seen: set[int] = set()
    path = queue_dynamics.__file__

    def tracer(frame: Any, event: str, arg: Any) -> Any:
        if frame.f_code.co_filename != path:
            return None
        if event == "line" and frame.f_lineno in lines:
            seen.add(frame.f_lineno)
        return tracer

    sys.settrace(tracer)
    try:
        states = sum(run_both(n, 60, 12, seed=n) for n in (1, 2, 3, 5, 8))
    finally:
        sys.settrace(None)
    assert states >= 3000
    missing = sorted(lines[k] for k in set(lines) - seen)
    assert not missing, f"regimes never exercised: {missing}"


def neumaier_sum(values: list[float]) -> float:
    """CPython 3.12+'s builtin ``sum()`` of floats (checked against 3.12.1 and 3.13.0, bit for bit)."""
    total, compensation = 0 + values[0], 0.0
    for x in values[1:]:
        t = total + x
        compensation += (total - t) + x if abs(total) >= abs(x) else (x - t) + total
        total = t
    return total + compensation if compensation and math.isfinite(compensation) else total


def plain_sum(values: list[float]) -> float:
    total = 0 + values[0]
    for x in values[1:]:
        total += x
    return total


@pytest.mark.parametrize("compensated", [False, True], ids=["python<=3.11", "python>=3.12"])
def test_forces_follow_the_interpreters_sum(monkeypatch: pytest.MonkeyPatch, compensated: bool) -> None:
    """Both of CPython's sum() algorithms: the kernel's flag picks the one the reference's builtin sum uses."""
    monkeypatch.setattr(queue_dynamics, "sum", neumaier_sum if compensated else plain_sum, raising=False)
    original = physics_loop.pack_params

    def packed(dynamics: QueueDynamics, config: EnvConfig) -> np.ndarray:
        params = original(dynamics, config)
        params[cf.P_COMPENSATED_SUM] = float(compensated)
        return params

    monkeypatch.setattr(physics_loop, "pack_params", packed)
    assert run_both(8, 20, 12, seed=11) == 240


def test_py_hypot_is_cpythons_math_hypot() -> None:
    rng = np.random.default_rng(0)
    a = rng.normal(size=200_000) * 10.0 ** rng.uniform(-6, 4, 200_000)
    b = rng.normal(size=200_000) * 10.0 ** rng.uniform(-6, 4, 200_000)
    a[:100], b[50:150] = 0.0, -0.0
    special = [(math.inf, math.nan), (math.nan, 1.0), (-math.inf, 2.0), (0.0, -0.0), (1e300, 1e300), (3.0, 4.0)]
    pairs = list(zip(a.tolist(), b.tolist())) + special
    got = np.array([cf.py_hypot(x, y) for x, y in pairs])
    expected = np.array([math.hypot(x, y) for x, y in pairs])
    np.testing.assert_array_equal(bits(got[~np.isnan(expected)]), bits(expected[~np.isnan(expected)]))
    assert np.array_equal(np.isnan(got), np.isnan(expected))


# --------------------------------------------------------------------------------------- contact gate
def test_footprints_are_the_bodies_pybullet_built() -> None:
    spec = MapSpec(bounds=(-4.0, -2.0, 4.5, 4.7), obstacles=OBSTACLE_MAPS[0].obstacles + OBSTACLE_MAPS[1].obstacles)
    with silenced(1):
        client = BulletClient(pybullet.DIRECT)
    try:
        bodies = scene.build_obstacles(client, spec)
        rows = scene.footprints(spec)
        assert len(rows) == len(bodies) == 2 + 4
        for body, row in zip(bodies, rows):
            (_, _, kind, dims, *_), = client.getCollisionShapeData(body, -1)
            position, orientation = client.getBasePositionAndOrientation(body)
            yaw = pybullet.getEulerFromQuaternion(orientation)[2]
            np.testing.assert_allclose(position[:2], row[1:3], atol=1e-12)
            np.testing.assert_allclose([math.cos(yaw), math.sin(yaw)], row[3:5], atol=1e-9)
            if row[0] == scene.CYLINDER_SHAPE:
                assert kind == pybullet.GEOM_CYLINDER and dims[1] == pytest.approx(row[5], abs=1e-12)
            else:
                assert kind == pybullet.GEOM_BOX
                np.testing.assert_allclose(dims[:2], 2.0 * row[5:7], atol=1e-12)
    finally:
        client.disconnect()


def test_clearance_never_exceeds_pybullets_distance() -> None:
    """The gate's premise: its bound is <= the true distance, so a skipped query had nothing to find."""
    backend = PyBulletBackend(EnvConfig())
    rng = np.random.default_rng(5)
    try:
        for spec, n in [(load_scenario("u_turn").map, 5), (OBSTACLE_MAPS[0], 3), (OBSTACLE_MAPS[1], 8)]:
            scenario = Scenario("probe", n, (0.0, 0.0, 0.0), (9.0, 0.0, 0.0), map=spec)
            backend.reset(scenario, model.state_from_pose(scenario.start, model.reference_distance(n)))
            p, body, dynamics = backend.client, backend.body, backend._dynamics  # white box
            obstacles = list(range(body + 1, p.getNumBodies()))
            closer = 0
            for _ in range(400):
                q, _ = random_state(rng, n)
                q[:2] = rng.uniform(-3.0, 4.0, 2)
                p.resetJointStatesMultiDof(body, list(range(n + 4)), [[v] for v in q], [[0.0]] * (n + 4))
                true = min(
                    min((c[8] for c in p.getClosestPoints(body, other, 20.0)), default=math.inf) for other in obstacles
                )
                bound = cf.clearance(q, dynamics.params, backend._footprints, -math.inf)
                # apart: bound <= distance; overlapping: bound <= 0. Bullet's distances are its GJK's: 0.1 mm slack
                assert bound <= max(true, 0.0) + 1e-4, (bound, true)
                closer += true < CONTACT_SLACK
            assert closer > 10  # the probe reached the obstacles
    finally:
        backend.close()


@pytest.fixture(scope="module")
def backends() -> Iterator[dict[str, PyBulletBackend]]:
    made = {"reference": PyBulletBackend(EnvConfig(), compiled=False), "gated": PyBulletBackend(EnvConfig()),
            "every_step": PyBulletBackend(EnvConfig()), "python_calls": PyBulletBackend(EnvConfig(), c_api=False)}
    made["every_step"].contact_slack = math.inf
    yield made
    for backend in made.values():
        backend.close()


@pytest.mark.parametrize("where", BUILTINS + list(OBSTACLES))
def test_fixed_commands_give_the_reference_episode(backends: dict[str, PyBulletBackend], where: str) -> None:
    """Every state, velocity, internal force and collision flag, at every step, bit for bit."""
    scenario = scenario_named(where)
    rng = np.random.default_rng(sum(map(ord, where)))
    collided = 0
    for _ in range(3):
        commands, phi = random_commands(rng, 120, where not in BUILTINS), tuple(rng.uniform(-0.3, 0.3, 2))
        names = ("gated", "reference", "python_calls")
        before = [backends[name].contact_queries for name in names]
        reference = drive_trace(backends["reference"], scenario, commands, phi)
        gated = drive_trace(backends["gated"], scenario, commands, phi)
        assert_same_traces(reference, gated)
        assert_same_traces(gated, drive_trace(backends["every_step"], scenario, commands, phi))
        assert_same_traces(gated, drive_trace(backends["python_calls"], scenario, commands, phi))
        queries = [backends[name].contact_queries - b for name, b in zip(names, before)]
        collided += any(step[2] for step in gated)
        assert queries[0] <= queries[1]
        assert queries[0] == queries[2]  # the C API loop queries where the Python calls' loop does
    if where in OBSTACLES:
        assert collided, "these commands drive into the obstacle"


def test_the_backends_run_the_physics_paths_they_say(backends: dict[str, PyBulletBackend]) -> None:
    scenario = load_scenario("straight")
    for backend in backends.values():
        drive_trace(backend, scenario, np.zeros((1, 4)), (0.0, 0.0))
    expected = {"reference": "reference", "gated": "c_api", "every_step": "c_api", "python_calls": "python_calls"}
    assert {name: backend.physics_path for name, backend in backends.items()} == expected
    assert backends["gated"].c_api_unavailable is None
    assert backends["python_calls"].c_api_unavailable == "c_api=False"


def test_open_floor_needs_no_contact_query(backends: dict[str, PyBulletBackend]) -> None:
    scenario = Scenario("open", 5, (0.0, 0.0, 0.0), (9.0, 0.0, 0.0))
    before = backends["gated"].contact_queries
    drive_trace(backends["gated"], scenario, np.tile([0.5, 0.3, 0.5, 0.3], (30, 1)), (0.0, 0.0))
    assert backends["gated"].contact_queries == before


def env_episode(compiled: bool, scenario: str, action: list[float], steps: int) -> tuple[str | None, int]:
    factory = lambda config, render_mode: PyBulletBackend(config, compiled=compiled)  # noqa: E731
    env = gym.make("TrolleyQueue-v0", scenario=scenario, backend=factory)
    env.reset(seed=0)
    try:
        for k in range(1, steps + 1):
            _, _, terminated, truncated, info = env.step(np.asarray(action, dtype=np.float32))
            if terminated or truncated:
                return info.get("termination"), k
        return None, steps
    finally:
        env.close()


def test_env_collision_tests_collide_at_the_same_step() -> None:
    """tests/test_env.py's reversing-into-the-wall, and driving into the walls ahead, on both backends."""
    for scenario, action in [("straight", [-1.0, 0.0, -1.0, 0.0]), ("u_turn", [1.0, 0.1, 1.0, 0.1]),
                             ("right_angle_mirror", [1.0, 0.0, 1.0, 0.0])]:
        reference = env_episode(False, scenario, action, 300)
        assert reference[0] == "collision", (scenario, reference)
        assert env_episode(True, scenario, action, 300) == reference, scenario


@pytest.mark.parametrize("name", BUILTINS)
def test_reference_controller_episodes_are_the_same(name: str) -> None:
    """The reference stack on both backends: same termination, steps, metrics, states and commands (exactly)."""
    from baselines.policy import ReferencePolicy
    from trolley_env.evaluation.episode import run_episode
    from trolley_env.evaluation.metrics import episode_metrics

    logs = []
    for compiled in (False, True):
        env = gym.make("TrolleyQueue-v0", scenario=name,
                       backend=lambda config, render_mode, c=compiled: PyBulletBackend(config, compiled=c))
        try:
            logs.append(run_episode(env, ReferencePolicy.for_env(env), seed=0))
        finally:
            env.close()
    reference, compiled_log = logs
    assert reference.termination == "goal_reached"
    assert episode_metrics(compiled_log) == episode_metrics(reference)
    for field in ("states", "measured_states", "commands", "nominal", "rewards", "l_error", "phi"):
        np.testing.assert_array_equal(getattr(compiled_log, field), getattr(reference, field), err_msg=field)
