"""Sweep cell fingerprints and what ``--resume`` refuses: rows without a fingerprint or with other columns,
cells whose definition changed (policy, its files, the packaged defaults, scenario, condition), and the
committed robustness rows, which must stay resumable."""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

import pytest

from tests.sweep_helpers import fake_episode
from tests.test_sweep import REFERENCE, ROOT, grid
from trolley_env.config import ConfigError
from trolley_env.evaluation.policy import definition_files
from trolley_env.evaluation.sweep.grid import COLUMNS, load_sweep_config
from trolley_env.evaluation.sweep.rows import (
    EPISODES_FILE,
    HASH_COLUMN,
    ROW_COLUMNS,
    cell_fingerprints,
    check_resumable,
    read_rows,
)
from trolley_env.evaluation.sweep.run import run_sweep


def test_resume_refuses_rows_that_predate_fingerprints(tmp_path: Path) -> None:
    values = ["a", "straight", "world", "10", "ok", "", "1"]  # a row as written before cell_hash, every column
    old = ",".join(COLUMNS) + "\n" + ",".join(values + [""] * (len(COLUMNS) - len(values))) + "\n"
    (tmp_path / EPISODES_FILE).write_text(old)
    with pytest.raises(ConfigError, match=r"1 of the 1 rows .* no cell_hash \(policy 'a', scenario 'straight', "
                                          r"condition 'world' \(1 rows\)\): they predate cell fingerprints"):
        run_sweep(grid(2), tmp_path, resume=True, episode_fn=fake_episode, progress=False)
    assert (tmp_path / EPISODES_FILE).read_text() == old


def test_resume_refuses_a_file_with_other_columns(tmp_path: Path) -> None:
    config = grid(2)
    header = [c for c in ROW_COLUMNS if c != "phi_max_deg"]  # a version with one metric less
    row = {"policy": "a", "scenario": "straight", "condition": "world", "seed": "10", "status": "ok",
           HASH_COLUMN: cell_fingerprints(config)[("a", "straight", "world")]}
    (tmp_path / EPISODES_FILE).write_text(",".join(header) + "\n" + ",".join(row.get(c, "") for c in header) + "\n")
    with pytest.raises(ConfigError, match=r"columns of episodes.csv are not this version's "
                                          r"\(missing \['phi_max_deg'\]"):
        run_sweep(config, tmp_path, resume=True, episode_fn=fake_episode, progress=False)


def test_cell_fingerprints_follow_the_definition_not_the_seeds(tmp_path: Path) -> None:
    hashes = cell_fingerprints(grid(2))
    assert list(hashes) == [("a", "straight", "world"), ("b", "straight", "world")]
    assert len(set(hashes.values())) == 2 and all(len(h) == 16 for h in hashes.values())
    assert cell_fingerprints(grid(5, seed_start=300)) == hashes  # seeds and episode count are not the cell
    world = tmp_path / "world.yaml"
    world.write_text("{}\n")  # the defaults, from a file
    assert cell_fingerprints(grid(2, env_config=world)) == hashes
    world.write_text("physics: {broadphase: dbvt}\n")  # speed only (SPEED_ONLY_FIELDS): the same episodes
    assert cell_fingerprints(grid(2, env_config=world)) == hashes
    world.write_text("trolley: {mass: 20.0}\n")
    assert set(cell_fingerprints(grid(2, env_config=world)).values()).isdisjoint(hashes.values())
    scenario = tmp_path / "line.yaml"
    scenario.write_text("name: line\ntrolleys: 3\nstart: [0.0, 0.0, 0.0]\ngoal: [6.0, 0.0, 0.0]\n")
    config = dataclasses.replace(grid(1), scenarios=(str(scenario),))
    before = cell_fingerprints(config)
    scenario.write_text("name: line\ntrolleys: 4\nstart: [0.0, 0.0, 0.0]\ngoal: [6.0, 0.0, 0.0]\n")
    assert set(cell_fingerprints(config).values()).isdisjoint(before.values())


def test_cell_fingerprints_follow_the_packaged_defaults_policies_are_built_over(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """An edit of configs/controller.yaml or configs/shield.yaml changes every policy's episodes, so its old
    rows must not resume; another packaged file (the training's) leaves them resumable."""
    from trolley_env.evaluation.sweep import rows as sweep_rows
    from trolley_env.strict import default_config_file

    packaged = tmp_path / "configs"
    shutil.copytree(default_config_file("env.yaml").parent, packaged)
    monkeypatch.setattr(sweep_rows, "default_config_file", lambda name: packaged / name)
    before = cell_fingerprints(grid(2))
    (packaged / "ppo.yaml").write_text((packaged / "ppo.yaml").read_text() + "# an edit\n")
    assert cell_fingerprints(grid(2)) == before
    for name in sweep_rows.POLICY_DEFAULTS:
        edited = packaged / name
        original = edited.read_text()
        edited.write_text(original.replace("tolerance: 1.0e-9", "tolerance: 1.0e-8") + "# an edit\n")
        assert set(cell_fingerprints(grid(2)).values()).isdisjoint(before.values()), name
        edited.write_text(original)
    assert cell_fingerprints(grid(2)) == before


def test_a_run_folders_fingerprint_is_its_model_not_the_evaluations_beside_it(tmp_path: Path) -> None:
    """A PPO cell's fingerprint covers the files its entry point loads (``agents.policy.run_files``): an
    evaluation written into the run folder afterwards leaves its rows resumable, a retrained model does not;
    an entry point without ``definition_files`` fingerprints every file of the folder."""
    run = tmp_path / "run"
    run.mkdir()
    for name in ("model.zip", "vecnormalize.pkl", "config.yaml", "env_config.yaml"):
        (run / name).write_bytes(name.encode())
    spec = {"name": "ppo", "entry_point": "agents.policy:load", "kwargs": {"run": str(run)}}
    config = load_sweep_config({"name": "g", "policies": [spec], "scenarios": ["straight"], "episodes": 1})
    before = cell_fingerprints(config)
    (run / "heldout_own_seed3000000.json").write_text("{}")
    (run / "learning_curve.png").write_bytes(b"png")
    assert cell_fingerprints(config) == before
    (run / "model.zip").write_bytes(b"retrained")
    assert set(cell_fingerprints(config).values()).isdisjoint(before.values())
    assert definition_files(REFERENCE, run) == sorted(run.iterdir())  # no such attribute: every file


def test_the_committed_robustness_rows_are_resumable(monkeypatch: pytest.MonkeyPatch) -> None:
    """``--resume`` of the committed robustness sweep accepts every row: each cell's fingerprint, as the
    shipped grid defines it now, is the one stored with its rows (benchmarks/results/sweep_robustness)."""
    monkeypatch.chdir(ROOT)  # the grid names its run folders relative to the repository root
    out = ROOT / "benchmarks" / "results" / "sweep_robustness"
    config = load_sweep_config(ROOT / "configs" / "sweeps" / "robustness.yaml")
    rows = read_rows(out / EPISODES_FILE)
    header = list(rows[0])
    check_resumable(out, header, rows, cell_fingerprints(config))
    assert {r[HASH_COLUMN] for r in rows} == set(cell_fingerprints(config).values())
