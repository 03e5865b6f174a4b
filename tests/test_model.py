"""Tests of trolley_env/model.py: derivatives against finite differences, the corrected CBF sign, poses."""

from __future__ import annotations

import numpy as np
import pytest

from trolley_env import model

EPS = 1e-6  # finite-difference step (s)
PHI_MAX = np.radians(50.0)


def flow_derivative(fn, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Central difference of ``fn`` along the continuous kinematics: ``(fn(x + eps f) - fn(x - eps f)) / 2 eps``.

    ``model.step(x, u, +-eps)`` is ``x +- eps B(x) u``, so this is the directional derivative
    ``d fn / dx . x_dot`` to O(eps^2), independent of the closed-form rates under test.
    """
    ahead, behind = model.step(x, u, EPS), model.step(x, u, -EPS)
    return (np.asarray(fn(ahead)) - np.asarray(fn(behind))) / (2 * EPS)


def turning_case(robot: int, direction: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A state with robot ``robot`` steered to side ``direction`` (+1 left, -1 right) and a command turning
    the same way, both robots moving (some backwards)."""
    pose = [rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-np.pi, np.pi)]
    phi = rng.uniform(-0.3, 0.3, 2)
    phi[robot] = direction * rng.uniform(0.2, 0.9)
    x = model.state_from_pose(pose, rng.uniform(1.5, 2.6), phi)
    u = np.array([rng.uniform(-0.6, 0.6), rng.uniform(-1, 1), rng.uniform(-0.6, 0.6), rng.uniform(-1, 1)])
    u[1 + 2 * robot] = direction * rng.uniform(0.2, 1.0)
    return x, u


CASES = [(robot, direction) for robot in (0, 1) for direction in (1, -1)]


@pytest.mark.parametrize(("robot", "direction"), CASES)
def test_queue_yaw_and_distance_rates_match_finite_differences(robot: int, direction: int) -> None:
    rng = np.random.default_rng([0, robot, direction + 1])
    for _ in range(200):
        x, u = turning_case(robot, direction, rng)
        psi_fd = flow_derivative(lambda s, x=x: np.unwrap([model.queue_yaw(x), model.queue_yaw(s)])[1], x, u)
        assert model.queue_yaw_rate(x, u) == pytest.approx(float(psi_fd), abs=1e-7)
        assert model.distance_rate(x, u) == pytest.approx(
            float(flow_derivative(model.distance, x, u)), abs=1e-7
        )


@pytest.mark.parametrize(("robot", "direction"), CASES)
def test_barrier_rate_matches_finite_differences(robot: int, direction: int) -> None:
    rng = np.random.default_rng([1, robot, direction + 1])
    for _ in range(200):
        x, u = turning_case(robot, direction, rng)
        fd = flow_derivative(lambda s: model.barrier(s, PHI_MAX), x, u)
        np.testing.assert_allclose(model.barrier_rate(x, u), fd, atol=1e-7)


@pytest.mark.parametrize(("robot", "direction"), CASES)
def test_cbf_rows_give_minus_the_barrier_rate(robot: int, direction: int) -> None:
    """``h_i_dot = -A_i u``, checked against the finite difference, so ``A_i u <= gamma h_i`` is eq. 18."""
    rng = np.random.default_rng([2, robot, direction + 1])
    for _ in range(200):
        x, u = turning_case(robot, direction, rng)
        rows = model.cbf_rows(x)
        fd = flow_derivative(lambda s: model.barrier(s, PHI_MAX), x, u)
        np.testing.assert_allclose(-rows @ u, fd, atol=1e-7)
        # Each condition involves only its own robot's yaw rate (eqs. 25): w_j's column is zero.
        assert rows[0, 3] == 0.0 and rows[1, 1] == 0.0


def test_cbf_rows_batch_matches_single() -> None:
    rng = np.random.default_rng(3)
    xs = np.stack([turning_case(i % 2, 1 - 2 * (i % 3 == 0), rng)[0] for i in range(20)])
    np.testing.assert_allclose(model.cbf_rows(xs), np.stack([model.cbf_rows(x) for x in xs]))


def _heading(theta: float) -> np.ndarray:
    return np.array([np.cos(theta), np.sin(theta)])


def paper_leader_barrier_rate(x: np.ndarray, u: np.ndarray) -> float:
    """The leader's ``h_0_dot`` with eqs. 21-23 exactly as printed (``i = 0``, ``j = 1``).

    ``psi_dot = (v_i / L) psi^{-perp} . theta_i + (v_j / L) psi^{perp} . theta_j`` with ``z^{-perp}`` the
    rotation by -pi/2, and ``h_i_dot = -phi_i (psi_dot - w_i)`` in the paper's ``phi = psi - theta``.
    """
    psi, length = model.queue_yaw(x), model.distance(x)
    minus_perp = np.array([np.sin(psi), -np.cos(psi)])
    perp = -minus_perp
    psi_dot = (u[0] * minus_perp @ _heading(x[2]) + u[2] * perp @ _heading(x[5])) / length
    phi_paper = model.wrap_angle(psi - x[2])
    return float(-phi_paper * (psi_dot - u[1]))


def paper_follower_barrier_rate(x: np.ndarray, u: np.ndarray) -> float:
    """The follower's ``h_1_dot`` with eqs. 21-23 as printed (``i = 1``, ``j = 0``)."""
    psi, length = model.queue_yaw(x), model.distance(x)
    minus_perp = np.array([np.sin(psi), -np.cos(psi)])
    psi_dot = (u[2] * minus_perp @ _heading(x[5]) - u[0] * minus_perp @ _heading(x[2])) / length
    phi_paper = model.wrap_angle(psi - x[5])
    return float(-phi_paper * (psi_dot - u[3]))


def test_paper_printed_sign_fails_for_the_leader_only() -> None:
    """DESIGN.md 3.4: eqs. 21-22 as printed are right for the follower; for the leader the sign flips.

    The finite difference of the kinematics (the ground truth) must reject the printed leader formula
    whenever the leader moves while steered, and accept the printed follower formula and the model's rows.
    """
    rng = np.random.default_rng(4)
    wrong = 0
    for _ in range(200):
        x, u = turning_case(0, 1 if rng.random() < 0.5 else -1, rng)
        truth = flow_derivative(lambda s: model.barrier(s, PHI_MAX), x, u)
        assert paper_follower_barrier_rate(x, u) == pytest.approx(truth[1], abs=1e-7)
        assert -(model.cbf_rows(x) @ u)[0] == pytest.approx(truth[0], abs=1e-7)
        # As printed, the leader's psi_dot has the wrong sign: h_0_dot is off by -2 phi_0 psi_dot.
        error = paper_leader_barrier_rate(x, u) - truth[0]
        psi_dot = model.queue_yaw_rate(x, u)
        assert error == pytest.approx(-2 * model.steering_angles(x)[0] * psi_dot, abs=1e-6)
        wrong += abs(error) > 1e-3
    assert wrong > 180


def test_paper_sign_would_fail_the_finite_difference_check() -> None:
    """The same check as above, for one hand-made case, with the numbers spelled out."""
    x = model.state_from_pose([0.0, 0.0, 0.0], 1.98, [np.radians(40.0), 0.0])
    u = np.array([0.5, 0.0, 0.0, 0.0])  # only the leader drives, straight along its heading
    truth = flow_derivative(lambda s: model.barrier(s, PHI_MAX), x, u)[0]
    # The leader pulls the queue toward its heading: phi_0 shrinks, h_0 grows.
    assert truth > 0
    assert paper_leader_barrier_rate(x, u) == pytest.approx(-truth, rel=1e-6)
    assert model.barrier_rate(x, u)[0] == pytest.approx(truth, rel=1e-6)


def test_state_from_pose_round_trip() -> None:
    rng = np.random.default_rng(5)
    for _ in range(200):
        pose = np.array([rng.uniform(-10, 10), rng.uniform(-10, 10), rng.uniform(-np.pi, np.pi)])
        length, phi = rng.uniform(0.5, 3.0), rng.uniform(-1.4, 1.4, 2)
        x = model.state_from_pose(pose, length, phi)
        got = model.system_pose(x)
        np.testing.assert_allclose(got[:2], pose[:2], atol=1e-12)
        assert model.wrap_angle(got[2] - pose[2]) == pytest.approx(0.0, abs=1e-12)
        assert model.distance(x) == pytest.approx(length, abs=1e-12)
        np.testing.assert_allclose(model.steering_angles(x), phi, atol=1e-12)
        assert model.distance_error_sq(x, 1.98) == pytest.approx(length**2 - 1.98**2, abs=1e-12)


def test_reference_distance() -> None:
    assert model.reference_distance(5) == pytest.approx(1.98)
    assert model.reference_distance(8) == pytest.approx(2.559)
    assert model.reference_distance(3) == pytest.approx(1.98 - 2 * 0.193)
    for bad in (0, -1, 2.5):
        with pytest.raises(ValueError, match="n_trolleys"):
            model.reference_distance(bad)


def test_step_is_euler_of_state_derivative() -> None:
    rng = np.random.default_rng(6)
    x, u = turning_case(1, 1, rng)
    nxt = model.step(x, u, 0.1)
    expected = x + 0.1 * model.state_derivative(x, u)
    np.testing.assert_allclose(nxt[[0, 1, 3, 4]], expected[[0, 1, 3, 4]])
    np.testing.assert_allclose(model.wrap_angle(nxt[[2, 5]] - expected[[2, 5]]), 0.0, atol=1e-12)


def _numpy_arctan2_is_libm() -> bool:
    """Whether numpy's float64 ``arctan2`` runs its baseline loop here, which calls libm's ``atan2`` (what
    ``math.atan2`` calls): on AVX-512 numpy has a loop of its own (SVML, documented up to 4 ulp apart)."""
    from numpy.lib.introspect import opt_func_info

    loops = {info["current"] for f in opt_func_info(func_name="^arctan2$", signature="^d").values()
             for info in f.values()}
    return all(loop.startswith("baseline") for loop in loops)


#: rad: how far an angle from ``arctan2`` may move where numpy's loop is not libm's (4 ulp of pi, plus the wrap)
ATAN2_TOL = 8 * float(np.spacing(np.pi))


def test_one_state_fast_paths_equal_the_batched_functions_bit_for_bit() -> None:
    """The one-state paths (Python floats) do the batched (numpy) path's operations: equal, not just close;
    the angles, from ``arctan2``, bit for bit where numpy's ``arctan2`` is libm's (AMD's AVX2, the baseline),
    else within :data:`ATAN2_TOL` (Intel's AVX-512).

    Includes headings near +-pi and coincident-ish robots, where a different formula would show."""
    rng = np.random.default_rng(11)
    xs = rng.uniform(-4.0, 4.0, (500, 6))
    xs[:, [2, 5]] = rng.uniform(-np.pi, np.pi, (500, 2))
    xs[:50, [2, 5]] = np.pi - rng.uniform(0, 1e-12, (50, 2))
    xs[50:100, 3:5] = xs[50:100, 0:2] + rng.normal(0, 1e-9, (50, 2))
    exact = _numpy_arctan2_is_libm()
    for fn in (model.distance, model.queue_yaw, model.system_pose, model.steering_angles):
        batched = np.asarray(fn(xs))
        single = np.array([fn(x) for x in xs])
        if exact or fn is model.distance:  # hypot: no arctan2
            assert np.array_equal(single, batched), fn.__name__
        else:  # angles near +-pi may land on either side of the wrap: compare them wrapped
            diff = single - batched
            if fn is model.system_pose:
                assert np.array_equal(single[:, :2], batched[:, :2]), fn.__name__
                diff = diff[:, 2]
            np.testing.assert_allclose(model.wrap_angle(diff), 0.0, rtol=0.0, atol=ATAN2_TOL, err_msg=fn.__name__)
    angles = rng.uniform(-20.0, 20.0, 1000)
    assert np.array_equal([model.wrap_angle(float(a)) for a in angles], model.wrap_angle(angles))
    assert all(type(model.wrap_angle(float(a))) is float for a in angles[:5])


def test_pose_angles_distance_is_the_three_functions_bit_for_bit() -> None:
    """The env's one-pass snapshot of a state gives exactly what system_pose, steering_angles and distance give
    (headings spread over several turns, so the wraps are exercised), and refuses a batch by name."""
    rng = np.random.default_rng(3)
    for _ in range(500):
        x = rng.uniform(-20, 20, 6)
        x[[2, 5]] = rng.uniform(-4 * np.pi, 4 * np.pi, 2)
        pose, phi, length = model.pose_angles_distance(x)
        assert pose.tobytes() == model.system_pose(x).tobytes()
        assert phi.tobytes() == model.steering_angles(x).tobytes()
        assert type(length) is float and length == model.distance(x)
    with pytest.raises(ValueError, match=r"pose_angles_distance takes one state of shape \(6,\)"):
        model.pose_angles_distance(np.zeros((2, 6)))


def test_nominal_trolley_poses_nest_the_queue_between_the_robots() -> None:
    """Along +x with the robots L_ref apart: trolley 1's centre gap + length/2 behind the leader, the next ones
    a pitch further each, all heading along the queue; the robots twice as far apart stretch it evenly."""
    n, length = 5, 0.79
    _, gap = model.queue_layout(n, length)
    l_ref = model.reference_distance(n)
    x = np.array([l_ref, 0.0, 0.3, 0.0, 0.0, -0.2])  # the robots' own headings do not move the trolleys
    poses = model.nominal_trolley_poses(x, n, length)
    assert poses.shape == (n, 3)
    behind = gap + 0.5 * length + model.L_REF_PER_TROLLEY * np.arange(n)
    np.testing.assert_allclose(poses[:, 0], l_ref - behind, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(poses[:, 1:], 0.0)
    stretched = model.nominal_trolley_poses(np.array([2 * l_ref, 0.0, 0.0, 0.0, 0.0, 0.0]), n, length)
    np.testing.assert_allclose(stretched[:, 0], 2 * l_ref - 2 * behind, rtol=0, atol=1e-12)
    turned = model.nominal_trolley_poses(np.array([0.0, l_ref, 0.0, 0.0, 0.0, 0.0]), n, length)
    np.testing.assert_allclose(turned[:, 1], l_ref - behind, rtol=0, atol=1e-12)
    np.testing.assert_allclose(turned[:, 2], np.pi / 2, rtol=0, atol=1e-15)
    with pytest.raises(ValueError, match="one state"):
        model.nominal_trolley_poses(np.zeros((2, 6)), n, length)


@pytest.mark.parametrize(
    "value",
    [np.array([0.1, -0.7, 1e-30, 3.0], np.float32), np.array([0.1, -0.7, 1e-300, 3.0]), [1, 2, 3, 4], (0.5, 0, -1, 2),
     np.arange(4), np.array([0.1, 0.2, 0.3, 0.4])[::-1], np.array([[0.1, 0.2, 0.3, 0.4]])[0, :]],
)
def test_finite_floats_are_finite_vectors_values(value: object) -> None:
    """The fast path (a float32 or float64 array) and the general one give the same Python floats, bit for bit."""
    floats = model.finite_floats(value, 4, "u")
    assert all(type(v) is float for v in floats)
    assert np.array(floats).view(np.int64).tolist() == model.finite_vector(value, 4, "u").view(np.int64).tolist()


@pytest.mark.parametrize(
    "value, match",
    [(np.array([0.1, np.nan, 0.0, 0.0], np.float32), "finite"), (np.array([np.inf, 0.0, 0.0, 0.0]), "finite"),
     (np.zeros(5), "shape"), (np.zeros((2, 2)), "shape"), (["a", 1, 2, 3], "real numbers"),
     (np.array([True, False, True, True]), "real numbers"), (np.zeros(4, np.complex128), "real numbers")],
)
def test_finite_floats_refuse_what_finite_vector_refuses(value: object, match: str) -> None:
    with pytest.raises(ValueError, match=f"u must .*{match}"):
        model.finite_floats(value, 4, "u")
