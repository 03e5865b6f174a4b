"""Tests of the safety filter (trolley_env/safety/): its config and what ``certify`` guarantees.

The constraint checks are independent of the filter's own arithmetic: the DT-CLF through
``model.step`` + ``model.distance_error_sq``, the CBF through a finite difference of ``model.barrier`` along
the kinematics. Its small exact solvers are compared with library solvers in ``tests/test_qp_solvers.py``.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from trolley_env import model
from trolley_env.config import ConfigError, EnvConfig
from trolley_env.safety import SafetyConfig, certify, decentralized_split
from tests.safety_helpers import L_REF, random_cases, random_command, random_state

MODES = ("decentralized", "centralized")
FD_EPS = 1e-6  # finite-difference step (s)


# ---------------------------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------------------------


def next_error(x: np.ndarray, u: np.ndarray, cfg: SafetyConfig) -> float:
    """``e_{k+1}`` from the model's Euler step."""
    return float(model.distance_error_sq(model.step(x, u, cfg.dt), L_REF))


def clf_holds(x: np.ndarray, u: np.ndarray, cfg: SafetyConfig, margin: float = 1e-8) -> bool:
    """``|e_{k+1}| <= sqrt(1 - c) |e_k|`` (the DT-CLF condition), independently of the filter."""
    return (
        abs(next_error(x, u, cfg)) <= math.sqrt(1 - cfg.c) * abs(model.distance_error_sq(x, L_REF)) + margin
    )


def cbf_margin(x: np.ndarray, u: np.ndarray, cfg: SafetyConfig) -> np.ndarray:
    """``h_i_dot + gamma h_i`` for both robots, ``h_dot`` by a central difference along the kinematics."""
    ahead, behind = model.step(x, u, FD_EPS), model.step(x, u, -FD_EPS)
    h_dot = (model.barrier(ahead, cfg.phi_max) - model.barrier(behind, cfg.phi_max)) / (2 * FD_EPS)
    return h_dot + cfg.gamma * model.barrier(x, cfg.phi_max)


def in_bounds(u: np.ndarray, cfg: SafetyConfig) -> bool:
    return bool(np.all(u >= np.array(cfg.lower)) and np.all(u <= np.array(cfg.upper)))


# ---------------------------------------------------------------------------------------------------------
# configuration
# ---------------------------------------------------------------------------------------------------------


def test_config_defaults() -> None:
    cfg = SafetyConfig()
    assert (cfg.c, cfg.gamma, cfg.phi_max_deg, cfg.dt, cfg.v_max, cfg.w_max) == (
        0.5,
        5.0,
        50.0,
        0.1,
        0.6,
        1.0,
    )
    assert cfg.phi_max == pytest.approx(np.radians(50.0))
    assert cfg.mode == "decentralized" and cfg.enable_clf and cfg.enable_cbf
    assert cfg.shares == ((0.5, 0.5), (0.5, 0.5))
    assert SafetyConfig(eta=((3.0, 1.0), (1.0, 1.0))).shares[0] == (0.75, 0.25)
    env = EnvConfig(control_hz=20)
    derived = SafetyConfig.from_env(env, mode="centralized")
    assert (derived.dt, derived.v_max, derived.mode) == (0.05, env.limits.v_max, "centralized")


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("c", 0.0),
        ("c", 1.5),
        ("gamma", -1.0),
        ("phi_max_deg", 200.0),
        ("dt", math.nan),
        ("v_max", 0.0),
        ("mode", "distributed"),
        ("r_clf", (1.0, -1.0)),
        ("r_cbf", (1.0, 1.0)),
        ("eta", ((1.0, 0.0), (1.0, 1.0))),
    ],
)
def test_config_rejects_bad_values_naming_the_field(field: str, value: object) -> None:
    with pytest.raises(ConfigError, match=field):
        SafetyConfig(**{field: value})


# ---------------------------------------------------------------------------------------------------------
# the filter
# ---------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("mode", MODES)
def test_cbf_condition_and_bounds_hold_after_filtering(mode: str) -> None:
    cfg = SafetyConfig(mode=mode)
    feasible = 0
    for x, u in random_cases(10, 2000):
        u_safe, report = certify(x, u, L_REF, cfg)
        assert in_bounds(u_safe, cfg) and np.all(np.isfinite(u_safe))
        expected = model.cbf_rows(x) @ u_safe - cfg.gamma * model.barrier(x, cfg.phi_max)
        np.testing.assert_allclose(report.cbf_residuals, expected, atol=1e-12)
        if report.cbf_feasible:
            feasible += 1
            assert report.cbf_satisfied
            assert np.all(cbf_margin(x, u_safe, cfg) >= -1e-6)
    assert feasible > 1800


def test_clf_condition_holds_after_filtering() -> None:
    rng = np.random.default_rng(11)
    cfg = SafetyConfig(enable_cbf=False)
    feasible = 0
    for _ in range(2000):
        x, u = random_state(rng, length_sd=0.2 if rng.random() < 0.2 else 0.02), random_command(rng)
        u_safe, report = certify(x, u, L_REF, cfg)
        assert in_bounds(u_safe, cfg)
        assert u_safe[1] == np.clip(u[1], -1, 1) and u_safe[3] == np.clip(u[3], -1, 1)  # the CLF keeps w
        e_now, e_next = model.distance_error_sq(x, L_REF), next_error(x, u_safe, cfg)
        assert report.clf_residual == pytest.approx(e_next**2 - (1 - cfg.c) * e_now**2, abs=1e-12)
        if report.clf_feasible:
            feasible += 1
            assert clf_holds(x, u_safe, cfg) and report.clf_satisfied
    assert feasible > 1500


@pytest.mark.parametrize("mode", MODES)
def test_full_pipeline_reports_both_constraints_truthfully(mode: str) -> None:
    """The CBF may undo the CLF's correction; the report must say so. Where the CBF left the CLF's command
    alone, both conditions hold."""
    cfg = SafetyConfig(mode=mode)
    both = 0
    for x, u in random_cases(12, 1500):
        u_safe, report = certify(x, u, L_REF, cfg)
        assert report.clf_satisfied == clf_holds(
            x, u_safe, cfg, margin=2e-9 * (1 + abs(report.distance_error))
        )
        if report.clf_feasible and report.cbf_feasible and np.array_equal(u_safe, report.u_clf):
            both += 1
            assert clf_holds(x, u_safe, cfg) and np.all(cbf_margin(x, u_safe, cfg) >= -1e-6)
        assert report.correction == pytest.approx(float(np.linalg.norm(u_safe - u)))
    assert both > 900


def test_decentralized_shares_sum_to_the_centralized_constraint() -> None:
    rng = np.random.default_rng(13)
    for _ in range(500):
        rows, rhs = rng.normal(size=(2, 4)), rng.normal(size=2)
        eta = tuple(tuple(float(v) for v in rng.uniform(0.1, 5.0, 2)) for _ in range(2))
        shares = SafetyConfig(eta=eta).shares
        split = decentralized_split(rows.tolist(), rhs.tolist(), shares)
        u = rng.normal(size=4)
        lhs = sum(np.array(rows_k) @ u[2 * k : 2 * k + 2] for k, (rows_k, _) in enumerate(split))
        np.testing.assert_allclose(lhs, rows @ u, atol=1e-12)
        np.testing.assert_allclose(sum(np.array(rhs_k) for _, rhs_k in split), rhs, atol=1e-12)


def test_decentralized_filter_satisfies_centralized_constraint_and_is_more_conservative() -> None:
    dec, cen = SafetyConfig(enable_clf=False), SafetyConfig(enable_clf=False, mode="centralized")
    weights = np.array(dec.r_cbf)
    compared = 0
    for x, u in random_cases(14, 1500, scale=1.0):
        u_dec, rep_dec = certify(x, u, L_REF, dec)
        u_cen, rep_cen = certify(x, u, L_REF, cen)
        if rep_dec.cbf_feasible:
            assert max(rep_dec.cbf_residuals) <= 1e-9  # both robots' shares met => eq. 27 met
            assert rep_cen.cbf_feasible
            # the split restricts each robot further: never closer to the nominal than eq. 27's optimum
            assert weights @ (u_dec - u) ** 2 >= weights @ (u_cen - u) ** 2 - 1e-9
            compared += 1
    assert compared > 1300


@pytest.mark.parametrize("mode", MODES)
def test_safe_command_is_left_unchanged(mode: str) -> None:
    """Commands that independently pass both conditions (with a margin) come back bit for bit."""
    rng = np.random.default_rng(15)
    cfg = SafetyConfig(mode=mode)
    unchanged = 0
    for _ in range(3000):
        x = random_state(rng, phi_deg=45.0)
        u = random_command(rng, scale=1.0)
        # aim the speeds at halving the distance error, so that some commands pass the DT-CLF
        phi, error = model.steering_angles(x), model.distance(x) - L_REF
        u[0] = np.clip(
            (u[2] * np.cos(phi[1]) - rng.uniform(0.3, 0.7) * error / cfg.dt) / np.cos(phi[0]), -0.6, 0.6
        )
        if not clf_holds(x, u, cfg, margin=-1e-7) or np.any(cbf_margin(x, u, cfg) < 1e-6):
            continue
        if mode == "decentralized":  # each robot must also meet its own shares (eqs. 30-31)
            rows, rhs = model.cbf_rows(x), cfg.gamma * model.barrier(x, cfg.phi_max)
            split = decentralized_split(rows.tolist(), rhs.tolist(), cfg.shares)
            if any(
                np.any(np.array(r) @ u[2 * k : 2 * k + 2] > np.array(b) - 1e-9)
                for k, (r, b) in enumerate(split)
            ):
                continue
        u_safe, report = certify(x, u, L_REF, cfg)
        assert np.array_equal(u_safe, u) and not report.intervened and report.correction == 0.0
        assert not report.clf_active and report.cbf_active == (False, False)
        unchanged += 1
    assert unchanged > 200


@pytest.mark.parametrize("mode", MODES)
def test_corrected_leader_sign(mode: str) -> None:
    """DESIGN.md 3.4. With the paper's printed sign the leader's ``psi_dot`` flips (tests/test_model.py):
    ``h_0_dot`` would read ``-phi_0 (w_0 + psi_dot)``. Two cases where that formula and the truth disagree."""
    cfg = SafetyConfig(mode=mode, enable_clf=False)

    def paper_margin(x: np.ndarray, u: np.ndarray) -> float:
        phi0 = model.steering_angles(x)[0]
        return float(
            -phi0 * (u[1] + model.queue_yaw_rate(x, u)) + cfg.gamma * model.barrier(x, cfg.phi_max)[0]
        )

    # Forward, leader steered 48 deg and turning slowly further out: safe (its pull on the queue shrinks
    # phi_0), so it must pass unchanged; the printed sign would call it unsafe and brake it.
    x = model.state_from_pose([0.0, 0.0, 0.3], L_REF, np.radians([48.0, 0.0]))
    u = np.array([0.6, 0.25, 0.6, 0.0])
    assert cbf_margin(x, u, cfg)[0] > 0.05 and paper_margin(x, u) < -0.05
    u_safe, report = certify(x, u, L_REF, cfg)
    assert np.array_equal(u_safe, u) and not report.intervened

    # Backing up with the leader steered 49.5 deg: unsafe (phi_0 grows), so the filter must act and the
    # true condition must hold afterwards; the printed sign would call it safe and let it through.
    x = model.state_from_pose([0.0, 0.0, 0.3], L_REF, np.radians([49.5, 0.0]))
    u = np.array([-0.4, 0.0, -0.4, 0.0])
    assert cbf_margin(x, u, cfg)[0] < -0.05 and paper_margin(x, u) > 0.05
    u_safe, report = certify(x, u, L_REF, cfg)
    assert report.intervened and report.cbf_active[0] and report.cbf_feasible
    assert np.all(cbf_margin(x, u_safe, cfg) >= -1e-6)


def test_disabled_stages_pass_the_command_through() -> None:
    off = SafetyConfig(enable_clf=False, enable_cbf=False)
    for x, u in random_cases(16, 200, scale=1.5):
        u_safe, report = certify(x, u, L_REF, off)
        np.testing.assert_array_equal(u_safe, np.clip(u, off.lower, off.upper))
        assert report.clipped == bool(np.any(u_safe != u))
        assert not report.clf_active and report.cbf_active == (False, False)


def test_clf_infeasible_returns_least_violating_bounded_command() -> None:
    """The robots are 0.6 m too far apart: one 0.1 s step cannot remove 30 % of e."""
    cfg = SafetyConfig(enable_cbf=False)
    rng = np.random.default_rng(17)
    for trial in range(50):
        x = model.state_from_pose(
            [0.0, 0.0, rng.uniform(-3, 3)], L_REF + 0.6, np.radians(rng.uniform(-40, 40, 2))
        )
        u_safe, report = certify(x, random_command(rng), L_REF, cfg)
        assert not report.clf_feasible and report.clf_relaxation > 0 and not report.clf_satisfied
        assert in_bounds(u_safe, cfg) and np.all(np.isfinite(u_safe))
        # least violating: no command in the box brings e_{k+1} closer to zero
        best = abs(next_error(x, u_safe, cfg))
        for _ in range(200):
            assert best <= abs(next_error(x, random_command(rng, scale=1.0), cfg)) + 1e-12
        corners = [np.array([a, 0.0, b, 0.0]) for a in (-0.6, 0.6) for b in (-0.6, 0.6)]
        assert best <= min(abs(next_error(x, c, cfg)) for c in corners) + 1e-12


@pytest.mark.parametrize("mode", MODES)
def test_cbf_infeasible_returns_least_violating_bounded_command(mode: str) -> None:
    """The leader is already at 80 deg, beyond phi_max: it cannot come back at gamma's rate within w_max."""
    cfg = SafetyConfig(mode=mode, enable_clf=False, w_max=0.3)
    rng = np.random.default_rng(18)
    for _ in range(50):
        x = model.state_from_pose(
            [0.0, 0.0, rng.uniform(-3, 3)], L_REF, np.radians([80.0, rng.uniform(-30, 30)])
        )
        u_safe, report = certify(x, random_command(rng), L_REF, cfg)
        assert not report.cbf_feasible and report.cbf_relaxation > 0 and not report.cbf_satisfied
        assert in_bounds(u_safe, cfg) and np.all(np.isfinite(u_safe))
        if mode == "centralized":  # least violating: the LP optimum of max_i residual_i
            worst = max(report.cbf_residuals)
            for _ in range(200):
                u = random_command(rng, scale=1.0) * np.array([1, 0.3, 1, 0.3])
                residual = model.cbf_rows(x) @ u - cfg.gamma * model.barrier(x, cfg.phi_max)
                assert worst <= residual.max() + 1e-8


@pytest.mark.parametrize(
    ("state", "command", "l_ref", "message"),
    [
        ([0.0, 0.0, 0.0, -2.0, 0.0, math.nan], [0.1, 0, 0.1, 0], L_REF, "state"),
        ([0.0, 0.0, 0.0, -2.0, 0.0], [0.1, 0, 0.1, 0], L_REF, "state"),
        ([[0.0, 0.0, 0.0, -2.0, 0.0, 0.0]] * 2, [0.1, 0, 0.1, 0], L_REF, "state"),
        (["a", 0.0, 0.0, -2.0, 0.0, 0.0], [0.1, 0, 0.1, 0], L_REF, "state"),
        ([0.0, 0.0, 0.0, -2.0, 0.0, 0.0], [0.1, math.inf, 0.1, 0], L_REF, "u_nominal"),
        ([0.0, 0.0, 0.0, -2.0, 0.0, 0.0], [0.1, 0, 0.1], L_REF, "u_nominal"),
        ([0.0, 0.0, 0.0, -2.0, 0.0, 0.0], None, L_REF, "u_nominal"),
        ([0.0, 0.0, 0.0, -2.0, 0.0, 0.0], [0.1, 0, 0.1, 0], math.nan, "l_ref"),
        ([0.0, 0.0, 0.0, -2.0, 0.0, 0.0], [0.1, 0, 0.1, 0], -1.0, "l_ref"),
        ([0.0, 0.0, 0.0, -2.0, 0.0, 0.0], [0.1, 0, 0.1, 0], "1.98", "l_ref"),
        ([1.0, 1.0, 0.0, 1.0, 1.0, 0.0], [0.1, 0, 0.1, 0], L_REF, "one point"),
    ],
)
def test_bad_inputs_raise_value_error_naming_them(state, command, l_ref, message) -> None:
    with pytest.raises(ValueError, match=message):
        certify(state, command, l_ref)


def test_huge_finite_nominal_is_clipped_not_an_overflow() -> None:
    """A finite nominal command far outside the bounds is clipped (the report's correction once overflowed)."""
    x = np.array([0.0, 0.0, 0.0, -L_REF, 0.0, 0.0])
    u_safe, report = certify(x, [1e200, -1e300, 0.1, 0.0], L_REF)
    assert report.clipped and np.all(np.isfinite(u_safe)) and in_bounds(u_safe, SafetyConfig())
    assert report.correction == pytest.approx(1e300)


def test_wrong_config_type_raises() -> None:
    with pytest.raises(TypeError, match="SafetyConfig"):
        certify(np.array([0.0, 0.0, 0.0, -2.0, 0.0, 0.0]), np.zeros(4), L_REF, {"mode": "centralized"})  # type: ignore[arg-type]


def test_report_is_plain_data() -> None:
    x = model.state_from_pose([1.0, 2.0, 0.4], L_REF + 0.02, np.radians([30.0, -20.0]))
    _, report = certify(x, np.array([0.7, 0.3, 0.5, -0.2]), L_REF)
    data = report.as_dict()
    json.dumps(data)  # no numpy types left
    assert data["clipped"] and data["clf_active"] and data["clf_satisfied"]
    assert all(data[k] >= 0 for k in ("clf_time_ms", "cbf_time_ms", "total_time_ms"))
    assert data["total_time_ms"] >= data["clf_time_ms"] + data["cbf_time_ms"]


@pytest.mark.parametrize("mode", MODES)
def test_extreme_states_never_raise_and_stay_bounded(mode: str) -> None:
    """Control-loop robustness: any steering angle, L from 10 um to 30 m, parallel headings, huge commands."""
    rng = np.random.default_rng(19)
    configs = [SafetyConfig(mode=mode, c=c) for c in (0.5, 1.0, 1e-6)]
    for i in range(1500):
        length = 10 ** rng.uniform(-5, 1.5)
        x = model.state_from_pose(rng.uniform(-100, 100, 3), length, rng.uniform(-np.pi, np.pi, 2))
        if i % 10 == 0:
            x[5] = x[2]
        cfg = configs[i % 3]
        u_safe, report = certify(x, rng.normal(size=4) * 10 ** rng.uniform(-3, 2), 10 ** rng.uniform(-1, 1), cfg)
        assert in_bounds(u_safe, cfg) and np.all(np.isfinite(u_safe))
        assert math.isfinite(report.clf_residual) and np.all(np.isfinite(report.cbf_residuals))
