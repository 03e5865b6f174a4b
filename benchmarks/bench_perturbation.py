"""How far the shipped PPO policies' closed loop moves when the network's output changes in its last float32 bits.

A stand-in for another CPU (``tests/test_reproduce.py``): torch picks its kernels by processor, and an AVX-512
CPU's moved the PPO rows (docs/reproducibility.md), while the settings this machine can take do not move the
policy's forward pass (``bench_torch_kernels.py``). Here every entry of the PPO
action a residual policy returns (before :class:`~trolley_env.residual.TrackerResidual` adds 0.3 of it to the
pursuit tracker's command, inside the shield) is multiplied by ``1 + e``, ``e`` drawn independently per entry
with a random sign and a magnitude uniform in ``[LOW, HIGH] * 2**-23`` (float32 ulps; a seeded RNG per
episode), and rounded to float32. Entries stable-baselines3 clipped to the action bound (+-1) are left alone:
that is perturbing the network's raw output before that clip.

For each shipped residual policy and each world of ``configs/sweeps/robustness.yaml`` (built as the sweep
builds them: its policy kwargs, its conditions' env configs, random halls, its seeds from ``seed_start``), N
episodes run as shipped and perturbed. Per (policy, world): outcome flips (termination or success), the
largest step difference, and per metric of ``test_reproduce.TOLERANCE`` the largest absolute difference over
the episodes whose outcome held, next to that tolerance; rows outside ``test_reproduce.same_within`` (what
the test would fail on); and whether the shipped runs repeat the committed sweep rows exactly (the harness check).

    python benchmarks/bench_perturbation.py [--episodes 25] [--ulps 1 4] [--seed 0] [--json FILE]
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import time
from importlib import resources
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
from common import REPO, run_cli, run_stamp

from trolley_env.evaluation.episode import run_episode
from trolley_env.evaluation.metrics import METRICS, episode_metrics
from trolley_env.evaluation.policy import build_policy
from trolley_env.evaluation.runner import make_eval_env
from trolley_env.evaluation.sweep.grid import SweepConfig, load_sweep_config
from trolley_env.evaluation.sweep.rows import EPISODES_FILE, cell_key, read_rows
from trolley_env.files import output_file, write_json
from trolley_env.strict import non_negative_float, non_negative_int, positive_int

SWEEP = REPO / "configs" / "sweeps" / "robustness.yaml"
COMMITTED = REPO / "benchmarks" / "results" / "sweep_robustness" / EPISODES_FILE
POLICIES = ("ppo_shielded", "ppo_shielded_randomized")
ULP = 2.0**-23  #: float32's machine epsilon: one ulp relative, at the bottom of a binade


def reproduce_module() -> ModuleType:
    """``tests/test_reproduce.py`` (``TOLERANCE``, ``STEP_SLACK``, ``same_within``), loaded from its file."""
    spec = importlib.util.spec_from_file_location("test_reproduce", REPO / "tests" / "test_reproduce.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def origins() -> dict[str, str]:
    """Where the project's packages (and ``trolley_env.configs``) were imported from."""
    import agents
    import trolley_env

    found = {m.__name__: str(Path(m.__file__ or "").parent) for m in (trolley_env, agents)}
    return found | {"trolley_env.configs": str(resources.files("trolley_env.configs"))}


class Perturbed:
    """``policy`` with each entry of its action multiplied by ``1 + e`` (module docstring); else the same."""

    def __init__(self, policy: Any, ulps: tuple[float, float]) -> None:
        self.policy, self.ulps = policy, ulps
        self.rng = np.random.default_rng(0)
        self.counts = {"entries": 0, "changed": 0, "saturated": 0}

    def __getattr__(self, name: str) -> Any:  # name, wrap_env, config, ...: the wrapped policy's
        return getattr(self.policy, name)

    def reset(self, info: Any, env: Any) -> None:
        self.policy.reset(info, env)

    def act(self, obs: Any, info: Any = None) -> np.ndarray:
        """The policy's action, perturbed where it lies inside (-1, 1)."""
        a = np.asarray(self.policy.act(obs, info), dtype=np.float32)
        e = self.rng.choice((-1.0, 1.0), a.shape) * self.rng.uniform(*self.ulps, a.shape) * ULP
        inside = np.abs(a) < 1.0
        out = np.where(inside, (a.astype(np.float64) * (1.0 + e)).astype(np.float32), a)
        self.counts["entries"] += a.size
        self.counts["changed"] += int(np.sum(out != a))
        self.counts["saturated"] += int(np.sum(~inside))
        return out


def compare(shipped: dict[str, Any], perturbed: dict[str, Any], reproduce: ModuleType) -> dict[str, Any]:
    """One episode's pair: outcome equal?, step difference, per tolerance metric the absolute difference."""
    diffs = {k: None if shipped[k] is None or perturbed[k] is None else abs(float(perturbed[k]) - float(shipped[k]))
             for k in reproduce.TOLERANCE}
    fails = [k for k in METRICS if not reproduce.same_within(k, _csv(perturbed[k]), _csv(shipped[k]))]
    return {"termination_equal": shipped["termination"] == perturbed["termination"],
            "success_equal": shipped["success"] == perturbed["success"],
            "step_diff": int(perturbed["steps"]) - int(shipped["steps"]), "abs_diff": diffs,
            "changed": any(shipped[k] != perturbed[k] for k in METRICS), "outside_tolerance": fails}


def _csv(value: Any) -> str | None:
    """A metric as a sweep's CSV holds it (``None`` for an empty cell)."""
    return None if value is None else str(value)


def run_cell(config: SweepConfig, policy_name: str, world: str, seeds: range, ulps: tuple[float, float],
             rng_seed: int, reproduce: ModuleType, committed: dict[tuple[str, str, str, int], dict[str, Any]]
             ) -> dict[str, Any]:
    """N episodes of one (policy, world), shipped and perturbed, compared."""
    spec, condition = config.policy(policy_name), config.condition(world)
    env_config = condition.load()
    policy = build_policy(spec.entry_point, spec.kwargs, env_config)
    env = make_eval_env(policy, ["random"], env_config)
    perturbed = Perturbed(policy, ulps)
    episodes, start = [], time.perf_counter()
    for seed in seeds:
        shipped = episode_metrics(run_episode(env, policy, seed))
        perturbed.rng = np.random.default_rng([rng_seed, POLICIES.index(policy_name), config.conditions.index(
            condition), seed])
        moved = episode_metrics(run_episode(env, perturbed, seed))
        old = committed.get((policy_name, "random", world, seed))
        same = None if old is None else all(_csv(shipped[k]) == old[k] for k in METRICS)
        episodes.append({"seed": seed, "shipped": shipped, "perturbed": moved, "shipped_is_committed": same,
                         **compare(shipped, moved, reproduce)})
    env.close()
    return {"policy": policy_name, "world": world, "episodes": episodes, "perturbation": perturbed.counts,
            "wall_s": time.perf_counter() - start, "summary": summarize(episodes, reproduce)}


def summarize(episodes: list[dict[str, Any]], reproduce: ModuleType) -> dict[str, Any]:
    """Per (policy, world): flips, the largest step difference, per metric the largest difference over the
    episodes whose outcome held (None: not recorded for this policy), rows outside the test's tolerances."""
    held = [e for e in episodes if e["termination_equal"] and e["success_equal"]]
    max_diff: dict[str, Any] = {}
    for k in reproduce.TOLERANCE:
        values = [(e["abs_diff"][k], e["seed"]) for e in held if e["abs_diff"][k] is not None]
        max_diff[k] = max(values) if values else None
    return {"episodes": len(episodes), "outcome_flips": len(episodes) - len(held),
            "flipped_seeds": [e["seed"] for e in episodes if e not in held],
            "changed": sum(e["changed"] for e in episodes),
            "max_abs_step_diff": max(abs(e["step_diff"]) for e in episodes),
            "max_abs_diff": max_diff, "outside_tolerance": sum(bool(e["outside_tolerance"]) for e in episodes),
            "shipped_is_committed": sum(bool(e["shipped_is_committed"]) for e in episodes)}


def table(cell: dict[str, Any], reproduce: ModuleType) -> str:
    """A cell's summary as a Markdown heading line and a metric table."""
    s, p = cell["summary"], cell["perturbation"]
    flipped = f" (seeds {s['flipped_seeds']})" if s["flipped_seeds"] else ""
    lines = [f"### {cell['policy']} / {cell['world']}: {s['episodes']} episodes ({cell['wall_s']:.0f} s), "
             f"{s['changed']} moved at all, {s['outcome_flips']} outcome flips{flipped}, "
             f"max |step diff| {s['max_abs_step_diff']} (slack {reproduce.STEP_SLACK}), "
             f"{s['outside_tolerance']} outside test_reproduce; shipped = committed row in "
             f"{s['shipped_is_committed']}/{s['episodes']}; entries perturbed {p['changed']}/{p['entries']} "
             f"({p['saturated']} at the bound)", "",
             "| metric | max abs diff (outcome held) | seed | tolerance (abs, rel) | share of tolerance |",
             "|---|---|---|---|---|"]
    for k, (absolute, relative) in reproduce.TOLERANCE.items():
        worst = s["max_abs_diff"][k]
        if worst is None:
            lines.append(f"| {k} | n/a (not recorded) | | {absolute:g}, {relative:g} | |")
        else:
            lines.append(f"| {k} | {worst[0]:.3g} | {worst[1]} | {absolute:g}, {relative:g} | "
                         f"{worst[0] / absolute:.1%} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=positive_int, default=25,
                        help="random halls per (policy, world), from seed_start")
    parser.add_argument("--ulps", type=non_negative_float, nargs=2, default=(1.0, 4.0), metavar=("LOW", "HIGH"),
                        help="|e| uniform in [LOW, HIGH] * 2**-23 (0 0: no perturbation, a control)")
    parser.add_argument("--seed", type=non_negative_int, default=0, help="the perturbation RNG's seed")
    parser.add_argument("--policies", nargs="+", default=list(POLICIES), choices=POLICIES)
    parser.add_argument("--worlds", nargs="+", default=["nominal", "randomized"])
    parser.add_argument("--json", type=output_file, help="write the results (every episode's pair) as JSON")
    args = parser.parse_args()
    out_path = Path(args.json).resolve() if args.json else None
    os.chdir(REPO)  # the sweep file's paths (env configs, run folders) are relative to the repository
    config, reproduce = load_sweep_config(SWEEP), reproduce_module()
    committed = {cell_key(r): r for r in read_rows(COMMITTED)}
    seeds = range(config.seed_start, config.seed_start + args.episodes)
    start, cells = time.perf_counter(), []
    for policy in args.policies:
        for world in args.worlds:
            cells.append(run_cell(config, policy, world, seeds, tuple(args.ulps), args.seed, reproduce, committed))
            print(table(cells[-1], reproduce) + "\n", flush=True)
    wall = time.perf_counter() - start
    print(f"{sum(len(c['episodes']) for c in cells)} pairs in {wall / 60:.1f} min")
    if out_path is not None:
        out = {**run_stamp(), "settings": vars(args) | {"json": None}, "sweep": str(SWEEP.relative_to(REPO)),
               "seeds": [seeds.start, seeds.stop - 1], "imports": origins(), "wall_s": wall, "cells": cells}
        write_json(out_path, json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    run_cli(main)
