"""Where a training run's wall time went: the rollouts and updates, and the held-out evaluations, from its logs.

Reads a run folder of ``python -m agents.train_ppo`` (its ``training_time.txt`` and the TensorBoard events
SB3 writes in ``tb/``). SB3 logs once per rollout (after collecting it, before its update), so the time
between two of those logs is one update and one rollout; a rollout during which the
:class:`~agents.callbacks.TrolleyEvalCallback` evaluated took longer by the evaluation. The evaluations'
time is that excess over the median rollout without one; the rest is training (rollouts, updates,
checkpoints).

Usage::

    python benchmarks/run_wall_time.py RUN_DIR [--commit REV] [--json FILE]
"""

from __future__ import annotations

import argparse
import itertools
import json
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from common import run_cli, run_stamp
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
from trolley_env.files import output_file, write_json


def latest_log(run: Path) -> Path:
    """The TensorBoard folder of the run's last training (SB3 numbers them ``ppo_1``, ``ppo_2``, ...).

    Raises:
        FileNotFoundError: the run folder has no ``tb/ppo_N`` log.
    """
    logs = [d for d in (run / "tb").glob("*_*") if d.is_dir() and d.name.rsplit("_", 1)[1].isdigit()]
    if not logs:
        raise FileNotFoundError(f"{run / 'tb'}: no TensorBoard log of a training (tb/ppo_N)")
    return max(logs, key=lambda d: int(d.name.rsplit("_", 1)[1]))


def wall_time(run: Path) -> dict[str, Any]:
    """The run's wall-time breakdown (seconds, steps, steps/s); see the module docstring."""
    tb = latest_log(run)
    events = EventAccumulator(str(tb))
    events.Reload()
    logs = events.Scalars("time/fps")
    steps = np.array([e.step for e in logs], dtype=float)
    wall = np.array([e.wall_time for e in logs])
    evals = [e.step for e in events.Scalars("eval/mean_reward")]
    span = np.diff(wall)
    with_eval = np.array([any(a < s <= b for s in evals) for a, b in itertools.pairwise(steps)])
    plain = float(np.median(span[~with_eval]))
    eval_s = float(np.sum(span[with_eval] - plain))
    config = yaml.safe_load((run / "config.yaml").read_text())
    minutes, _, rest = (run / "training_time.txt").read_text().partition(" min for ")
    total_steps = int(rest.split()[0])
    learn_s = 60.0 * float(minutes)
    return {
        "run": run.name,
        "command": (run / "command.txt").read_text().strip(),
        # vec_env: a run folder written before the field existed trained in SubprocVecEnv workers
        "config": {k: config[k] for k in ("timesteps", "n_envs", "seed")}
        | {"vec_env": config.get("vec_env", "subproc"), "eval": config["eval"]},
        "steps": total_steps,
        "learn_s": learn_s,
        "evaluations": len(evals),
        "eval_s": eval_s,
        "eval_s_each": eval_s / max(len(evals), 1),
        "training_s": learn_s - eval_s,
        "steps_per_s": total_steps / learn_s,
        "training_steps_per_s": total_steps / (learn_s - eval_s),
        "rollout_steps": float(np.median(np.diff(steps))),
        "rollout_s_median": plain,
        # the VM's speed swings: the spread over the rollouts (each with its update) without an evaluation,
        # steps/s, 10/50/90th percentile
        "rollout_steps_per_s_quantiles": [
            float(q) for q in np.percentile(np.diff(steps)[~with_eval] / span[~with_eval], [10, 50, 90])
        ],
    }


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path)
    parser.add_argument("--json", type=output_file, metavar="FILE")
    parser.add_argument("--commit", metavar="REV", help="the code revision the run trained with (recorded as is)")
    args = parser.parse_args(argv)
    result = {**run_stamp(), **wall_time(args.run), "commit": args.commit}
    print(
        f"{result['run']}: {result['steps']:,} steps in {result['learn_s'] / 60:.1f} min "
        f"({result['steps_per_s']:.0f} steps/s); {result['evaluations']} evaluations "
        f"{result['eval_s'] / 60:.1f} min ({result['eval_s_each']:.1f} s each); training alone "
        f"{result['training_s'] / 60:.1f} min ({result['training_steps_per_s']:.0f} steps/s); rollouts with their updates "
        "{:.0f} / {:.0f} / {:.0f} steps/s (10/50/90th percentile)".format(*result["rollout_steps_per_s_quantiles"])
    )
    if args.json:
        write_json(args.json, json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    run_cli(main)
