"""The PPO tables of ``docs/gen_results.py``: every policy on the same held-out episodes, the training runs,
and the independent seeds of each config (``benchmarks/bench_ppo_seeds.py``). The standard library, and the
package's own interval (:func:`trolley_env.evaluation.stats.wilson`, scipy's) for the seeds' pooled episodes."""

from __future__ import annotations

import csv
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from trolley_env.evaluation.stats import wilson

from result_tables import RESULTS, _join, kilo, load, machine_line, num, pct, plural, table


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


def _evaluations(history: Sequence[dict[str, float]]) -> str:
    """The held-out success at every evaluation of a run's history: ``"100k..300k: 97, 93, 97%"``."""
    success = ", ".join(pct(h["success_rate"])[:-1] for h in history) + "%"
    return f"{kilo(int(history[0]['timesteps']))}..{kilo(int(history[-1]['timesteps']))}: {success}"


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
            _evaluations(history) if history else "-",
            ", ".join(breaks) or "none",
            halls,
        ])
    header = ["run", "steps", "wall time", "held-out success at each evaluation (30 halls)",
              "breaks at any evaluation", "100 randomized halls (seeds 1,000,000..)"]
    return table(header, rows)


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
                    num(r.get("time_to_goal_s"), 1), num(r.get("phi_max_deg"), 1),
                    num(r["distance_error_cm"]["mean"], 3), changed]
        return out

    header = ["world", "run"] + [f"{label}: {col}" for label in sets
                                 for col in ("success", "breaks / collisions / time-outs", "time to goal (s)",
                                             "max abs(phi) (deg)", "mean abs(L - L_ref) (cm)", "shield changed")]
    parts = []
    for world, w in data["worlds"].items():
        rows = [[world, Path(r["run"]).name, *cells(r)] for r in w["seeds"]]
        iqm_cells = []
        for label in sets:
            i = w["iqm"][label]
            rates = [i[k] for k in ("success_rate", "break_rate", "collision_rate", "timeout_rate")]
            shown = [f"{pct(r['iqm'])} [{pct(r['low'])}, {pct(r['high'])}]" for r in rates]
            iqm_cells += [shown[0], " / ".join(shown[1:]), "-", "-", "-", "-"]
        rows.append([world, f"IQM of {len(w['seeds'])} seeds [95% bootstrap]", *iqm_cells])
        rows.append([world, f"{len(w['seeds'])} seeds' episodes pooled [95% Wilson]", *_pooled_cells(w["seeds"], sets)])
        rows.append([world, "reference stack, same episodes", *cells(w["reference"])])
        if "tracker" in w:
            where = "in the shield" if shield else "no shield"
            rows.append([world, f"pursuit tracker alone ({where}), same episodes", *cells(w["tracker"])])
        parts.append(table(header, rows))
    episodes = {label: data["worlds"][next(iter(data["worlds"]))]["seeds"][0][label]["episodes"] for label in sets}
    lead = (f"`{data['label']}`: {len(next(iter(data['worlds'].values()))['seeds'])} independent seeds, "
            f"{episodes['built-ins']} built-in and {episodes['random halls']} random-hall episodes each, "
            f"reset seeds from {data['seed']:,} (no training worker, training-time evaluation or design choice used "
            "them). "
            "Worlds: `own` is the run's training world, `nominal` the same with its randomization off.")
    return _join(lead, *parts, machine_line(data))


def _pooled_cells(seeds: Sequence[dict[str, Any]], sets: Sequence[str]) -> list[str]:
    """The seeds' episodes of each set pooled: successes of all episodes with the Wilson 95% interval (it bounds
    the rate where the seeds' bootstrap, every seed alike, has no width), and the summed ends."""
    out = []
    for label in sets:
        episodes = sum(r[label]["episodes"] for r in seeds)
        successes = sum(round(r[label]["success_rate"] * r[label]["episodes"]) for r in seeds)
        interval = wilson(successes, episodes)
        ends = " / ".join(str(sum(r[label][k] for r in seeds)) for k in ("breaks", "collisions", "timeouts"))
        out += [f"{successes} of {episodes}: {pct(interval['rate'])} [{pct(interval['low'])}, {pct(interval['high'])}]",
                ends, "-", "-", "-", "-"]
    return out


#: Issue 17's attempts before the shipped config, in order: what each changed (the page cannot read that from
#: a run folder; every number of the table comes from the folder's files).
ATTEMPTS = {
    "attempt4_direct_clearance_correction_seed7": "direct action, plus the clearance probes and the shield's "
    "last correction in the observation",
    "attempt5_residual_pilot_seed7": "residual, scale 0.5, a tracker that stopped while its targets were behind",
    "attempt6_residual_scale05_seed0": "the same at seed 0",
    "attempt7_path_targets_seed0": "residual, scale 0.3, a tracker that never stops, its targets on the path",
}


def _halls(path: Path) -> str:
    """An evaluation JSON's random halls (``{"result": {...}}`` or the result itself): success, breaks,
    collisions, time-outs; empty without the file."""
    if not path.is_file():
        return ""
    data = load(path)
    r = data.get("result", data)["random halls"]
    return (f"{pct(r['success_rate'])} of {r['episodes']} ({plural(r['breaks'], 'break')}, "
            f"{plural(r['collisions'], 'collision')}, {plural(r['timeouts'], 'time-out')})")


def ppo_attempts_table(folders: Sequence[Path], shipped: dict[str, Any]) -> str:
    """Issue 17's attempts (:data:`ATTEMPTS`), each from its run folder: its worker seed, budget, held-out
    success at every training-time evaluation, the last evaluation's failures and, where evaluated, the 100
    held-out halls with the tracker alone on them; then the shipped config's five seeds (``shipped``: its
    ``bench_ppo_seeds.py`` JSON)."""
    rows = []
    for folder in folders:
        history = _history(folder)
        last = history[-1]
        minutes, steps = _training_time(folder)
        workers = load(folder / "worker_seeds.json") if (folder / "worker_seeds.json").is_file() else []
        failures = (f"{pct(last['collision_rate'])} collisions, {pct(last['timeout_rate'])} time-outs, "
                    f"{pct(last['break_rate'])} breaks")
        halls = _halls(folder / "heldout_own.json")
        tracker = _halls(folder / "tracker_alone_own.json")
        rows.append([
            folder.name, ATTEMPTS[folder.name], f"{workers[0]}..{workers[-1]}" if workers else "-",
            (f"{kilo(steps)}, {num(minutes, 1)} min" if steps and minutes is not None
             else f"stopped after {kilo(int(last['timesteps']))}"),
            _evaluations(history),
            failures,
            (halls + (f"; the tracker alone {tracker}" if tracker else "")) or "-",
        ])
    runs = shipped["worlds"]["own"]["seeds"]
    per_seed = ", ".join(pct(r["random halls"]["success_rate"])[:-1] for r in runs) + "%"
    breaks = sum(r[s]["breaks"] for r in runs for s in ("built-ins", "random halls"))
    rows.append([
        "shipped config (`five_seeds/`)", "residual, scale 0.3, the tangent targets",
        "seeds " + ", ".join(Path(r["run"]).name.rsplit("seed", 1)[-1] for r in runs), "the seeds' table", "-", "-",
        f"seeds' random halls (from {shipped['seed']:,}): {per_seed}; {plural(breaks, 'break')}",
    ])
    header = ["run", "what changed", "worker seeds", "steps, wall time", "held-out success at each evaluation (30 halls)",
              "at the last evaluation", "100 held-out halls (seeds 1,000,000..)"]
    return table(header, rows)


#: The shipped runs under ``agents/pretrained/`` and where to use each (not a measurement).
PRETRAINED = {
    "ppo_shielded": "in the simulation",
    "ppo_shielded_randomized": "where the world is imperfect, and on the robots",
    "ppo_unshielded": "for comparison",
}


def pretrained_table(folders: Sequence[Path]) -> str:
    """The shipped runs: the command's config and seed (``command.txt``), the budget and wall time
    (``training_time.txt``), the held-out success at the run's last training-time evaluation."""
    rows = []
    for folder in folders:
        command = (folder / "command.txt").read_text()
        config, seed = re.search(r"--config (\S+)", command), re.search(r"--seed (\d+)", command)
        minutes, steps = _training_time(folder)
        last = _history(folder)[-1]
        rows.append([
            f"`agents/pretrained/{folder.name}`",
            f"`{config.group(1) if config else '?'}`, seed {seed.group(1) if seed else '?'}",
            f"{num(steps, 0, comma=True)} steps in {num(minutes, 1)} min" if steps and minutes is not None else "-",
            f"{pct(last['success_rate'])} at {kilo(int(last['timesteps']))}",
            PRETRAINED.get(folder.name, "-"),
        ])
    header = ["run", "trained", "budget, wall time", "held-out success at its last evaluation (30 halls)", "use it"]
    return table(header, rows)


def ppo_vs_tracker_table(reports: Sequence[dict[str, Any]]) -> str:
    """What PPO adds to its base: per config (``bench_ppo_seeds.py`` JSON, its training world), the pursuit
    tracker alone (the residual env with a zero action) and the range over the seeds, on the same held-out halls."""

    def span(values: Sequence[float], digits: int) -> str:
        low, high = num(min(values), digits), num(max(values), digits)
        return low if low == high else f"{low}-{high}"

    rows = []
    for data in reports:
        world = data["worlds"]["own"]
        if "tracker" not in world:
            continue
        seeds = [s["random halls"] for s in world["seeds"]]
        base = world["tracker"]["random halls"]
        for run, r in (("tracker alone", [base]), (f"PPO, {len(seeds)} seeds", seeds)):
            rows.append([data["label"], run, span([x["success_rate"] * 100 for x in r], 0) + "%",
                         span([x["breaks"] for x in r], 0),
                         span([x["distance_error_cm"]["mean"] for x in r], 3),
                         span([x["time_to_goal_s"] for x in r], 1)])
    # a run that fails halls has its time to goal over fewer (and perhaps easier) ones: the header says so
    return table(["config", "policy", "success", "breaks", "mean abs(L - L_ref) (cm)",
                  "time to goal (s), over the halls it reached"], rows)


def _rerun_outcome(world: str, h: dict[str, Any]) -> str:
    """One world's held-out outcome of a rerun row: success per set and the breaks, the committed run's too
    where the evaluations differ."""

    def text(i: int) -> str:
        sets = h["headline"]
        rates = ", ".join(f"{name} {pct(figures['success_rate'][i])}" for name, figures in sets.items())
        return f"{rates}, {plural(sum(f['breaks'][i] for f in sets.values()), 'break')}"

    return f"{world}: {text(0)}" + ("" if h["equal"] else f" (committed: {text(1)})")


def rerun_table(data: dict[str, Any], order: Sequence[str] = ()) -> str:
    """``benchmarks/compare_runs.py``: a retrained study's runs against the committed ones, one row each, the
    configs named in ``order`` first (each run folder is ``CONFIG_seedK``)."""
    rank = {name: i for i, name in enumerate(order)}

    def key(row: dict[str, Any]) -> tuple[int, str]:
        config, _, seed = row["run"].rpartition("_seed")
        return rank.get(config, len(rank)), f"{config}_{int(seed):06d}" if seed.isdigit() else row["run"]

    rows = []
    for r in sorted(data["rows"], key=key):
        w, history, held = r["weights"], r["history"]["differ"], r["heldout"]
        rows.append([
            f"`{r['run']}`",
            "-" if w is None else ("equal" if w["equal"] else f"up to {num(w['max_abs_diff'], 2)} apart"),
            "every column equal" if not history else "all but " + ", ".join(history),
            f"{sum(h['equal'] for h in held.values())} of {len(held)}" if held else "not evaluated",
            "; ".join(_rerun_outcome(file.split("_")[1], h) for file, h in held.items()) or "-",  # heldout_WORLD_*
            r["training_time"].split(" for ")[0],
        ])
    header = ["run", "policy weights", "training-time evaluations equal (eval_history.csv)",
              "held-out evaluations equal to the last digit", "held-out success and breaks", "training time"]
    return _join(table(header, rows), machine_line(data))
