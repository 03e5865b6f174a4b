"""Several independent seeds of one PPO config on the same held-out episodes: per-seed rows and the IQM.

Each run folder (one seed of ``agents.train_ppo``) is evaluated deterministically inside its shield (or
without, as it trained) on the built-ins and their mirrors (``--builtin-episodes`` each) and ``--halls``
random halls, seeds ``--seed + i`` (1,000,000 on by default: no training worker and no training-time
evaluation used them). Worlds: the run's own (its env config), and with ``--nominal`` also at nominal
physics (its randomization off). The reference stack (MPC + DT-CLF + CBF) drives the same episodes of each
world, for the time-to-goal comparison. Per seed: success, breaks, collisions, time-outs, time to goal; over
the seeds: the interquartile mean of each rate with its bootstrap 95% interval
(:mod:`trolley_env.evaluation.stats`).

    python benchmarks/bench_ppo_seeds.py RUN [RUN ...] --label NAME [--nominal] [--halls 100]
        [--builtin-episodes 10] [--seed 1000000] [--json FILE] [--curves FILE.png] [--runs-only]

Each run's rows are kept in ``RUN/heldout_WORLD.json`` (``RUN/heldout_WORLD_seedN.json`` for another ``--seed``)
and reused on the same episodes (``--runs-only`` evaluates a seed as soon as it has trained; the final call
adds the reference stack and the IQM).
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from bench_ppo import metrics, scenario_sets
from common import REPO, run_cli, run_stamp

from agents.evaluate import DEFAULT_SEED, load_policy
from agents.policy import LoadedPolicy
from agents.evaluate import evaluate as evaluate_ppo
from agents.plots import plot_seed_curves
from baselines.evaluate import evaluate as evaluate_reference
from baselines.policy import load_controller_config
from trolley_env.config import EnvConfig
from trolley_env.evaluation import EpisodeLog
from trolley_env.evaluation.stats import iqm_interval
from trolley_env.files import output_file, write_json, write_text_whole
from trolley_env.strict import non_negative_int, positive_int

RATES = ("success_rate", "break_rate", "collision_rate", "timeout_rate")


def _row(logs: Sequence[EpisodeLog]) -> dict[str, Any]:
    m = metrics(logs)
    n = m["episodes"]
    return {**m, "break_rate": m["breaks"] / n, "collision_rate": m["collisions"] / n, "timeout_rate": m["timeouts"] / n}


def cached(
    path: Path, sets: dict[str, list[tuple[str, int]]], seed: int, compute: Callable[[], Any], model: Path | None = None
) -> Any:
    """``compute()``, kept in ``path`` and read back from there when it was made on the same episodes (and, with
    ``model``, of the same model file: a run retrained in place is evaluated again)."""
    key: dict[str, Any] = {"sets": {label: [list(item) for item in items] for label, items in sets.items()}, "seed": seed}
    if model is not None:
        key["model_sha256"] = hashlib.sha256(model.read_bytes()).hexdigest()
    if path.is_file():
        stored = json.loads(path.read_text())
        if stored.get("episodes") == key:
            return stored["result"]
    result = compute()
    write_text_whole(path, json.dumps({"episodes": key, "result": result}, indent=2))  # the cache, whole or not at all
    return result


def cache_file(folder: Path, kind: str, world: str, seed: int) -> Path:
    """Where rows of ``kind`` (heldout, reference, tracker) in ``world`` on the episodes from ``seed`` are kept."""
    return folder / (f"{kind}_{world}.json" if seed == DEFAULT_SEED else f"{kind}_{world}_seed{seed}.json")


def evaluate_run(run: Path, world: str, sets: dict[str, list[tuple[str, int]]], seed: int) -> dict[str, Any]:
    """One seed's rows per scenario set in ``world`` (``own`` or ``nominal``), kept in :func:`cache_file`.

    A run evaluated before on the same episodes (scenario sets and seed) is read back, not rerun, so each seed
    can be evaluated as soon as it finishes training and the table assembled at the end.
    """
    return cached(cache_file(run, "heldout", world, seed), sets, seed, lambda: _evaluate_run(run, world, sets, seed),
                  model=run / "model.zip" if (run / "model.zip").is_file() else None)


def _evaluate_run(run: Path, world: str, sets: dict[str, list[tuple[str, int]]], seed: int) -> dict[str, Any]:
    return {"run": shown_path(run), "world": world, **_policy_rows(load_policy(run), world, sets, seed)}


def shown_path(run: Path) -> str:
    """``run`` as rows name it: relative to the repository when inside it (the same on every clone)."""
    resolved = run.resolve()
    return str(resolved.relative_to(REPO)) if resolved.is_relative_to(REPO) else str(resolved)


def world_config(policy: LoadedPolicy, world: str) -> EnvConfig:
    """The env config of ``world``: the run's own (``own``) or the same at nominal physics (``nominal``)."""
    return policy.env_config if world == "own" else policy.env_config.nominal()


def _policy_rows(policy: LoadedPolicy, world: str, sets: dict[str, list[tuple[str, int]]], seed: int) -> dict[str, Any]:
    """``policy``'s row per scenario set, in its shield as it trained, in ``world``."""
    env_config = world_config(policy, world)
    out: dict[str, Any] = {}
    for label, items in sets.items():
        logs: list[EpisodeLog] = []
        for scenario, episodes in items:
            logs += evaluate_ppo(policy, [scenario], policy.config.shield.enabled, env_config, episodes, seed,
                                 progress=False)
        out[label] = _row(logs)
    return out


@dataclasses.dataclass
class TrackerAlone(LoadedPolicy):
    """A residual run's env (shield and pursuit tracker) driven by a zero residual: what the policy adds."""

    name: str = "pursuit tracker alone"

    def act(self, obs: NDArray[np.float32], info: Mapping[str, Any] | None = None) -> NDArray[np.float32]:
        return np.zeros(self.model.action_space.shape, dtype=np.float32)


def evaluate_tracker_world(
    loaded: LoadedPolicy, world: str, sets: dict[str, list[tuple[str, int]]], seed: int
) -> dict[str, Any]:
    """``loaded``'s pursuit tracker, in its shield as it trained, without the learned residual, on the same
    episodes of ``world``."""
    policy = TrackerAlone(**{f.name: getattr(loaded, f.name) for f in dataclasses.fields(LoadedPolicy)})
    return _policy_rows(policy, world, sets, seed)


def evaluate_reference_world(env_config: EnvConfig, sets: dict[str, list[tuple[str, int]]], seed: int) -> dict[str, Any]:
    """The reference stack on the same episodes of ``env_config``'s world."""
    controller = load_controller_config()
    out: dict[str, Any] = {}
    for label, items in sets.items():
        logs: list[EpisodeLog] = []
        for scenario, episodes in items:
            logs += evaluate_reference(scenario, controller, env_config, seed=seed, episodes=episodes, progress=False)
        out[label] = _row(logs)
    return out


def aggregate(rows: Sequence[dict[str, Any]], sets: Sequence[str]) -> dict[str, Any]:
    """Per scenario set and rate: the IQM over the seeds with its bootstrap interval."""
    return {label: {rate: iqm_interval([r[label][rate] for r in rows]) for rate in RATES} for label in sets}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="run folders, one per seed")
    parser.add_argument("--label", required=True, help="the config's name in tables")
    parser.add_argument("--nominal", action="store_true", help="also at nominal physics (randomized runs)")
    parser.add_argument("--halls", type=positive_int, default=100)
    parser.add_argument("--builtin-episodes", type=positive_int, default=10)
    parser.add_argument("--seed", type=non_negative_int, default=DEFAULT_SEED)
    parser.add_argument("--json", type=output_file)
    parser.add_argument("--curves", type=Path, help="also draw the seeds' learning curves to this PNG")
    parser.add_argument("--runs-only", action="store_true",
                        help="evaluate the runs (RUN/heldout_WORLD*.json) without the reference stack or a table")
    args = parser.parse_args()
    missing = [str(run) for run in args.runs if args.curves and not (run / "eval_history.csv").exists()]
    if missing:  # before the evaluations, not after them
        parser.error(f"--curves: no eval_history.csv in {', '.join(missing)} (a run's training-time evaluations)")
    if args.curves and args.curves.suffix != ".png":
        parser.error(f"--curves {args.curves}: must be a .png file")
    sets = scenario_sets(args.builtin_episodes, args.halls)
    worlds = ["own", "nominal"] if args.nominal else ["own"]
    result: dict[str, Any] = {**run_stamp(), "label": args.label, "seed": args.seed, "worlds": {}}
    for world in worlds:
        rows = [evaluate_run(run, world, sets, args.seed) for run in args.runs]
        if args.runs_only:
            continue
        keep = args.runs[0]  # the first run's folder keeps the reference's and the tracker's rows too
        first = load_policy(keep)
        reference = cached(cache_file(keep, "reference", world, args.seed), sets, args.seed,
                           lambda: evaluate_reference_world(world_config(first, world), sets, args.seed))
        result["worlds"][world] = {"seeds": rows, "iqm": aggregate(rows, list(sets)), "reference": reference}
        if first.config.action.mode == "residual":
            result["worlds"][world]["tracker"] = cached(cache_file(keep, "tracker", world, args.seed), sets, args.seed,
                                                        lambda: evaluate_tracker_world(first, world, sets, args.seed))
        for row in rows:
            cells = "  ".join(f"{label}: {row[label]['success_rate']:.0%} ok, {row[label]['breaks']} breaks"
                              for label in sets)
            print(f"{args.label} [{world}] {row['run']}: {cells}", flush=True)
        if args.json:  # after each world: a stop loses nothing finished
            write_json(args.json, json.dumps(result, indent=2) + "\n")
    if args.curves:
        plot_seed_curves({run.name: run / "eval_history.csv" for run in args.runs}, args.curves, args.label)


if __name__ == "__main__":
    run_cli(main)
