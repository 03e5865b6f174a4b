"""Evaluate a trained PPO policy, inside the safety shield or not: success, breaks, interventions as JSON.

    python -m agents.evaluate --model agents/pretrained/ppo_shielded [--shield | --no-shield]
        [--scenario S] [--episodes N] [--seed K] [--json FILE] [--plot DIR] [--video FILE.gif]
        [--env-config FILE] [--robust-cbf] [--env TrolleyQueueReal-v0 [--link FILE]] [--record DIR]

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
    time_to_goal_s{mean, max}, per_episode[...] (with --episodes N > 1)

``break_rate`` counts ``distance_break`` and ``angle_break``; ``shield_intervention_rate`` is the share
of steps the shield changed (null without the shield); ``time_to_goal_s`` is over the successful
episodes. ``--plot DIR`` writes the same figure panels as ``baselines.evaluate`` (one folder per
episode); ``--video FILE.gif`` records the first episode. ``--robust-cbf`` runs the policy inside the
shield with the robust CBF of :mod:`trolley_env.safety` (``cbf: robust`` over the run's shield config), a run
trained without the shield too.
``--env TrolleyQueueReal-v0`` runs the policy on the real robots (or the emulator,
``python -m trolley_env.real.emulator``) over the link of ``--link FILE`` (default
``configs/real_robot.yaml``), with the same JSON. ``--record DIR`` writes the run as a rosbag2 bag (MCAP), as
``baselines.evaluate`` does (:mod:`trolley_env.evaluation.recording`). The metrics are
:func:`trolley_env.evaluation.summarize`'s, the same as ``baselines.evaluate``'s (every key of both CLIs is
in both JSON objects, but ``model``, the ``--model`` path, which comes first here and only here). A progress
bar over the episodes (with ``--episodes N > 1``) and, at the end, a summary table go to stderr;
stdout carries only the JSON. If an episode after the first fails, the episodes before it are still
written, with ``aborted`` naming it and its error, as ``baselines.evaluate`` does. Bad input (an unknown
model, a ``--record DIR`` that exists and is not empty or cannot be written, ...: all checked before anything
runs) prints ``error: ...`` and exits 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from collections.abc import Sequence
from pathlib import Path

from agents.config import HELD_OUT_SEED
from agents.policy import LoadedPolicy, load_policy, run_files, with_shield_cbf
from trolley_env.config import ConfigError, EnvConfig, load_config
from trolley_env.evaluation import EpisodeLog
from trolley_env.evaluation import evaluate as evaluate_policy
from trolley_env.evaluation.outputs import BAD_INPUT, Plan, add_output_args, run_cli
from trolley_env.evaluation.video import Recording
from trolley_env.factory import ENV_IDS, REAL_ID, LinkSource
from trolley_env.strict import non_negative_int, positive_int

#: Reset seed of the first evaluation episode by default (outside every training seed).
DEFAULT_SEED = HELD_OUT_SEED

__all__ = ["DEFAULT_SEED", "LoadedPolicy", "evaluate", "load_policy", "main", "with_shield_cbf"]


def evaluate(
    policy: LoadedPolicy,
    scenarios: Sequence[str],
    shield: bool,
    env_config: EnvConfig,
    episodes: int = 1,
    seed: int = DEFAULT_SEED,
    recording: Recording | None = None,
    progress: bool = True,
    env_id: str | None = None,
    link: LinkSource = None,
    record: str | Path | None = None,
) -> list[EpisodeLog]:
    """``episodes`` episodes of ``policy`` on ``scenarios`` (one drawn per reset), seeds ``seed + i``.

    ``shield``: inside the run's shield or not; ``env_id`` defaults to the run's; ``link`` is the robot link
    for ``TrolleyQueueReal-v0``; ``record`` a bag directory for the run.
    """
    policy = dataclasses.replace(policy, shield=shield)
    return evaluate_policy(
        policy, scenarios, env_config, episodes, seed, env_id=env_id or policy.config.env_id, link=link,
        recording=recording, progress=progress, record=record,
    )


def build_parser() -> argparse.ArgumentParser:
    """The CLI's argument parser."""
    parser = argparse.ArgumentParser(prog="python -m agents.evaluate", description=__doc__.splitlines()[0])
    parser.add_argument("--model", required=True, help="run folder or .zip")
    shield = parser.add_mutually_exclusive_group()
    shield.add_argument("--shield", dest="shield", action="store_true", default=None, help="inside the SafetyShield")
    shield.add_argument("--no-shield", dest="shield", action="store_false", help="without the shield")
    parser.add_argument("--scenario", help="built-in name, YAML file, random or random:N (default: the run's)")
    parser.add_argument("--episodes", type=positive_int, default=1, help="number of episodes")
    parser.add_argument(
        "--seed", type=non_negative_int, default=DEFAULT_SEED, help=f"seed of episode 0 (default {DEFAULT_SEED})"
    )
    add_output_args(parser)
    parser.add_argument("--env-config", metavar="FILE", help="environment YAML (default: the run's env config)")
    parser.add_argument("--env", choices=ENV_IDS, help="environment id (default: the run's, TrolleyQueue-v0)")
    parser.add_argument("--link", metavar="FILE", help="robot link YAML for TrolleyQueueReal-v0")
    parser.add_argument(
        "--robust-cbf", action="store_true", help="inside the shield (a run trained without it too), its CBF robust"
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """The CLI; returns the exit status (0 ok, 2 bad input, or an episode after the first failed)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.robust_cbf and args.shield is False:
        parser.error("--robust-cbf: not allowed with --no-shield (it is the shield's CBF)")
    model = Path(args.model)  # its run files are the run's inputs: no output may land on them
    # a .zip reads its folder's run files too (load_policy)
    reads = {"--model": run_files(model) if model.is_dir() else [model, *run_files(model.parent)]}
    return run_cli(args, lambda: _plan(args), (*BAD_INPUT, ValueError), reads)


def _plan(args: argparse.Namespace) -> Plan:
    """The run the arguments ask for: the model loaded, its env config and shield, the scenarios."""
    policy = load_policy(args.model)
    if args.robust_cbf:
        policy = dataclasses.replace(policy, config=with_shield_cbf(policy.config))
    env_id = args.env or policy.config.env_id
    env_config = load_config(args.env_config) if args.env_config else policy.env_config
    if env_id == REAL_ID and not args.env_config:  # the robots are the imperfect world: no simulated one on top
        env_config = env_config.nominal()
    shield = policy.config.shield.enabled or args.robust_cbf if args.shield is None else args.shield
    scenarios = [args.scenario] if args.scenario else list(policy.config.all_scenarios)
    if args.link is not None and env_id != REAL_ID:
        raise ConfigError(f"--link: only with --env {REAL_ID}, not {env_id}")
    label = f"PPO {'in' if shield else 'without'} shield{' (robust CBF)' if args.robust_cbf else ''}"
    return Plan(
        lambda outputs: evaluate(
            policy, scenarios, shield, env_config, args.episodes, args.seed, outputs.recording,
            env_id=env_id, link=args.link, record=outputs.record,
        ),
        label,
        {"model": str(args.model)},
    )


if __name__ == "__main__":
    sys.exit(main())
