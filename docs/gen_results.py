"""Write the documentation's tables of measured results from the JSON in ``benchmarks/results/``.

Every table of numbers on the site is a Markdown snippet in ``docs/results/`` that this script writes and
the pages include (``--8<-- "results/NAME.md"``, pymdownx.snippets), so a number on a page is the number a
file holds. Nothing here runs a benchmark: it reads the committed JSON (and, for the PPO runs, the
``eval_history.csv`` and ``training_time.txt`` of ``benchmarks/results/ppo_runs/``) and formats it. One
table is not a measurement: the dependency layers, read from ``tests/test_layers.py``, which checks them.

    python docs/gen_results.py            # rewrite docs/results/*.md
    python docs/gen_results.py --check    # exit 1, naming each stale snippet and its source, if any differs

``tests/test_docs.py`` runs the check in-process. After a benchmark writes new JSON, run the script and
commit the snippets with the JSON. The script uses the standard library only.
"""

from __future__ import annotations

import argparse
import ast
import csv
import json
import re
import sys
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
OUT = ROOT / "docs" / "results"

Row = Sequence[str]


# --------------------------------------------------------------------------------------------- formatting


def table(header: Row, rows: Iterable[Row]) -> str:
    """A Markdown table; ``|`` inside a cell is escaped."""

    def line(cells: Row) -> str:
        return "| " + " | ".join(str(c).replace("|", "\\|") for c in cells) + " |"

    return "\n".join([line(header), "|" + "---|" * len(header), *(line(r) for r in rows)])


def num(value: float | None, digits: int = 2, *, sign: bool = False, comma: bool = False) -> str:
    """``value`` to ``digits`` decimals (``-`` for None); ``sign`` adds ``+``, ``comma`` groups thousands."""
    if value is None:
        return "-"
    spec = ("+" if sign else "") + ("," if comma else "") + f".{digits}f"
    return format(value, spec)


def pct(rate: float | None, digits: int = 0, *, sign: bool = False) -> str:
    """A rate (0..1) as a percentage: ``0.934 -> "93%"``."""
    return "-" if rate is None else num(100 * rate, digits, sign=sign) + "%"


def span(values: Sequence[float], digits: int) -> str:
    """``"0.38"`` when all values agree at the precision, else ``"1.42-1.59"`` (low-high)."""
    lo, hi = num(min(values), digits), num(max(values), digits)
    return lo if lo == hi else f"{lo}-{hi}"


def with_measured(true: float | None, measured: float | None, digits: int) -> str:
    """``"50.8"``, or ``"50.8 (measured 53.1)"`` where the measured value differs at the shown precision."""
    text = num(true, digits)
    if true is not None and measured is not None and num(measured, digits) != text:
        text += f" (measured {num(measured, digits)})"
    return text


def machine_line(data: dict[str, Any]) -> str:
    """The JSON's ``machine`` entry as a sentence, or an empty string when it has none."""
    machine = data.get("machine") if isinstance(data, dict) else None
    if not machine:
        return ""
    parts = [str(machine.get("cpu", "")), f"{machine['cores']} cores" if "cores" in machine else "",
             f"Python {machine['python']}" if "python" in machine else "", str(machine.get("platform", ""))]
    return "Machine of this run (from the JSON): " + ", ".join(p for p in parts if p) + "."


def plural(n: int, word: str) -> str:
    """``"1 collision"``, ``"2 collisions"``."""
    return f"{n} {word}" + ("" if n == 1 else "s")


def kilo(steps: int) -> str:
    """``300000 -> "300k"``, ``1000000 -> "1M"``."""
    if steps % 1_000_000 == 0:
        return f"{steps // 1_000_000}M"
    return f"{round(steps / 1000)}k"


def load(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        message = f"gen_results: {_show(path)} is missing (a snippet of docs/results/ is built from it)"
        raise FileNotFoundError(message) from None


# ------------------------------------------------------------------------------------------------ tables

PPO_TABLE_ORDER = ("unshielded", "shielded", "randomized")


def ppo_table_files() -> list[Path]:
    """``ppo_table_*.json`` in the table's order: unshielded, shielded, randomized, then any other by name."""
    files = sorted(RESULTS.glob("ppo_table_*.json"))
    rank = {f"ppo_table_{k}.json": i for i, k in enumerate(PPO_TABLE_ORDER)}
    return sorted(files, key=lambda p: (rank.get(p.name, len(rank)), p.name))


def ppo_table(tables: Sequence[dict[str, Any]]) -> str:
    """The PPO comparison: each policy on the built-ins and on the random halls."""
    rows = []
    for data in tables:
        for entry in data["rows"]:
            first = True
            for key, stats in entry.items():
                if key == "policy":
                    continue
                shield = stats.get("intervention_rate")
                shield_text = "-" if shield is None else f"{pct(shield)[:-1]} / {pct(stats.get('cbf_rate'))[:-1]}"
                err = stats["distance_error_cm"]
                rows.append([
                    entry["policy"] if first else "",
                    f"{key}, {stats['episodes']} episodes",
                    pct(stats["success_rate"]),
                    str(stats["breaks"]),
                    str(stats["collisions"]),
                    str(stats["timeouts"]),
                    shield_text,
                    f"{num(err['mean'])} / {num(err['max'])}",
                    num(stats["phi_max_deg"], 1),
                    num(stats["time_to_goal_s"], 1),
                ])
                first = False
    header = ["policy", "scenarios", "success", "breaks", "collisions", "time-outs",
              "shield changed / CBF changed (% of steps)", "mean / max abs(L - L_ref) (cm)", "max abs(phi) (deg)",
              "time to goal (s)"]
    seeds = sorted({str(d.get("seed")) for d in tables if "seed" in d})
    notes = [f"Reset seeds from {', '.join(seeds)}." if seeds else "", machine_line(tables[0]) if tables else ""]
    return _join(table(header, rows), *notes)


def _training_time(folder: Path) -> tuple[float | None, int | None]:
    """(minutes, steps) from a run's ``training_time.txt`` ("34.56 min for 1001472 steps")."""
    path = folder / "training_time.txt"
    if not path.is_file():
        return None, None
    match = re.match(r"\s*([\d.]+) min for (\d+) steps", path.read_text())
    return (float(match.group(1)), int(match.group(2))) if match else (None, None)


def _history(folder: Path) -> list[dict[str, float]]:
    with open(folder / "eval_history.csv", newline="") as handle:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(handle)]


#: What the page cannot read from a run folder: which run shipped.
SHIPPED = {
    "ppo_shielded_seed0": "agents/pretrained/ppo_shielded",
    "ppo_shielded_randomized_seed0": "agents/pretrained/ppo_shielded_randomized",
}


def ppo_runs_table(folders: Sequence[Path]) -> str:
    """Training runs: budget, wall time, held-out success at every evaluation, breaks, the 100-hall check."""
    rows = []
    for folder in folders:
        history = _history(folder)
        minutes, steps = _training_time(folder)
        success = ", ".join(pct(h["success_rate"])[:-1] for h in history) + "%"
        breaks = [f"{pct(h['break_rate'])} at {kilo(int(h['timesteps']))}" for h in history if h["break_rate"] > 0]
        halls = "-"
        eval_file = folder / "eval_randomized_100_halls.json"
        if eval_file.is_file():
            e = load(eval_file)
            terms = e.get("terminations", {})
            n_breaks = round(e["break_rate"] * e["episodes"])
            halls = (f"{pct(e['success_rate'])} success, {plural(n_breaks, 'break')}, "
                     f"{plural(terms.get('collision', 0), 'collision')}, "
                     f"{plural(terms.get('time_limit', 0), 'time-out')}, "
                     f"max abs(phi) {num(max(e['phi_max_deg']), 1)} deg")
        name = folder.name + (f" (shipped: {SHIPPED[folder.name]})" if folder.name in SHIPPED else "")
        last = int(history[-1]["timesteps"]) if history else 0
        rows.append([
            name,
            num(steps, 0, comma=True) if steps else f"stopped after {kilo(last)}",
            "-" if minutes is None else f"{num(minutes, 1)} min",
            f"{kilo(int(history[0]['timesteps']))}..{kilo(last)}: {success}" if history else "-",
            ", ".join(breaks) or "none",
            halls,
        ])
    header = ["run", "steps", "wall time", "held-out success at each evaluation (30 halls)",
              "breaks at any evaluation", "100 randomized halls (seeds 1,000,000..)"]
    return table(header, rows)


def robustness_table(summary: dict[str, Any], policy_order: Sequence[str] = ()) -> str:
    """The robustness sweep's cells (``summary.json`` of ``trolley_env.evaluation.sweep``).

    Cells are ordered by ``policy_order`` (the sweep file's), then as the file lists them. Where a cell has
    the measured maxima (``distance_error_cm_max_measured``, ``phi_max_deg.max_measured``: newer sweeps),
    they are shown beside the plant's true value when they differ at the shown precision.
    """
    cells = list(summary["cells"])
    rank = {name: i for i, name in enumerate(policy_order)}
    first_seen = {name: i for i, name in reversed(list(enumerate(c["policy"] for c in cells)))}
    cells.sort(key=lambda c: (rank.get(c["policy"], len(rank)), first_seen[c["policy"]]))
    several_scenarios = len({c["scenario"] for c in cells}) > 1

    def rate(stats: dict[str, Any]) -> str:
        if stats.get("rate") is None:
            return "-"
        return f"{num(100 * stats['rate'], 1)}% [{num(100 * stats['low'], 1)}, {num(100 * stats['high'], 1)}]"

    rows = []
    for c in cells:
        phi = c["phi_max_deg"]
        share = c.get("phi_above_50_share")
        worst = with_measured(c.get("distance_error_cm_max"), c.get("distance_error_cm_max_measured"), 2)
        row = [c["policy"], *([c["scenario"]] if several_scenarios else []), c["condition"], str(c["episodes"]),
               rate(c["success"]), rate(c["break"]), rate(c["collision"]),
               with_measured(phi.get("max"), phi.get("max_measured"), 1), str(phi.get("episodes_above_50", "-")),
               pct(share, 3), f"{num(c.get('distance_error_cm_mean'))} / {worst}",
               num(c["time_to_goal_s"].get("mean"), 1)]
        rows.append(row)
    header = ["policy", *(["scenario"] if several_scenarios else []), "physics", "episodes", "success", "breaks",
              "collisions", "max abs(phi) (deg)", "episodes above 50 deg", "steps above 50 deg",
              "mean / max abs(L - L_ref) (cm)", "time to goal (s)"]
    failed = sum(int(c.get("failed", 0)) for c in cells)
    scenarios = ", ".join(sorted({c["scenario"] for c in cells}))
    lead = (f"Sweep `{summary.get('sweep', '?')}`: {summary.get('episodes', '?')} episodes in {len(cells)} cells "
            f"(scenario {scenarios}), {failed} failed.")
    measured = any("max_measured" in c["phi_max_deg"] or "distance_error_cm_max_measured" in c for c in cells)
    note = ("Values are the plant's true state; \"(measured X)\" is the maximum the policy saw where it differs."
            if measured else "")
    return _join(lead, table(header, rows), note)


def sweep_policy_order() -> list[str]:
    """The policies of ``configs/sweeps/robustness.yaml``, in its order (the table's row order)."""
    path = ROOT / "configs" / "sweeps" / "robustness.yaml"
    if not path.is_file():
        return []
    return re.findall(r"name:\s*([A-Za-z0-9_]+)", path.read_text().split("policies:", 1)[-1].split("scenarios:")[0])


def sweep_throughput_table(data: dict[str, Any]) -> str:
    """``bench_sweep.py``: a plain loop against the sweep on Ray, paired rounds."""
    rows = []
    for r in data["results"]:
        median = f"{pct(r['overhead_median'], 1, sign=True)} [{num(100 * r['overhead_low'], 1, sign=True)}, " \
                 f"{num(100 * r['overhead_high'], 1, sign=True)}]"
        if r["workers"] > 1:
            median += f" (speed-up {num(r['speedup'])})"
        rows.append([str(r["workers"]), num(r["plain_episodes_per_s"]), num(r["ray_episodes_per_s"]), median,
                     pct(r["overhead_pooled"], 1, sign=True), pct(r["dispatch"], 1, sign=True),
                     pct(r["worker"], 1, sign=True), num(r["ray_init_s"], 1), num(r["warmup_s"], 1),
                     str(r["episodes"])])
    header = ["workers", "plain loop (episodes/s)", "Ray (episodes/s)",
              f"Ray against the plain loop: median of {data.get('rounds', '?')} rounds [95%]", "pooled",
              "Ray's own cost", "episodes inside the actors", "Ray start (s)", "warm-up (s)", "episodes per way"]
    lead = (f"Grid `{data.get('config', '?')}`, {data.get('rounds', '?')} rounds of {data.get('block', '?')} "
            "seeds per cell.")
    return _join(lead, table(header, rows), machine_line(data))


def real_table(data: dict[str, Any]) -> str:
    """``bench_real.py``: the simulation and the real-robot env against the emulator, per scenario."""
    rows = []
    condition_rank = {"clean": 0, "faulty": 1}
    for scenario, sim in data["sim"].items():
        rows.append(_real_row(scenario, "sim", "-", sim, None))
        runs = [r for r in data["real"] if r["scenario"] == scenario]
        runs.sort(key=lambda r: (condition_rank.get(r["condition"], 2), r["condition"], r["mode"]))
        rows += [_real_row(scenario, r["mode"], r["condition"], r, r.get("delta_vs_sim")) for r in runs]
    header = ["scenario", "mode", "condition", "result", "steps", "mean / max error (cm)", "max phi (deg)",
              "d max error (cm)", "d phi (deg)"]
    lead = f"Policy: `{data['policy']}`, inside its shield." if "policy" in data else ""
    return _join(lead, table(header, rows), machine_line(data))


def _real_row(scenario: str, mode: str, condition: str, r: dict[str, Any], delta: dict[str, Any] | None) -> list[str]:
    err = r["distance_error_cm"]
    d_err = "" if delta is None else num(delta["distance_error_max_cm"], 2, sign=True)
    d_phi = "" if delta is None else num(max(abs(x) for x in delta["phi_max_deg"]), 2)
    return [scenario, mode, condition, r["termination"] or "-", str(r["steps"]),
            f"{num(err['mean'])} / {num(err['max'])}", num(max(r["phi_max_deg"]), 1), d_err, d_phi]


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
    rows = [[r["scenario"], num(r["env_steps_per_s"], 0, comma=True), str(r["physics_steps_per_env_step"]),
             num(r["raw_physics_steps_per_s"], 0, comma=True), num(r["overhead_ratio"], 1),
             f"{num(r['reset_ms_median'])} / {num(r['reset_ms_max'], 1)}", str(r["episodes"]), num(r["rss_mb"], 0)]
            for r in data["rows"]]
    header = ["scenario", "env steps/s", "physics steps / env step", "raw PyBullet steps/s",
              "raw / env physics rate", "reset ms (median / max)", "episodes", "RSS MB"]
    return _join(table(header, rows), machine_line(data))


def physics_table(data: dict[str, Any]) -> str:
    """``bench_physics.py``: the backend alone, per scenario and queue length."""
    rows = [[r["scenario"], str(r["trolleys"]), num(r["control_steps_per_s"], 0, comma=True), num(r["step_ms"], 3),
             num(r["physics_steps_per_s"], 0, comma=True), num(r["raw_physics_steps_per_s"], 0, comma=True),
             num(r["overhead_ratio"], 1), num(r["reset_us"], 0), str(r["collisions"])] for r in data["rows"]]
    header = ["scenario", "trolleys", "control steps/s", "ms per control step", "physics steps/s",
              "raw PyBullet steps/s", "raw / backend physics rate", "reset us", "collisions"]
    p = data.get("physics", {})
    lead = (f"{p.get('physics_hz')} Hz physics, {p.get('control_hz')} Hz control, {p.get('solver_iterations')} "
            f"solver iterations; RSS {num(data.get('rss_mb'), 0)} MB.") if p else ""
    return _join(lead, table(header, rows), machine_line(data))


def planner_table(data: dict[str, Any]) -> str:
    """``bench_planner.py``: planning time and path length per scenario."""
    rows = [[r["scenario"], str(r["runs"]), pct(r["success_rate"]), num(r["median_ms"], 1), num(r["max_ms"], 1),
             num(r["median_expansions"], 0), num(r["median_length_m"])] for r in data["results"]]
    header = ["scenario", "runs", "planned", "median ms", "max ms", "median expansions", "path m (median)"]
    return _join(table(header, rows), machine_line(data))


SHIELD_BREAKS = ("distance_break", "angle_break")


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


def reproducibility_table(reports: Sequence[dict[str, Any]]) -> str:
    """``bench_reproducibility.py`` reports: per comparison and policy, what changed and by how much."""
    rows = []
    for report in reports:
        for name, res in report["results"].items():
            for policy, r in res["policies"].items():
                worst = max(r["max_rel_diff"].items(), key=lambda kv: kv[1], default=("-", 0.0))
                c = r["changed"]
                rows.append([name, policy, str(r["rows"]), str(c["termination"]), str(c["success"]),
                             str(c["steps"]), "0 (bit for bit)" if worst[1] == 0 else f"{worst[1]:.1e} ({worst[0]})"])
    header = ["comparison", "policy", "episodes", "terminations changed", "successes changed", "step counts changed",
              "largest relative change of a metric (which)"]
    machines = sorted({machine_line(report) for report in reports})
    return _join(table(header, rows), "\n\n".join(machines))


def layers_table(source: str) -> str:
    """The dependency layers of ``tests/test_layers.py`` (its ``LAYERS`` and ``PEERS``), bottom up."""
    tree = ast.parse(source)
    values = {}
    for node in tree.body:
        if isinstance(node, ast.AnnAssign):
            target = node.target
        elif isinstance(node, ast.Assign):
            target = node.targets[0]
        else:
            continue
        if isinstance(target, ast.Name) and target.id in ("LAYERS", "PEERS") and node.value is not None:
            values[target.id] = ast.literal_eval(node.value)
    peers = set(values.get("PEERS", ()))
    rows = []
    for index, prefixes in enumerate(values["LAYERS"]):
        note = " (peers: neither imports the other)" if peers and peers <= set(prefixes) else ""
        rows.append([str(index), ", ".join(f"`{p}`" for p in prefixes) + note])
    return table(["layer", "modules (a name covers its submodules; the longest match wins)"], rows)


# ------------------------------------------------------------------------------------------------ driver


@dataclass(frozen=True)
class Snippet:
    """One generated file: its name under ``docs/results/``, its sources and how it is built."""

    name: str
    sources: tuple[str, ...]  # paths relative to the repository root
    build: Callable[[], str]


def _join(*parts: str) -> str:
    return "\n\n".join(p for p in parts if p)


def _runs(*names: str) -> list[Path]:
    return [RESULTS / "ppo_runs" / n for n in names if (RESULTS / "ppo_runs" / n).is_dir()]


NOMINAL_RUNS = ("ppo_shielded_seed0", "ppo_shielded_seed1", "ppo_shielded_seed2", "ppo_seed0", "ppo_seed1",
                "ppo_seed2", "attempt1_ppo_shielded_seed0", "attempt2_reward_v2_seed0")
RANDOMIZED_RUNS = ("ppo_shielded_randomized_seed0", "ppo_shielded_randomized_seed1",
                   "ppo_shielded_randomized_seed2", "attempt3_randomized_paper_clf_seed0")


def snippets() -> list[Snippet]:
    """Every generated file, with the JSON it comes from."""
    r = "benchmarks/results/"

    def closed() -> Any:
        return load(RESULTS / "closed_loop.json")

    return [
        Snippet("ppo_table.md", tuple(str(p.relative_to(ROOT)) for p in ppo_table_files()),
                lambda: ppo_table([load(p) for p in ppo_table_files()])),
        Snippet("ppo_runs_nominal.md", (r + "ppo_runs/",), lambda: ppo_runs_table(_runs(*NOMINAL_RUNS))),
        Snippet("ppo_runs_randomized.md", (r + "ppo_runs/",), lambda: ppo_runs_table(_runs(*RANDOMIZED_RUNS))),
        Snippet("robustness.md", (r + "sweep_robustness/summary.json", "configs/sweeps/robustness.yaml"),
                lambda: robustness_table(load(RESULTS / "sweep_robustness" / "summary.json"), sweep_policy_order())),
        Snippet("sweep_throughput.md", (r + "sweep.json",),
                lambda: sweep_throughput_table(load(RESULTS / "sweep.json"))),
        Snippet("real_reference.md", (r + "real_reference.json",),
                lambda: real_table(load(RESULTS / "real_reference.json"))),
        Snippet("real_ppo_shielded.md", (r + "real_ppo_shielded.json",),
                lambda: real_table(load(RESULTS / "real_ppo_shielded.json"))),
        Snippet("real_ppo_shielded_randomized.md", (r + "real_ppo_shielded_randomized.json",),
                lambda: real_table(load(RESULTS / "real_ppo_shielded_randomized.json"))),
        Snippet("closed_loop.md", (r + "closed_loop.json",), lambda: closed_loop_table(closed())),
        Snippet("closed_loop_all.md", (r + "closed_loop.json",), lambda: closed_loop_all_table(closed())),
        Snippet("ablations.md", (r + "closed_loop.json",), lambda: ablation_table(closed())),
        Snippet("modules.md", (r + "mpc.json", r + "safety.json"),
                lambda: modules_table(load(RESULTS / "mpc.json"), load(RESULTS / "safety.json"))),
        Snippet("certify_stages.md", (r + "safety.json",), lambda: certify_stages_table(load(RESULTS / "safety.json"))),
        Snippet("env.md", (r + "env.json",), lambda: env_table(load(RESULTS / "env.json"))),
        Snippet("physics.md", (r + "physics.json",), lambda: physics_table(load(RESULTS / "physics.json"))),
        Snippet("planner.md", (r + "planner.json",), lambda: planner_table(load(RESULTS / "planner.json"))),
        Snippet("shield.md", (r + "shield.json",), lambda: shield_table(load(RESULTS / "shield.json"))),
        Snippet("reproducibility.md", (r + "reproducibility_kernels.json", r + "reproducibility_cpus.json"),
                lambda: reproducibility_table([load(RESULTS / "reproducibility_kernels.json"),
                                               load(RESULTS / "reproducibility_cpus.json")])),
        Snippet("layers.md", ("tests/test_layers.py",),
                lambda: layers_table((ROOT / "tests" / "test_layers.py").read_text())),
    ]


def render(snippet: Snippet) -> str:
    """The file's full text: a do-not-edit note naming its sources, then the tables."""
    sources = ", ".join(snippet.sources)
    note = f"<!-- generated by docs/gen_results.py from {sources}: do not edit, rerun the script -->"
    return f"{note}\n\n{snippet.build().rstrip()}\n"


def _show(path: Path) -> str:
    """``path`` relative to the repository root when it lies inside it."""
    try:
        return str(path.relative_to(ROOT))
    except ValueError:
        return str(path)


def stale(out: Path = OUT) -> list[str]:
    """A message per generated file in ``out`` that is missing or differs from what the sources give."""
    problems = []
    for snippet in snippets():
        path = out / snippet.name
        try:
            text = render(snippet)
        except (OSError, KeyError, ValueError, TypeError) as err:
            problems.append(f"cannot build {_show(path)} from {', '.join(snippet.sources)}: {err!r}")
            continue
        if not path.is_file():
            problems.append(f"missing: {_show(path)} (from {', '.join(snippet.sources)})")
        elif path.read_text() != text:
            problems.append(f"stale: {_show(path)} differs from what {', '.join(snippet.sources)} give")
    known = {s.name for s in snippets()}
    problems += [f"unknown: {_show(p)} is not generated by docs/gen_results.py"
                 for p in sorted(out.glob("*.md")) if p.name not in known]
    return problems


def write(out: Path = OUT) -> list[Path]:
    """Write every generated file; returns the ones that changed."""
    out.mkdir(parents=True, exist_ok=True)
    changed = []
    for snippet in snippets():
        path, text = out / snippet.name, render(snippet)
        if not path.is_file() or path.read_text() != text:
            path.write_text(text)
            changed.append(path)
    return changed


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python docs/gen_results.py", description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="exit 1 if a generated file is stale, write nothing")
    args = parser.parse_args(argv)
    if args.check:
        problems = stale()
        for message in problems:
            print(message, file=sys.stderr)
        if problems:
            print("run: python docs/gen_results.py", file=sys.stderr)
            return 1
        print(f"docs/results: {len(snippets())} files up to date")
        return 0
    changed = write()
    for path in changed:
        print(f"wrote {_show(path)}")
    print(f"docs/results: {len(snippets())} files, {len(changed)} changed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
