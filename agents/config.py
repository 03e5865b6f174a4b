"""The PPO training configuration (``configs/ppo.yaml``, ``configs/ppo_shielded.yaml``): frozen, strict.

Every field has a default and a unit where it has one; :func:`load_train_config` lays a YAML file or a
mapping over the shipped ``configs/ppo_shielded.yaml`` strictly (an unknown key, a wrong type or a bad value
is a :class:`~trolley_env.config.ConfigError` naming the field); :func:`load_run_config` reads a run
folder's resolved record as it is. ``ppo`` holds flat stable-baselines3 ``PPO`` keyword arguments, as in
rl-baselines3-zoo, checked against ``PPO.__init__``'s signature.
"""

from __future__ import annotations

import dataclasses
import shutil
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from trolley_env.config import (
    ConfigError, check_field, default_config_file, load_config, load_layered, load_yaml_config, read_yaml,
)
from trolley_env.factory import ENV_IDS
from trolley_env.residual import ResidualArgumentError, check_tracker_speed
from trolley_env.safety.env_step import shield_config_for
from trolley_env.scenarios import names_a_file, names_random_halls

from agents.ppo_checks import check_ppo_kwargs

#: Training worker ``i`` of a run with ``seed`` first resets with seed ``seed * SEED_STRIDE + i``; at most
#: this many workers, so runs of different seeds never share a worker seed.
SEED_STRIDE = 1000
#: The first reset seed of ``python -m agents.evaluate``'s held-out episodes by default; training worker
#: seeds stay below it.
HELD_OUT_SEED = 1_000_000
#: How the training envs run (:attr:`TrainConfig.vec_env`).
VEC_ENVS = ("dummy", "subproc")


@dataclass(frozen=True)
class ShieldSettings:
    """Whether the policy trains (and is evaluated by default) inside :class:`~trolley_env.wrappers.SafetyShield`."""

    enabled: bool = True  #: wrap every training and evaluation env in the shield
    penalty: float = 0.0  #: reward -= penalty * correction^2 (normalised units) (-)
    #: the policy sees the shield's last correction (u_safe - u_nominal over the limits, 4 entries); only
    #: when ``enabled`` (:attr:`correction_observed`)
    observe_correction: bool = False
    #: SafetyConfig fields overriding the packaged ``configs/shield.yaml`` (a mapping; empty: that file as it
    #: is); ``dt`` and the limits always follow the env (:func:`trolley_env.wrappers.shield_config`)
    config: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        check_field(self.penalty >= 0, "penalty", f"must be >= 0, got {self.penalty!r}")

    @property
    def correction_observed(self) -> bool:
        """The policy's observation ends with the shield's correction: ``observe_correction`` in a run that
        trains in the shield (without it there is no correction to observe, whatever a layered file says)."""
        return self.enabled and self.observe_correction


#: ``action.mode`` choices: the policy's action is the command, or a correction on the pursuit tracker's
ACTION_MODES = ("direct", "residual")


@dataclass(frozen=True)
class ActionSettings:
    """What the policy's action means (:class:`~trolley_env.residual.TrackerResidual` for ``residual``)."""

    mode: str = "direct"  #: 'direct' (the normalised command) or 'residual' (a correction on the tracker's)
    residual_scale: float = 0.5  #: residual: how far an action of +-1 moves the tracker's command (normalised)
    tracker_speed: float | None = None  #: residual: the tracker's cruise speed (m/s); None: the env's v_max
    tracker_lookahead: float = 0.6  #: residual: the tracker's pure-pursuit lookahead (m)

    def __post_init__(self) -> None:
        check_field(self.mode in ACTION_MODES, "mode", f"must be one of {ACTION_MODES}, got {self.mode!r}")
        check_field(self.residual_scale > 0, "residual_scale", f"must be > 0, got {self.residual_scale!r}")
        check_field(self.tracker_lookahead > 0, "tracker_lookahead", f"must be > 0, got {self.tracker_lookahead!r}")
        speed = self.tracker_speed
        check_field(speed is None or speed > 0, "tracker_speed", f"must be > 0 or null, got {speed!r}")


@dataclass(frozen=True)
class NormalizeSettings:
    """``VecNormalize`` settings (statistics saved in the run folder as ``vecnormalize.pkl``)."""

    observation: bool = True  #: normalise observations with running mean and variance
    reward: bool = False  #: normalise rewards by the running return's std
    clip_obs: float = 10.0  #: clip normalised observations to +-clip_obs (-)

    def __post_init__(self) -> None:
        check_field(self.clip_obs > 0, "clip_obs", f"must be > 0, got {self.clip_obs!r}")

    @property
    def enabled(self) -> bool:
        """Whether the run keeps ``VecNormalize`` statistics at all (observations or rewards normalised)."""
        return self.observation or self.reward


@dataclass(frozen=True)
class EvalSettings:
    """The ``EvalCallback`` on held-out seeds during training."""

    every_steps: int = 100_000  #: evaluate every this many environment steps (all workers together)
    episodes: int = 30  #: episodes per evaluation
    #: reset seed of the first held-out episode: episode i of every evaluation resets with ``seed + i`` (the
    #: episodes ``agents.evaluate --seed`` drives), whatever the episodes before it did. Above every
    #: training worker seed (``TrainConfig.worker_seeds``).
    seed: int = 10_000_000
    #: eval envs, each in its own process (1: in the training process). Env ``j`` drives the episodes
    #: ``seed + j, seed + j + workers, ...``: the same episodes as one env, with the same floats (the policy
    #: acts on each env's observation alone), while the training workers wait. On the 2-core development VM
    #: 2 workers took longer than 1 (``benchmarks/bench_eval.py``): use it where there are cores to spare.
    workers: int = 1

    def __post_init__(self) -> None:
        check_field(self.every_steps > 0, "every_steps", f"must be > 0, got {self.every_steps!r}")
        check_field(self.episodes > 0, "episodes", f"must be > 0, got {self.episodes!r}")
        check_field(self.workers > 0, "workers", f"must be > 0, got {self.workers!r}")
        check_field(
            self.episodes % self.workers == 0,
            "workers",
            f"must divide episodes={self.episodes} (each eval env drives the same number of the held-out "
            f"episodes), got {self.workers!r}",
        )


@dataclass(frozen=True)
class CurriculumStage:
    """Train on ``scenarios`` until ``until_steps`` environment steps (None: to the end)."""

    scenarios: tuple[str, ...]
    until_steps: int | None = None

    def __post_init__(self) -> None:
        check_field(len(self.scenarios) > 0, "scenarios", "must name at least one scenario")


@dataclass(frozen=True)
class TrainConfig:
    """Everything ``python -m agents.train_ppo`` needs; see ``configs/ppo_shielded.yaml``.

    The defaults a config starts from are that file's (:func:`load_train_config`). The field defaults here
    are what a run folder's record means by a key it lacks (:func:`load_run_config`): what runs trained with
    before the key existed (``action.mode: direct``, ...), so they differ from the shipped file on purpose.
    """

    env_id: str = "TrolleyQueue-v0"  #: the Gymnasium id
    #: built-in names, YAML paths, or "random" (a new airport hall with 3-8 trolleys every reset); each
    #: reset draws one of them uniformly. Ignored when ``curriculum`` is set.
    scenarios: tuple[str, ...] = ("random",)
    curriculum: tuple[CurriculumStage, ...] = ()  #: stages of scenarios by training step; empty: none
    env_config: str | None = None  #: env YAML (a path); None: the env defaults
    shield: ShieldSettings = field(default_factory=ShieldSettings)
    action: ActionSettings = field(default_factory=ActionSettings)
    normalize: NormalizeSettings = field(default_factory=NormalizeSettings)
    eval: EvalSettings = field(default_factory=EvalSettings)
    timesteps: int = 1_000_000  #: total environment steps (-)
    n_envs: int = 4  #: parallel training envs (at most ``SEED_STRIDE``)
    #: how the ``n_envs`` envs run: "dummy" (in the training process, one after another: SB3's
    #: ``DummyVecEnv``) or "subproc" (a process each: ``SubprocVecEnv``, forkserver). The same training bit
    #: for bit (:func:`agents.envs.vec_env`); on this project's 2-core VMs "dummy" trains 1.15x
    #: [1.03, 1.23] as fast (no pipes, no pickled infos, no 5 processes on 2 cores: docs/benchmarks.md);
    #: "subproc" may pay off with more cores than envs.
    vec_env: str = "dummy"
    #: PPO's seed (python, numpy, torch); training worker i first resets with seed * 1000 + i
    #: (:attr:`worker_seeds`, recorded as the run folder's ``worker_seeds.json``)
    seed: int = 0
    checkpoint_every: int = 200_000  #: save model + normalisation every this many steps
    #: torch's CPU threads in the training process (its forward passes and updates). 1: with 4 env worker
    #: processes on 2 cores a second thread only waited for a core (1 thread: 1.1-1.3x the training steps/s
    #: of torch's default of 2); with the envs in the training process 2 threads gave the same steps/s
    #: (0.98-1.02x) for the 64x64 policy (docs/benchmarks.md).
    torch_threads: int = 1
    ppo: dict[str, Any] = field(default_factory=dict)  #: flat stable-baselines3 PPO keyword arguments

    def __post_init__(self) -> None:
        check_field(self.env_id in ENV_IDS, "env_id", f"must be one of {list(ENV_IDS)}, got {self.env_id!r}")
        check_field(len(self.scenarios) > 0, "scenarios", "must name at least one scenario")
        for name in ("timesteps", "n_envs", "checkpoint_every", "torch_threads"):
            value = getattr(self, name)
            check_field(value > 0, name, f"must be > 0, got {value!r}")
        check_field(self.seed >= 0, "seed", f"must be >= 0, got {self.seed!r}")
        check_field(self.vec_env in VEC_ENVS, "vec_env", f"must be one of {', '.join(VEC_ENVS)}, got {self.vec_env!r}")
        check_field(
            self.n_envs <= SEED_STRIDE,
            "n_envs",
            f"must be <= {SEED_STRIDE} (worker seeds seed * {SEED_STRIDE} + i of different seeds would overlap), "
            f"got {self.n_envs!r}",
        )
        top = self.worker_seeds[-1]
        bound = min(self.eval.seed, HELD_OUT_SEED)
        check_field(
            top < bound,
            "seed",
            f"worker seeds seed * {SEED_STRIDE} + i reach {top} with seed={self.seed}, n_envs={self.n_envs}; they "
            f"must stay below eval.seed={self.eval.seed} and agents.evaluate's held-out {HELD_OUT_SEED:,}",
        )
        for i, stage in enumerate(self.curriculum):
            last = i == len(self.curriculum) - 1
            ok = (stage.until_steps is None) == last
            check_field(ok, f"curriculum[{i}].until_steps", "only the last stage has no until_steps")
        bounds = [s.until_steps for s in self.curriculum[:-1]]
        check_field(bounds == sorted(bounds), "curriculum", "until_steps must increase")
        check_ppo_kwargs(self.ppo)

    @property
    def worker_seeds(self) -> tuple[int, ...]:
        """The first reset seed of each training worker: ``seed * SEED_STRIDE + i`` for worker ``i``."""
        return self._seed_block(0)  # unchecked: __post_init__ names the field

    def _seed_block(self, first: int) -> tuple[int, ...]:
        """The workers' seeds ``seed * SEED_STRIDE + first + i``."""
        return tuple(self.seed * SEED_STRIDE + first + i for i in range(self.n_envs))

    def resumed_worker_seeds(self, resumes: int) -> tuple[int, ...]:
        """The workers' seeds after the run's ``resumes``-th resume (0: its start, :attr:`worker_seeds`): the
        next ``n_envs`` seeds of the run's block, ``seed * SEED_STRIDE + resumes * n_envs + i``, so a resumed
        run neither repeats its own seeds nor takes another run's.

        Raises:
            ConfigError: the run's block of ``SEED_STRIDE`` seeds is used up.
        """
        first = resumes * self.n_envs
        if first + self.n_envs > SEED_STRIDE:
            raise ConfigError(f"resume {resumes}: the run's {SEED_STRIDE} worker seeds are used up")
        seeds = self._seed_block(first)
        bound = min(self.eval.seed, HELD_OUT_SEED)
        if seeds[-1] >= bound:  # eval.seed inside the run's block: the start's seeds are checked, not a resume's
            raise ConfigError(
                f"resume {resumes}: the workers' seeds {seeds[0]}..{seeds[-1]} would reach the held-out episodes "
                f"(eval.seed={self.eval.seed}, agents.evaluate's {HELD_OUT_SEED:,})"
            )
        return seeds

    def stage_scenarios(self, step: int) -> tuple[str, ...]:
        """The scenarios to train on at environment step ``step``."""
        for stage in self.curriculum:
            if stage.until_steps is None or step < stage.until_steps:
                return stage.scenarios
        return self.scenarios

    @property
    def all_scenarios(self) -> tuple[str, ...]:
        """Every scenario the run trains on (the default evaluation set)."""
        if not self.curriculum:
            return self.scenarios
        return tuple(dict.fromkeys(s for stage in self.curriculum for s in stage.scenarios))


def ppo_kwargs(config: TrainConfig) -> dict[str, Any]:
    """The ``ppo`` mapping as PPO keyword arguments (``activation_fn`` names turned into torch modules)."""
    import torch.nn as nn

    kwargs = dict(config.ppo)
    policy_kwargs = dict(kwargs.get("policy_kwargs", {}))
    if "activation_fn" in policy_kwargs:
        modules = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU, "leaky_relu": nn.LeakyReLU}
        policy_kwargs["activation_fn"] = modules[policy_kwargs["activation_fn"]]
    if policy_kwargs:
        kwargs["policy_kwargs"] = policy_kwargs
    return kwargs


#: The shipped training config a file or a mapping overrides (the one a user starts from).
DEFAULT_TRAIN_FILE = "ppo_shielded.yaml"


def load_train_config(source: str | Path | dict[str, Any] | TrainConfig) -> TrainConfig:
    """A :class:`TrainConfig` by the one defaults rule: the packaged ``configs/ppo_shielded.yaml`` is the
    default, and a YAML path or a mapping overrides its keys (nested sections key by key); a config is used as
    it is. Strict: errors name the field and the file, those that need the env config included
    (:func:`check_against_env`)."""
    config = load_layered(TrainConfig, source, default_config_file(DEFAULT_TRAIN_FILE), "training config")
    check_against_env(config)
    return config


def check_against_env(config: TrainConfig) -> None:
    """The fields only the env config can check, checked before any env is built: the env config itself, the
    shield's config on that env's control period and limits (an unknown or out-of-range key), the
    residual tracker's speed within the env's ``v_max``.

    Raises:
        ConfigError: naming the field.
    """
    env = load_config(config.env_config)
    shield_config_for(config.shield.config, env)  # a run trained outside it may be evaluated inside it
    try:
        check_tracker_speed(config.action.tracker_speed, env.limits.v_max)
    except ResidualArgumentError as err:
        raise action_error(err) from None


def action_error(err: ResidualArgumentError) -> ConfigError:
    """``err`` (a :class:`~trolley_env.residual.TrackerResidual` argument) as the ``action`` field it came from."""
    field_of = {"scale": "residual_scale", "speed": "tracker_speed", "lookahead": "tracker_lookahead"}
    return ConfigError(f"action.{field_of[err.argument]}: {err.reason}")


def load_run_config(path: str | Path) -> TrainConfig:
    """A run folder's ``config.yaml``: the resolved record of what it trained with, read strictly as it is.

    Keys a record lacks (fields added since: ``action`` before the residual, ``vec_env``, ``torch_threads``)
    take the dataclass defaults, which were what those runs trained with; no shipped file is laid beneath.
    Scenario files the run copied into its folder (:func:`with_scenario_copies`) are read from there, from
    any working directory.
    """
    read_yaml(path)  # a missing file or bad YAML names the file
    folder = Path(path).parent
    config = load_yaml_config(TrainConfig, path)

    def in_folder(entry: str) -> str:
        copy = folder / entry
        return str(copy.resolve()) if entry.startswith(f"{SCENARIO_FOLDER}/") and copy.is_file() else entry

    return map_scenarios(config, in_folder)


#: the run folder's copies of the scenario files it trains on, which its ``config.yaml`` names
SCENARIO_FOLDER = "scenarios"


def map_scenarios(config: TrainConfig, fn: Callable[[str], str]) -> TrainConfig:
    """``config`` with ``fn`` applied to every scenario entry (``scenarios`` and each curriculum stage's)."""
    stages = tuple(dataclasses.replace(s, scenarios=tuple(map(fn, s.scenarios))) for s in config.curriculum)
    return dataclasses.replace(config, scenarios=tuple(map(fn, config.scenarios)), curriculum=stages)


def with_scenario_copies(config: TrainConfig, out: Path) -> TrainConfig:
    """Copy every scenario file ``config`` names (an entry :func:`trolley_env.scenarios.names_a_file`) into
    ``out/scenarios/``, and return the config naming the copies (``scenarios/<i>_<name>``, relative to ``out``),
    so the run folder loads and resumes from any working directory."""
    copies: dict[str, str] = {}

    def copied(entry: str) -> str:
        if names_random_halls(entry) or not names_a_file(entry):
            return entry  # a built-in, random or random:N
        path = Path(entry)
        if entry not in copies:
            name = f"{SCENARIO_FOLDER}/{len(copies)}_{path.name}"
            (out / SCENARIO_FOLDER).mkdir(exist_ok=True)
            shutil.copyfile(path, out / name)
            copies[entry] = name
        return copies[entry]

    return map_scenarios(config, copied)
