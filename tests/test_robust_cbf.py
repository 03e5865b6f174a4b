"""The robust CBF (trolley_env.safety, cbf='robust'): it keeps the band on a lagged plant where the paper's does not."""

from __future__ import annotations

import math

import numpy as np
import pytest

from baselines.evaluate import build_parser
from baselines.evaluate import main as evaluate_main
from baselines.policy import load_controller_config
from trolley_env import model
from trolley_env.config import ConfigError, from_dict
from trolley_env.safety import SafetyConfig, certify
from tests.lagged_plant import DEAD, TAU, simulate



def lagged_plant_max_phi(
    config: SafetyConfig, u_nominal: tuple[float, ...], tau: float = TAU, dead: float = DEAD
) -> float:
    """Largest |phi| (deg) when the filter drives the lagged plant with a constant ``u_nominal`` for 6 s."""
    return simulate(config, lambda _: u_nominal, tau, dead).max_phi_deg


@pytest.mark.parametrize("mode", ["decentralized", "centralized"])
@pytest.mark.parametrize("u_nominal", [(0.5, 1.0, 0.5, -0.3), (0.6, -1.0, 0.3, 1.0)])
def test_robust_cbf_keeps_the_band_on_a_lagged_plant(mode: str, u_nominal: tuple[float, ...]) -> None:
    r_cbf = (10.0, 1.0, 10.0, 1.0)
    paper = SafetyConfig(mode=mode, r_cbf=r_cbf)
    robust = SafetyConfig(mode=mode, r_cbf=r_cbf, cbf="robust", actuator_tau_s=TAU, dead_time_s=DEAD)
    # measured (AMD EPYC, 2026-12-25): the paper's 53.2-57.1 deg, the robust 49.00-49.01 deg, over the four cases;
    # the margins (2 deg, 1 deg) are far beyond what another CPU's last bits do to a 6 s closed loop
    assert lagged_plant_max_phi(paper, u_nominal) > 51.0
    assert lagged_plant_max_phi(robust, u_nominal) <= 50.0


def test_both_variants_hold_on_the_model_they_were_written_for() -> None:
    # an (almost) lag-free plant: the paper's filter holds, the robust one too
    for config in (SafetyConfig(), SafetyConfig(cbf="robust", actuator_tau_s=0.0)):
        # deg: 50.00000008 measured (the band's 50 deg, the 1e-4 s lag); 0.05 for another CPU's trig in the loop
        assert lagged_plant_max_phi(config, (0.5, 1.0, 0.5, -0.3), tau=1e-4, dead=0.0) <= 50.05


def test_paper_variant_is_unchanged_by_u_previous() -> None:
    rng = np.random.default_rng(0)
    l_ref = model.reference_distance(5)
    for _ in range(20):
        x = model.state_from_pose(np.array([0.0, 0.0, 0.0]), l_ref) + np.r_[0, 0, rng.uniform(-0.8, 0.8), 0, 0, 0]
        u = rng.uniform(-1, 1, 4) * [0.6, 1.0, 0.6, 1.0]
        a, _ = certify(x, u, l_ref, SafetyConfig())
        b, _ = certify(x, u, l_ref, SafetyConfig(), u_previous=rng.uniform(-1, 1, 4))
        np.testing.assert_array_equal(a, b)


def test_robust_cbf_is_the_paper_rows_at_the_predicted_state() -> None:
    l_ref = model.reference_distance(5)
    x = model.state_from_pose(np.array([0.0, 0.0, 0.0]), l_ref) + np.r_[0, 0, 0.7, 0, 0, 0]
    cfg = SafetyConfig(cbf="robust", dead_time_s=0.04, robust_margin_deg=2.0)
    previous = np.array([0.4, 0.8, 0.4, 0.0])
    _, report = certify(x, np.array([0.5, 1.0, 0.5, 0.0]), l_ref, cfg, u_previous=previous)
    predicted = model.step(x, previous, 0.11 + 0.04 + 0.05)
    np.testing.assert_allclose(report.barrier, model.barrier(predicted, math.radians(48.0)), atol=1e-12)
    assert cfg.prediction_horizon == pytest.approx(0.2)


@pytest.mark.parametrize(
    ("data", "match"),
    [
        ({"cbf": "fancy"}, "cbf: must be one of paper, robust"),
        ({"dead_time_s": -0.1}, "dead_time_s: must be a finite number >= 0"),
        ({"robust_margin_deg": 60.0}, "robust_margin_deg: must be below phi_max_deg"),
    ],
)
def test_bad_robust_settings_name_the_field(data: dict[str, object], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        from_dict(SafetyConfig, data)


def test_cli_and_configs_select_the_variant(capsys: pytest.CaptureFixture[str]) -> None:
    assert load_controller_config().safety.cbf == "paper"
    robust = load_controller_config().with_modules(robust=True)
    assert robust.safety.cbf == "robust" and robust.with_modules(robust=False).safety.cbf == "paper"
    assert build_parser().parse_args(["--scenario", "straight", "--robust-cbf"]).robust_cbf
    with pytest.raises(SystemExit):
        evaluate_main(["--scenario", "straight", "--robust-cbf", "--no-cbf"])
    assert "--robust-cbf: not allowed with --no-cbf" in capsys.readouterr().err


def test_agents_robust_cbf_reaches_the_shield() -> None:
    import gymnasium as gym

    import trolley_env  # noqa: F401  (registers the envs)
    from agents.config import TrainConfig
    from agents.policy import with_shield_cbf
    from trolley_env.wrappers import SafetyShield

    config = with_shield_cbf(TrainConfig())
    assert config.shield.config["cbf"] == "robust"
    env = SafetyShield(gym.make("TrolleyQueue-v0", scenario="straight"), config=config.shield.config)
    env.reset(seed=0)
    assert env.safety_config.cbf == "robust"
    applied = []
    for _ in range(3):  # the shield hands the commands it applied to the robust CBF's prediction
        _, _, _, _, info = env.step(np.array([1.0, 1.0, 1.0, 1.0], dtype=np.float32))
        applied.append(info["command"])
    # copies of the applied commands, oldest first: exact
    np.testing.assert_array_equal(env._pipeline.commands, np.array(applied[-env.safety_config.pipeline_length :]))
    env.close()
