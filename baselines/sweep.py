"""Evaluation sweeps on Ray: policies x scenarios x conditions x seeds, one Ray actor task per episode.

    python -m baselines.sweep --config configs/sweeps/smoke.yaml [--address ADDR] [--out DIR] [--resume]
        [--workers N] [--no-plots]

The grid is a sweep file (:mod:`baselines.sweep_grid`). Episodes run as Ray tasks on one actor per CPU
(:mod:`baselines.sweep_pool`): a local Ray on all cores by default (``--workers N`` caps it), an existing
cluster with ``--address`` (``auto`` or ``ray://host:10001``). Ray is the optional extra ``scale``
(``pip install -e ".[scale]"``).

* ``OUT/episodes.csv`` (``--out``, default ``sweeps/<name>``): one row per finished episode, written and
  flushed the moment it finishes (columns :data:`ROW_COLUMNS`: the grid cell, the seed, the cell's
  fingerprint ``cell_hash``, ``status`` ``ok`` or ``failed`` with its ``error``, the metrics, the physics
  draws ``physics.*``), so a crash loses nothing finished. ``--resume`` keeps the rows there and runs only
  the missing episodes (failed ones included: they were recorded, they are not re-run); without it an
  existing file is an error. ``--resume`` refuses (:func:`check_resumable`) rows run with another
  definition of a cell of the same name (:func:`cell_fingerprints`: the policy spec, the scenario, the
  condition's env config, as read from their files now), rows without a fingerprint (written before there
  were any) and a file with other columns (an older version's).
* An episode that raises, kills its worker or runs past ``timeout_s`` (counted from when it starts
  running; its actor is killed and replaced) is tried once more; then it is recorded as ``failed`` with
  its error, never dropped.
* ``OUT/summary.json``: per grid cell success, break and collision rates with 95% Wilson intervals,
  distance (tracking) error, max |phi|, share of steps above 50 deg, time to goal (:mod:`baselines.sweep_summary`);
  ``OUT/plots/``: rates per cell, max |phi| and success against each randomized factor.

A tqdm bar on stderr shows episodes done, failures and the ETA. Bad input prints ``error: ...``, exits 2.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import hashlib
import json
import sys
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from tqdm import tqdm

from baselines.policy import load_controller_config
from baselines.sweep_grid import (
    CELL,
    COLUMNS,
    ConditionSpec,
    PolicySpec,
    SweepConfig,
    empty_row,
    load_sweep_config,
    run_episode,
    scenario_spec,
)
from baselines.sweep_pool import EpisodePool
from baselines.sweep_summary import markdown_table, summarize_rows
from trolley_env.config import ConfigError, config_to_dict

EPISODES_FILE = "episodes.csv"
SUMMARY_FILE = "summary.json"
TABLE_FILE = "summary.md"  #: the summary as a Markdown table (the README's robustness table)
HASH_COLUMN = "cell_hash"  #: the grid cell's fingerprint (:func:`cell_fingerprints`)
#: Columns of ``episodes.csv``: :data:`baselines.sweep_grid.COLUMNS` with :data:`HASH_COLUMN` after the cell.
ROW_COLUMNS = COLUMNS[: len(CELL)] + (HASH_COLUMN,) + COLUMNS[len(CELL) :]
#: The files of a PPO run that :func:`agents.evaluate.load_policy` reads (``agents.train_ppo``'s ``*_FILE``).
RUN_FILES = ("model.zip", "config.yaml", "env_config.yaml", "vecnormalize.pkl")
Cell = tuple[str, str, str]  #: a grid cell's (policy, scenario, condition) names


def cell_key(row: dict[str, Any]) -> tuple[str, str, str, int]:
    """The grid cell and seed of a row (read back from CSV: the seed as int)."""
    return (str(row["policy"]), str(row["scenario"]), str(row["condition"]), int(row["seed"]))


def read_rows(path: Path) -> list[dict[str, Any]]:
    """The rows of an episodes CSV (strings, empty cells as None); [] when there is none."""
    if not path.is_file():
        return []
    with path.open(newline="") as f:
        return [{k: (v if v != "" else None) for k, v in row.items()} for row in csv.DictReader(f)]


def read_header(path: Path) -> list[str]:
    """The column names of an episodes CSV; [] when there is none."""
    if not path.is_file():
        return []
    with path.open(newline="") as f:
        return next(csv.reader(f), [])


def cell_fingerprints(config: SweepConfig) -> dict[Cell, str]:
    """A stable hash (16 hex digits) of every grid cell's definition, by its (policy, scenario, condition).

    A cell's definition is what its episodes depend on but its names do not say: the policy spec, with the
    controller config it loads (reference) or the bytes of its run's :data:`RUN_FILES` (ppo); the scenario
    as loaded (a YAML file's content); the condition's env config as loaded (its content with the defaults
    filled in, not its file name). Seeds, episode count, timeout and sweep name are not in it, nor the code.
    """
    policies = {p.name: _policy_definition(p) for p in config.policies}
    scenarios = {s: _scenario_definition(s) for s in config.scenarios}
    conditions = {c.name: _condition_definition(c) for c in config.conditions}
    return {
        (p, s, c): _digest({"policy": policies[p], "scenario": scenarios[s], "condition": conditions[c]})
        for p in policies
        for s in scenarios
        for c in conditions
    }


def _policy_definition(policy: PolicySpec) -> dict[str, Any]:
    """A policy spec's fields and the content of the files it names (:func:`cell_fingerprints`)."""
    definition: dict[str, Any] = {"spec": dataclasses.asdict(policy)}
    if policy.kind == "reference":
        definition["controller"] = config_to_dict(load_controller_config(policy.controller))
    else:  # the files load_policy reads: a run folder, or a model .zip beside them
        path = Path(str(policy.run))
        folder, model = (path, path / RUN_FILES[0]) if path.is_dir() else (path.parent, path)
        files = [model] + [folder / name for name in RUN_FILES[1:]]
        definition["run"] = {f.name: hashlib.sha256(f.read_bytes()).hexdigest() if f.is_file() else None
                             for f in files}
    return definition


def _scenario_definition(scenario: str) -> dict[str, Any]:
    spec = scenario_spec(scenario)  # a Scenario (a file's content, a built-in) or RandomHalls
    return {"spec": scenario, "kind": type(spec).__name__, **config_to_dict(spec)}


def _condition_definition(condition: ConditionSpec) -> dict[str, Any]:
    return {"name": condition.name, "env_config": config_to_dict(condition.load())}


def _digest(definition: dict[str, Any]) -> str:
    text = json.dumps(definition, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def check_resumable(out: Path, header: list[str], rows: list[dict[str, Any]], hashes: dict[Cell, str]) -> None:
    """Refuse to ``--resume`` ``out`` unless its rows are this grid's cells, as they are defined now.

    ``header`` and ``rows``: its episodes CSV; ``hashes``: :func:`cell_fingerprints` of the grid. Rows of
    cells no longer in the grid are kept, unchecked (the summary lists them after the grid's).

    Raises:
        ConfigError: rows without a fingerprint, other columns, or a cell whose definition changed, named.
    """
    path = out / EPISODES_FILE
    unmarked = [r for r in rows if not r.get(HASH_COLUMN)]
    if unmarked:
        raise ConfigError(
            f"--resume {out}: {len(unmarked)} of the {len(rows)} rows of {EPISODES_FILE} have no {HASH_COLUMN} "
            f"({_cells_text(unmarked)}): they predate cell fingerprints, so whether they were run with this "
            "sweep's policies, scenarios and env configs cannot be checked. Run the sweep into another --out, "
            f"or delete {path} to rerun it"
        )
    if header != list(ROW_COLUMNS):
        missing, extra = sorted(set(ROW_COLUMNS) - set(header)), sorted(set(header) - set(ROW_COLUMNS))
        raise ConfigError(
            f"--resume {out}: the columns of {EPISODES_FILE} are not this version's (missing {missing}, "
            f"unknown {extra}, or another order), so new rows would not line up with them. Run the sweep "
            f"into another --out, or delete {path} to rerun it"
        )
    changed = [r for r in rows if hashes.get(_cell(r), r[HASH_COLUMN]) != r[HASH_COLUMN]]
    if changed:
        raise ConfigError(
            f"--resume {out}: {EPISODES_FILE} has rows of grid cells whose definition (policy spec, scenario or "
            f"condition env config) changed under the same name since they were run: {_cells_text(changed)}. "
            f"Run the sweep into another --out, or delete those cells' rows from {path} to rerun them"
        )


def _cell(row: dict[str, Any]) -> Cell:
    return (str(row["policy"]), str(row["scenario"]), str(row["condition"]))


def _cells_text(rows: list[dict[str, Any]]) -> str:
    """``policy 'a', scenario 's', condition 'c' (3 rows); ...``: the cells of ``rows``, first seen first."""
    counts: dict[Cell, int] = {}
    for row in rows:
        counts[_cell(row)] = counts.get(_cell(row), 0) + 1
    return "; ".join(f"policy {p!r}, scenario {s!r}, condition {c!r} ({n} rows)" for (p, s, c), n in counts.items())


class RowWriter:
    """Appends rows of :data:`ROW_COLUMNS` to a CSV file, flushing each one; ``fresh``: start it anew."""

    def __init__(self, path: Path, fresh: bool = False) -> None:
        new = fresh or not path.is_file() or path.stat().st_size == 0
        self._file = path.open("w" if new else "a", newline="")
        self._writer = csv.DictWriter(self._file, fieldnames=ROW_COLUMNS, restval="", extrasaction="raise")
        if new:
            self._writer.writeheader()

    def write(self, row: dict[str, Any]) -> None:
        self._writer.writerow({k: ("" if v is None else v) for k, v in row.items()})
        self._file.flush()

    def close(self) -> None:
        self._file.close()


@contextmanager
def ray_session(address: str | None, workers: int | None) -> Iterator[Any]:
    """The ``ray`` module, initialised (a local Ray, or ``address``); shut down after if this started it."""
    try:
        import ray
    except ImportError:
        raise ConfigError('baselines.sweep needs Ray: pip install -e ".[scale]"') from None
    started = not ray.is_initialized()
    if started:
        kwargs: dict[str, Any] = {"address": address} if address else {"num_cpus": workers}
        ray.init(include_dashboard=False, log_to_driver=False, **kwargs)
    try:
        yield ray
    finally:
        if started:
            ray.shutdown()


def run_sweep(
    config: SweepConfig,
    out: Path,
    resume: bool = False,
    address: str | None = None,
    workers: int | None = None,
    episode_fn: Callable[..., dict[str, Any]] = run_episode,
    progress: bool = True,
    pool: EpisodePool | None = None,
) -> dict[str, Any]:
    """Run the missing episodes of ``config`` on Ray, writing rows to ``out/episodes.csv``; the summary.

    ``episode_fn(policy_spec, scenario, condition_spec, seed) -> row`` runs one episode (tests swap it).
    ``pool``: run on these warm actors instead (Ray already up; ``address``, ``workers`` and ``episode_fn``
    are then the pool's).

    Raises:
        ConfigError: ``out`` already has rows and ``resume`` is False; ``resume`` and rows that may not be
            this grid's (:func:`check_resumable`); or Ray is not installed.
    """
    out.mkdir(parents=True, exist_ok=True)
    path = out / EPISODES_FILE
    done = read_rows(path)
    if done and not resume:
        raise ConfigError(f"--out {out}: {EPISODES_FILE} exists; pass --resume to continue it or pick another --out")
    hashes = cell_fingerprints(config)
    if done:
        check_resumable(out, read_header(path), done, hashes)
    finished = {cell_key(r) for r in done}
    todo = [c for c in config.cells() if cell_key(c) not in finished]
    writer = RowWriter(path, fresh=not done)  # a file without rows has nothing to keep, maybe an old header
    try:
        if todo and pool is not None:
            _dispatch(pool, config, todo, hashes, writer, progress)
        elif todo:
            with ray_session(address, workers) as ray:
                with EpisodePool(ray, episode_fn, int(ray.cluster_resources().get("CPU", 1))) as own:
                    _dispatch(own, config, todo, hashes, writer, progress)
    finally:
        writer.close()
    order = {cell_key(c): i for i, c in enumerate(config.cells())}  # the summary in the grid's order
    rows = sorted(read_rows(path), key=lambda r: order.get(cell_key(r), len(order)))
    summary = {"sweep": config.name, "episodes": len(rows), "cells": summarize_rows(rows)}
    (out / SUMMARY_FILE).write_text(json.dumps(summary, indent=2) + "\n")
    (out / TABLE_FILE).write_text(markdown_table(summary["cells"]) + "\n")
    return summary


def _dispatch(
    pool: EpisodePool,
    config: SweepConfig,
    todo: list[dict[str, Any]],
    hashes: dict[Cell, str],
    writer: RowWriter,
    progress: bool,
) -> None:
    """Run ``todo`` on ``pool``, writing each row (with its cell's hash) as it lands, under a progress bar."""
    failures = 0
    bar = tqdm(total=len(todo), desc=config.name, unit="ep", disable=not progress, file=sys.stderr)

    def args(cell: dict[str, Any]) -> tuple[Any, ...]:
        return config.policy(cell["policy"]), cell["scenario"], config.condition(cell["condition"]), cell["seed"]

    def record(cell: dict[str, Any], row: dict[str, Any] | None, attempts: int, error: str) -> None:
        nonlocal failures
        mark = {HASH_COLUMN: hashes[(cell["policy"], cell["scenario"], cell["condition"])]}
        if row is None:
            writer.write({**empty_row(cell), **mark, "status": "failed", "error": error, "attempts": attempts})
            failures += 1
        else:
            writer.write({**empty_row(cell), **row, **mark, "status": "ok", "attempts": attempts})
        bar.update(1)
        bar.set_postfix(failed=failures)

    try:
        pool.run(todo, args, record, config.timeout_s)
    finally:
        bar.close()


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m baselines.sweep", description=__doc__.splitlines()[0])
    parser.add_argument("--config", required=True, help="sweep YAML (configs/sweeps/*.yaml)")
    parser.add_argument("--address", help="Ray cluster address (auto, ray://host:10001); default: a local Ray")
    parser.add_argument("--out", help="output folder (default: sweeps/<name>)")
    parser.add_argument("--resume", action="store_true", help="keep OUT's rows, run only the missing episodes")
    parser.add_argument("--workers", type=int, help="local Ray: number of CPUs (default: all)")
    parser.add_argument("--no-plots", action="store_true", help="skip OUT/plots")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """The CLI; returns the exit status (0 ok, 2 bad input)."""
    args = build_parser().parse_args(argv)
    try:
        config = load_sweep_config(args.config)
        out = Path(args.out or Path("sweeps") / config.name)
        summary = run_sweep(config, out, args.resume, args.address, args.workers)
        if not args.no_plots:
            from baselines.sweep_plots import plot_sweep

            plot_sweep(read_rows(out / EPISODES_FILE), summary, out / "plots")
    except (ConfigError, OSError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(markdown_table(summary["cells"]))
    print(json.dumps({"out": str(out), "episodes": summary["episodes"]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
