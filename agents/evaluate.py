"""Evaluate a trained PPO policy, inside the safety shield or not: success, breaks, interventions as JSON.

    python -m agents.evaluate --model agents/pretrained/ppo_shielded [--shield | --no-shield]
        [--scenario S] [--episodes N] [--seed K] [--json FILE] [--plot DIR] [--video FILE.gif]
        [--env-config FILE] [--robust-cbf] [--env TrolleyQueueReal-v0 [--link FILE]]

``--model`` is a run folder of :mod:`agents.train_ppo` (``model.zip``, ``vecnormalize.pkl``,
``config.yaml``, ``env_config.yaml``) or a ``.zip`` (its folder's files are used when present). The
env config is the run's ``env_config.yaml`` unless ``--env-config`` says otherwise (on
``TrolleyQueueReal-v0`` with its randomization off: the robots are the imperfect world). ``--scenario``
takes what ``baselines.evaluate`` takes (a built-in name, a YAML file, ``random``, ``random:N``);
default: the run's training scenarios, else ``random``. ``--shield`` /
``--no-shield`` default to the run's training setting (the run's shield config and penalty). Episode
``i`` resets with seed ``K + i``; the default ``K = 1,000,000`` lies outside the training seeds
(``seed * 1000 + worker``) and the training-time evaluation seeds (10,000,000 on). The policy acts
deterministically.

Prints one JSON object (also written to ``--json FILE``)::

    episodes, success_rate, break_rate, collision_rate, terminations{reason: count},
    shield_intervention_rate, mean_return, distance_error_cm{mean, std, max}, phi_max_deg[2],
    time_to_goal_s{mean, max}, per_episode[...]

``break_rate`` counts ``distance_break`` and ``angle_break``; ``shield_intervention_rate`` is the share
of steps the shield changed (null without the shield); ``time_to_goal_s`` is over the successful
episodes. ``--plot DIR`` writes the same figure panels as ``baselines.evaluate`` (one folder per
episode); ``--video FILE.gif`` records the first episode. ``--robust-cbf`` runs the shield with the
robust CBF of :mod:`trolley_env.safety` (``cbf: robust`` over the run's shield config).
``--env TrolleyQueueReal-v0`` runs the policy on the real robots (or the emulator,
``python -m trolley_env.real.emulator``) over the link of ``--link FILE`` (default
``configs/real_robot.yaml``), with the same JSON. Bad input prints ``error: ...`` and exits 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize
from tqdm import tqdm

from agents.callbacks import BREAKS
from agents.config import TrainConfig, load_train_config
from agents.envs import make_env
from agents.train_ppo import CONFIG_FILE, ENV_CONFIG_FILE, MODEL_FILE, NORMALIZE_FILE
from baselines.episode import EpisodeLog, distance_phi_stats, episode_log, rollout
from baselines.outputs import write_outputs
from baselines.video import Recording, check_video_path
from trolley_env.backends.base import BackendError
from trolley_env.config import ConfigError, EnvConfig, load_config
from trolley_env.factory import ENV_IDS, REAL_ID, LinkSource
from trolley_env.planning import PlanningError
from trolley_env.safety import SafetyConfig
from trolley_env.wrappers import SafetyShield

#: Reset seed of the first evaluation episode by default (outside every training seed).
DEFAULT_SEED = 1_000_000


@dataclass
class LoadedPolicy:
    """A PPO model with its observation normalisation and the run's training config."""

    model: PPO
    normalizer: VecNormalize | None
    config: TrainConfig
    source: Path
    #: the env config the run trained on (its ``env_config.yaml``; else the config's ``env_config``)
    env_config: EnvConfig

    def act(self, obs: NDArray[np.float32]) -> NDArray[np.float32]:
        """The deterministic action for one (raw) observation."""
        if self.normalizer is not None:
            obs = self.normalizer.normalize_obs(obs)
        action, _ = self.model.predict(obs, deterministic=True)
        return np.asarray(action, dtype=np.float32)


def with_shield_cbf(config: TrainConfig, variant: str = "robust") -> TrainConfig:
    """``config`` with its shield's CBF set to ``variant`` (``paper`` or ``robust``), other fields kept."""
    shield = dataclasses.replace(config.shield, config={**config.shield.config, "cbf": variant})
    return dataclasses.replace(config, shield=shield)


def load_policy(path: str | Path) -> LoadedPolicy:
    """Load a run folder or a ``.zip`` (module docstring), from any working directory.

    The returned ``config.env_config`` names the run folder's ``env_config.yaml`` when it has one.

    Raises:
        OSError: no model at ``path``.
        ConfigError: the run's ``config.yaml`` is invalid.
    """
    path = Path(path)
    folder, zip_path = (path, path / MODEL_FILE) if path.is_dir() else (path.parent, path)
    if not zip_path.is_file():
        raise OSError(f"--model {path}: no {MODEL_FILE} there" if path.is_dir() else f"--model {path}: no such file")
    config_path = folder / CONFIG_FILE
    config = load_train_config(config_path) if config_path.is_file() else TrainConfig()
    config, env_config = _run_env_config(config, folder)
    model = PPO.load(zip_path, device="cpu")
    normalizer = None
    stats = folder / NORMALIZE_FILE
    if stats.is_file():
        placeholder = DummyVecEnv([lambda: make_env(config, ("straight",), shield=False, env_config=env_config)])
        normalizer = VecNormalize.load(str(stats), placeholder)
        normalizer.training = False
        normalizer.norm_reward = False
        placeholder.close()
    return LoadedPolicy(model, normalizer, config, path, env_config)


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


def run_episode(
    env: Any, policy: LoadedPolicy, seed: int, env_config: EnvConfig, frames: list[NDArray[np.uint8]] | None = None
) -> EpisodeLog:
    """One deterministic episode of ``policy`` in ``env`` (shielded or not), logged."""
    run = rollout(env, lambda obs, info: policy.act(obs), seed, frames)
    shielded = [i["shield"] for i in run.infos if "shield" in i]
    scale = np.array(env_config.limits.command_scale)
    if shielded:
        nominal = [s["u_nominal"] for s in shielded]
        records = {
            "intervened": np.array([s["intervened"] for s in shielded]),
            "correction": np.array([s["correction"] for s in shielded]),
            "cbf_changed": np.array([s["cbf_changed"] for s in shielded]),
        }
    else:
        nominal = [i["command"] for i in run.infos]  # no filter: what the env applied (clipped)
        records = {}
    counts = Counter(reason for s in shielded for reason in s["infeasible"])
    shield = _find_shield(env)
    safety = shield.safety_config if shield else SafetyConfig(enable_clf=False, enable_cbf=False, **_limits(scale))
    return episode_log(
        run,
        seed,
        env_config,
        float(env.unwrapped.reference_distance),
        nominal,
        records,
        counts,
        safety,
        "PPO",
    )


def _limits(scale: NDArray[np.float64]) -> dict[str, float]:
    return {"v_max": float(scale[0]), "w_max": float(scale[1])}


def _find_shield(env: Any) -> SafetyShield | None:
    while env is not None:
        if isinstance(env, SafetyShield):
            return env
        env = getattr(env, "env", None)
    return None


def summarize(logs: Sequence[EpisodeLog], shielded: bool) -> dict[str, Any]:
    """The JSON object of ``logs`` (module docstring)."""
    if not logs:
        raise ValueError("no episodes to summarize")
    reasons = [log.termination for log in logs]
    n = len(logs)
    distance, phi_max = distance_phi_stats(logs)
    goal_times = [float(log.times[-1]) for log in logs if log.success]
    interventions = np.concatenate([log.records.get("intervened", np.empty(0)) for log in logs])
    return {
        "episodes": n,
        "success_rate": reasons.count("goal_reached") / n,
        "break_rate": sum(r in BREAKS for r in reasons) / n,
        "collision_rate": reasons.count("collision") / n,
        "terminations": dict(Counter(reasons)),
        "shield": shielded,
        "shield_intervention_rate": float(np.mean(interventions)) if shielded and interventions.size else None,
        "mean_return": float(np.mean([np.sum(log.rewards) for log in logs])),
        "distance_error_cm": distance,
        "phi_max_deg": phi_max,
        "time_to_goal_s": {
            "mean": float(np.mean(goal_times)) if goal_times else None,
            "max": float(np.max(goal_times)) if goal_times else None,
        },
        "scenario": sorted({log.scenario.name for log in logs}),
        "seed": logs[0].seed,
        "per_episode": [
            {
                "seed": log.seed,
                "scenario": log.scenario.name,
                "trolleys": log.scenario.trolleys,
                "termination": log.termination,
                "steps": log.steps,
                "return": float(np.sum(log.rewards)),
                "distance_error_cm_max": float(100.0 * np.max(np.abs(log.l_error))),
                "phi_max_deg": np.degrees(np.max(np.abs(log.phi), axis=0)).tolist(),
                "intervention_rate": float(np.mean(log.records["intervened"])) if "intervened" in log.records else None,
            }
            for log in logs
        ],
    }


def evaluate(
    policy: LoadedPolicy,
    scenarios: Sequence[str],
    shield: bool,
    env_config: EnvConfig,
    episodes: int = 100,
    seed: int = DEFAULT_SEED,
    recording: Recording | None = None,
    progress: bool = True,
    env_id: str | None = None,
    link: LinkSource = None,
) -> list[EpisodeLog]:
    """``episodes`` episodes of ``policy`` on ``scenarios`` (one drawn per reset), seeds ``seed + i``.

    ``env_id`` defaults to the run's; ``link`` is the robot link for ``TrolleyQueueReal-v0``.
    """
    if episodes < 1:
        raise ConfigError(f"--episodes: must be >= 1, got {episodes}")
    render_mode = None if recording is None else "rgb_array"
    env = make_env(policy.config, scenarios, shield, env_config, render_mode, env_id, link)
    try:
        if recording is not None:
            recording.fps = float(env.metadata["render_fps"])
        bar = tqdm(range(episodes), desc="episodes", unit="ep", disable=not progress or episodes == 1, file=sys.stderr)
        frames = None if recording is None else recording.frames
        return [run_episode(env, policy, seed + i, env_config, frames if i == 0 else None) for i in bar]
    finally:
        env.close()


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m agents.evaluate", description=__doc__.splitlines()[0])
    parser.add_argument("--model", required=True, help="run folder or .zip")
    shield = parser.add_mutually_exclusive_group()
    shield.add_argument("--shield", dest="shield", action="store_true", default=None, help="inside the SafetyShield")
    shield.add_argument("--no-shield", dest="shield", action="store_false", help="without the shield")
    parser.add_argument("--scenario", help="built-in name, YAML file, random or random:N (default: the run's)")
    parser.add_argument("--episodes", type=int, default=1, help="number of episodes")
    parser.add_argument("--seed", type=int, default=DEFAULT_SEED, help=f"seed of episode 0 (default {DEFAULT_SEED})")
    parser.add_argument("--json", metavar="FILE", help="also write the JSON object to FILE")
    parser.add_argument("--plot", metavar="DIR", help="write the figure panels as PNG to DIR")
    parser.add_argument("--video", metavar="FILE", help="record the first episode as an animated GIF (.gif)")
    parser.add_argument("--env-config", metavar="FILE", help="environment YAML (default: the run's env config)")
    parser.add_argument("--env", choices=ENV_IDS, help="environment id (default: the run's, TrolleyQueue-v0)")
    parser.add_argument("--link", metavar="FILE", help="robot link YAML for TrolleyQueueReal-v0")
    parser.add_argument("--robust-cbf", action="store_true", help="the shield's CBF: the robust variant")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """The CLI; returns the exit status (0 ok, 2 bad input)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.robust_cbf and args.shield is False:
        parser.error("--robust-cbf: not allowed with --no-shield (it is the shield's CBF)")
    try:
        policy = load_policy(args.model)
        if args.robust_cbf:
            policy = dataclasses.replace(policy, config=with_shield_cbf(policy.config))
        env_id = args.env or policy.config.env_id
        env_config = load_config(args.env_config) if args.env_config else policy.env_config
        if env_id == REAL_ID and not args.env_config:  # the robots are the imperfect world: no simulated one on top
            env_config = env_config.nominal()
        shield = policy.config.shield.enabled or args.robust_cbf if args.shield is None else args.shield
        scenarios = [args.scenario] if args.scenario else list(policy.config.all_scenarios)
        video = None if args.video is None else check_video_path(args.video)
        recording = None if video is None else Recording()
        if args.link is not None and env_id != REAL_ID:
            raise ConfigError(f"--link: only with --env {REAL_ID}, not {env_id}")
        logs = evaluate(
            policy, scenarios, shield, env_config, args.episodes, args.seed, recording, env_id=env_id, link=args.link
        )
        result = {"model": str(args.model), **summarize(logs, shield)}
        text = json.dumps(result, indent=2)
        write_outputs(text, logs, args.json, args.plot, video, recording)
    except (ConfigError, PlanningError, BackendError, OSError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
