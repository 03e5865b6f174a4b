"""The tables of ``docs/gen_results.py``: formatting, and one builder per kind of result JSON.

Each builder takes the parsed JSON (or what it needs of it) and returns Markdown; nothing here reads a
benchmark's output except through :func:`load`. Standard library only.
"""

from __future__ import annotations

import ast
import csv
import json
import re
from collections.abc import Iterable, Sequence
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


#: What the page cannot read from a run folder: which of the earlier (direct-action) runs shipped, until
#: seed 0 of the residual configs replaced them on 2026-12-18.
SHIPPED = {
    "ppo_shielded_seed0": "agents/pretrained/ppo_shielded until 2026-12-18",
    "ppo_shielded_randomized_seed0": "agents/pretrained/ppo_shielded_randomized until 2026-12-18",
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


def ordered_cells(summary: dict[str, Any], policy_order: Sequence[str] = ()) -> list[dict[str, Any]]:
    """A sweep summary's cells ordered by ``policy_order`` (the sweep file's), then as the file lists them."""
    cells = list(summary["cells"])
    rank = {name: i for i, name in enumerate(policy_order)}
    first_seen = {name: i for i, name in reversed(list(enumerate(c["policy"] for c in cells)))}
    return sorted(cells, key=lambda c: (rank.get(c["policy"], len(rank)), first_seen[c["policy"]]))


def robustness_table(summary: dict[str, Any], policy_order: Sequence[str] = ()) -> str:
    """The robustness sweep's cells (``summary.json`` of ``trolley_env.evaluation.sweep``).

    Cells are ordered by ``policy_order`` (the sweep file's), then as the file lists them. Where a cell has
    the measured maxima (``distance_error_cm_max_measured``, ``phi_max_deg.max_measured``: newer sweeps),
    they are shown beside the plant's true value when they differ at the shown precision.
    """
    cells = ordered_cells(summary, policy_order)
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


def ppo_seeds_table(data: dict[str, Any], shield: bool = True) -> str:
    """One config's independent seeds (``benchmarks/bench_ppo_seeds.py`` JSON): per world, a row per seed,
    the IQM over the seeds with its bootstrap 95% interval, and the reference stack on the same episodes."""
    sets = ("built-ins", "random halls")

    def cells(row: dict[str, Any]) -> list[str]:
        out = []
        for label in sets:
            r = row[label]
            changed = pct(r["intervention_rate"]) if r.get("intervention_rate") is not None else "-"
            out += [pct(r["success_rate"]), f"{r['breaks']} / {r['collisions']} / {r['timeouts']}",
                    num(r.get("time_to_goal_s"), 1), num(r.get("phi_max_deg"), 1), changed]
        return out

    header = ["world", "run"] + [f"{label}: {col}" for label in sets
                                 for col in ("success", "breaks / collisions / time-outs", "time to goal (s)",
                                             "max abs(phi) (deg)", "shield changed")]
    parts = []
    for world, w in data["worlds"].items():
        rows = [[world, Path(r["run"]).name, *cells(r)] for r in w["seeds"]]
        iqm_cells = []
        for label in sets:
            i = w["iqm"][label]
            ok, bad = i["success_rate"], [i[k]["iqm"] for k in ("break_rate", "collision_rate", "timeout_rate")]
            iqm_cells += [f"{pct(ok['iqm'])} [{pct(ok['low'])}, {pct(ok['high'])}]",
                          " / ".join(pct(v) for v in bad), "-", "-", "-"]
        rows.append([world, f"IQM of {len(w['seeds'])} seeds [95% bootstrap]", *iqm_cells])
        rows.append([world, "reference stack, same episodes", *cells(w["reference"])])
        if "tracker" in w:
            where = "in the shield" if shield else "no shield"
            rows.append([world, f"pursuit tracker alone ({where}), same episodes", *cells(w["tracker"])])
        parts.append(table(header, rows))
    episodes = {label: data["worlds"][next(iter(data["worlds"]))]["seeds"][0][label]["episodes"] for label in sets}
    lead = (f"`{data['label']}`: {len(next(iter(data['worlds'].values()))['seeds'])} independent seeds, "
            f"{episodes['built-ins']} built-in and {episodes['random halls']} random-hall episodes each, "
            f"reset seeds from {data['seed']:,} (no training worker or training-time evaluation used them). "
            "Worlds: `own` is the run's training world, `nominal` the same with its randomization off.")
    return _join(lead, *parts, machine_line(data))


def readme_seeds(reports: Sequence[dict[str, Any]]) -> str:
    """The README's PPO line per config and world: the IQM of held-out success over the seeds on the random
    halls, the breaks of all seeds, time to goal against the tracker alone and the reference stack."""
    rows = []
    for data in reports:
        for world, w in data["worlds"].items():
            halls = [r["random halls"] for r in w["seeds"]]
            ok = w["iqm"]["random halls"]["success_rate"]
            tracker = w.get("tracker", {}).get("random halls", {}).get("time_to_goal_s")
            shown = {"own": "its training world", "nominal": "nominal physics"}.get(world, world)
            rows.append([f"`{data['label']}`", shown, str(len(halls)),
                         f"{pct(ok['iqm'])} [{pct(ok['low'])}, {pct(ok['high'])}]", str(sum(r["breaks"] for r in halls)),
                         f"{span([r['time_to_goal_s'] for r in halls], 1)} / {num(tracker, 1)} / "
                         f"{num(w['reference']['random halls']['time_to_goal_s'], 1)}"])
    return table(["PPO config", "world", "seeds", "success on 100 held-out halls (IQM [95%])", "breaks",
                  "time to goal (s): PPO / tracker alone / reference"], rows)


def readme_results(summary: dict[str, Any], policy_order: Sequence[str]) -> str:
    """The README's robustness table: per policy and physics, success, breaks and the worst of the plant's state."""
    rows = [[c["policy"], c["condition"], f"{num(100 * c['success']['rate'], 1)}%",
             f"{num(100 * c['break']['rate'], 1)}%", num(c["phi_max_deg"].get("max"), 1),
             num(c.get("distance_error_cm_max"), 2), num(c["time_to_goal_s"].get("mean"), 1)] for c in ordered_cells(summary, policy_order)]
    return table(["policy", "physics", "success", "breaks", "max abs(phi) (deg)", "max abs(L - L_ref) (cm)",
                  "time to goal (s)"], rows)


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


def _join(*parts: str) -> str:
    return "\n\n".join(p for p in parts if p)


def _show(path: Path) -> str:
    """``path`` relative to the repository root when it lies inside it."""
    try:
        return str(path.relative_to(ROOT))
    except ValueError:
        return str(path)
