"""``benchmarks/compare_runs.py``: a retrained study against a committed one, run as its own process on copies
of a committed run folder, one of them changed where the script must see it."""

from __future__ import annotations

import io
import json
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
RUN = ROOT / "benchmarks" / "results" / "ppo_runs" / "five_seeds" / "ppo_seed0"
HELDOUT = "heldout_own_seed3000000.json"


def _copy_run(study: Path, name: str) -> Path:
    run = study / name
    run.mkdir(parents=True)
    for file in ("model.zip", "eval_history.csv", "training_time.txt", HELDOUT):
        shutil.copy(RUN / file, run / file)
    return run


def _nudge_weights(model: Path, by: float) -> None:
    """Add ``by`` to the first entry of the policy's first tensor, everything else of the zip kept."""
    with zipfile.ZipFile(model) as archive:
        files = {info.filename: archive.read(info) for info in archive.infolist()}
    state = torch.load(io.BytesIO(files["policy.pth"]), weights_only=True)
    first = next(iter(state))
    state[first].view(-1)[0] += by
    buffer = io.BytesIO()
    torch.save(state, buffer)
    files["policy.pth"] = buffer.getvalue()
    with zipfile.ZipFile(model, "w") as archive:
        for name, data in files.items():
            archive.writestr(name, data)


def test_equal_runs_compare_equal_and_each_change_is_named(tmp_path: Path) -> None:
    committed, new = tmp_path / "committed", tmp_path / "new"
    for name in ("same", "changed", "unfinished"):
        _copy_run(committed, name)
        _copy_run(new, name)
    changed = new / "changed"
    _nudge_weights(changed / "model.zip", 0.125)  # exact in float32: the difference reads back as 0.125
    history = (changed / "eval_history.csv").read_text().splitlines()
    fields = history[1].split(",")
    fields[-1] = str(float(fields[-1]) + 1.0)  # mean_length of the first evaluation
    (changed / "eval_history.csv").write_text("\n".join([history[0], ",".join(fields), *history[2:]]) + "\n")
    heldout = json.loads((changed / HELDOUT).read_text())
    heldout["result"]["random halls"]["success_rate"] = 0.5
    heldout["result"]["run"] = "elsewhere"  # a path, not a figure: not a difference
    (changed / HELDOUT).write_text(json.dumps(heldout))
    (new / "unfinished" / "model.zip").unlink()

    done = subprocess.run(
        [sys.executable, "benchmarks/compare_runs.py", str(new), str(committed), "--json", str(tmp_path / "c.json")],
        capture_output=True, text=True, timeout=120, cwd=ROOT,
    )
    assert done.returncode == 0, done.stderr
    assert "not finished (no model.zip), left out: unfinished" in done.stderr
    rows = {r["run"]: r for r in json.loads((tmp_path / "c.json").read_text())["rows"]}
    assert sorted(rows) == ["changed", "same"]
    same, diff = rows["same"], rows["changed"]
    assert same["weights"] == {"equal": True, "max_abs_diff": 0.0}
    assert same["history"]["differ"] == []
    assert same["heldout"][HELDOUT]["equal"] and same["heldout"][HELDOUT]["differ"] == []
    assert diff["weights"] == {"equal": False, "max_abs_diff": 0.125}
    assert diff["history"]["differ"] == ["mean_length"]
    held = diff["heldout"][HELDOUT]
    assert not held["equal"] and held["differ"] == ["result/random halls/success_rate"]
    committed_halls = json.loads((RUN / HELDOUT).read_text())["result"]["random halls"]
    assert held["headline"]["random halls"]["success_rate"] == [0.5, committed_halls["success_rate"]]
    assert held["headline"]["random halls"]["distance_error_cm/mean"] == [committed_halls["distance_error_cm"]["mean"]] * 2
    assert sorted(held["headline"]) == ["built-ins", "random halls"]
    assert diff["training_time"] == (RUN / "training_time.txt").read_text().strip()


def test_studies_with_no_run_in_common_are_an_error(tmp_path: Path) -> None:
    _copy_run(tmp_path / "a", "one")
    _copy_run(tmp_path / "b", "two")
    done = subprocess.run(
        [sys.executable, "benchmarks/compare_runs.py", str(tmp_path / "a"), str(tmp_path / "b")],
        capture_output=True, text=True, timeout=120, cwd=ROOT,
    )
    assert done.returncode == 2 and "have no run folder in common" in done.stderr, done.stderr


def test_a_cut_short_model_is_named(tmp_path: Path) -> None:
    _copy_run(tmp_path / "committed", "run")
    model = _copy_run(tmp_path / "new", "run") / "model.zip"
    model.write_bytes(model.read_bytes()[:30000])  # a copy that stopped part way
    done = subprocess.run(
        [sys.executable, "benchmarks/compare_runs.py", str(tmp_path / "new"), str(tmp_path / "committed")],
        capture_output=True, text=True, timeout=120, cwd=ROOT,
    )
    assert done.returncode == 2 and f"{model}: not a whole" in done.stderr, done.stderr
