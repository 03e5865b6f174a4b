"""Building the env stacks PPO trains and is evaluated on: scenario mixes, the shield, ``Monitor``.

One training env is ``Monitor(SafetyShield(ScenarioMix(gym.make(env_id))))``: ``Monitor`` outside the
shield (it logs the penalized reward and sees ``info["shield"]``), the shield directly around the env
(``ScenarioMix`` only switches the scenario at reset and passes actions through).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.monitor import Monitor

import trolley_env  # noqa: F401  (registers the envs)
from trolley_env.config import EnvConfig, load_config
from trolley_env.factory import LinkSource
from trolley_env.factory import make_env as make_any_env
from trolley_env.scenarios import Scenario, scenario_spec
from trolley_env.wrappers import SafetyShield

from agents.config import TrainConfig

#: Keys of ``info`` that ``Monitor`` copies into the episode record (and so into SB3's ``ep_info_buffer``).
MONITOR_KEYS = ("is_success",)


class ScenarioMix(gym.Wrapper[Any, Any, Any, Any]):
    """Draws one of ``scenarios`` uniformly at every reset, from its own RNG (seeded by ``reset(seed=...)``).

    ``set_scenarios`` switches the set (a curriculum stage); a single scenario is set once and kept.
    ``seeded_resets`` records every reset that received a seed, as ``(seed, scenario drawn)`` (a training
    worker has one: its first reset, from ``TrainConfig.worker_seeds``; later ones continue its RNGs).

    With ``consecutive_seeds`` a reset without a seed after one with seed ``s`` resets with ``s + 1``, then
    ``s + 2``, ...: episode ``i`` after ``reset(seed=s)`` is the episode of seed ``s + i`` whatever the
    episodes before it did (the held-out evaluation: under randomization the per-step noise draws from the
    env's RNG, so continuing the stream would make later halls depend on the policy).
    """

    def __init__(self, env: gym.Env[Any, Any], scenarios: Sequence[str], consecutive_seeds: bool = False) -> None:
        super().__init__(env)
        self._rng = np.random.default_rng()
        self.seeded_resets: list[tuple[int, Scenario | None]] = []
        self.consecutive_seeds = consecutive_seeds
        self._next_seed: int | None = None
        self.set_scenarios(scenarios)

    def set_scenarios(self, scenarios: Sequence[str]) -> None:
        """Use ``scenarios`` (names as in :func:`scenario_spec`) from the next reset on."""
        if not scenarios:
            raise ValueError("ScenarioMix needs at least one scenario")
        self._specs = [scenario_spec(s) for s in scenarios]
        self._switch = True

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        if seed is None and self._next_seed is not None:
            seed = self._next_seed
        if seed is not None:
            self._rng = np.random.default_rng(seed)
            self._next_seed = int(seed) + 1 if self.consecutive_seeds else None
        options = dict(options or {})
        if "scenario" not in options and (self._switch or len(self._specs) > 1):
            options["scenario"] = self._specs[int(self._rng.integers(len(self._specs)))]
            self._switch = False
        obs, info = self.env.reset(seed=seed, options=options)
        if seed is not None:
            self.seeded_resets.append((int(seed), info.get("scenario")))
        return obs, info


def make_env(
    config: TrainConfig,
    scenarios: Sequence[str],
    shield: bool,
    env_config: EnvConfig | None = None,
    render_mode: str | None = None,
    env_id: str | None = None,
    link: LinkSource = None,
    consecutive_seeds: bool = False,
) -> gym.Env[Any, Any]:
    """One env of the stack (module docstring), ``Monitor`` outermost.

    ``env_id`` defaults to the run's (``config.env_id``); ``link`` is for ``TrolleyQueueReal-v0`` only;
    ``consecutive_seeds``: see :class:`ScenarioMix`.
    """
    env_config = env_config or load_config(config.env_config)
    env_id = env_id or config.env_id
    env: gym.Env[Any, Any] = make_any_env(
        env_id, scenario_spec(scenarios[0]), env_config, link=link, render_mode=render_mode
    )
    env = ScenarioMix(env, scenarios, consecutive_seeds)
    if shield:
        env = SafetyShield(env, config=config.shield.config, penalty=config.shield.penalty)
    return Monitor(env, info_keywords=MONITOR_KEYS)


def env_factory(
    config: TrainConfig, scenarios: Sequence[str], shield: bool, consecutive_seeds: bool = False
) -> Callable[[], gym.Env[Any, Any]]:
    """A picklable thunk for ``SubprocVecEnv``."""

    def thunk() -> gym.Env[Any, Any]:
        return make_env(config, scenarios, shield, consecutive_seeds=consecutive_seeds)

    return thunk
