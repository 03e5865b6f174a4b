"""The tables of ``docs/gen_results.py``: formatting, and one builder per kind of result JSON.

Each builder takes the parsed JSON (or what it needs of it) and returns Markdown; nothing here reads a
benchmark's output except through :func:`load`. Standard library only.
"""

from __future__ import annotations

import ast
import json
import re
from collections.abc import Callable, Iterable, Sequence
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


MACHINE_PREFIX = "Machine of this run (from the JSON): "


def machine_line(data: dict[str, Any]) -> str:
    """The JSON's ``machine`` entry as a sentence, or an empty string when it has none."""
    machine = data.get("machine") if isinstance(data, dict) else None
    if not machine:
        return ""
    parts = [str(machine.get("cpu", "")), f"{machine['cores']} cores" if "cores" in machine else "",
             f"Python {machine['python']}" if "python" in machine else "", str(machine.get("platform", ""))]
    date = f", measured {data['date'][:10]}" if isinstance(data.get("date"), str) else ""
    return MACHINE_PREFIX + ", ".join(p for p in parts if p) + date + "."


def machines_line(reports: Sequence[dict[str, Any]]) -> str:
    """:func:`machine_line` for a table whose rows come from ``reports``, one row each: the one machine, or each
    machine with the rows measured on it."""
    lines = [machine_line(r) for r in reports]
    distinct = sorted(set(lines) - {""})
    if len(distinct) <= 1:
        return distinct[0] if distinct else ""
    parts = []
    for line in distinct:
        rows = [str(i + 1) for i, x in enumerate(lines) if x == line]
        parts.append(f"{line[len(MACHINE_PREFIX):-1]} ({'rows' if len(rows) > 1 else 'row'} {', '.join(rows)})")
    return "Machines of these runs (from the JSON): " + "; ".join(parts) + "."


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


def readme_headline(summary: dict[str, Any], policy_order: Sequence[str], reports: Sequence[dict[str, Any]]) -> str:
    """The README's first results table: per policy, the robustness sweep's nominal / randomized cells (success,
    breaks and the worst of the plant's state over 1000 halls each) and, for a PPO config, its independent seeds
    in their training world (the IQM of held-out success with its interval, the breaks of all seeds)."""
    cells: dict[str, dict[str, dict[str, Any]]] = {}
    for c in ordered_cells(summary, policy_order):
        cells.setdefault(c["policy"], {})[c["condition"]] = c
    seeds = {data["label"]: data["worlds"]["own"] for data in reports}

    def both(policy: str, value: Callable[[dict[str, Any]], str]) -> str:
        worlds = cells.get(policy, {})
        return " / ".join(value(worlds[w]) if w in worlds else "-" for w in ("nominal", "randomized"))

    rows = []
    for policy in [*cells, *(label for label in seeds if label not in cells)]:
        study = seeds.get(policy)
        if study is None:
            seed_cell = "-"
        else:
            ok = study["iqm"]["random halls"]["success_rate"]
            breaks = sum(r["random halls"]["breaks"] for r in study["seeds"])
            seed_cell = (f"{pct(ok['iqm'])} [{pct(ok['low'])}, {pct(ok['high'])}], {breaks} breaks "
                         f"({len(study['seeds'])} seeds)")
        rows.append([policy, both(policy, lambda c: f"{num(100 * c['success']['rate'], 1)}%"),
                     both(policy, lambda c: f"{num(100 * c['break']['rate'], 1)}%"),
                     both(policy, lambda c: num(c["phi_max_deg"].get("max"), 1)),
                     both(policy, lambda c: num(c.get("distance_error_cm_max"), 2)),
                     both(policy, lambda c: num(c["time_to_goal_s"].get("mean"), 1)), seed_cell])
    return table(["policy", "success, nominal / randomized", "breaks", "max abs(phi) (deg)",
                  "max abs(L - L_ref) (cm)", "time to goal (s)", "independent seeds: held-out success (IQM [95%])"],
                 rows)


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
    # each report's machine, naming its comparisons: the reports ran on different days (and VMs)
    machines = [f"{machine_line(r)[len(MACHINE_PREFIX):-1]} ({', '.join(r['results'])})"
                for r in reports if machine_line(r)]
    note = "Machines of these runs (from the JSON): " + "; ".join(machines) + "." if machines else ""
    return _join(table(header, rows), note)



#: the metrics of the perturbation table, with the tolerance ``tests/test_reproduce.py`` holds them to
PERTURBED_METRICS = (("distance_error_cm_mean", "cm"), ("distance_error_cm_max", "cm"), ("phi_max_deg", "deg"),
                     ("intervention_rate", ""))


def perturbation_table(data: dict[str, Any]) -> str:
    """``bench_perturbation.py``: per policy and world, what 1-4 float32 ulps on the PPO action moved."""
    rows = []
    for cell in data["cells"]:
        summary = cell["summary"]  # the script's own summary of the cell's episodes
        worst = [summary["max_abs_diff"][m][0] for m, _ in PERTURBED_METRICS]  # [difference, seed]
        rows.append([cell["policy"], cell["world"], str(summary["episodes"]), str(summary["changed"]),
                     str(summary["outcome_flips"]), str(summary["max_abs_step_diff"]),
                     *[f"{w:.1e}" for w in worst], str(summary["outside_tolerance"])])
    header = ["policy", "world", "episodes", "moved", "outcomes changed", "largest step difference",
              *[f"largest change of {m} ({u})" if u else f"largest change of {m}" for m, u in PERTURBED_METRICS],
              "rows outside the test's tolerances"]
    s = data["settings"]
    lead = (f"Each PPO action entry times 1 + e, |e| uniform in {num(s['ulps'][0], 0)}-{num(s['ulps'][1], 0)} "
            f"float32 ulps (random sign), against the same episode as shipped; {s['episodes']} random halls per "
            f"row from the robustness sweep's seeds.")
    return _join(lead, table(header, rows), machine_line(data))

def old_timeouts_table(data: dict[str, Any]) -> str:
    """``bench_old_timeouts.py``: the direct-action randomized run's nominal-physics time-outs, replayed in
    their revision, by what the last steps of each show."""
    s, n = data["summary"], data["summary"]["episodes"]
    q1, median, q3 = s["phi_end_deg_quartiles"]
    rows = [
        ["replayed to the sweep row's step and time-out", f"{s['same_steps']} of {n}"],
        ["standing still (under 1 cm of progress in the last 100 steps)", f"{s['standing_still']} of {n}"],
        ["the policy's own speed command, median (of v_max)", pct(s["policy_speed_median"], 1)],
        ["the certified speed the robots got, median (m/s)", num(s["applied_speed_mps_median"], 3)],
        ["larger steering angle at the end, quartiles (deg)", f"{num(q1, 1)} / {num(median, 1)} / {num(q3, 1)}"],
        ["at the CBF's boundary at the end (>= 48 deg)", f"{s['at_the_boundary']} of {n}"],
        ["CBF active on most of the last 100 steps", f"{s['cbf_active_most_steps']} of {n}"],
        ["reached 48 deg at some point (the sweep's maximum)", f"{s['phi_max_ever_48']} of {n}"],
    ]
    tree = data["tree"]
    lead = (f"The {n} time-outs at nominal physics of the direct-action randomized PPO run in the robustness sweep "
            f"of {tree['commit'][:7]}, replayed in that revision's source tree, summarised over the last "
            f"{data['window_steps']} control steps of each.")
    return _join(lead, table(["", "time-outs"], rows), machine_line(data))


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
