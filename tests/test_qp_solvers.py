"""The safety filter's small exact solvers (trolley_env/safety/qp.py, qp_band.py) against library solvers:
the polytope projection against OSQP, its least violation against SciPy's HiGHS, the band projection against a
dense sampling of the feasible set's boundary."""

from __future__ import annotations

import math

import numpy as np
import osqp
import pytest
import scipy.sparse as sp
from scipy.optimize import linprog

from trolley_env import model
from trolley_env.safety import clf_quadratic
from trolley_env.safety.qp import project_onto_polytope
from trolley_env.safety.qp_band import Quadratic2, project_onto_quadratic_band
from tests.safety_helpers import L_REF, random_cases, random_state


def osqp_projection(t, w, rows, rhs, lower, upper) -> tuple[np.ndarray | None, str]:
    """``min sum w (x - t)^2, rows x <= rhs, lower <= x <= upper`` with OSQP at tight tolerances."""
    n = len(t)
    solver = osqp.OSQP(algebra="builtin")  # naming it skips a per-call probe of the algebras
    solver.setup(
        sp.csc_matrix(np.diag(2 * w)),
        -2 * w * t,
        sp.csc_matrix(np.vstack([rows, np.eye(n)])),
        np.concatenate([np.full(len(rhs), -np.inf), lower]),
        np.concatenate([rhs, upper]),
        verbose=False,
        eps_abs=1e-10,
        eps_rel=1e-10,
        polishing=True,
        max_iter=100000,
    )
    result = solver.solve(raise_error=False)
    return result.x, result.info.status


def lp_least_violation(rows, rhs, lower, upper) -> float:
    """``min_{box} max_i rows_i x - rhs_i`` with SciPy's HiGHS."""
    n = rows.shape[1]
    lp = linprog(
        np.r_[np.zeros(n), 1.0],
        A_ub=np.c_[rows, -np.ones(len(rhs))],
        b_ub=rhs,
        bounds=[*zip(lower, upper), (None, None)],
        method="highs",
    )
    assert lp.status == 0
    return float(lp.fun)


def random_polytope_instance(rng: np.random.Generator, n: int):
    t = rng.normal(size=n) * 1.5
    w = rng.uniform(0.2, 3.0, n)
    rows = rng.normal(size=(2, n)) * (rng.random((2, n)) > 0.2)  # some zero entries, as in the CBF rows
    rhs = rng.normal(size=2) * 0.5
    lower, upper = -rng.uniform(0.3, 1.5, n), rng.uniform(0.3, 1.5, n)
    return t, w, rows, rhs, lower, upper


def band_reference(q: Quadratic2, t, w, band, lower, upper, n: int = 1001) -> float:
    """The best feasible point among a dense sampling of the set's boundary (and the target): points of
    both level sets found exactly along ``n`` lines in each axis direction, and ``n`` points per box edge.
    No better than the true optimum, so an exact solver must match or beat it."""
    points = [np.array([[t[0], t[1]]])]
    for fixed in (0, 1):
        free = 1 - fixed
        values = np.linspace(lower[fixed], upper[fixed], n)
        a, b, c = q.on_line(fixed, values)
        for level in band:
            disc = b * b - a * (c - level)
            ok = disc >= 0
            for sign in (-1.0, 1.0):
                if a > 0:
                    s = (-b[ok] + sign * np.sqrt(disc[ok])) / a
                else:
                    nz = ok & (b != 0)
                    s = (level - c[nz]) / (2 * b[nz])
                    ok = nz
                pts = np.empty((s.size, 2))
                pts[:, fixed], pts[:, free] = values[ok], s
                points.append(pts)
        for value in (lower[fixed], upper[fixed]):
            pts = np.empty((n, 2))
            pts[:, fixed], pts[:, free] = value, np.linspace(lower[free], upper[free], n)
            points.append(pts)
    p = np.concatenate(points)
    x0, x1 = p[:, 0], p[:, 1]
    qv = q.q00 * x0**2 + 2 * q.q01 * x0 * x1 + q.q11 * x1**2 + 2 * (q.g0 * x0 + q.g1 * x1) + q.k
    feasible = (
        (x0 >= lower[0])
        & (x0 <= upper[0])
        & (x1 >= lower[1])
        & (x1 <= upper[1])
        & (qv >= band[0] - 1e-10)
        & (qv <= band[1] + 1e-10)
    )
    cost = w[0] * (x0 - t[0]) ** 2 + w[1] * (x1 - t[1]) ** 2
    return float(cost[feasible].min()) if feasible.any() else math.inf


def random_band_instance(rng: np.random.Generator, kind: int):
    """CLF-shaped instances from the model (parallel, near-parallel and crossing headings; e = 0 included)
    and generic convex quadratics (full rank, rank one) with random bands (equality bands included)."""
    lower, upper = (-0.6, -0.6), (0.6, 0.6)
    if kind < 2:
        x = random_state(rng)
        if kind == 1:  # (nearly) parallel headings: the conics degenerate into line pairs
            x[5] = x[2] + rng.choice([0.0, 1e-9, 1e-5])
        q = clf_quadratic(x, L_REF, 0.1)
        radius = math.sqrt(1 - rng.uniform(0.1, 1.0)) * abs(q.k)
        band = (-radius, radius)
        t = rng.uniform(-0.8, 0.8, 2)
    else:
        basis = rng.normal(size=(2, 2))
        mat = basis.T @ basis if kind == 2 else np.outer(basis[0], basis[0])
        g = rng.normal(size=2)
        q = Quadratic2(
            float(mat[0, 0]),
            float(mat[0, 1]),
            float(mat[1, 1]),
            float(g[0]),
            float(g[1]),
            float(rng.normal()),
        )
        low = float(rng.normal() * 2)
        band = (low, low if rng.random() < 0.2 else low + abs(float(rng.normal())) * 2)
        t = rng.normal(size=2) * 0.8
        lower, upper = (-1.0, -1.0), (1.0, 1.0)
    return (
        q,
        tuple(float(v) for v in t),
        tuple(float(v) for v in rng.uniform(0.3, 3.0, 2)),
        band,
        lower,
        upper,
    )


@pytest.mark.parametrize("n", [2, 4])
def test_polytope_projection_matches_osqp(n: int) -> None:
    # Tolerances against the largest gaps measured over these 1200 instances (AMD EPYC, 2026-12-24): the
    # relaxation 1.1e-16 from the LP's slack (1e-9), the rows' violation 1.0e-9 over the slack when relaxed
    # (the solver's own 1e-9 margin; 1e-8) and 7e-14 when feasible (1e-9), active rows 1e-13 from their bound
    # (1e-8), the cost 3e-12 from OSQP's (rel 1e-6 / abs 1e-8) and the point 4e-11 from OSQP's (1e-5: OSQP stops
    # at eps 1e-10 on its own residuals, a looser stop than the exact solver's; an ill-conditioned instance's
    # point moves far more than its cost). A CPU's last bits move none of these by orders of magnitude.
    rng = np.random.default_rng(n)
    checked = infeasible = 0
    for _ in range(1200):
        t, w, rows, rhs, lower, upper = random_polytope_instance(rng, n)
        got = project_onto_polytope(t, w, rows.tolist(), rhs.tolist(), lower, upper)
        x = np.array(got.x)
        assert np.all(x >= lower) and np.all(x <= upper)
        if not got.feasible:  # least violating: the LP's uniform slack, and no more than it
            slack = lp_least_violation(rows, rhs, lower, upper)
            assert slack > 1e-9
            infeasible += 1
            assert got.relaxation == pytest.approx(slack, abs=1e-9)
            assert np.max(rows @ x - rhs) <= slack + 1e-8
            continue
        assert np.max(rows @ x - rhs) <= 1e-9  # feasible as claimed
        ref, status = osqp_projection(t, w, rows, rhs, lower, upper)
        assert status == "solved"
        cost, ref_cost = w @ (x - t) ** 2, w @ (ref - t) ** 2
        assert cost == pytest.approx(ref_cost, rel=1e-6, abs=1e-8)
        np.testing.assert_allclose(x, ref, atol=1e-5)
        for i, active in enumerate(got.active):
            assert not active or abs(rows[i] @ x - rhs[i]) <= 1e-8
        checked += 1
    assert checked > 800 and infeasible > 50  # both branches exercised


def test_polytope_projection_relaxed_problem_matches_osqp() -> None:
    """When infeasible, the answer is the projection onto the rows relaxed by the least uniform slack."""
    rng = np.random.default_rng(7)
    compared = 0
    while compared < 100:
        t, w, rows, rhs, lower, upper = random_polytope_instance(rng, 4)
        got = project_onto_polytope(t, w, rows.tolist(), rhs.tolist(), lower, upper)
        if got.feasible:
            continue
        x = np.array(got.x)
        # on the relaxed rows and in the bounds (the tolerances of test_polytope_projection_matches_osqp's
        # relaxed case), so a cheaper point that ignored the rows cannot pass the cost check below
        assert np.all(x >= lower) and np.all(x <= upper)
        assert np.max(rows @ x - rhs) <= got.relaxation + 1e-8
        ref, status = osqp_projection(t, w, rows, rhs + got.relaxation + 1e-9, lower, upper)
        if status != "solved":
            continue
        # the same projection as OSQP's on the rows relaxed by that slack: measured over these 100 instances (AMD
        # EPYC, 2026-12-25) at most 8.1e-9 relative (8.5e-8 absolute, costs ~10), the rows 1.0e-9 over the slack;
        # rel 1e-6 covers OSQP's stop at eps 1e-10 and the 1e-9 it was given beyond the slack
        assert w @ (x - t) ** 2 == pytest.approx(w @ (ref - t) ** 2, rel=1e-6, abs=1e-6)
        compared += 1


def test_band_projection_beats_dense_boundary_sampling() -> None:
    """The DT-CLF solver is exact: never worse than any feasible point of a dense sampling of the set's
    boundary (where the optimum lies), always feasible, and infeasible only when no sample is feasible."""
    rng = np.random.default_rng(8)
    gaps = []
    for trial in range(1000):
        q, t, w, band, lower, upper = random_band_instance(rng, trial % 4)
        got = project_onto_quadratic_band(t, w, q, band, lower, upper)
        x = got.x
        assert lower[0] <= x[0] <= upper[0] and lower[1] <= x[1] <= upper[1]
        reference = band_reference(q, t, w, band, lower, upper)
        if not got.feasible:
            assert reference == math.inf
            reach = q(*x)  # the nearest reachable value: exactly the relaxation away from the band
            assert min(abs(reach - band[0]), abs(reach - band[1])) == pytest.approx(got.relaxation, abs=1e-9)
            continue
        assert band[0] - 1e-9 <= q(*x) <= band[1] + 1e-9
        cost = w[0] * (x[0] - t[0]) ** 2 + w[1] * (x[1] - t[1]) ** 2
        assert cost <= reference + 1e-9 * (1 + reference)
        if math.isfinite(reference):
            gaps.append(reference - cost)
    assert len(gaps) > 800
    assert np.median(gaps) < 1e-4  # the sampling is dense: the comparison has teeth


def test_band_projection_least_violation_is_extreme_of_the_box() -> None:
    """Infeasible: the answer reaches the value of q nearest the band over the whole box."""
    q = Quadratic2(1.0, 0.0, 1.0, 0.0, 0.0, 0.0)  # |x|^2
    got = project_onto_quadratic_band((0.2, 0.1), (1.0, 1.0), q, (5.0, 6.0), (-1.0, -1.0), (1.0, 1.0))
    assert not got.feasible and got.relaxation == pytest.approx(3.0)
    assert np.allclose(np.abs(got.x), 1.0)  # a corner: max |x|^2 = 2
    got = project_onto_quadratic_band((0.9, 0.9), (1.0, 1.0), q, (-2.0, -1.0), (0.5, 0.5), (1.0, 1.0))
    assert not got.feasible and got.x == pytest.approx((0.5, 0.5)) and got.relaxation == pytest.approx(1.5)


def test_clf_quadratic_is_the_models_next_step_error() -> None:
    for x, u in random_cases(9, 300):
        q = clf_quadratic(x, L_REF, 0.1)
        assert q(u[0], u[2]) == pytest.approx(
            float(model.distance_error_sq(model.step(x, u, 0.1), L_REF)), abs=1e-12
        )
        assert q.k == pytest.approx(float(model.distance_error_sq(x, L_REF)))
