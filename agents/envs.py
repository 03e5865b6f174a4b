"""Building the env stacks PPO trains and is evaluated on: scenario mixes, the shield, ``Monitor``.

One training env is ``Monitor(TrackerResidual(SafetyShield(ScenarioMix(gym.make(env_id)))))``: ``Monitor``
outermost (it logs the penalized reward and sees ``info["shield"]``), the residual action (``action.mode:
residual``, every shipped config; absent with ``direct``) outside the shield, so the shield certifies the
command that reaches the robots, and the shield directly around the env (``ScenarioMix`` only switches the
scenario at reset and passes actions through).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv

import trolley_env  # noqa: F401  (registers the envs)
from trolley_env.config import EnvConfig, load_config
from trolley_env.factory import LinkSource
from trolley_env.factory import make_env as make_any_env
from trolley_env.residual import ResidualArgumentError, TrackerResidual
from trolley_env.scenarios import scenario_spec
from trolley_env.wrappers import SafetyShield, ScenarioMix

from agents.config import VEC_ENVS, TrainConfig, action_error

#: Keys of ``info`` that ``Monitor`` copies into the episode record (and so into SB3's ``ep_info_buffer``).
MONITOR_KEYS = ("is_success",)


def make_env(
    config: TrainConfig,
    scenarios: Sequence[str],
    shield: bool,
    env_config: EnvConfig | None = None,
    render_mode: str | None = None,
    env_id: str | None = None,
    link: LinkSource = None,
    seed_step: int = 0,
) -> gym.Env[Any, Any]:
    """One env of the stack (module docstring), ``Monitor`` outermost.

    ``env_id`` defaults to the run's (``config.env_id``); ``link`` is for ``TrolleyQueueReal-v0`` only;
    ``seed_step``: see :class:`ScenarioMix`.
    """
    env_config = env_config or load_config(config.env_config)
    env_id = env_id or config.env_id
    env: gym.Env[Any, Any] = make_any_env(
        env_id, scenario_spec(scenarios[0]), env_config, link=link, render_mode=render_mode
    )
    env = ScenarioMix(env, scenarios, seed_step)
    if shield:
        env = shielded(env, config)
    env = with_action(env, config)
    return Monitor(env, info_keywords=MONITOR_KEYS)


def shielded(env: gym.Env[Any, Any], config: TrainConfig) -> SafetyShield:
    """``env`` inside the run's shield: its filter config, reward penalty and observed correction."""
    return SafetyShield(
        env,
        config=config.shield.config,
        penalty=config.shield.penalty,
        observe_correction=config.shield.correction_observed,
    )


def with_action(env: gym.Env[Any, Any], config: TrainConfig) -> gym.Env[Any, Any]:
    """``env`` as the run's action mode needs it: a residual on the pursuit tracker, outside the shield."""
    action = config.action
    if action.mode == "direct":
        return env
    try:
        return TrackerResidual(env, action.residual_scale, action.tracker_speed, action.tracker_lookahead)
    except ResidualArgumentError as err:  # a value that needs the env to check (tracker_speed <= v_max), or not finite
        raise action_error(err) from None


def env_factory(
    config: TrainConfig, scenarios: Sequence[str], shield: bool, seed_step: int = 0
) -> Callable[[], gym.Env[Any, Any]]:
    """A picklable thunk for :func:`vec_env` (``SubprocVecEnv`` pickles it into each worker)."""

    def thunk() -> gym.Env[Any, Any]:
        return make_env(config, scenarios, shield, seed_step=seed_step)

    return thunk


def vec_env(thunks: Sequence[Callable[[], gym.Env[Any, Any]]], kind: str) -> VecEnv:
    """The envs of ``thunks`` as one SB3 ``VecEnv``: ``kind`` "dummy" in this process (``DummyVecEnv``),
    "subproc" one process each (``SubprocVecEnv``, forkserver; a single env stays in this process).

    Both give PPO the same arrays (``DummyVecEnv`` rounds rewards to float32 where ``SubprocVecEnv``
    keeps the env's float64, but PPO's rollout buffer rounds them to float32 either way, a truncated
    episode's bootstrapped value included): the same training bit for bit (``tests/test_agents.py``).
    """
    if kind == "subproc" and len(thunks) > 1:
        try:
            return SubprocVecEnv(list(thunks), start_method="forkserver")
        except (EOFError, ConnectionError):  # a worker died building its env: its error (a bad config), not the pipe's
            thunks[0]().close()
            raise
    if kind in VEC_ENVS:
        return DummyVecEnv(list(thunks))
    raise ValueError(f"vec env kind must be one of {', '.join(VEC_ENVS)}, got {kind!r}")


def stop_workers(venv: VecEnv, wait_s: float = 5.0) -> None:
    """After a stop (Ctrl-C, SIGTERM) inside ``venv``'s step: a ``SubprocVecEnv``'s workers are terminated and
    its pipes closed, and ``venv.close()`` then does nothing more. Its own ``close`` would first read the
    pending replies, but a stop can land between a reply's length and its body: the pipe is then out of
    step and that read waits forever. In-process envs are left to ``close``."""
    inner = venv.unwrapped
    if not isinstance(inner, SubprocVecEnv) or inner.closed:
        return
    for process in inner.processes:
        process.terminate()
    for process in inner.processes:
        process.join(wait_s)
        if process.is_alive():  # deaf to SIGTERM (stuck in native code): SIGKILL
            process.kill()
            process.join()
    for remote in inner.remotes:
        remote.close()
    inner.closed = True
