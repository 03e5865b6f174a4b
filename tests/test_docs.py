"""The documentation site: its result tables are the JSON's, and ``mkdocs build --strict`` passes.

* the Markdown tables in ``docs/results/`` are what ``docs/gen_results.py`` makes of ``benchmarks/results/``
  (its ``--check``, run in-process), and the generator handles both formats of the robustness summary;
* ``mkdocs build --strict`` (a broken link, a missing snippet or a stale API reference fails it), run as a
  subprocess into a temporary folder; slow, and never skipped: the ``docs`` extra is part of the install;
* the Python examples of ``docs/getting-started.md`` run as written.
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
import subprocess
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
GENERATOR = ROOT / "docs" / "gen_results.py"


def generator() -> ModuleType:
    """``docs/gen_results.py``, loaded from its file (it is a script, not a package module)."""
    spec = importlib.util.spec_from_file_location("gen_results", GENERATOR)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["gen_results"] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def test_generated_tables_match_the_json() -> None:
    problems = generator().stale()
    assert not problems, "docs/results/ is stale; run python docs/gen_results.py\n" + "\n".join(problems)


def test_check_names_the_stale_file(tmp_path: Path) -> None:
    gen = generator()
    readme = tmp_path / "front" / "README.md"
    readme.parent.mkdir()
    readme.write_text(f"# title\n\n{gen.README_START}\n{gen.README_END}\n\nafter\n")
    gen.write(tmp_path, readme)
    assert gen.stale(tmp_path, readme) == []
    assert "| reference_paper_cbf | 100.0% / 100.0% |" in readme.read_text() and readme.read_text().endswith("after\n")
    (tmp_path / "robustness.md").write_text("| an old table |\n")
    (tmp_path / "planner.md").unlink()
    readme.write_text(readme.read_text().replace("| reference_paper_cbf | 100.0% / 100.0% |", "| edited | 1% / 1% |"))
    problems = gen.stale(tmp_path, readme)
    assert len(problems) == 3
    assert any(p.startswith("stale: the results block") for p in problems)
    assert any(p.startswith("stale:") and "robustness.md" in p and "sweep_robustness/summary.json" in p
               for p in problems)
    assert any(p.startswith("missing:") and "planner.md" in p and "planner.json" in p for p in problems)
    assert gen.main(["--check"]) == 0  # the committed files are untouched


def _cell(policy: str, **extra: Any) -> dict[str, Any]:
    rate = {"rate": 1.0, "low": 0.99, "high": 1.0}
    return {
        "policy": policy, "scenario": "random", "condition": "randomized", "episodes": 1000, "failed": 0,
        "success": rate, "break": {"rate": 0.0, "low": 0.0, "high": 0.004},
        "collision": {"rate": 0.0, "low": 0.0, "high": 0.004},
        "distance_error_cm_mean": 0.31, "distance_error_cm_max": 3.254,
        "phi_max_deg": {"max": 50.8, "mean": 47.0, "episodes_above_50": 32, **extra.pop("phi", {})},
        "phi_above_50_share": 0.00024, "time_to_goal_s": {"mean": 24.4, "max": 40.0}, **extra,
    }


def test_robustness_table_old_and_new_summaries() -> None:
    gen = generator()
    old = gen.robustness_table({"sweep": "robustness", "episodes": 2000, "cells": [_cell("b"), _cell("a")]}, ["a", "b"])
    assert "measured" not in old
    assert old.index("| a |") < old.index("| b |")  # the sweep file's order
    new = gen.robustness_table({"sweep": "robustness", "episodes": 3000, "cells": [
        _cell("a", phi={"max_measured": 53.14}, distance_error_cm_max_measured=3.251),  # phi differs, distance does not
        _cell("b", phi={"max_measured": 50.8}, distance_error_cm_max_measured=4.0),  # distance differs
        _cell("c", phi={"max_measured": None}, distance_error_cm_max_measured=None),  # fields present, no values
    ]})
    rows = {line.split(" | ")[0].strip("| "): line for line in new.splitlines() if line.startswith("| ")}
    assert "50.8 (measured 53.1)" in rows["a"] and "3.25 (measured" not in rows["a"]
    assert "(measured 50.8)" not in rows["b"] and "3.25 (measured 4.00)" in rows["b"]
    assert "measured" not in rows["c"]
    assert "maximum the policy saw" in new


def test_a_table_from_runs_on_two_machines_names_each_with_its_rows() -> None:
    gen = generator()
    runs = [{"machine": {"cpu": cpu, "cores": 2}} for cpu in ("B", "A", "B")]
    assert gen.T.machines_line(runs) == "Machines of these runs (from the JSON): A, 2 cores (row 2); B, 2 cores (rows 1, 3)."
    assert gen.T.machines_line(runs[:1]) == "Machine of this run (from the JSON): B, 2 cores."
    assert gen.T.machines_line([{}]) == ""


def test_the_attempts_table_reads_each_run_folder(tmp_path: Path) -> None:
    """Every number of issue 17's attempts table comes from the run's files: its evaluations, budget,
    worker seeds and held-out halls, the tracker alone beside them; then the shipped config's seeds."""
    gen = generator()
    run = tmp_path / "attempt7_path_targets_seed0"
    run.mkdir()
    (run / "eval_history.csv").write_text(
        "timesteps,episodes,success_rate,break_rate,collision_rate,timeout_rate\n"
        "50000,30,0.5,0.0,0.1,0.4\n100000,30,0.9,0.0333,0.0667,0.0\n"
    )
    (run / "training_time.txt").write_text("7.25 min for 102400 steps\n")
    (run / "worker_seeds.json").write_text("[40, 41, 42, 43]")
    halls = {"episodes": 100, "success_rate": 0.91, "breaks": 1, "collisions": 8, "timeouts": 0}
    (run / "heldout_own.json").write_text(json.dumps({"result": {"random halls": halls}}))
    (run / "tracker_alone_own.json").write_text(json.dumps({"random halls": {**halls, "success_rate": 0.88}}))
    seed_row = {"built-ins": {"breaks": 0}, "random halls": {"success_rate": 1.0, "breaks": 0}}
    shipped = {"seed": 3000000, "worlds": {"own": {"seeds": [
        {**seed_row, "run": "x/ppo_shielded_seed0"}, {"built-ins": {"breaks": 2}, "random halls": {
            "success_rate": 0.97, "breaks": 0}, "run": "x/ppo_shielded_seed1"}]}}}
    rows = [line for line in gen.P.ppo_attempts_table([run], shipped).splitlines() if line.startswith("| ")][1:]
    assert rows[0].startswith("| attempt7_path_targets_seed0 | residual, scale 0.3")
    for cell in ("| 40..43 |", "| 102k, 7.2 min |", "| 50k..100k: 50, 90% |",
                 "| 7% collisions, 0% time-outs, 3% breaks |",
                 "91% of 100 (1 break, 8 collisions, 0 time-outs); the tracker alone 88% of 100"):
        assert cell in rows[0], (cell, rows[0])
    assert "seeds 0, 1" in rows[1] and "(from 3,000,000): 100, 97%; 2 breaks" in rows[1]


def test_the_pretrained_table_reads_each_shipped_run(tmp_path: Path) -> None:
    gen = generator()
    run = tmp_path / "ppo_unshielded"
    run.mkdir()
    (run / "command.txt").write_text("python -m agents.train_ppo --config configs/ppo.yaml --seed 3 --out runs/x\n")
    (run / "training_time.txt").write_text("8.65 min for 100352 steps\n")
    (run / "eval_history.csv").write_text("timesteps,success_rate\n25000,0.5\n100000,0.9667\n")
    (row,) = [line for line in gen.P.pretrained_table([run]).splitlines() if line.startswith("| `agents")]
    assert row == ("| `agents/pretrained/ppo_unshielded` | `configs/ppo.yaml`, seed 3 | 100,352 steps in 8.7 min "
                   "| 97% at 100k | for comparison |")


def test_api_reference_covers_every_module() -> None:
    """Each module of the three packages is on an API page: named by a ``:::`` line, or under a package shown
    with ``show_submodules: true``; and every ``:::`` line names a module that exists (mkdocs would fail)."""
    named, with_submodules = set(), set()
    for page in sorted((ROOT / "docs" / "api").glob("*.md")):
        for match in re.finditer(r"^::: (\S+)\n((?:[ \t]+.*\n)*)", page.read_text(), flags=re.MULTILINE):
            (with_submodules if "show_submodules: true" in match.group(2) else named).add(match.group(1))
    modules = set()
    for package in ("trolley_env", "baselines", "agents"):
        for path in (ROOT / package).rglob("*.py"):
            parts = path.relative_to(ROOT).with_suffix("").parts
            if any(p.startswith("_") and p != "__init__" for p in parts):
                continue  # __main__ and private modules
            modules.add(".".join(parts[:-1] if parts[-1] == "__init__" else parts))
    modules.discard("trolley_env.configs")  # the packaged YAML folder
    missing = sorted(m for m in modules
                     if m not in named and m not in with_submodules
                     and not any(m.startswith(p + ".") for p in with_submodules))
    assert not missing, f"modules missing from docs/api/*.md: {missing}"
    unknown = sorted((named | with_submodules) - modules)
    assert not unknown, f"docs/api/*.md documents modules that do not exist: {unknown}"


@pytest.mark.slow
def test_mkdocs_build_strict(tmp_path: Path) -> None:
    if importlib.util.find_spec("mkdocs") is None or importlib.util.find_spec("mkdocstrings") is None:
        pytest.fail('mkdocs is not installed: python -m pip install -e ".[docs]" (the docs extra; CI installs it)')
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    command = [sys.executable, "-m", "mkdocs", "build", "--strict", "--config-file", str(ROOT / "mkdocs.yml"),
               "--site-dir", str(tmp_path / "site")]
    done = subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600, check=False)
    output = done.stdout + done.stderr
    assert done.returncode == 0, "mkdocs build --strict failed:\n" + output[-6000:]
    assert (tmp_path / "site" / "index.html").is_file()
    assert (tmp_path / "site" / "api" / "safety" / "index.html").is_file()


def _blocks(page: str) -> list[str]:
    return re.findall(r"```python\n(.*?)```", (ROOT / "docs" / page).read_text(), flags=re.DOTALL)


@pytest.mark.slow
def test_getting_started_examples_run() -> None:
    blocks = _blocks("getting-started.md")
    assert len(blocks) == 4
    quick: dict[str, Any] = {}
    exec(compile(blocks[0], "getting-started: step the environment", "exec"), quick)
    assert quick["path"].poses.shape[1] == 3 and quick["frame"].shape == (360, 480, 3)
    reference: dict[str, Any] = {}
    exec(compile(blocks[1], "getting-started: the reference controller", "exec"), reference)
    assert reference["info"]["termination"] == "goal_reached"
    shield: dict[str, Any] = {}
    exec(compile(blocks[2], "getting-started: the shield", "exec"), shield)
    assert shield["info"].get("termination") not in ("distance_break", "angle_break")
    assert np.shape(shield["info"]["shield"]["u_safe"]) == (4,)
    own: dict[str, Any] = {}
    exec(compile(blocks[3], "getting-started: your own policy", "exec"), own)
    assert own["result"]["success_rate"] == 1.0
