"""The robust DT-CLF (trolley_env.safety, clf='robust') and the command pipeline both robust stages predict with."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import trolley_env  # noqa: F401  (registers the envs)
from trolley_env import model
from trolley_env.config import ConfigError, from_dict
from trolley_env.safety import CommandPipeline, SafetyConfig, certify, predict_pipeline
from trolley_env.wrappers import SafetyShield
from tests.lagged_plant import simulate


def bang_bang(period: int):  # type: ignore[no-untyped-def]
    """Leader fast and follower slow for ``period`` steps, then the other way round: a policy that corrects
    the distance with full-speed differences."""
    return lambda k: (0.6, 0.0, 0.05, 0.0) if (k // period) % 2 == 0 else (0.05, 0.0, 0.6, 0.0)


@pytest.mark.parametrize("dead", [0.05, 0.08])
def test_robust_clf_holds_the_distance_on_a_lagged_noisy_plant(dead: float) -> None:
    # 2 mm pose noise excites the loop; the paper's DT-CLF on the measured, late state breaks the queue
    paper = simulate(SafetyConfig(), bang_bang(4), dead=dead, steps=80, pose_noise=0.002)
    robust = simulate(SafetyConfig(clf="robust", dead_time_s=dead), bang_bang(4), dead=dead, steps=80, pose_noise=0.002)
    # measured (AMD EPYC, 2026-12-25): the paper's 6.9 / 8.0 cm, the robust 1.2 / 1.5 cm at 50 / 80 ms
    assert paper.max_distance_error_cm > 5.0  # past the 5 cm break
    assert robust.max_distance_error_cm < 2.5


def test_robust_clf_bounds_the_distance_where_the_paper_diverges() -> None:
    # noise-free, from e = 0, 20 s: against 80 ms dead time and the lag the paper's filter drifts into a
    # growing oscillation; the robust one keeps a bounded one (every bang-bang period 1-6 steps, 2 cm or less)
    robust = SafetyConfig(clf="robust", dead_time_s=0.08)
    # measured (AMD EPYC, 2026-12-25): the paper's 8.1 cm; the robust at most 1.96 cm (period 2; 0 for the others)
    assert simulate(SafetyConfig(), bang_bang(4), dead=0.08, steps=200).max_distance_error_cm > 5.0
    for period in range(1, 7):
        assert simulate(robust, bang_bang(period), dead=0.08, steps=200).max_distance_error_cm < 2.5


def test_the_prediction_needs_the_whole_pipeline() -> None:
    # T = 0.24 s > dt: predicting with the last command alone mistakes a bang-bang sequence and oscillates
    robust = SafetyConfig(clf="robust", dead_time_s=0.08)
    assert simulate(robust, bang_bang(3), dead=0.08, steps=200).max_distance_error_cm < 1e-6
    assert simulate(robust, bang_bang(3), dead=0.08, steps=200, history=False).max_distance_error_cm > 1.0


def test_predict_pipeline_replays_the_commands_oldest_first() -> None:
    x = model.state_from_pose(np.array([0.0, 0.0, 0.3]), 2.0)
    a, b = np.array([0.1, 0.5, 0.1, -0.2]), np.array([0.4, -0.3, 0.2, 0.6])
    # T = 0.16 s, dt = 0.1 s: the newest (b) acts for the last 0.1 s, the older (a) for the 0.06 s before
    expected = model.step(model.step(x, a, 0.06), b, 0.1)
    np.testing.assert_allclose(predict_pipeline(x, np.array([a, b]), 0.16, 0.1), expected, atol=1e-15)
    # a single command fills the horizon; older commands than needed do not matter
    np.testing.assert_allclose(predict_pipeline(x, b[None], 0.16, 0.1), model.step(x, b, 0.16), atol=1e-15)
    np.testing.assert_allclose(predict_pipeline(x, np.array([b, a, b]), 0.16, 0.1), expected, atol=1e-15)


def test_robust_clf_is_the_paper_condition_at_the_predicted_state() -> None:
    l_ref = model.reference_distance(5)
    x = model.state_from_pose(np.array([0.0, 0.0, 0.2]), l_ref + 0.01)
    pending = np.array([[0.3, 0.1, 0.5, 0.0], [0.5, 0.0, 0.2, 0.1]])
    cfg = SafetyConfig(clf="robust", dead_time_s=0.07)
    _, report = certify(x, np.array([0.6, 0.0, 0.1, 0.0]), l_ref, cfg, u_previous=pending)
    predicted = predict_pipeline(x, pending, 0.11 + 0.07 + 0.05, 0.1)
    assert report.distance_error == pytest.approx(model.distance_error_sq(predicted, l_ref), abs=1e-12)
    assert report.clf_satisfied
    assert cfg.pipeline_length == 3 and SafetyConfig().pipeline_length == 0


def test_pipeline_keeps_what_the_prediction_needs() -> None:
    pipeline = CommandPipeline(SafetyConfig(cbf="robust", dead_time_s=0.07))  # T = 0.23 s: 3 commands
    assert pipeline.commands is None
    for k in range(5):
        pipeline.push(np.full(4, float(k)))
    np.testing.assert_array_equal(pipeline.commands, np.array([[2.0] * 4, [3.0] * 4, [4.0] * 4]))
    pipeline.clear()
    assert pipeline.commands is None


@pytest.mark.parametrize(
    ("u_previous", "match"),
    [(np.zeros((2, 3)), r"\(4,\) or \(m, 4\)"), (np.full((2, 4), np.nan), "finite"), (np.zeros(5), "u_previous")],
)
def test_bad_pipelines_are_named(u_previous: np.ndarray, match: str) -> None:
    l_ref = model.reference_distance(5)
    x = model.state_from_pose(np.array([0.0, 0.0, 0.0]), l_ref)
    with pytest.raises(ValueError, match=match):
        certify(x, np.zeros(4), l_ref, SafetyConfig(clf="robust"), u_previous=u_previous)


def test_bad_clf_variant_names_the_field() -> None:
    with pytest.raises(ConfigError, match="clf: must be one of paper, robust"):
        from_dict(SafetyConfig, {"clf": "fancy"})


def test_shield_hands_the_applied_commands_to_the_robust_filter() -> None:
    env = SafetyShield(gym.make("TrolleyQueue-v0", scenario="straight"), config={"clf": "robust", "cbf": "robust"})
    env.reset(seed=0)
    applied = []
    for _ in range(4):
        _, _, _, _, info = env.step(np.array([1.0, 0.5, 0.8, -0.5], dtype=np.float32))
        applied.append(info["command"])
    # the pipeline holds copies of the applied commands: exact
    np.testing.assert_array_equal(env._pipeline.commands, np.array(applied[-env.safety_config.pipeline_length :]))
    env.reset(seed=1)
    assert env._pipeline.commands is None  # a new episode starts at rest
    env.close()
