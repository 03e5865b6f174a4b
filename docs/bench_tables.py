"""The benchmark tables of ``docs/gen_results.py``: the reference stack, modules, env, physics, planner, shield.

Loaded after :mod:`result_tables` (its formatting helpers), by ``docs/gen_results.py``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import PurePath
from typing import Any

from result_tables import _join, machine_line, machines_line, num, pct, span, table

def _case(entry: dict[str, Any]) -> tuple[str, bool]:
    """(base scenario of a closed-loop case, planned at the tight 55 deg steering?)."""
    return entry["case"].split()[0], "steer=" in entry["case"]


def _full(entry: dict[str, Any]) -> bool:
    return entry["ablation"] == "full" and not _case(entry)[1]


def closed_loop_table(cases: Sequence[dict[str, Any]]) -> str:
    """The full stack on the three built-ins, 5 trolleys."""
    rows = []
    for e in cases:
        base = _case(e)[0]
        if not _full(e) or e["trolleys"] != 5 or base.endswith("_mirror"):
            continue
        err, phi, step = e["distance_error_cm"], e["phi_max_deg"], e["timing_ms"]["step"]
        rows.append([base, e["termination"], f"{num(err['mean'], 3)} / {num(err['max'], 3)}",
                     f"{num(phi[0], 1)} / {num(phi[1], 1)}", f"{num(step['median'])} / {num(step['p99'])}"])
    order = {"straight": 0, "right_angle": 1, "u_turn": 2}
    rows.sort(key=lambda r: order.get(r[0], 9))
    header = ["scenario", "result", "mean / max abs(L - L_ref) (cm)", "max abs(phi_0) / abs(phi_1) (deg)",
              "step ms median / p99"]
    return table(header, rows)


def closed_loop_all_table(cases: Sequence[dict[str, Any]]) -> str:
    """Every full-stack case (3, 5, 8 trolleys, mirrors), per-module medians, and a summary line."""
    full = [e for e in cases if _full(e)]
    rows = []
    for e in full:
        err, phi, t = e["distance_error_cm"], e["phi_max_deg"], e["timing_ms"]
        rows.append([_case(e)[0], str(e["trolleys"]), e["termination"], str(e["steps"]),
                     f"{num(err['mean'])} / {num(err['max'])}", f"{num(phi[0], 1)} / {num(phi[1], 1)}",
                     f"{num(t['mpc']['median'])} / {num(t['clf']['median'])} / {num(t['cbf']['median'])}",
                     f"{num(t['step']['median'])} / {num(t['step']['p99'])}", num(t["planner"], 1)])
    header = ["scenario", "trolleys", "result", "steps", "mean / max abs(L - L_ref) (cm)",
              "max abs(phi_0) / abs(phi_1) (deg)", "median ms: MPC / DT-CLF / CBF", "step ms median / p99",
              "planner ms"]
    goals = sum(e["termination"] == "goal_reached" for e in full)

    def worst(f: Callable[[dict[str, Any]], float]) -> float:
        return max(f(e) for e in full)

    def medians(stage: str) -> str:
        return span([e["timing_ms"][stage]["median"] for e in full], 2)

    summary = (
        f"{goals} of {len(full)} full-stack runs reach the goal; mean error <= "
        f"{num(worst(lambda e: e['distance_error_cm']['mean']))} cm, max <= "
        f"{num(worst(lambda e: e['distance_error_cm']['max']))} cm, both angles <= "
        f"{num(worst(lambda e: max(e['phi_max_deg'])), 1)} deg. Per-module medians: MPC {medians('mpc')} ms, "
        f"DT-CLF {medians('clf')} ms, CBF {medians('cbf')} ms; the whole step {medians('step')} ms median and "
        f"<= {num(worst(lambda e: e['timing_ms']['step']['p99']))} ms p99; planning "
        f"{span([e['timing_ms']['planner'] for e in full], 1)} ms."
    )
    return _join(summary, table(header, rows))


#: The ablations of the closed-loop benchmark: (label, ablation, planned at 55 deg).
ABLATIONS = (
    ("full stack", "full", False),
    ("no CBF", "no-cbf", False),
    ("no DT-CLF", "no-clf", False),
    ("MPC only", "mpc-only", False),
    ("centralized CBF", "centralized-cbf", False),
    ("full stack, U-turn planned at 55 deg", "full", True),
    ("no CBF, U-turn planned at 55 deg", "no-cbf", True),
)


def ablation_table(cases: Sequence[dict[str, Any]]) -> str:
    """Ablations on u_turn and u_turn_mirror, 5 trolleys: ranges over the two runs."""
    rows = []
    for label, ablation, tight in ABLATIONS:
        group = [e for e in cases if e["ablation"] == ablation and _case(e)[1] == tight and e["trolleys"] == 5
                 and _case(e)[0] in ("u_turn", "u_turn_mirror")]
        if not group:
            continue
        results = sorted({e["termination"] for e in group})
        error = (f"{span([e['distance_error_cm']['mean'] for e in group], 2)} / "
                 f"{span([e['distance_error_cm']['max'] for e in group], 2)}")
        rows.append([label, ", ".join(results), str(len(group)), error,
                     span([e["phi_max_deg"][0] for e in group], 1), span([e["phi_max_deg"][1] for e in group], 1)])
    header = ["modules", "result", "runs", "mean / max abs(L - L_ref) (cm)", "max abs(phi_0) (deg)",
              "max abs(phi_1) (deg)"]
    return table(header, rows)


def robust_cbf_table(full: Sequence[dict[str, Any]], robust: Sequence[dict[str, Any]]) -> str:
    """The reference stack with the paper's and the robust CBF on the built-ins, 5 trolleys, one episode each
    (``closed_loop.json``'s full stack against ``closed_loop_robust_cbf.json``)."""
    def pick(rows: Sequence[dict[str, Any]], scenario: str) -> dict[str, Any]:
        return next(e for e in rows if _case(e) == (scenario, False) and e["trolleys"] == 5
                    and e["ablation"] in ("full", "robust-cbf"))

    rows = []
    for scenario in ("straight", "right_angle", "u_turn"):
        p, r = pick(full, scenario), pick(robust, scenario)
        d = [e["distance_error_cm"] for e in (p, r)]
        rows.append([scenario, "paper / robust", f"{num(max(p['phi_max_deg']), 2)} / {num(max(r['phi_max_deg']), 2)}",
                     f"{num(d[0]['mean'], 3)} / {num(d[1]['mean'], 3)}, {num(d[0]['max'], 2)} / {num(d[1]['max'], 2)}",
                     f"{p['steps']} / {r['steps']}"])
    return table(["scenario", "CBF", "max phi (deg)", "mean / max abs(L - L_ref) (cm)", "steps"], rows)


def modules_table(mpc: dict[str, Any], safety: dict[str, Any]) -> str:
    """``bench_mpc.py`` and ``bench_safety.py``: per-call timings of the MPC, ``certify`` and the QP solvers."""
    rows = [[f"MPC, {r['setting']}", num(r["median_ms"]), num(r["p99_ms"]), num(r["mean_iterations"], 1)]
            for r in mpc["results"]]
    for key, r in safety["certify"].items():
        mode, _, workload = key.partition("/")
        rows.append([f"certify (DT-CLF + {mode} CBF), {workload} workload", num(r["certify_ms"]["median"]),
                     num(r["certify_ms"]["p99"]), "-"])
    for key, r in safety["solvers"].items():
        rows.append([f"CBF QP, {key}", num(r["median"], 3), num(r["p99"], 3), "-"])
    header = ["module", "median ms", "p99 ms", "mean iterations"]
    path = mpc.get("path", {})
    lead = (f"MPC on an arc of radius {path.get('radius')} m over {path.get('angle_deg')} deg, "
            f"{path.get('offset')} m initial offset, {path.get('repeats')} closed loops per setting.") if path else ""
    return _join(lead, table(header, rows))


def certify_stages_table(safety: dict[str, Any]) -> str:
    """``bench_safety.py``: the two stages of ``certify`` and how often each changed the command."""
    rows = []
    for key, r in safety["certify"].items():
        mode, _, workload = key.partition("/")
        rows.append([mode, workload, f"{num(r['clf_ms']['median'], 3)} / {num(r['clf_ms']['p99'], 3)}",
                     f"{num(r['cbf_ms']['median'], 3)} / {num(r['cbf_ms']['p99'], 3)}", pct(r["clf_active"], 1),
                     pct(r["cbf_active"], 1), pct(r["clf_undone_by_cbf"], 2), pct(r["infeasible"], 1)])
    header = ["CBF mode", "workload", "DT-CLF ms median / p99", "CBF ms median / p99", "DT-CLF active",
              "CBF active", "CLF correction undone by the CBF", "infeasible"]
    return table(header, rows)


def env_table(data: dict[str, Any]) -> str:
    """``bench_env.py``: env steps/s, reset times and memory per scenario."""
    def glide(r: dict[str, Any]) -> list[str]:  # rows from before the gliding measure have none
        if "glide_ratio" not in r:
            return ["-", "-"]
        return [num(r["glide_physics_steps_per_s"], 0, comma=True), num(r["glide_ratio"], 1)]

    rows = [[r["scenario"], num(r["env_steps_per_s"], 0, comma=True), str(r["physics_steps_per_env_step"]),
             num(r["raw_physics_steps_per_s"], 0, comma=True), num(r["overhead_ratio"], 1), *glide(r),
             f"{num(r['reset_ms_median'])} / {num(r['reset_ms_max'], 1)}", str(r["episodes"]), num(r["rss_mb"], 0)]
            for r in data["rows"]]
    header = ["scenario", "env steps/s", "physics steps / env step", "raw PyBullet steps/s (at rest)",
              "raw / env physics rate", "raw steps/s (gliding)", "gliding / env physics rate",
              "reset ms (median / max)", "episodes", "worker RSS MB"]
    return _join(table(header, rows), machine_line(data))


def physics_table(data: dict[str, Any]) -> str:
    """``bench_physics.py``: the backend alone, per scenario and queue length."""
    rows = [[r["scenario"], str(r["trolleys"]), num(r["control_steps_per_s"], 0, comma=True), num(r["step_ms"], 3),
             num(r["physics_steps_per_s"], 0, comma=True), num(r["raw_physics_steps_per_s"], 0, comma=True),
             num(r["overhead_ratio"], 1), num(r["reset_us"], 0), str(r["collisions"])] for r in data["rows"]]
    header = ["scenario", "trolleys", "control steps/s", "ms per control step", "physics steps/s",
              "raw PyBullet steps/s", "raw / backend physics rate", "reset us", "collisions"]
    p = data.get("physics", {})
    ratios = [r["overhead_ratio"] for r in data["rows"]]
    lead = (f"{p.get('physics_hz')} Hz physics, {p.get('control_hz')} Hz control, {p.get('solver_iterations')} "
            f"solver iterations; RSS {num(data.get('rss_mb'), 0)} MB; raw / backend physics rate "
            f"{num(min(ratios), 2)}-{num(max(ratios), 2)}.") if p else ""
    return _join(lead, table(header, rows), machine_line(data))


def planner_table(data: dict[str, Any]) -> str:
    """``bench_planner.py``: planning time and path length per scenario."""
    rows = [[r["scenario"], str(r["runs"]), pct(r["success_rate"]), num(r["median_ms"], 1), num(r["max_ms"], 1),
             num(r["median_expansions"], 0), num(r["median_length_m"])] for r in data["results"]]
    header = ["scenario", "runs", "planned", "median ms", "max ms", "median expansions", "path m (median)"]
    return _join(table(header, rows), machine_line(data))


def shield_table(data: dict[str, Any]) -> str:
    """``bench_shield.py``: random actions with and without the shield, and the stress test of its settings."""
    rows = []
    previous = None
    for r in data["rows"]:
        ended = ", ".join(f"{n} {k}" for k, n in sorted(r["terminations"].items(), key=lambda kv: -kv[1]))
        rows.append([r["test"] if r["test"] != previous else "", r["case"], str(r["episodes"]), str(r["breaks"]),
                     ended, num(r["phi_max_deg"], 1), num(r["distance_error_max_cm"]), pct(r["intervention_rate"]),
                     pct(r["cbf_rate"]), pct(r["clf_fail_float32_roundtrip"]), pct(r["clf_fail_applied"])])
        previous = r["test"]
    header = ["test", "shield", "episodes", "formation breaks", "how the episodes ended", "max abs(phi) (deg)",
              "max abs(L - L_ref) (cm)", "steps the shield changed", "steps with a CBF row binding",
              "DT-CLF fails again via float32", "DT-CLF fails as applied"]
    return _join(table(header, rows), machine_line(data))


def _ci(values: Sequence[float], digits: int = 2) -> str:
    """``[point, low, high]`` as ``point [low, high]``."""
    return f"{num(values[0], digits)} [{num(values[1], digits)}, {num(values[2], digits)}]"


def env_speed_table(data: dict[str, Any]) -> str:
    """``bench_env.py --baseline REV``: paired ratios of the working tree against the baseline revision."""
    def maybe(p: dict[str, Any], key: str, show: Callable[[Any], str]) -> str:
        return show(p[key]) if key in p else "-"  # the "all" row has the steps/s ratios only

    rows = [[p["scenario"], num(p["old_steps_per_s"], 0, comma=True), num(p["new_steps_per_s"], 0, comma=True),
             _ci(p["ratio"]), _ci(p["ratio_cpu"]), maybe(p, "old_bare_over_env", lambda v: num(v[0], 1)),
             maybe(p, "new_bare_over_env", lambda v: _ci(v, 1)),
             maybe(p, "new_bare_old_world_over_env", lambda v: _ci(v, 1)),
             maybe(p, "old_glide_over_env", lambda v: num(v[0], 1)),
             maybe(p, "new_glide_over_env", lambda v: _ci(v, 1)), maybe(p, "old_env_over_physics", lambda v: num(v[0], 1)),
             maybe(p, "new_env_over_physics", lambda v: _ci(v, 1)), maybe(p, "shield_ratio", _ci)] for p in data["paired"]]
    header = ["scenario", "old env steps/s", "new env steps/s", "new/old (wall) [95%]", "new/old (CPU s) [95%]",
              "bare/env old", "bare/env new [95%]", "bare (old world)/env new [95%]", "glide/env old",
              "glide/env new [95%]", "env/PyBullet old", "env/PyBullet new [95%]", "shielded new/old [95%]"]
    old = data["trees"]["old"]
    lead = (f"Against `{old['rev']}` ({old['commit'][:10]}), {data['settings']['rounds']} paired rounds, measured "
            f"{data['date'][:10]}; medians of the per-round ratios with bootstrap 95% intervals. bare/env: bare "
            "`stepSimulation` of the same world at rest over the env's physics rate; bare (old world)/env new: the "
            "old tree's world at rest (PyBullet's default broadphase) over the new env's physics rate; glide/env: the "
            "same with the world's base joint gliding at 1 mm/s; env/PyBullet: the env step's time over the "
            "`stepSimulation` time inside it, on the same episodes (the target, within 2x of bare physics, and the "
            "three measures: below the table).")
    return _join(lead, table(header, rows), machine_line(data))


def env_floor_table(data: dict[str, Any]) -> str:
    """``bench_env.py``'s floor of ``bare/env``: the compiled physics loop's time against the env step's and the
    world at rest, per scenario (the new tree's paired medians)."""
    rows = [[p["scenario"], _ci(p["new_bare_over_env"]), _ci(p["new_bare_over_loop"]), _ci(p["new_env_over_loop"]),
             num(2.0 / p["new_bare_over_loop"][0], 2)] for p in data["paired"] if "new_bare_over_loop" in p]
    header = ["scenario", "bare/env [95%]", "bare/loop [95%]", "env step / loop [95%]",
              "env step / loop that bare/env = 2 allows"]
    tree = data["trees"]["new"]
    lead = (f"`bench_env.py` at `{tree['commit'][:7]}`, {data['settings']['rounds']} paired rounds, measured "
            f"{data['date'][:10]}; medians over rounds with bootstrap 95% intervals. loop: the compiled physics loop "
            "alone (`CLoop.run`: PyBullet's calls, the forces, the measurement; none of the env's Python), timed in "
            "the same episodes.")
    return _join(lead, table(header, rows), machine_line(data))


def bare_motion_table(data: dict[str, Any]) -> str:
    """``bench_bare_motion.py``: bare ``stepSimulation`` of each world at rest and gliding, us per call."""
    speeds = [s["speed"] for s in data["rows"][0]["speeds"]]
    rows = [[r["scenario"], num(r["rest_us"][0], 1)]
            + [f"{num(s['us'][0], 1)} ({_ci(s['over_rest'])})" for s in r["speeds"]] for r in data["rows"]]
    header = ["world", "at rest (us)", *(f"gliding {v:g} m/s: us (x rest [95%])" for v in speeds)]
    lead = (f"{data['settings']['rounds']} rounds of {data['settings']['steps']:,} bare calls per world and speed, "
            f"measured {data['date'][:10]}; medians over rounds, each speed's paired ratio to rest with its "
            "bootstrap 95% interval.")
    return _join(lead, table(header, rows), machine_line(data))


def broadphase_table(data: dict[str, Any]) -> str:
    """``bench_broadphase.py``: the env step and bare ``stepSimulation`` with Bullet's simple broadphase over its
    tree (dbvt), per world."""
    measures = (("env_step", "env step"), ("bare_rest", "bare, at rest"), ("bare_glide", "bare, gliding"))
    rows = []
    for r in data["rows"]:
        low, high = r["static_bodies"]
        rows.append([r["world"], str(low) if low == high else f"{low}-{high}"]
                    + [f"{num(r[m]['dbvt'][0], 1)} / {num(r[m]['simple'][0], 1)} ({_ci(r[m]['simple_over_dbvt'])})"
                       for m, _ in measures])
    header = ["world", "static bodies", *(f"{label}: dbvt / simple us (simple/dbvt [95%])" for _, label in measures)]
    s = data["settings"]
    lead = (f"{s['rounds']} paired rounds per world (an open-loop episode of up to {s['steps']} env steps, then "
            f"{s['bare_steps']:,} bare calls at rest and gliding at 1 mm/s), measured {data['date'][:10]}; medians "
            "over rounds, simple's paired ratio to dbvt with its bootstrap 95% interval.")
    return _join(lead, table(header, rows), machine_line(data))


def _tree_name(tree: dict[str, Any]) -> str:
    """A measured tree as the table names it: its revision, or a working tree by the commit it stood at (its
    JSON's ``commit``), with its count of modified files if it had any."""
    if tree["rev"] != "WORKTREE":
        return f"`{tree['rev']}`"
    modified = tree.get("modified_files") or 0
    return f"`{tree['commit'][:7]}`" + (f" + {modified} modified files" if modified else "")


def train_speed_table(runs: Sequence[dict[str, Any]]) -> str:
    """``bench_train.py``: PPO training env steps/s (updates included), a revision against a baseline, one row
    per JSON (``--config-tree own``: each tree its own config; ``old``: both the baseline's), with how each
    side ran its 4 envs (a JSON from before ``vec_env`` was recorded: ``SubprocVecEnv`` workers)."""
    labels = {"own": "each tree its own config", "old": "both trees the baseline's config"}
    rows = []
    for data in runs:
        s, settings, trees = data["summary"], data["settings"], data["trees"]
        tree = settings.get("config_tree", "own")
        kinds = [data["workers"][tag].get("vec_env", "subproc") for tag in ("old", "new")]
        revs = [_tree_name(trees[tag]) for tag in ("old", "new")]
        same = trees["old"]["commit"] == trees["new"]["commit"] and not trees["new"]["modified_files"]
        code = f"{revs[0]}, both sides" if same else f"{revs[0]} -> {revs[1]}"
        rows.append([f"`{settings['config']}`, {labels[tree]}", code, f"{kinds[0]} -> {kinds[1]}",
                     num(s["old_steps_per_s"][0], 0), num(s["new_steps_per_s"][0], 0), _ci(s["ratio"]),
                     _ci(s["ratio_cpu"]), f"{settings['rounds']} x {settings['chunk']:,}, {data['date'][:10]}"])
    header = ["PPO in the shield, 4 envs", "code (old -> new)", "envs (old -> new)", "old steps/s", "new steps/s",
              "new/old (wall) [95%]", "new/old (CPU s) [95%]", "paired rounds x steps, date"]
    lead = ("`benchmarks/bench_train.py`, each row one run: medians of the per-round ratios with bootstrap 95% "
            "intervals. Envs: `subproc`, a `SubprocVecEnv` worker process per env; `dummy`, a `DummyVecEnv` "
            "in the training process (`vec_env` in the training config).")
    return _join(lead, table(header, rows), machines_line(runs))


def train_wall_table(runs: list[dict[str, Any]]) -> str:
    """``run_wall_time.py``: training runs' wall time, their held-out evaluations apart (newest first)."""
    rows = [[f"`{d['commit']}`" if d.get("commit") else "-", d["date"][:10],
             d["config"].get("vec_env", "subproc"), f"{d['steps']:,}",
             num(d["learn_s"] / 60, 1), num(d["steps_per_s"], 0),
             f"{d['evaluations']} x {d['config']['eval']['episodes']} episodes", num(d["eval_s"] / 60, 1),
             num(d["training_s"] / 60, 1), num(d["training_steps_per_s"], 0),
             " / ".join(num(q, 0) for q in d["rollout_steps_per_s_quantiles"])] for d in runs]
    header = ["code", "date", "envs", "steps", "wall min", "steps/s", "evaluations", "eval min", "training min",
              "training steps/s", "rollout + update steps/s (10th / 50th / 90th pct)"]
    first = runs[0]
    cfg, ev = first["config"], first["config"]["eval"]
    lead = (f"`{first['command']}` ({cfg['n_envs']} envs, held-out evaluation every {ev['every_steps']:,} "
            "steps; each run its own `--out`), on the otherwise idle VM; envs: `dummy` in the training process, "
            "`subproc` a worker process each; the evaluations' time from the run's TensorBoard log "
            "(`benchmarks/run_wall_time.py`).")
    return _join(lead, table(header, rows), machines_line(runs))


def eval_workers_table(data: dict[str, Any]) -> str:
    """``bench_eval.py``: one training-time evaluation with 1 eval env against ``workers`` processes."""
    s, settings = data["summary"], data["settings"]
    n = settings["workers"]
    rows = [[f"{settings['episodes']} episodes ({s['steps']:,} steps)", num(s["seconds_1"][0], 1),
             num(s["seconds_n"][0], 1), _ci(s["ratio"]), "yes" if s["same_episodes"] else "**no**"]]
    header = ["evaluation", "1 env s", f"{n} workers s", "speed-up [95%]", "same episodes, bit for bit"]
    lead = (f"`benchmarks/bench_eval.py`: the `{PurePath(settings['run']).name}` run shipped that day, its held-out "
            f"evaluation, {settings['rounds']} paired rounds, {data['date'][:10]}.")
    return _join(lead, table(header, rows), machine_line(data))
