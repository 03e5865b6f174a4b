"""Benchmark ``TrolleyQueue-v0`` as an RL user sees it, the working tree against a baseline revision.

Two persistent worker processes, one per implementation (``--baseline REV``, default 8664a5b, extracted
under /tmp; the working tree /work/main), each importing only its own tree (checked, see
``common.tree_check``). The driver runs paired units: for round ``k`` and scenario ``s`` it sends the
same unit to both workers, in alternating order (old-new, new-old, ...): the same episodes (reset seeds)
under the same open-loop actions (smoothed random commands drawn from the episode seed, never from the
state, so they cannot depend on float differences between the versions), each episode stopped at its end.
Per unit each worker times:

* ``env.step`` over the episodes (env steps/s; resets timed apart);
* bare ``stepSimulation`` of the same world right after a reset (its physics rate against the env's:
  ``bare/env`` = bare physics steps/s over env steps/s x substeps, target <= 2), and again with its base
  joint gliding at :data:`GLIDE` (``glide/env``): a world exactly at rest is the one Bullet steps fastest,
  as its broadphase then has no bounding box to update; any motion at all, 1 um/s or 0.3 m/s, costs the
  same more (``bench_bare_motion.py``), so the glide is the bare physics of a world that moves;
* PyBullet's own time in the env's episodes: the same episodes again with ``pybullet.stepSimulation``
  timed call by call (the new tree only: its physics loop calls the module's function; the old tree's
  ``BulletClient`` would lose its client id under a Python wrapper). A world at rest right after a reset
  steps faster than one whose links move (Bullet's broadphase then updates its tree of their bounding
  boxes every step), so ``env/PyBullet`` (the env step's time over the ``stepSimulation`` time inside it, the
  old tree's against the new tree's physics of the same episodes) is the env's distance from the physics
  it really runs, where ``bare/env`` measures it from a world at rest;
* the compiled physics loop's own time in the same episodes (the new tree only: ``CLoop.run`` timed, the same
  episodes again): PyBullet's calls, the forces and the measurement without any of the env's Python, so
  ``bare/loop`` (the at-rest rate over the loop's physics rate) is the lowest ``bare/env`` that any change to
  the env's Python could reach;
* the same episodes through ``SafetyShield`` (default config): ``SafetyShield.step`` against the env step
  inside it, and ``certify`` alone (so the wrapper's own cost is the rest).

Only paired ratios count (the VM's speed swings from one second to the next): per scenario the ratio
new/old of each round's pair, its median and a bootstrap 95% interval over rounds (target >= 2x); the
same ratio per CPU second of the worker is shown next to it (less sensitive to other jobs on the host).
``--json`` writes ``rows`` (the new tree alone, as ``docs/bench_tables.py``'s ``env_table`` reads them), ``paired`` (the
tables) and ``units`` (every unit's raw timings), with the machine, the date and both trees.

Usage::

    python benchmarks/bench_env.py [--baseline REV] [--new WORKTREE|REV] [--scenarios ...]
                                   [--rounds 12] [--episodes 1] [--json FILE]
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

import numpy as np
from bench_env_episodes import bare_physics, loop_seconds, physics_seconds, run_episodes
from bench_env_tables import print_tables
from common import (
    Clock,
    Worker,
    add_revision_args,
    bootstrap_median,
    check_coordinator_args,
    revision_tree,
    rss_mb,
    run_cli,
    run_stamp,
    serve,
    write_coordinator_json,
)

#: The base joint's speed (m/s) in the gliding bare measure: 2.4 cm in 2,400 physics steps, no forces.
GLIDE = 0.001

SCENARIOS = ["straight", "right_angle", "u_turn", "straight_mirror", "right_angle_mirror", "u_turn_mirror", "random"]


# --- worker side: runs inside one tree's process ------------------------------------------------------------


class EnvWorker:
    """One tree's envs (one per scenario, built on first use) and the unit it times."""

    def __init__(self) -> None:
        self.envs: dict[str, tuple[Any, Any, Clock, Clock]] = {}

    def env(self, scenario: str) -> tuple[Any, Any, Clock, Clock]:
        """``(env, shield, inner_clock, certify_clock)``: the shield wraps the same env, the clocks time
        the env step inside the shield and the shield's ``certify``."""
        if scenario not in self.envs:
            import gymnasium as gym

            import trolley_env  # noqa: F401  (registers the env)
            from trolley_env.wrappers import SafetyShield

            env = gym.make("TrolleyQueue-v0", scenario=scenario)
            inner, certify = Clock(), Clock()
            timed_env = gym.Wrapper(env)
            timed_env.step = inner.wrap(env.step)  # type: ignore[method-assign]
            shield = SafetyShield(timed_env)
            shield.certify = certify.wrap(shield.certify)  # type: ignore[method-assign]
            self.envs[scenario] = (env, shield, inner, certify)
        return self.envs[scenario]

    def handle(self, msg: dict[str, Any]) -> dict[str, Any]:
        """``{"cmd": "unit", "scenario", "seeds", "max_steps", "bare_steps"}``: the unit's timings."""
        env, shield, inner, certify = self.env(msg["scenario"])
        plain = run_episodes(env, msg["seeds"], msg["max_steps"])
        physics_s = physics_seconds(env, msg["seeds"], msg["max_steps"]) if msg.get("time_physics") else None
        loop_s = loop_seconds(env, msg["seeds"], msg["max_steps"]) if msg.get("time_physics") else None
        bare_s, bare_cpu_s, substeps = bare_physics(env, msg["seeds"][0], msg["bare_steps"])
        glide_s, glide_cpu_s, _ = bare_physics(env, msg["seeds"][0], msg["bare_steps"], GLIDE)
        inner.seconds = certify.seconds = 0.0
        shielded = run_episodes(shield, msg["seeds"], msg["max_steps"])
        return {
            **plain,
            "substeps": substeps,
            "bare_steps": msg["bare_steps"],
            "bare_s": bare_s,
            "bare_cpu_s": bare_cpu_s,
            "glide_s": glide_s,
            "glide_cpu_s": glide_cpu_s,
            "physics_s": physics_s,
            "loop_s": loop_s,
            "shield_steps": shielded["steps"],
            "shield_s": shielded["step_s"],
            "shield_inner_s": inner.seconds,
            "certify_s": certify.seconds,
            "shield_episode_steps": shielded["episode_steps"],
            "rss_mb": rss_mb(),
        }


def worker_main(root: str) -> None:
    worker = EnvWorker()
    serve(root, worker.handle, lambda: {"role": "bench_env"})


# --- driver side ---------------------------------------------------------------------------------------------


def unit_stats(old: dict[str, Any], new: dict[str, Any]) -> dict[str, float]:
    """The paired quantities of one unit (rates in steps/s, costs in microseconds per step)."""
    out: dict[str, float] = {}
    for tag, r in (("old", old), ("new", new)):
        rate = r["steps"] / r["step_s"]
        out[f"{tag}_steps_per_s"] = rate
        out[f"{tag}_bare_over_env"] = (r["bare_steps"] / r["bare_s"]) / (rate * r["substeps"])
        out[f"{tag}_glide_over_env"] = (r["bare_steps"] / r["glide_s"]) / (rate * r["substeps"])
        out[f"{tag}_cpu_steps_per_s"] = r["steps"] / r["step_cpu_s"]
        out[f"{tag}_bare_over_env_cpu"] = (r["bare_steps"] / r["bare_cpu_s"]) / (
            out[f"{tag}_cpu_steps_per_s"] * r["substeps"]
        )
        out[f"{tag}_shield_over_env"] = r["shield_s"] / r["shield_inner_s"]
        out[f"{tag}_shield_us"] = 1e6 * (r["shield_s"] - r["shield_inner_s"]) / r["shield_steps"]
        out[f"{tag}_certify_us"] = 1e6 * r["certify_s"] / r["shield_steps"]
        out[f"{tag}_shield_steps_per_s"] = r["shield_steps"] / r["shield_s"]
        out[f"{tag}_reset_ms"] = 1e3 * float(np.median(r["reset_s"]))
    # the old tree's world at rest (PyBullet's default broadphase, dbvt) over the new env's physics rate
    old_bare = old["bare_steps"] / old["bare_s"]
    out["new_bare_old_world_over_env"] = old_bare / (out["new_steps_per_s"] * new["substeps"])
    if new.get("physics_s") and new["episode_steps"] == old["episode_steps"]:  # the same episodes' PyBullet time (new tree)
        for tag, r in (("old", old), ("new", new)):
            out[f"{tag}_env_over_physics"] = r["step_s"] / new["physics_s"]
    if new.get("loop_s"):  # the floor of bare/env: the at-rest rate over the physics loop's own rate
        out["new_bare_over_loop"] = (new["bare_steps"] / new["bare_s"]) / (new["steps"] / new["loop_s"] * new["substeps"])
        out["new_env_over_loop"] = new["step_s"] / new["loop_s"]  # the env step's time over the loop's inside it
    out["ratio"] = out["new_steps_per_s"] / out["old_steps_per_s"]
    out["ratio_cpu"] = out["new_cpu_steps_per_s"] / out["old_cpu_steps_per_s"]
    out["shield_ratio"] = out["new_shield_steps_per_s"] / out["old_shield_steps_per_s"]
    same = all(old[k] == new[k] for k in ("episode_steps", "actions", "shield_episode_steps"))
    out["same_episodes"] = float(same)
    return out


def run_rounds(workers: dict[str, Worker], args: argparse.Namespace) -> list[dict[str, Any]]:
    """Warm-up, then ``args.rounds`` rounds of one paired unit per scenario, alternating the order."""
    units: list[dict[str, Any]] = []
    for k in range(-args.warmup, args.rounds):
        for si, scenario in enumerate(args.scenarios):
            seeds = [args.seed + 1000 * max(k, 0) + j for j in range(args.episodes)]
            msg = {
                "cmd": "unit",
                "scenario": scenario,
                "seeds": seeds,
                "max_steps": args.max_steps,
                "bare_steps": args.bare_steps,
            }
            order = ["old", "new"] if (k + si) % 2 == 0 else ["new", "old"]
            replies = {tag: workers[tag].request(**msg, time_physics=tag == "new") for tag in order}
            if k >= 0:
                units.append(
                    {
                        "round": k,
                        "scenario": scenario,
                        "first": order[0],
                        **replies,
                        **unit_stats(replies["old"], replies["new"]),
                    }
                )
        if k >= 0:
            done = [u for u in units if u["round"] == k]
            print(f"round {k + 1}/{args.rounds}: new/old {np.median([u['ratio'] for u in done]):.2f}", file=sys.stderr)
    return units


def pooled(units: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One ``all`` unit per round: total steps over total step time of every scenario, per tree."""
    rows = []
    for k in sorted({u["round"] for u in units}):
        done = [u for u in units if u["round"] == k]
        row: dict[str, Any] = {"round": k, "scenario": "all"}
        for tag in ("old", "new"):
            row[f"{tag}_steps_per_s"] = sum(u[tag]["steps"] for u in done) / sum(u[tag]["step_s"] for u in done)
            row[f"{tag}_cpu_steps_per_s"] = sum(u[tag]["steps"] for u in done) / sum(u[tag]["step_cpu_s"] for u in done)
        row["ratio"] = row["new_steps_per_s"] / row["old_steps_per_s"]
        row["ratio_cpu"] = row["new_cpu_steps_per_s"] / row["old_cpu_steps_per_s"]
        rows.append(row)
    return rows


def summarize(units: list[dict[str, Any]], scenarios: list[str]) -> list[dict[str, Any]]:
    """Per scenario (and ``all``): medians over rounds, each paired ratio as ``[median, low, high]``."""
    keys = (
        "ratio",
        "ratio_cpu",
        "shield_ratio",
        *(
            f"{t}_{k}"
            for t in ("old", "new")
            for k in (
                "bare_over_env", "bare_over_env_cpu", "glide_over_env", "env_over_physics", "shield_over_env"
            )
        ),
        "new_bare_old_world_over_env",
        "new_bare_over_loop",
        "new_env_over_loop",
    )
    rows = []
    for scenario in [*scenarios, "all"]:
        mine = [u for u in (pooled(units) if scenario == "all" else units) if u["scenario"] == scenario]
        row: dict[str, Any] = {"scenario": scenario, "rounds": len(mine)}
        for key in mine[0]:
            if key.startswith(("old_", "new_")) and isinstance(mine[0][key], float):
                row[key] = float(np.median([u[key] for u in mine]))
        for key in keys:
            if key in mine[0]:
                row[key] = list(bootstrap_median([u[key] for u in mine]))
        if scenario != "all":
            row["same_episodes_share"] = float(np.mean([u["same_episodes"] for u in mine]))
        rows.append(row)
    return rows


def single_rows(units: list[dict[str, Any]], scenarios: list[str], tag: str = "new") -> list[dict[str, Any]]:
    """One tree's rows as ``docs/bench_tables.py``'s ``env_table`` reads them, pooled over rounds."""
    rows = []
    for scenario in scenarios:
        mine = [u[tag] for u in units if u["scenario"] == scenario]
        steps, step_s = sum(r["steps"] for r in mine), sum(r["step_s"] for r in mine)
        substeps, resets = mine[0]["substeps"], [1e3 * t for r in mine for t in r["reset_s"]]
        raw = sum(r["bare_steps"] for r in mine) / sum(r["bare_s"] for r in mine)
        glide = sum(r["bare_steps"] for r in mine) / sum(r["glide_s"] for r in mine)
        rows.append(
            {
                "scenario": scenario,
                "env_steps_per_s": steps / step_s,
                "physics_steps_per_env_step": substeps,
                "raw_physics_steps_per_s": raw,
                "overhead_ratio": raw / (steps / step_s * substeps),
                "glide_physics_steps_per_s": glide,
                "glide_ratio": glide / (steps / step_s * substeps),
                "reset_ms_median": float(np.median(resets)),
                "reset_ms_max": float(np.max(resets)),
                "episodes": len(resets),
                "rss_mb": max(r["rss_mb"] for r in mine),
            }
        )
    return rows


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_revision_args(parser)
    parser.add_argument("--scenarios", nargs="+", default=SCENARIOS)
    parser.add_argument("--rounds", type=int, default=12, help="paired rounds (each: one unit per scenario)")
    parser.add_argument("--warmup", type=int, default=1, help="untimed rounds first")
    parser.add_argument("--episodes", type=int, default=1, help="episodes per unit")
    parser.add_argument("--max-steps", type=int, default=400, help="an episode stops at its end or here")
    parser.add_argument("--bare-steps", type=int, default=2400, help="bare stepSimulation calls per unit")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", metavar="FILE", help="also write everything (per-unit data included) as JSON")
    parser.add_argument("--worker", metavar="ROOT", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if not args.worker:
        check_coordinator_args(parser, args, ("rounds", "episodes", "max_steps", "bare_steps"), ("warmup", "seed"))
    return args


def main(argv: list[str] | None = None) -> dict[str, Any]:
    args = parse_args(argv)
    if args.worker:
        worker_main(args.worker)
        return {}
    trees: dict[str, dict[str, Any]] = {}
    workers: dict[str, Worker] = {}
    try:
        for tag, rev in (("old", args.baseline), ("new", args.new)):
            root, trees[tag] = revision_tree(rev)
            workers[tag] = Worker(f"bench_env-{tag}", __file__, root)
            trees[tag].update(digest=workers[tag].hello["digest"], imports=workers[tag].hello["imports"])
        units = run_rounds(workers, args)
        for tag, worker in workers.items():  # every module loaded during the run came from the worker's tree
            end = worker.request(cmd="check")
            rss = max(u[tag]["rss_mb"] for u in units)
            trees[tag].update(modules_checked_at_end=True, digest_at_end=end["digest"], rss_mb=rss)
    finally:
        for worker in workers.values():
            worker.close()
    rows = summarize(units, args.scenarios)
    stamp = run_stamp()
    print_tables(rows, trees, stamp)
    settings = {k: v for k, v in vars(args).items() if k not in ("json", "worker")}
    # "rows": the new tree alone (docs' env table); "paired": the side-by-side summary; "units": raw data
    result = {
        **stamp,
        "trees": trees,
        "settings": settings,
        "rows": single_rows(units, args.scenarios),
        "paired": rows,
        "units": units,
    }
    if args.json:
        write_coordinator_json(args.json, result)  # checked by check_coordinator_args
    return result


if __name__ == "__main__":
    run_cli(main)
