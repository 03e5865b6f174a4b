"""Sweep files (trolley_env.evaluation.sweep.grid) and the sweep statistics: bad files name the field, the
shipped files load, a bad policy argument fails before any episode, Wilson and IQM intervals. No Ray needed."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from trolley_env.config import ConfigError
from trolley_env.evaluation.stats import iqm, iqm_interval, wilson
from trolley_env.evaluation.sweep.grid import load_sweep_config
from trolley_env.evaluation.sweep.rows import EPISODES_FILE
from trolley_env.evaluation.sweep.run import run_sweep
from trolley_env.evaluation.sweep.summary import summarize_cell

REFERENCE = "baselines.policy:load"
ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize(
    ("data", "match"),
    [
        ({"policies": [{"name": "a", "entry_point": REFERENCE, "kwargs": {"cfb": "robust"}}], "scenarios": ["straight"]},
         r"policies\[0\] \(a\): kwargs: baselines.policy:load takes no cfb \(it takes cbf, "),
        ({"policies": [{"name": "a"}], "scenarios": ["straight"]}, r"policies\[0\].entry_point: must name"),
        ({"policies": [{"name": "a", "entry_point": "baselines.policy"}], "scenarios": ["straight"]}, "is not 'module:attr'"),
        ({"policies": [{"name": "a", "entry_point": "baselines.nowhere:load"}], "scenarios": ["straight"]},
         "cannot import 'baselines.nowhere'"),
        ({"policies": [{"name": "a", "entry_point": "baselines.policy:nothing"}], "scenarios": ["straight"]},
         "has no 'nothing'"),
        ({"policies": [{"name": "a", "entry_point": REFERENCE}], "scenarios": ["nowhere"]}, r"scenarios\[0\]:"),
        ({"policies": [{"name": "a", "entry_point": REFERENCE}], "scenarios": ["random:x"]},
         "random:N needs a trolley count"),
        ({"policies": [{"name": "a", "entry_point": REFERENCE}] * 2, "scenarios": ["straight"]}, "names must be unique"),
        ({"policies": [{"name": "a", "entry_point": REFERENCE}], "scenarios": ["straight"], "seeds": 3},
         "unknown key.*seeds"),
        ({"policies": [{"name": "a", "entry_point": REFERENCE}], "scenarios": ["straight"],
          "conditions": [{"name": "x", "env_config": "no.yaml"}]}, r"conditions\[0\].env_config: no.yaml: no such file"),
        # the format before entry points: rewritten for the user
        ({"policies": [{"name": "a", "kind": "reference", "cbf": "paper"}], "scenarios": ["straight"]},
         r'policies\[0\] \(a\): .kind: reference. is the sweep format before 2026-12-19; a policy is now named by its '
         r'entry point: \{"name": "a", "entry_point": "baselines.policy:load", "kwargs": \{"cbf": "paper"\}\}'),
        ({"policies": [{"name": "p", "kind": "ppo", "run": "agents/pretrained/ppo_shielded", "shield": True}],
          "scenarios": ["straight"]},
         r'"entry_point": "agents.policy:load", "kwargs": \{"run": "agents/pretrained/ppo_shielded", "shield": true\}'),
    ],
)
def test_bad_sweep_files_name_the_field(data: dict[str, Any], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        load_sweep_config({"name": "bad", **data})


def test_shipped_sweep_files_load() -> None:
    big = load_sweep_config(ROOT / "configs" / "sweeps" / "robustness.yaml")
    assert len(big.cells()) == 5 * 1 * 2 * 1000
    assert {p.kwargs.get("cbf") for p in big.policies} == {"paper", "robust", "none", None}  # None: the run's
    for policy in big.policies:  # every PPO run the sweep names is shipped
        run = policy.kwargs.get("run")
        assert run is None or (ROOT / str(run) / "model.zip").is_file(), run


@pytest.mark.parametrize(
    ("entry_point", "kwargs", "match"),
    [
        (REFERENCE, {"cbf": "fancy"}, r"cbf: must be one of paper, robust, none, got 'fancy'"),
        (REFERENCE, {"clf": "none"}, r"clf: must be true or false, got 'none'"),  # a string is not False
        (REFERENCE, {"centralized": 1}, r"centralized: must be true or false, got 1"),
        ("agents.policy:load", {"run": "agents/pretrained/ppo_shielded", "shield": "no"},
         r"shield: must be true, false or absent, got 'no'"),
    ],
)
def test_a_bad_policy_argument_fails_before_any_episode(
    tmp_path: Path, entry_point: str, kwargs: dict[str, Any], match: str
) -> None:
    """Values are the entry point's to check: the sweep builds each policy once before it dispatches."""
    config = load_sweep_config({"name": "bad", "policies": [{"name": "a", "entry_point": entry_point,
                                                             "kwargs": kwargs}], "scenarios": ["straight"]})
    with pytest.raises(ConfigError, match=r"policy 'a': " + match):
        run_sweep(config, tmp_path, progress=False)
    assert not (tmp_path / EPISODES_FILE).exists()


def test_wilson_interval_and_cell_summary() -> None:
    ci = wilson(0, 1000)
    assert ci["rate"] == 0.0 and ci["low"] == 0.0 and 0.003 < ci["high"] < 0.004  # ~3.8 / n
    assert wilson(0, 0)["rate"] is None
    rows = [{"status": "ok", "success": "True", "termination": "goal_reached", "phi_max_deg": "51", "steps": "10",
             "phi_above_50_share": "0.1", "time_s": "3"},
            {"status": "ok", "success": "False", "termination": "angle_break", "phi_max_deg": "61", "steps": "30",
             "phi_above_50_share": "0.5", "time_s": "4"}]
    cell = summarize_cell(rows)
    assert cell["break"]["rate"] == 0.5 and cell["phi_max_deg"]["episodes_above_50"] == 2
    rows[0]["distance_error_cm_mean"], rows[1]["distance_error_cm_mean"] = "1.0", "3.0"
    assert summarize_cell(rows)["distance_error_cm_mean"] == (1.0 * 10 + 3.0 * 30) / 40  # pooled over the steps
    assert cell["phi_above_50_share"] == pytest.approx((1 + 15) / 40) and cell["time_to_goal_s"]["mean"] == 3.0


def test_iqm_and_its_bootstrap_interval() -> None:
    assert iqm([0.0, 0.9, 0.95, 1.0, 1.0]) == pytest.approx((0.9 + 0.95 + 1.0) / 3)  # one value cut at each end
    assert iqm([0.5] * 5) == 0.5
    ci = iqm_interval([0.07, 0.5, 0.93, 0.97, 1.0])
    assert ci["low"] <= ci["iqm"] <= ci["high"] and ci["low"] < 0.6 and ci["high"] == pytest.approx(1.0, abs=0.02)
    assert iqm_interval([0.07, 0.5, 0.93, 0.97, 1.0]) == ci  # seeded: the same interval every time
    assert iqm_interval([0.8]) == {"iqm": 0.8, "low": 0.8, "high": 0.8}
