"""The evaluation CLI (baselines/evaluate.py), its summaries and its figures (trolley_env/evaluation/plots.py); its
GIF, outputs that fail and stops: tests/test_evaluate_outputs.py."""

from __future__ import annotations

import json
import pickle
from pathlib import Path as FilePath
from typing import Any

import numpy as np
import pytest

import baselines.evaluate
import trolley_env.evaluation.outputs
import trolley_env.evaluation.runner
from baselines.evaluate import evaluate, main, summarize
from baselines.policy import ControllerConfig, load_controller_config
from trolley_env.evaluation.metrics import episode_metrics, pooled_share, termination_rates
from trolley_env.evaluation.runner import evaluate as run_policy
from trolley_env.residual import TrackerResidual
from trolley_env.wrappers import SafetyShield
from trolley_env.config import ConfigError, EnvConfig
from trolley_env.model import reference_distance
from trolley_env.scenarios import MAX_QUEUE

from tests.evaluate_helpers import run_cli

PANELS = ("path.png", "distance_error.png", "steering.png", "controls.png", "overview.png")


def assert_design_schema(result: dict[str, Any]) -> None:
    """The keys and types of DESIGN.md 5."""
    assert isinstance(result["success"], bool)
    assert isinstance(result["termination"], str)
    assert isinstance(result["steps"], int) and result["steps"] > 0
    assert isinstance(result["sim_time_s"], float) and result["sim_time_s"] > 0
    assert set(result["distance_error_cm"]) == {"mean", "std", "max"}
    assert len(result["phi_max_deg"]) == 2
    timing = result["timing_ms"]
    assert isinstance(timing["planner"], float) and timing["planner"] > 0
    for module in ("mpc", "clf", "cbf"):
        assert {"median", "p99"} <= set(timing[module]), module
        assert 0 < timing[module]["median"] <= timing[module]["p99"]


def test_cli_writes_the_design_json(tmp_path: FilePath) -> None:
    out = tmp_path / "sub" / "result.json"
    proc = run_cli("--scenario", "straight", "--seed", "3", "--json", str(out))
    assert proc.returncode == 0, proc.stderr
    result = json.loads(out.read_text())
    assert json.loads(proc.stdout) == result  # stdout carries only the JSON (no PyBullet banner)
    assert_design_schema(result)
    assert result["success"] and result["termination"] == "goal_reached"
    assert result["scenario"] == "straight" and result["seed"] == 3 and result["trolleys"] == 5
    assert result["modules"] == {"clf": True, "cbf": True, "cbf_mode": "decentralized", "cbf_variant": "paper"}
    assert result["sim_time_s"] == pytest.approx(0.1 * result["steps"])
    assert result["distance_error_cm"]["max"] < 2.0 and max(result["phi_max_deg"]) <= 50.0


def test_bad_scenario_exits_with_a_message() -> None:
    proc = run_cli("--scenario", "no_such_place")
    assert proc.returncode == 2
    assert "error: unknown scenario 'no_such_place'" in proc.stderr and "Traceback" not in proc.stderr
    assert proc.stdout == ""


def test_unplannable_scenario_exits_with_the_planner_reason(
    tmp_path: FilePath, capsys: pytest.CaptureFixture[str]
) -> None:
    scenario = tmp_path / "blocked.yaml"
    scenario.write_text(
        "name: blocked\nstart: [0.0, 0.0, 0.0]\ngoal: [6.0, 0.0, 0.0]\n"
        "map:\n  bounds: [-3.0, -3.0, 9.0, 3.0]\n  obstacles:\n"
        "    - {type: box, center: [6.0, 0.0], size: [1.0, 1.0]}\n"
    )
    assert main(["--scenario", str(scenario)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: goal pose") and "in collision" in err and "Traceback" not in err


def test_bad_file_arguments_exit_with_a_message(tmp_path: FilePath, capsys: pytest.CaptureFixture[str]) -> None:
    controller = tmp_path / "controller.yaml"
    controller.write_text("safety:\n  gama: 5.0\n")
    assert main(["--scenario", "straight", "--controller", str(controller)]) == 2
    assert "safety.gama" in capsys.readouterr().err
    assert main(["--scenario", str(tmp_path / "missing.yaml")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_no_cbf_with_centralized_cbf_is_a_usage_error() -> None:
    proc = run_cli("--scenario", "straight", "--no-cbf", "--centralized-cbf")
    assert proc.returncode == 2 and proc.stdout == ""
    assert "error: argument --centralized-cbf: not allowed with argument --no-cbf" in proc.stderr
    assert "Traceback" not in proc.stderr


@pytest.mark.parametrize("scenario", ["straight", "random"])
@pytest.mark.parametrize("value", ["0", str(MAX_QUEUE + 1), "three"])
def test_trolleys_outside_the_scenario_range_is_a_usage_error(
    scenario: str, value: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(["--scenario", scenario, "--trolleys", value])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "error: argument --trolleys: must be an integer" in err and f"got {value}" in err.replace("'", "")
    if value != "three":
        assert f"in [1, {MAX_QUEUE}]" in err


@pytest.mark.parametrize("trolleys", ["1", str(MAX_QUEUE)])
def test_trolleys_the_scenario_accepts_are_passed_on(trolleys: str, monkeypatch: pytest.MonkeyPatch) -> None:
    seen: dict[str, Any] = {}

    def fake_evaluate(
        scenario: str, controller: ControllerConfig, env_config: EnvConfig, n: int | None, *_: Any, **__: Any
    ) -> Any:
        seen.update(trolleys=n, mode=controller.safety.mode, cbf=controller.safety.enable_cbf)
        raise ConfigError("stop here")

    monkeypatch.setattr(baselines.evaluate, "evaluate", fake_evaluate)
    assert main(["--scenario", "straight", "--trolleys", trolleys, "--centralized-cbf"]) == 2
    assert seen == {"trolleys": int(trolleys), "mode": "centralized", "cbf": True}


def test_unwritable_json_exits_with_a_message(
    tmp_path: FilePath, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(baselines.evaluate, "evaluate", lambda *args, **kwargs: [])
    monkeypatch.setattr(trolley_env.evaluation.outputs, "summarize", lambda logs: {"success": True})
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    for target in (tmp_path, blocker / "result.json"):  # a folder; a path through a file
        assert main(["--scenario", "straight", "--json", str(target)]) == 2
        captured = capsys.readouterr()
        assert captured.err.startswith(f"error: --json {target}: ") and "Traceback" not in captured.err
        assert captured.out == ""


def test_switches_episodes_and_plots(tmp_path: FilePath, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "r.json"
    argv = ["--scenario", "right_angle_mirror", "--trolleys", "3", "--no-cbf", "--episodes", "2"]
    assert main([*argv, "--json", str(out), "--plot", str(tmp_path / "fig")]) == 0
    result = json.loads(out.read_text())
    assert_design_schema({**result, "timing_ms": {**result["timing_ms"], "cbf": {"median": 1, "p99": 1}}})
    assert result["timing_ms"]["cbf"] is None  # switched off
    assert result["modules"] == {"clf": True, "cbf": False, "cbf_mode": None, "cbf_variant": None}
    assert result["scenario"] == "right_angle_mirror_n3" and result["trolleys"] == 3
    assert result["episodes"] == 2 and len(result["per_episode"]) == 2
    assert result["steps"] == sum(e["steps"] for e in result["per_episode"])
    assert result["success_rate"] == 1.0 and result["terminations"] == {"goal_reached": 2}
    assert "2/2" in capsys.readouterr().err  # the progress bar
    for episode in ("episode_000", "episode_001"):
        for panel in PANELS:
            data = (tmp_path / "fig" / episode / panel).read_bytes()
            assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000, (episode, panel)


def test_summary_statistics_are_those_of_the_absolute_distance_error() -> None:
    logs = evaluate("u_turn", load_controller_config(), EnvConfig(), seed=1, progress=False)
    result, log = summarize(logs), logs[0]
    err_cm = 100.0 * np.abs(log.l_error[1:])
    assert result["steps"] == log.steps == len(err_cm) == len(log.records["u_safe"])
    # the same floats summed in another order at most (approx's 1e-6 relative is ulps here); a signed error's
    # statistics, the bug this guards against, differ from these by far more
    assert result["distance_error_cm"]["mean"] == pytest.approx(np.mean(err_cm))
    assert result["distance_error_cm"]["std"] == pytest.approx(np.std(err_cm))
    assert result["distance_error_cm"]["max"] == pytest.approx(np.max(err_cm))
    np.testing.assert_allclose(result["phi_max_deg"], np.degrees(np.max(np.abs(log.phi[1:]), axis=0)))
    # the env applied u_safe, handed over as a normalised float32 action: float32 rounding, 3e-8 m/s at 0.6 m/s
    np.testing.assert_allclose(log.commands, log.records["u_safe"], atol=1e-6)
    assert result["within_safe_band"] and result["fallbacks"]["mpc_fallback"] == 0


def test_the_training_callbacks_rates_are_the_summarys() -> None:
    """pooled_share, what agents' evaluation callback computes from each episode's own rate and length, gives
    summarize()'s intervention rate on episodes of different lengths: pooled over the steps, not the mean of
    the episodes' rates (summarize's other rates are termination_rates itself)."""
    class Tracker:  # the pursuit tracker inside the shield (a zero residual): it intervenes on most steps, not all
        def wrap_env(self, env: Any) -> Any:
            return TrackerResidual(SafetyShield(env), scale=0.3)

        def reset(self, info: Any, env: Any) -> None:
            pass

        def act(self, obs: Any, info: Any) -> np.ndarray:
            return np.zeros(4, dtype=np.float32)

    logs = [log for name in ("straight", "u_turn") for log in run_policy(Tracker(), [name], EnvConfig(), progress=False)]
    result, rows = summarize(logs), [episode_metrics(log) for log in logs]
    assert rows[0]["steps"] != rows[1]["steps"]
    pooled = pooled_share([row["intervention_rate"] for row in rows], [row["steps"] for row in rows])
    assert pooled == pytest.approx(result["shield_intervention_rate"], rel=1e-12)  # the same flags, other sums
    assert pooled != pytest.approx(np.mean([row["intervention_rate"] for row in rows]), rel=1e-6)
    assert np.isnan(pooled_share([float("nan")], [10]))  # no shield: no rate
    with pytest.raises(ValueError, match="no episodes"):
        termination_rates([])


def test_random_halls_with_a_fixed_queue_length(tmp_path: FilePath, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "random.json"
    assert main(["--scenario", "random", "--trolleys", "4", "--episodes", "2", "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert json.loads(capsys.readouterr().out) == result  # stdout carries only the JSON
    assert result["trolleys"] == 4 and result["l_ref_m"] == pytest.approx(reference_distance(4))
    names = [episode["scenario"] for episode in result["per_episode"]]
    assert len(set(names)) == 2 and all(name.startswith("random_hall") for name in names)
    assert all(episode["trolleys"] == 4 for episode in result["per_episode"])


def test_an_episode_that_fails_after_the_first_keeps_those_before_it(
    tmp_path: FilePath, short_scenario: FilePath, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """A failure in episode 2 (here the policy's reset; on the robots a reset that finds no plan or a lost
    link) raises EvaluationAborted holding episode 1's log; report writes that episode with ``aborted``
    naming the failure. A failure in the first episode, or a bug's TypeError, raises as it is."""
    from trolley_env.evaluation.outputs import Outputs, report
    from trolley_env.evaluation.runner import EvaluationAborted

    class FailsAtReset:
        def __init__(self, fail_at: int) -> None:
            self.resets, self.fail_at = 0, fail_at

        def reset(self, info: Any, env: Any) -> None:
            self.resets += 1
            if self.resets == self.fail_at:
                raise ValueError("the robots went away")
            if self.resets == -self.fail_at:
                raise TypeError("a bug")

        def act(self, obs: Any, info: Any) -> np.ndarray:
            return np.array([0.5, 0.0, 0.5, 0.0], np.float32)

    with pytest.raises(ValueError, match="the robots went away"):  # nothing finished: nothing to keep
        run_policy(FailsAtReset(1), [str(short_scenario)], EnvConfig(), episodes=3, progress=False)
    with pytest.raises(TypeError, match="a bug"):  # not bad input: a traceback, whichever episode
        run_policy(FailsAtReset(-2), [str(short_scenario)], EnvConfig(), episodes=3, progress=False)
    with pytest.raises(EvaluationAborted) as stop:
        run_policy(FailsAtReset(2), [str(short_scenario)], EnvConfig(), episodes=3, progress=False)
    assert [len(stop.value.logs), stop.value.episode, stop.value.episodes] == [1, 1, 3]
    assert str(stop.value) == "episode 2 of 3 failed (the 1 episode(s) before it are reported): the robots went away"
    copy = pickle.loads(pickle.dumps(stop.value))  # crosses a process boundary whole
    assert (str(copy), copy.episode, len(copy.logs)) == (str(stop.value), 1, 1)
    out = tmp_path / "r.json"
    text, failed = report({"model": "m"}, stop.value, "policy", Outputs(json=str(out)))
    assert failed == []
    written = json.loads(out.read_text())
    assert json.loads(text) == written and written["model"] == "m" and written["episodes"] == 1
    assert written["aborted"] == {"episode": 1, "episodes": 3, "error": "the robots went away"}
    assert written["terminations"] == {stop.value.logs[0].termination: 1}
    assert "| policy (stopped: episode 2 of 3 failed) | 1 |" in capsys.readouterr().err

    def stops_after_one(*args: Any, **kwargs: Any) -> list[Any]:
        raise stop.value

    monkeypatch.setattr(baselines.evaluate, "evaluate", stops_after_one)  # the CLI: JSON on stdout, then exit 2
    assert main(["--scenario", "straight"]) == 2
    captured = capsys.readouterr()
    assert json.loads(captured.out)["aborted"]["episode"] == 1 and "error: episode 2 of 3 failed" in captured.err


def test_the_summary_names_the_stack_and_the_endings_it_has_no_column_for() -> None:
    """--no-cbf and --robust-cbf are named in the table (not 'decentralized CBF'); a stale pose or a lost link
    is counted in 'other endings', not hidden behind a 0% success with no failure."""
    from trolley_env.evaluation.outputs import summary_table

    base = load_controller_config()
    assert baselines.evaluate.stack_label(base) == "reference stack (decentralized CBF)"
    assert baselines.evaluate.stack_label(base.with_modules(cbf=False)) == "reference stack (no CBF)"
    assert baselines.evaluate.stack_label(base.with_modules(robust=True, clf=False)) == (
        "reference stack (robust decentralized CBF, no DT-CLF)"
    )
    summary = {"episodes": 2, "terminations": {"stale_pose": 1, "link_lost": 1}, "success_rate": 0.0,
               "distance_error_cm": {"mean": 0.1, "max": 0.2}, "time_to_goal_s": {"mean": None},
               "phi_max_deg": [1.0, 2.0]}
    row = summary_table(summary, "x").splitlines()[2]
    assert row.endswith("| 1 link_lost, 1 stale_pose |") and "| 0% | 0 | 0 | 0 |" in row


def test_flags_not_given_keep_the_controller_files_modules(tmp_path: FilePath) -> None:
    """A controller YAML's centralized mode, CBF or DT-CLF switch is not reset by the flags one did not give."""
    controller = tmp_path / "controller.yaml"
    controller.write_text("safety: {mode: centralized, enable_clf: false}\n")
    result = json.loads(run_cli("--scenario", "straight", "--controller", str(controller)).stdout)
    assert result["modules"] == {"clf": False, "cbf": True, "cbf_mode": "centralized", "cbf_variant": "paper"}
    controller.write_text("safety: {enable_cbf: false}\n")  # a flag naming a CBF switches it on
    result = json.loads(run_cli("--scenario", "straight", "--controller", str(controller), "--robust-cbf").stdout)
    assert result["modules"] == {"clf": True, "cbf": True, "cbf_mode": "decentralized", "cbf_variant": "robust"}


