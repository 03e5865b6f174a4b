"""A trained PPO run as a policy: :func:`load_policy` (a run folder or a ``.zip``) and :func:`load`, its entry
point for sweep files (``entry_point: "agents.policy:load"``).

A run folder of :mod:`agents.train_ppo` holds ``model.zip``, ``vecnormalize.pkl`` (the observation
statistics), ``config.yaml`` and ``env_config.yaml``; a ``.zip`` uses its folder's files when present. The
loaded :class:`LoadedPolicy` acts deterministically and, by default, inside the run's shield.
"""

from __future__ import annotations

import dataclasses
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from agents.archive import check_sb3_archive
from agents.callbacks import BEST_MODEL_FILE, BEST_NORMALIZE_FILE
from agents.config import TrainConfig, load_run_config
from agents.envs import make_env, shielded, with_action
from agents.train_ppo import CONFIG_FILE, ENV_CONFIG_FILE, MODEL_FILE, NORMALIZE_FILE
from trolley_env.config import ConfigError, EnvConfig, check_field, load_config
from trolley_env.safety import CBF_VARIANTS
from trolley_env.wrappers import correction_space

#: ``cbf`` choices of :func:`load`: the shield's CBF whatever the run trained with.
CBF_CHOICES = CBF_VARIANTS


def _no_schedule(_progress_remaining: float) -> float:
    """A training schedule's stand-in for a model that only acts."""
    return 0.0


#: what ``PPO.load`` takes instead of unpickling the training schedules (cloudpickled closures, which another
#: Python or SB3 may not read back), as rl-baselines3-zoo's ``enjoy`` does: acting never uses them
INFERENCE_OBJECTS: dict[str, Any] = {"learning_rate": 0.0, "lr_schedule": _no_schedule, "clip_range": _no_schedule}


@dataclass
class LoadedPolicy:
    """A PPO model with its observation normalisation and the run's training config; a
    :class:`~trolley_env.evaluation.policy.Policy` that acts deterministically.

    ``shield``: it drives the env inside a :class:`~trolley_env.wrappers.SafetyShield` with the run's shield
    config and penalty (:meth:`wrap_env`); by default as it trained.
    """

    model: PPO
    normalizer: VecNormalize | None
    config: TrainConfig
    source: Path
    #: the env config the run trained on (its ``env_config.yaml``; else the config's ``env_config``)
    env_config: EnvConfig
    shield: bool = True
    name: str = "PPO"

    def reset(self, info: Mapping[str, Any], env: Any) -> None:
        """Nothing to prepare: the policy keeps no state between steps."""

    def act(self, obs: NDArray[np.float32], info: Mapping[str, Any] | None = None) -> NDArray[np.float32]:
        """The deterministic action for one (raw) observation; ``info`` is not used."""
        if self.normalizer is not None:
            obs = self.normalizer.normalize_obs(obs)
        action, _ = self.model.predict(obs, deterministic=True)
        return np.asarray(action, dtype=np.float32)

    def wrap_env(self, env: gym.Env[Any, Any]) -> gym.Env[Any, Any]:
        """``env`` inside the run's shield (when :attr:`shield`) and its action mode, as in training.

        Without the shield, a run that observed the shield's correction sees a correction of zeros (there
        is no shield to correct its commands), so it can drive without one."""
        if self.shield:
            env = shielded(env, self.config)
        elif self.config.shield.correction_observed:
            zeros = np.zeros(4, np.float32)
            env = gym.wrappers.TransformObservation(
                env, lambda obs: np.concatenate([obs, zeros]), correction_space(env.observation_space)
            )
        env = with_action(env, self.config)
        self._check_observations(env)
        return env

    def _check_observations(self, env: gym.Env[Any, Any]) -> None:
        """Refuse an env whose observations are not the ones the model was trained on (another
        ``observation`` section in the env config), before a step feeds it vectors of another size."""
        trained = getattr(self.model, "observation_space", None)  # None: a policy without a model (tests)
        if trained is not None and trained.shape != env.observation_space.shape:
            raise ConfigError(
                f"--model {self.source}: the run observes {trained.shape} values, this env gives "
                f"{env.observation_space.shape}: evaluate it with "
                "the env config it trained on (its env_config.yaml), or one with the same observation section"
            )


def with_shield_cbf(config: TrainConfig, variant: str = "robust") -> TrainConfig:
    """``config`` with its shield's CBF set to ``variant`` (``paper`` or ``robust``), other fields kept."""
    shield = dataclasses.replace(config.shield, config={**config.shield.config, "cbf": variant})
    return dataclasses.replace(config, shield=shield)


def load_policy(path: str | Path) -> LoadedPolicy:
    """Load a run folder or a ``.zip`` (module docstring), from any working directory.

    The returned ``config.env_config`` names the run folder's ``env_config.yaml`` when it has one.

    Raises:
        OSError: no model at ``path``.
        ConfigError: the run's ``config.yaml`` is missing or invalid, or its observation statistics
            (``vecnormalize.pkl``) are missing though it normalised.
    """
    path = Path(path)
    folder, zip_path = (path, path / MODEL_FILE) if path.is_dir() else (path.parent, path)
    if not zip_path.is_file():
        raise OSError(f"--model {path}: no {MODEL_FILE} there" if path.is_dir() else f"--model {path}: no such file")
    config_path = folder / CONFIG_FILE
    if not config_path.is_file():
        raise ConfigError(f"--model {path}: no {CONFIG_FILE} beside {zip_path.name} (a run folder of agents.train_ppo "
                          "holds both): without it the observations and actions the model was trained on are unknown")
    config, env_config = _run_env_config(load_run_config(config_path), folder)
    try:
        check_sb3_archive(zip_path)
        model = PPO.load(zip_path, device="cpu", custom_objects=INFERENCE_OBJECTS)
    except (OSError, ValueError, KeyError, AssertionError, EOFError, zipfile.BadZipFile) as err:
        raise ConfigError(f"--model {path}: {zip_path.name} is not a model agents.train_ppo saved whole "
                          f"({str(err).removeprefix('Error: ') or type(err).__name__}): train the run again") from None
    normalizer = None
    stats = folder / stats_file(zip_path)
    if config.normalize.enabled and not stats.is_file():
        raise ConfigError(f"--model {path}: the run normalised its observations, but {stats.name} (their "
                          f"statistics) is missing beside {zip_path.name}")
    if stats.is_file():
        shield = config.shield.enabled  # the stack's observation space: the shield and the action mode may extend it
        placeholder = DummyVecEnv([lambda: make_env(config, ("straight",), shield=shield, env_config=env_config)])
        try:
            normalizer = VecNormalize.load(str(stats), placeholder)
        except Exception as err:  # pickle raises what the bytes make it raise (a damaged or foreign file)
            placeholder.close()
            raise ConfigError(f"--model {path}: {stats.name} cannot be read ({type(err).__name__}: {err}): "
                              "the run folder is damaged; copy the file again from where the run was trained") from None
        normalizer.training = False
        normalizer.norm_reward = False
        placeholder.close()
    return LoadedPolicy(model, normalizer, config, path, env_config, shield=config.shield.enabled)


def stats_file(zip_path: Path) -> str:
    """The observation statistics that belong to a run folder's model ``zip_path``: ``best_vecnormalize.pkl``
    for ``best_model.zip`` (saved with it at its evaluation), else ``vecnormalize.pkl`` (the end of training)."""
    return BEST_NORMALIZE_FILE if zip_path.name == BEST_MODEL_FILE else NORMALIZE_FILE


def _run_env_config(config: TrainConfig, folder: Path) -> tuple[TrainConfig, EnvConfig]:
    """The env config a run trained on, and ``config`` pointing at it, from any working directory.

    The run folder's ``env_config.yaml`` (the resolved config) wins; ``config.env_config`` (a path the
    training resolved against its own working directory) is then replaced by that file's absolute path.
    Without that file, ``config.env_config`` is read as it is (relative paths: the working directory).

    Raises:
        ConfigError: no ``env_config.yaml`` in ``folder`` and ``config.env_config`` names no file.
    """
    env_path = folder / ENV_CONFIG_FILE
    if env_path.is_file():
        env_path = env_path.resolve()
        return dataclasses.replace(config, env_config=str(env_path)), load_config(env_path)
    named = None if config.env_config is None else Path(config.env_config)
    if named is not None and not named.is_file():
        where = "" if named.is_absolute() else f" (relative to the working directory {Path.cwd()})"
        raise ConfigError(
            f"--model {folder}: no {ENV_CONFIG_FILE} there, and the run's env_config {config.env_config!r} "
            f"is no file{where}"
        )
    return config, load_config(config.env_config)


def load(run: str, shield: bool | None = None, cbf: str | None = None) -> LoadedPolicy:
    """A PPO run as a sweep's policy (``entry_point: "agents.policy:load"``).

    Args:
        run: the run folder (or ``.zip``) of :mod:`agents.train_ppo`.
        shield: drive inside the run's shield (None: as the run trained).
        cbf: the shield's CBF, ``paper`` or ``robust``, whatever the run trained with (None: the run's).

    Raises:
        OSError: no model at ``run``.
        ConfigError: a bad run config, an unknown ``cbf`` or a ``shield`` that is not true, false or absent,
            named.
    """
    if cbf is not None and cbf not in CBF_CHOICES:
        raise ConfigError(f"cbf: must be one of {', '.join(CBF_CHOICES)} or absent, got {cbf!r}")
    check_field(shield is None or isinstance(shield, bool), "shield", f"must be true, false or absent, got {shield!r}")
    policy = load_policy(run)
    if cbf is not None:
        policy = dataclasses.replace(policy, config=with_shield_cbf(policy.config, cbf))
    if shield is not None:
        policy = dataclasses.replace(policy, shield=shield)
    return policy


def run_files(folder: Path) -> list[Path]:
    """The files of a run folder that define its policy, as :func:`load_policy` reads them: the model, the
    observation normalisation, the training config and the env config (those present). A sweep fingerprints
    these (``load.definition_files``), so evaluations written into the folder later leave its rows valid."""
    names = (MODEL_FILE, NORMALIZE_FILE, CONFIG_FILE, ENV_CONFIG_FILE)
    return [folder / name for name in names if (folder / name).is_file()]


load.definition_files = run_files  # type: ignore[attr-defined]
