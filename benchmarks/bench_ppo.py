"""PPO with and without the shield against the reference stack: the comparison table of docs/training-ppo.md
("Every policy on the same held-out episodes").

Rows: a PPO run trained without the shield (evaluated without and inside it), a run trained inside the
shield (evaluated inside and without it), and the reference stack (MPC -> DT-CLF -> CBF). Columns per
scenario set: the built-in scenarios and their mirrors (``--builtin-episodes`` each) and ``--halls``
random halls (3-8 trolleys). Every policy drives the same episodes: seeds ``--seed + i``, by default
1,000,000 on, which no training run used (training: ``seed * 1000 + worker``; training-time evaluation:
10,000,000 on). Reported: success, formation breaks, collisions, time-outs, the shield's intervention
rate and its CBF share, mean and max ``|L - L_ref|`` (cm), max ``|phi|`` (deg) and mean time to goal (s).

    python benchmarks/bench_ppo.py --shielded agents/pretrained/ppo_shielded --unshielded runs/ppo_seed0
        [--randomized agents/pretrained/ppo_shielded_randomized] [--halls 100] [--builtin-episodes 10]
        [--seed 1000000] [--only TEXT ...] [--json FILE]

Every row runs at nominal physics: a run's own env config (reward, observation) with its
``randomization`` section switched off, so a run trained under ``configs/randomized.yaml``
(``--randomized``) is compared on the same world as the others.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from common import run_cli, run_stamp

from agents.evaluate import DEFAULT_SEED, load_policy
from agents.evaluate import evaluate as evaluate_ppo
from baselines.evaluate import evaluate as evaluate_reference
from baselines.policy import load_controller_config
from trolley_env.config import load_config
from trolley_env.evaluation import BREAKS, EpisodeLog, summarize
from trolley_env.files import output_file, write_json
from trolley_env.scenarios import builtin_names
from trolley_env.strict import non_negative_int, positive_int


def scenario_sets(builtin_episodes: int, halls: int) -> dict[str, list[tuple[str, int]]]:
    """Scenario set -> ``(scenario, episodes)``."""
    names = [name for base in builtin_names() for name in (base, f"{base}_mirror")]
    return {"built-ins": [(name, builtin_episodes) for name in names], "random halls": [("random", halls)]}


def metrics(logs: Sequence[EpisodeLog]) -> dict[str, Any]:
    """The table's columns for ``logs``, from the evaluation layer's one summary."""
    summary = summarize(logs)
    reasons = summary["terminations"]
    return {
        "episodes": summary["episodes"],
        "success_rate": summary["success_rate"],
        "breaks": sum(reasons.get(b, 0) for b in BREAKS),
        "collisions": reasons.get("collision", 0),
        "timeouts": reasons.get("time_limit", 0),
        "terminations": reasons,
        "intervention_rate": summary["shield_intervention_rate"],
        "cbf_rate": summary["shield_cbf_rate"],
        "distance_error_cm": summary["distance_error_cm"],
        "phi_max_deg": max(summary["phi_max_deg"]),
        "time_to_goal_s": summary["time_to_goal_s"]["mean"],
    }


def run_row(name: str, run: Any, sets: dict[str, list[tuple[str, int]]], seed: int) -> dict[str, Any]:
    """One table row: ``run`` is ``("ppo", folder, shield)`` or ``("reference",)``."""
    row: dict[str, Any] = {"policy": name}
    policy = load_policy(run[1]) if run[0] == "ppo" else None  # once per row, not per scenario
    controller, env_config = load_controller_config(), load_config(None)
    for label, items in sets.items():
        logs: list[EpisodeLog] = []
        for scenario, episodes in items:
            if policy is None:
                logs += evaluate_reference(scenario, controller, env_config, seed=seed, episodes=episodes)
            else:
                logs += evaluate_ppo(policy, [scenario], run[2], policy.env_config.nominal(), episodes, seed)
        row[label] = metrics(logs)
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--shielded", type=Path, required=True, help="run folder of PPO trained inside the shield")
    parser.add_argument("--unshielded", type=Path, required=True, help="run folder of PPO trained without it")
    parser.add_argument("--randomized", type=Path, help="run folder of PPO trained in the shield under randomization")
    parser.add_argument("--halls", type=positive_int, default=100)
    parser.add_argument("--builtin-episodes", type=positive_int, default=10)
    parser.add_argument("--seed", type=non_negative_int, default=DEFAULT_SEED)
    parser.add_argument("--only", nargs="+", help="run only the rows whose names contain one of these")
    parser.add_argument("--json", type=output_file, metavar="FILE")
    args = parser.parse_args()
    runs: dict[str, Any] = {
        "PPO trained without shield, no shield": ("ppo", args.unshielded, False),
        "PPO trained without shield, in shield": ("ppo", args.unshielded, True),
        "PPO trained in shield, in shield": ("ppo", args.shielded, True),
        "PPO trained in shield, no shield": ("ppo", args.shielded, False),
        "reference stack (MPC + DT-CLF + CBF)": ("reference",),
    }
    if args.randomized is not None:
        runs["PPO trained in shield, randomized, in shield"] = ("ppo", args.randomized, True)
        runs["PPO trained in shield, randomized, no shield"] = ("ppo", args.randomized, False)
    sets = scenario_sets(args.builtin_episodes, args.halls)
    chosen = [name for name in runs if not args.only or any(o in name for o in args.only)]
    if not chosen:
        parser.error(f"--only {' '.join(args.only)}: no row's name contains any of these; the rows: {', '.join(runs)}")
    rows = [run_row(name, runs[name], sets, args.seed) for name in chosen]
    print(f"{'policy':<48} {'set':<13} {'success':>8} {'breaks':>6} {'coll.':>5} {'t/o':>4} {'interv.':>7} "
          f"{'CBF':>5} {'|dL| cm mean/max':>16} {'max phi':>7} {'t goal s':>8}")
    for row in rows:
        for label in sets:
            m = row[label]
            interv = "-" if m["intervention_rate"] is None else f"{m['intervention_rate']:.0%}"
            cbf = "-" if m["cbf_rate"] is None else f"{m['cbf_rate']:.0%}"
            t_goal = "-" if m["time_to_goal_s"] is None else f"{m['time_to_goal_s']:.1f}"
            d = m["distance_error_cm"]
            print(
                f"{row['policy']:<48} {label:<13} {m['success_rate']:>8.0%} {m['breaks']:>6} {m['collisions']:>5} "
                f"{m['timeouts']:>4} {interv:>7} {cbf:>5} {d['mean']:>7.2f} / {d['max']:<6.2f} {m['phi_max_deg']:>7.1f} {t_goal:>8}"
            )
    if args.json:
        out = {**run_stamp(), "seed": args.seed, "shielded": str(args.shielded),
               "unshielded": str(args.unshielded), "randomized": str(args.randomized), "rows": rows}
        write_json(args.json, json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    run_cli(main)
