"""The PyBullet backend's life cycle and input checks: fast resets and rebuilt worlds leak no memory, no
connection outlives its backend, a closed backend and bad input raise, the GUI falls back to headless without
a display, frames show the system, and the same commands give the same states; the env stops its backend
at every episode end, and pose-difference velocities in the sim match PyBullet's."""

from __future__ import annotations

import gc
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import gymnasium as gym
import numpy as np
import psutil
import pybullet
import pytest

from trolley_env.backends.base import BackendError
from trolley_env.backends.pybullet_sim import PyBulletBackend
from trolley_env.config import EnvConfig
from trolley_env.env import TrolleyQueueEnv
from trolley_env.scenarios import BoxObstacle, CylinderObstacle, MapSpec, Scenario
from tests.backend_helpers import open_floor, start_state


@pytest.fixture
def backend() -> Iterator[PyBulletBackend]:
    sim = PyBulletBackend(EnvConfig())
    yield sim
    sim.close()


def test_fast_reset_reuses_the_world_and_leaks_no_memory(backend: PyBulletBackend) -> None:
    scenario = open_floor(5, map=MapSpec(bounds=(-5.0, -5.0, 5.0, 5.0)))
    x = start_state(scenario)
    process = psutil.Process()
    for _ in range(50):  # warm up
        backend.reset(scenario, x)
        backend.step(np.full(4, 0.1))
    builds = backend.world_builds
    rss = process.memory_info().rss
    for _ in range(1000):
        backend.reset(scenario, x)
        backend.step(np.full(4, 0.1))
    growth_mb = (process.memory_info().rss - rss) / 2**20
    assert backend.world_builds == builds, "an unchanged scenario must not rebuild the world"
    assert growth_mb < 5.0, f"RSS grew {growth_mb:.1f} MB over 1000 resets"
    backend.reset(scenario.with_trolleys(6), start_state(scenario.with_trolleys(6)))
    assert backend.world_builds == builds + 1


def test_rebuilding_worlds_leaks_no_memory(backend: PyBulletBackend) -> None:
    process = psutil.Process()
    scenarios = [open_floor(n, map=MapSpec((-5.0, -5.0, 5.0, 5.0), (CylinderObstacle((4, 4), 0.3),))) for n in (3, 8)]

    def cycle(times: int) -> None:
        for k in range(times):
            s = scenarios[k % 2]
            backend.reset(s, start_state(s))
            backend.step(np.zeros(4))

    cycle(50)
    rss = process.memory_info().rss
    cycle(200)
    assert (process.memory_info().rss - rss) / 2**20 < 5.0


def connected(client_id: int) -> bool:
    return bool(pybullet.getConnectionInfo(physicsClientId=client_id)["isConnected"])


def open_connections(upto: int = 64) -> int:
    return sum(connected(i) for i in range(upto))


def test_construct_close_leaks_no_connections() -> None:
    scenario = open_floor(3)
    gc.collect()
    before = open_connections()
    for _ in range(20):
        sim = PyBulletBackend(EnvConfig())
        cid = sim.client._client  # the BulletClient's connection id
        sim.reset(scenario, start_state(scenario))
        assert connected(cid) and open_connections() == before + 1
        sim.close()
        assert not connected(cid)
        sim.close()  # idempotent
    assert open_connections() == before
    dropped = PyBulletBackend(EnvConfig())  # never closed: the finalizer releases it
    cid = dropped.client._client
    del dropped
    gc.collect()
    assert not connected(cid) and open_connections() == before


def test_closed_backend_raises(backend: PyBulletBackend) -> None:
    scenario = open_floor(3)
    backend.reset(scenario, start_state(scenario))
    backend.close()
    for call in (
        lambda: backend.step(np.zeros(4)),
        backend.render,
        lambda: backend.reset(scenario, start_state(scenario)),
    ):
        with pytest.raises(BackendError):
            call()


@pytest.mark.parametrize(
    "command",
    [[np.nan, 0, 0, 0], [0, np.inf, 0, 0], [0.1, 0.1, 0.1], np.zeros((2, 2)), "fast", [0, 0, 0, None]],
    ids=["nan", "inf", "short", "matrix", "text", "none"],
)
def test_bad_commands_raise_value_error(backend: PyBulletBackend, command: object) -> None:
    scenario = open_floor(3)
    backend.reset(scenario, start_state(scenario))
    with pytest.raises(ValueError):
        backend.step(command)  # type: ignore[arg-type]


def test_gui_without_display_runs_headless_instead_of_exiting(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    if not sys.platform.startswith("linux"):
        pytest.skip("the display check is for X11")
    monkeypatch.delenv("DISPLAY", raising=False)
    sim = PyBulletBackend(EnvConfig(), gui=True)
    try:
        assert not sim.gui_open and "no display" in caplog.text
        scenario = open_floor(3)
        sim.reset(scenario, start_state(scenario))
        sim.step(np.full(4, 0.2))
        assert sim.render() is None  # human mode: nothing to return
    finally:
        sim.close()


@pytest.mark.parametrize("display", [":987", "127.0.0.1:987.0"])
def test_gui_with_a_stale_display_runs_headless_instead_of_exiting(display: str) -> None:
    """DISPLAY set but no X server there (a local socket that is not there, a TCP port that refuses, as a
    dead SSH forwarding leaves it): PyBullet's GUI would exit the process; the env warns and runs headless.
    In a subprocess, since a failure here ends the process that makes the env."""
    if not sys.platform.startswith("linux"):
        pytest.skip("the display check is for X11")
    code = ("import gymnasium as gym, numpy as np, trolley_env\n"
            "env = gym.make('TrolleyQueue-v0', scenario='straight', render_mode='human')\n"
            "env.reset(seed=0); env.step(np.zeros(4, np.float32)); env.close(); print('survived')\n")
    env = {**os.environ, "DISPLAY": display, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0 and proc.stdout.strip() == "survived", (proc.returncode, proc.stdout, proc.stderr[-2000:])
    assert "no display" in proc.stderr


def test_step_before_reset_and_bad_start_raise() -> None:
    sim = PyBulletBackend(EnvConfig())
    try:
        with pytest.raises(BackendError):
            sim.step(np.zeros(4))
        with pytest.raises(ValueError):
            sim.reset(open_floor(3), np.array([0.0, 0.0, np.nan, -1.0, 0.0, 0.0]))
        with pytest.raises(ValueError):
            sim.reset(open_floor(3), np.zeros(5))
    finally:
        sim.close()


def test_render_shows_the_system(backend: PyBulletBackend) -> None:
    config = backend.config.render
    for spec in (MapSpec(bounds=(-4.0, -3.0, 6.0, 3.0), obstacles=(BoxObstacle((3.0, 2.0), (1.0, 0.5)),)), MapSpec()):
        scenario = open_floor(5, map=spec, start=(1.0, 0.5, 0.2))
        backend.reset(scenario, start_state(scenario))
        frame = backend.render()
        assert frame is not None
        assert frame.shape == (config.height, config.width, 3) and frame.dtype == np.uint8
        assert frame.std() > 10.0, "blank frame"
        pixels = frame.reshape(-1, 3).astype(int)
        red = (pixels[:, 0] > 150) & (pixels[:, 1] < 100) & (pixels[:, 2] < 100)
        blue = (pixels[:, 2] > 150) & (pixels[:, 0] < 100)
        assert red.sum() > 20 and blue.sum() > 20, "both robots visible"


def rollout(backend: PyBulletBackend, scenario: Scenario, steps: int) -> np.ndarray:
    backend.reset(scenario, start_state(scenario, (0.1, -0.1)))
    t = np.arange(steps) * 0.1
    commands = np.stack([0.5 + 0.1 * np.sin(t), 0.4 * np.sin(t), 0.5 - 0.1 * np.cos(t), -0.3 * np.cos(t)], axis=1)
    trace = [backend.step(u) for u in commands]
    return np.array([np.concatenate([m.state, m.velocity, [m.time]]) for m in trace])


def test_same_commands_give_the_same_states(backend: PyBulletBackend) -> None:
    scenario = open_floor(5, map=MapSpec(obstacles=(CylinderObstacle((3.0, 2.5), 0.4),)))
    first = rollout(backend, scenario, 30)
    again = rollout(backend, scenario, 30)  # fast-path reset
    other = PyBulletBackend(EnvConfig())
    try:
        fresh = rollout(other, scenario, 30)
    finally:
        other.close()
    # exact: the same process and kernels, so a reset must restore the world bit for bit
    np.testing.assert_array_equal(first, again)
    np.testing.assert_array_equal(first, fresh)


# ---------------------------------------------------------------------------- the env contract, in the sim too
class _Spy(PyBulletBackend):
    """The simulation, counting stops and failing with a BackendError at step ``fail_at``."""

    def __init__(self, config: EnvConfig, fail_at: int | None) -> None:
        super().__init__(config)
        self.stops, self.steps, self.fail_at = 0, 0, fail_at

    def stop(self) -> None:
        self.stops += 1
        super().stop()

    def step(self, command: np.ndarray):  # type: ignore[no-untyped-def]
        self.steps += 1
        if self.steps == self.fail_at:
            raise BackendError("simulated fault", "link_lost")
        return super().step(command)


@pytest.mark.parametrize("fail_at", [None, 3])
def test_the_env_stops_the_backend_at_every_episode_end(fail_at: int | None) -> None:
    spy: list[_Spy] = []

    def factory(config: EnvConfig, _mode: str | None) -> _Spy:
        spy.append(_Spy(config, fail_at))
        return spy[0]

    env = TrolleyQueueEnv("straight", config={"termination": {"time_limit_s": 0.5}}, backend=factory)
    env.reset(seed=0)
    for k in range(1, 6):
        _, _, terminated, truncated, info = env.step(np.full(4, 0.5, np.float32))
        assert spy[0].stops == int(terminated or truncated)
        if terminated or truncated:
            break
    if fail_at is None:
        assert truncated and "termination" not in info and k == 5
    else:
        assert terminated and info["termination"] == "link_lost" and k == 3
    env.close()


def test_sim_pose_estimate_velocity_matches_the_truth() -> None:
    obs = {}
    for source in ("truth", "pose_estimate"):
        env = gym.make("TrolleyQueue-v0", scenario="straight", config={"observation": {"velocity_source": source}})
        env.reset(seed=0)
        for _ in range(15):
            o, *_ = env.step(np.array([0.6, 0.0, 0.6, 0.0], np.float32))
        obs[source] = o[5:9]
        env.close()
    assert obs["truth"][0] > 0.5  # moving at ~0.36 m/s over v_max = 0.6
    # over the limits: 0.0039 measured (AMD EPYC, 2026-12-24), the finite difference's lag at constant speed; 0.03
    np.testing.assert_allclose(obs["pose_estimate"], obs["truth"], atol=0.03)
