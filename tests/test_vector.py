"""``gym.make_vec`` and SB3 vector envs with the shield: both autoreset conventions, sync and async."""

from __future__ import annotations

import functools
import warnings
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env, data_equivalence
from gymnasium.utils.passive_env_checker import check_obs
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space, iterate
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

import trolley_env  # noqa: F401  (registers the envs)
from trolley_env.wrappers import SafetyShield

SHORT = {"termination": {"time_limit_s": 1.0}}  # 10 steps: several episode ends in a short test
FORWARD = np.array([1.0, 0.0, 1.0, 0.0], dtype=np.float32)
REVERSE = np.array([-1.0, 0.0, -1.0, 0.0], dtype=np.float32)
#: 35 steps: straight's env 0, reversing, hits the wall behind its start at step 30 (terminated, ``collision``);
#: env 1, driving ahead, times out at step 35 (truncated). 40 steps see one end of each kind, and what follows.
ENDS = {"termination": {"time_limit_s": 3.5}}
ENDING_ACTIONS = np.stack([REVERSE, FORWARD])
ENDING_STEPS = 40


@pytest.mark.parametrize("mode", ["sync", "async"])
@pytest.mark.parametrize("autoreset", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_make_vec_runs_the_shield_through_episode_ends(mode: str, autoreset: AutoresetMode) -> None:
    venv = gym.make_vec("TrolleyQueue-v0", num_envs=2, vectorization_mode=mode, wrappers=[SafetyShield],
                        vector_kwargs={"autoreset_mode": autoreset}, scenario="straight", config=SHORT)
    try:
        single = gym.make("TrolleyQueue-v0", scenario="straight", config=SHORT)
        assert venv.single_observation_space == single.observation_space and venv.num_envs == 2
        single.close()
        obs, info = venv.reset(seed=0)
        assert venv.observation_space.contains(obs)
        ends, after_end = 0, None
        for _ in range(25):  # stepping on: the vector env resets ended envs, never steps a latched one
            obs, reward, terminated, truncated, info = venv.step(np.tile(FORWARD, (2, 1)))
            assert venv.observation_space.contains(obs) and np.all(np.isfinite(reward))
            if after_end is not None and autoreset is AutoresetMode.NEXT_STEP:
                assert np.all(reward[after_end] == 0.0)  # the reset step of an ended env
                after_end = None
            done = terminated | truncated
            if np.any(done):
                after_end = done
            ends += int(np.sum(done))
            assert "shield" in info  # the shield ran in the sub-envs
        assert ends == 4  # two episodes of 10 steps each, in each of the two envs
    finally:
        venv.close()


@pytest.mark.parametrize("vec_cls", [DummyVecEnv, SubprocVecEnv])
def test_sb3_vector_envs_reset_ended_episodes_in_the_same_step(vec_cls: type) -> None:
    """SB3's convention: the env resets at once and the final observation is in the info."""
    thunks = [lambda: SafetyShield(gym.make("TrolleyQueue-v0", scenario="straight", config=SHORT))] * 2
    venv = vec_cls(thunks) if vec_cls is DummyVecEnv else vec_cls(thunks, start_method="forkserver")
    try:
        venv.seed(0)
        venv.reset()
        ends = 0
        for _ in range(21):
            obs, reward, done, infos = venv.step(np.tile(FORWARD, (2, 1)))
            for i in np.flatnonzero(done):
                assert infos[i]["terminal_observation"].shape == obs[i].shape
                assert infos[i]["TimeLimit.truncated"] or "termination" in infos[i]
                ends += 1
        assert ends == 4
    finally:
        venv.close()


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_make_vec_sub_envs_pass_gymnasiums_checker(mode: str) -> None:
    """Each sub-env ``make_vec`` builds (the shield around the checked env) passes ``check_env``: spaces, seeding
    and determinism of reset and step, the observation's dtype and bounds. Gymnasium 1.x has no checker for a
    vector env (``check_env`` refuses one: a ``VectorEnv`` is no ``gym.Env``), so the sub-envs are checked: the
    sync env's own, and for async the ones its ``env_fns`` build, the constructors its worker processes call."""
    venv = gym.make_vec("TrolleyQueue-v0", num_envs=2, vectorization_mode=mode, wrappers=[SafetyShield],
                        scenario="straight", config=SHORT)
    try:
        envs = venv.envs if mode == "sync" else [env_fn() for env_fn in venv.env_fns]
        for env in envs:
            assert isinstance(env, SafetyShield) and "PassiveEnvChecker" in str(env)
            with warnings.catch_warnings():
                warnings.simplefilter("error")  # any complaint of the checker fails the test, but
                warnings.filterwarnings("ignore", message=".*different from the unwrapped version")  # a wrapper
                check_env(env, skip_render_check=True)  # closes the env at the end
    finally:
        venv.close()


@functools.cache
def single_resets(n: int = 2) -> tuple[gym.spaces.Space, list[tuple[np.ndarray, np.ndarray]]]:
    """The shielded single env's observation space, and for each seed ``i < n`` its first and second reset
    observation (``reset(seed=i)``, then ``reset()``): what a vector env seeded 0 gives its sub-env ``i`` at
    the start and at its first autoreset (an episode draws nothing from the env's random generator)."""
    env = SafetyShield(gym.make("TrolleyQueue-v0", scenario="straight", config=ENDS))
    try:
        resets = [(env.reset(seed=i)[0], env.reset()[0]) for i in range(n)]
        return env.observation_space, resets
    finally:
        env.close()


@functools.cache
def vector_trace(mode: str, autoreset: AutoresetMode) -> list[tuple[Any, ...]]:
    """``reset(seed=0)`` and :data:`ENDING_STEPS` steps of :data:`ENDING_ACTIONS` through ``make_vec`` with the
    shield: ``[(obs, info), (obs, reward, terminated, truncated, info), ...]``."""
    venv = gym.make_vec("TrolleyQueue-v0", num_envs=2, vectorization_mode=mode, wrappers=[SafetyShield],
                        vector_kwargs={"autoreset_mode": autoreset}, scenario="straight", config=ENDS)
    try:
        assert venv.metadata["autoreset_mode"] == autoreset
        trace: list[tuple[Any, ...]] = [venv.reset(seed=0)]
        trace += [venv.step(ENDING_ACTIONS) for _ in range(ENDING_STEPS)]
        return trace
    finally:
        venv.close()


def assert_valid_observations(batch: np.ndarray, space: gym.spaces.Space, method: str) -> None:
    """Gymnasium's passive checks of an observation (type, dtype, inside the space) on each sub-env's part."""
    assert batch_space(space, 2).contains(batch)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # check_obs warns; a warning fails
        for obs in iterate(batch_space(space, 2), batch):
            check_obs(obs, space, method)


def check_same_step(step: tuple[Any, ...], space: gym.spaces.Space, second_resets: list[np.ndarray]) -> None:
    """SAME_STEP: an ended env's final observation and info are in the info, exactly for the envs that ended;
    the final observation is a valid one, not the reset observation returned in its place (that one is the
    single env's second reset); the final info has the episode's termination (none on a time-out)."""
    obs, _, terminated, truncated, info = step
    ended = terminated | truncated
    if not ended.any():
        assert "final_obs" not in info and "final_info" not in info and "_path" not in info
        return
    assert np.array_equal(info["_final_obs"], ended) and np.array_equal(info["_final_info"], ended)
    assert np.array_equal(info["_path"], ended)  # the reset info of the ended envs, in the same step
    final = info["final_info"]
    assert np.array_equal(final.get("_termination", np.zeros(2, bool)), terminated)
    for i in range(2):
        if not ended[i]:
            assert info["final_obs"][i] is None
            continue
        final_obs = info["final_obs"][i]
        assert space.contains(final_obs) and not np.array_equal(final_obs, obs[i])
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            check_obs(final_obs, space, "step")
        assert data_equivalence(obs[i], second_resets[i], exact=True)
        assert final["_shield"][i] and final["_state"][i]  # the shield ran on the final step
        if terminated[i]:
            assert final["termination"][i] == "collision"


def check_next_step(step: tuple[Any, ...], after_end: np.ndarray, second_resets: list[np.ndarray]) -> None:
    """NEXT_STEP: the step after an env's end is its reset step (reward 0, neither terminated nor truncated,
    the reset info, the observation the single env's second reset gives); nothing is in a final_* key."""
    obs, reward, terminated, truncated, info = step
    assert "final_obs" not in info and "final_info" not in info
    assert np.array_equal(info.get("_path", np.zeros(2, bool)), after_end)  # reset info at reset steps only
    for i in np.flatnonzero(after_end):
        assert reward[i] == 0.0 and not terminated[i] and not truncated[i]
        assert data_equivalence(obs[i], second_resets[i], exact=True)


@pytest.mark.parametrize("mode", ["sync", "async"])
@pytest.mark.parametrize("autoreset", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_make_vec_autoreset_conventions_with_the_shield(mode: str, autoreset: AutoresetMode) -> None:
    """Both of Gymnasium's conventions in both modes, one termination (a collision) and one time-out: every
    observation passes Gymnasium's passive checks, the shield runs at every step, and the envs that ended
    follow the convention (:func:`check_same_step`, :func:`check_next_step`)."""
    space, resets = single_resets()
    trace = vector_trace(mode, autoreset)
    first_obs, _ = trace[0]
    assert_valid_observations(first_obs, space, "reset")
    assert all(data_equivalence(first_obs[i], resets[i][0], exact=True) for i in range(2))
    assert not any(np.array_equal(first, second) for first, second in resets)  # a reset is told from the next
    after_end, ends = np.zeros(2, bool), []
    for k, step in enumerate(trace[1:], start=1):
        obs, reward, terminated, truncated, info = step
        assert_valid_observations(obs, space, "step")
        assert np.all(np.isfinite(reward)) and np.all(info["_shield"])
        if autoreset is AutoresetMode.SAME_STEP:
            check_same_step(step, space, [second for _, second in resets])
        else:
            check_next_step(step, after_end, [second for _, second in resets])
        after_end = terminated | truncated
        ends += [(k, i, bool(terminated[i])) for i in np.flatnonzero(after_end)]
    assert [(i, hit) for _, i, hit in ends] == [(0, True), (1, False)], ends  # env 0 hit the wall, env 1 timed out
    assert ends[1][0] == 35 and 20 <= ends[0][0] < 35, ends


@pytest.mark.parametrize("autoreset", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_async_steps_what_sync_steps(autoreset: AutoresetMode) -> None:
    """The worker processes give, under the same seed, the sync env's observations, rewards, ends, states and
    final observations, bit for bit: the same machine, and the forked workers inherit the process's kernels."""
    for sync_step, async_step in zip(vector_trace("sync", autoreset), vector_trace("async", autoreset), strict=True):
        assert data_equivalence(sync_step[:-1], async_step[:-1], exact=True)
        sync_info, async_info = sync_step[-1], async_step[-1]
        for key in ("state", "_state", "final_obs", "_final_obs"):
            assert data_equivalence(sync_info.get(key), async_info.get(key), exact=True), key
