"""A sweep's rows on disk: ``episodes.csv`` read and written row by row, and the fingerprints of its cells.

``--resume`` keeps the rows there and runs only the missing episodes (``--retry-failed``: the failed ones
too, :func:`drop_failed_rows`), and refuses
(:func:`check_resumable`) rows run with another definition of a cell of the same name
(:func:`cell_fingerprints`), rows without a fingerprint (written before there were any) and a file with
other columns (an older version's).
"""

from __future__ import annotations

import csv
import fcntl
import hashlib
import io
import json
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from trolley_env.config import SPEED_ONLY_FIELDS, ConfigError, config_to_dict
from trolley_env.evaluation.policy import definition_files
from trolley_env.evaluation.sweep.grid import CELL, COLUMNS, ConditionSpec, PolicySpec, SweepConfig, scenario_spec
from trolley_env.files import write_text_whole
from trolley_env.strict import default_config_file

EPISODES_FILE = "episodes.csv"
SUMMARY_FILE = "summary.json"
TABLE_FILE = "summary.md"  #: the summary as a Markdown table (what the CLI prints)
LOCK_FILE = ".sweep.lock"  #: held while a sweep writes into its folder (:func:`sweep_lock`)
HASH_COLUMN = "cell_hash"  #: the grid cell's fingerprint (:func:`cell_fingerprints`)
#: Columns of ``episodes.csv``: :data:`trolley_env.evaluation.sweep.grid.COLUMNS` with :data:`HASH_COLUMN` after the cell.
ROW_COLUMNS = COLUMNS[: len(CELL)] + (HASH_COLUMN,) + COLUMNS[len(CELL) :]
Cell = tuple[str, str, str]  #: a grid cell's (policy, scenario, condition) names
#: The packaged YAML that policies lay their settings over (``configs/``): the reference controller's
#: ``controller.yaml`` and the shield's ``shield.yaml`` (a PPO run's shield section overrides its keys); the
#: env's ``env.yaml`` is in each condition's config as loaded
POLICY_DEFAULTS = ("controller.yaml", "shield.yaml")


def cell_key(row: dict[str, Any]) -> tuple[str, str, str, int]:
    """The grid cell and seed of a row (read back from CSV: the seed as int)."""
    return (str(row["policy"]), str(row["scenario"]), str(row["condition"]), int(row["seed"]))


def read_rows(path: Path) -> list[dict[str, Any]]:
    """The rows of an episodes CSV (strings, empty cells as None); [] when there is none.

    Raises:
        ConfigError: a row has another number of fields than the header (a damaged file), its lines named.
    """
    if not path.is_file():
        return []
    with path.open(newline="") as f:
        lines = list(csv.reader(f))
    if not lines:
        return []
    header, body = lines[0], lines[1:]
    damaged = [str(i + 2) for i, line in enumerate(body) if len(line) != len(header)]
    if damaged:
        raise ConfigError(f"{path}: line(s) {', '.join(damaged[:10])} have not the {len(header)} fields of its "
                          "header: the file is damaged; delete those lines to run their episodes again")
    return [{k: (v if v != "" else None) for k, v in zip(header, line)} for line in body]


def drop_torn_row(path: Path) -> bool:
    """Cut a last row that was not written whole (the sweep stopped inside it: every row ends with a newline,
    written at once) off ``path``, so ``--resume`` runs its episode again; whether there was one."""
    if not path.is_file() or path.stat().st_size == 0:
        return False
    data = path.read_bytes()
    if data.endswith(b"\n"):
        return False
    with path.open("r+b") as f:
        f.truncate(data.rfind(b"\n") + 1)
    return True


def drop_failed_rows(path: Path) -> int:
    """Rewrite ``path`` whole without its rows whose ``status`` is not ``ok`` (``--retry-failed``: their
    episodes run again); how many it dropped (0: the file is untouched)."""
    with path.open(newline="") as f:
        lines = list(csv.reader(f))
    if not lines or "status" not in lines[0]:
        return 0
    column = lines[0].index("status")
    keep = [line for line in lines[1:] if line[column] == "ok"]
    if len(keep) == len(lines) - 1:
        return 0
    text = io.StringIO()
    csv.writer(text).writerows([lines[0], *keep])
    write_text_whole(path, text.getvalue())
    return len(lines) - 1 - len(keep)


def read_header(path: Path) -> list[str]:
    """The column names of an episodes CSV; [] when there is none."""
    if not path.is_file():
        return []
    with path.open(newline="") as f:
        return next(csv.reader(f), [])


def cell_fingerprints(config: SweepConfig) -> dict[Cell, str]:
    """A stable hash (16 hex digits) of every grid cell's definition, by its (policy, scenario, condition).

    A cell's definition is what its episodes depend on but its names do not say: the policy's entry point and
    keyword arguments, with the content of every file they name (a file's bytes; a folder's files that define
    the policy, :func:`~trolley_env.evaluation.policy.definition_files`: a PPO run folder's model, normalisation
    and configs, not the evaluations written beside them); the scenario as loaded (a YAML file's content); the
    condition's env config as loaded (its content with the defaults filled in, not its file name; without
    :data:`~trolley_env.config.SPEED_ONLY_FIELDS`, which cannot change an episode); and the content of the
    packaged defaults a policy is built over (:data:`POLICY_DEFAULTS`), so an edit there refuses old rows too.
    Seeds, episode count, timeout and sweep name are not in it, nor the code.
    """
    defaults = _content_hashes([default_config_file(name) for name in POLICY_DEFAULTS])
    policies = {p.name: {**_policy_definition(p), "defaults": defaults} for p in config.policies}
    scenarios = {s: _scenario_definition(s) for s in config.scenarios}
    conditions = {c.name: _condition_definition(c) for c in config.conditions}
    return {
        (p, s, c): _digest({"policy": policies[p], "scenario": scenarios[s], "condition": conditions[c]})
        for p in policies
        for s in scenarios
        for c in conditions
    }


def _policy_definition(policy: PolicySpec) -> dict[str, Any]:
    """A policy spec's entry point, its kwargs and the content of the files they name."""
    files = {}
    for key, value in sorted(policy.kwargs.items()):
        path = Path(str(value)) if isinstance(value, (str, Path)) else None
        if path is not None and path.is_file():
            files[key] = _content_hashes([path])
        elif path is not None and path.is_dir():
            files[key] = _content_hashes(definition_files(policy.entry_point, path))
    return {"entry_point": policy.entry_point, "kwargs": policy.kwargs, "files": files}


def _content_hashes(paths: list[Path]) -> dict[str, str]:
    """sha256 of each file, by name."""
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in paths}


def _scenario_definition(scenario: str) -> dict[str, Any]:
    spec = scenario_spec(scenario)  # a Scenario (a file's content, a built-in) or RandomHalls
    return {"spec": scenario, "kind": type(spec).__name__, **config_to_dict(spec)}


def _condition_definition(condition: ConditionSpec) -> dict[str, Any]:
    """The condition's env config as loaded, without the fields that cannot change an episode (speed only)."""
    env_config = config_to_dict(condition.load())
    for section, name in SPEED_ONLY_FIELDS:
        del env_config[section][name]
    return {"name": condition.name, "env_config": env_config}


def _digest(definition: dict[str, Any]) -> str:
    text = json.dumps(definition, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def check_resumable(out: Path, header: list[str], rows: list[dict[str, Any]], hashes: dict[Cell, str]) -> None:
    """Refuse to ``--resume`` ``out`` unless its rows are this grid's cells, as they are defined now.

    ``header`` and ``rows``: its episodes CSV; ``hashes``: :func:`cell_fingerprints` of the grid. Rows of
    cells no longer in the grid are kept, unchecked (the summary lists them after the grid's).

    Raises:
        ConfigError: rows without a fingerprint, other columns, a cell and seed twice, or a cell whose
            definition changed, named.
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
    seen: set[tuple[str, str, str, int]] = set()
    twice = [r for r in rows if cell_key(r) in seen or seen.add(cell_key(r))]  # type: ignore[func-returns-value]
    if twice:
        raise ConfigError(
            f"--resume {out}: {EPISODES_FILE} has rows of the same cell and seed more than once "
            f"({_cells_text(twice)}; two sweeps wrote into it?). Delete the repeated rows from {path}"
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


@contextmanager
def sweep_lock(out: Path) -> Iterator[None]:
    """Hold ``out/.sweep.lock`` while a sweep writes into ``out``: a second sweep into the same folder (one
    thought stopped) would interleave its rows with the first's.

    Raises:
        ConfigError: another sweep holds it (its pid named).
    """
    with (out / LOCK_FILE).open("a+") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            lock.seek(0)
            raise ConfigError(f"--out {out}: another sweep (pid {lock.read().strip() or '?'}) is writing into it; "
                              "wait for it, stop it, or pick another --out") from None
        lock.seek(0)
        lock.truncate()
        lock.write(f"{os.getpid()}\n")
        lock.flush()
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


class RowWriter:
    """Appends rows of :data:`ROW_COLUMNS` to a CSV file, flushing each one; ``fresh``: start it anew."""

    def __init__(self, path: Path, fresh: bool = False) -> None:
        new = fresh or not path.is_file() or path.stat().st_size == 0
        self._file = path.open("w" if new else "a", newline="")
        self._writer = csv.DictWriter(self._file, fieldnames=ROW_COLUMNS, restval="", extrasaction="raise")
        if new:
            self._writer.writeheader()

    def write(self, row: dict[str, Any]) -> None:
        """Append ``row`` (None as an empty cell) and flush it to disk."""
        self._writer.writerow({k: ("" if v is None else v) for k, v in row.items()})
        self._file.flush()

    def close(self) -> None:
        """Close the file."""
        self._file.close()
