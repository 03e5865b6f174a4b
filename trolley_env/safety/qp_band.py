"""The DT-CLF's exact solver: the point nearest a target inside a band of a convex quadratic.

``min_x sum_j w_j (x_j - t_j)^2`` over two variables in a box, subject to ``lo <= q(x) <= hi``: the
feasible set of the DT-CLF of paper eq. 14 is the region between two conics, not convex and not a QP.
See :mod:`trolley_env.safety.qp` for the shared result type and the polytope (CBF-QP) solver.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from trolley_env.safety.qp import Projection, clip


@dataclass(frozen=True)
class Quadratic2:
    """``q(x) = x^T Q x + 2 g^T x + k`` in two variables, ``Q = [[q00, q01], [q01, q11]]`` positive semidefinite."""

    q00: float
    q01: float
    q11: float
    g0: float
    g1: float
    k: float

    def __call__(self, x0: float, x1: float) -> float:
        """Value at ``(x0, x1)``."""
        return (
            self.q00 * x0 * x0
            + 2.0 * self.q01 * x0 * x1
            + self.q11 * x1 * x1
            + 2.0 * (self.g0 * x0 + self.g1 * x1)
            + self.k
        )

    def on_line(self, fixed: int, value: float) -> tuple[float, float, float]:
        """``(a, b, c)`` with ``q = a s^2 + 2 b s + c`` along ``x_fixed = value``, ``s`` the other coordinate."""
        if fixed == 0:
            return (
                self.q11,
                self.q01 * value + self.g1,
                self.q00 * value * value + 2.0 * self.g0 * value + self.k,
            )
        return self.q00, self.q01 * value + self.g0, self.q11 * value * value + 2.0 * self.g1 * value + self.k


def project_onto_quadratic_band(
    target: Sequence[float],
    weights: Sequence[float],
    quadratic: Quadratic2,
    band: tuple[float, float],
    lower: Sequence[float],
    upper: Sequence[float],
    tol: float = 1e-9,
) -> Projection:
    """Weighted projection of a 2-vector onto ``{lower <= x <= upper, band[0] <= q(x) <= band[1]}``.

    The set is the part of the box between two conics (an annulus in the DT-CLF's next-step displacement):
    not convex. Method (exact up to rounding): if the target is feasible it is the answer. Otherwise:

    1. Fast path. If the target lies beyond one end of the band, the nearest point of that whole level set
       is optimal whenever it lies in the box (it minimises over a superset of the feasible set). With the
       metric's eigenbasis and the Lagrange multiplier ``mu`` (``(W + mu Q) x = W t - mu g``), it is the one
       root of the secular equation with ``W + mu Q`` positive semidefinite; there the secular function is
       monotone and convex, so Newton's method from the correct side converges monotonically.
    2. Otherwise the answer lies on the boundary of the set, made of box edges and arcs of the level sets
       ``q = lo`` and ``q = hi``. On each box edge ``q`` is a 1-D quadratic, so the feasible part of the edge
       is at most two intervals (from the roots), whose best points are the clipped target coordinate. On a
       level set every candidate is a stationary point of the distance along the conic: the secular
       equation multiplied out is a polynomial of degree <= 4 in the multiplier, whose real roots
       (companion-matrix eigenvalues, polished by Newton steps) give them all; the "hard case" (multiplier
       at a pole) adds the points where the conic crosses the corresponding axis line. The feasible
       candidate nearest the target wins.

    Feasibility is decided exactly: the set is non-empty iff the band meets ``[min q, max q]`` over the box
    (``q`` is continuous, the box connected). If it does not, the band is widened to the nearest reachable
    value of ``q`` (``relaxation`` says how far) and the point there nearest the target is returned.

    ``active`` is ``(lo binds, hi binds)``.
    """
    t0, t1 = float(target[0]), float(target[1])
    lo, hi = band
    q = quadratic
    value = q(t0, t1)
    in_box = lower[0] <= t0 <= upper[0] and lower[1] <= t1 <= upper[1]
    if in_box and lo - tol <= value <= hi + tol:
        return Projection((t0, t1), True, (False, False), 0.0)
    scale = (math.sqrt(weights[0]), math.sqrt(weights[1]))
    violated = hi if value > hi else lo if value < lo else None
    if violated is not None:
        nearest = _ConicFrame(q, (t0, t1), scale, violated).nearest()
        if nearest is not None and _in_box(nearest, lower, upper, tol) and abs(q(*nearest) - violated) <= tol:
            return _finish(q, nearest, (lo, hi), lower, upper, tol)
    return _nearest_on_boundary(q, (t0, t1), weights, scale, (lo, hi), lower, upper, tol)


def _nearest_on_boundary(
    q: Quadratic2,
    target: tuple[float, float],
    weights: Sequence[float],
    scale: tuple[float, float],
    band: tuple[float, float],
    lower: Sequence[float],
    upper: Sequence[float],
    tol: float,
) -> Projection:
    """Step 2 of :func:`project_onto_quadratic_band`: the nearest feasible candidate on the set's boundary
    (box edges, stationary points on both level sets), the band first widened to ``q``'s range if it misses it."""
    (t0, t1), (lo, hi) = target, band
    (qmin, argmin), (qmax, argmax) = _quadratic_range(q, lower, upper)
    feasible, relaxation = True, 0.0
    if hi < qmin - tol:
        feasible, relaxation, lo, hi = False, qmin - hi, min(lo, qmin), qmin
    elif lo > qmax + tol:
        feasible, relaxation, lo, hi = False, lo - qmax, qmax, max(hi, qmax)
    candidates = [argmin, argmax]
    for level in (lo, hi):
        if qmin - tol <= level <= qmax + tol:  # else the level set misses the box
            candidates += _ConicFrame(q, (t0, t1), scale, level).stationary_points()
    candidates += _edge_candidates(q, (t0, t1), (lo, hi), lower, upper)

    def cost(x: Sequence[float]) -> float:
        return weights[0] * (x[0] - t0) ** 2 + weights[1] * (x[1] - t1) ** 2

    def violation(x: Sequence[float]) -> float:
        v = q(clip(x[0], lower[0], upper[0]), clip(x[1], lower[1], upper[1]))
        return max(lo - v, v - hi)

    admissible = [p for p in candidates if _in_box(p, lower, upper, tol) and violation(p) <= tol]
    if not admissible:  # only through rounding on a degenerate set: the candidate nearest the band
        admissible = [min(candidates, key=violation)]
    return _finish(q, min(admissible, key=cost), (lo, hi), lower, upper, tol, feasible, relaxation)


def _in_box(x: Sequence[float], lower: Sequence[float], upper: Sequence[float], tol: float) -> bool:
    """``x`` lies in the box, up to ``tol``."""
    return lower[0] - tol <= x[0] <= upper[0] + tol and lower[1] - tol <= x[1] <= upper[1] + tol


def _finish(
    q: Quadratic2,
    x: Sequence[float],
    band: tuple[float, float],
    lower: Sequence[float],
    upper: Sequence[float],
    tol: float,
    feasible: bool = True,
    relaxation: float = 0.0,
) -> Projection:
    """The result at ``x`` clipped into the box, with the band's ends that bind there."""
    x = (clip(x[0], lower[0], upper[0]), clip(x[1], lower[1], upper[1]))
    v = q(*x)
    return Projection(x, feasible, (v <= band[0] + tol, v >= band[1] - tol), relaxation)


def _quadratic_range(
    q: Quadratic2, lower: Sequence[float], upper: Sequence[float]
) -> tuple[tuple[float, tuple[float, float]], tuple[float, tuple[float, float]]]:
    """``(min q, argmin), (max q, argmax)`` over the box (convex ``q``: max at a corner, min by enumeration)."""
    corners = [(a, b) for a in (lower[0], upper[0]) for b in (lower[1], upper[1])]
    points = list(corners)
    det = q.q00 * q.q11 - q.q01 * q.q01
    if det > 1e-14 * (q.q00 * q.q11) and det > 0.0:
        x0 = (-q.q11 * q.g0 + q.q01 * q.g1) / det
        x1 = (q.q01 * q.g0 - q.q00 * q.g1) / det
        if lower[0] <= x0 <= upper[0] and lower[1] <= x1 <= upper[1]:
            points.append((x0, x1))
    for fixed in (0, 1):
        free = 1 - fixed
        for value in (lower[fixed], upper[fixed]):
            a, b, _ = q.on_line(fixed, value)
            if a > 0.0:
                s = clip(-b / a, lower[free], upper[free])
                points.append((value, s) if fixed == 0 else (s, value))
    values = [q(*p) for p in points]
    i_min = min(range(len(points)), key=values.__getitem__)
    i_max = max(range(4), key=values.__getitem__)
    return (values[i_min], points[i_min]), (values[i_max], points[i_max])


def _sublevel(a: float, b: float, c: float, level: float) -> tuple[float, float] | None:
    """``{s : a s^2 + 2 b s + c <= level}`` for ``a >= 0``: an interval (ends may be infinite) or None."""
    c = c - level
    if a > 0.0:
        disc = b * b - a * c
        if disc < 0.0:
            return None
        root = math.sqrt(disc)
        big = -(b + math.copysign(root, b))  # the cancellation-free root formula
        if big == 0.0:
            return 0.0, 0.0
        r1, r2 = big / a, c / big
        return (r1, r2) if r1 <= r2 else (r2, r1)
    if b > 0.0:
        return -math.inf, -c / (2.0 * b)
    if b < 0.0:
        return -c / (2.0 * b), math.inf
    return (-math.inf, math.inf) if c <= 0.0 else None


def _edge_candidates(
    q: Quadratic2,
    target: tuple[float, float],
    band: tuple[float, float],
    lower: Sequence[float],
    upper: Sequence[float],
) -> list[tuple[float, float]]:
    """On each box edge, the points of the feasible intervals nearest the target."""
    out = []
    for fixed in (0, 1):
        free = 1 - fixed
        for value in (lower[fixed], upper[fixed]):
            a, b, c = q.on_line(fixed, value)
            below_hi = _sublevel(a, b, c, band[1])
            if below_hi is None:
                continue
            left, right = max(below_hi[0], lower[free]), min(below_hi[1], upper[free])
            if left > right:
                continue
            below_lo = _sublevel(a, b, c, band[0])  # q < lo inside it: cut it out
            pieces = [(left, right)]
            if below_lo is not None:
                pieces = [(left, min(right, below_lo[0])), (max(left, below_lo[1]), right)]
            for p_left, p_right in pieces:
                if p_left <= p_right:
                    s = clip(target[free], p_left, p_right)
                    out.append((value, s) if fixed == 0 else (s, value))
    return out


def _poly_mul(p: Sequence[float], r: Sequence[float]) -> list[float]:
    """Product of polynomials given as coefficient lists, lowest degree first."""
    out = [0.0] * (len(p) + len(r) - 1)
    for i, pi in enumerate(p):
        for j, rj in enumerate(r):
            out[i + j] += pi * rj
    return out


def _real_roots(poly: list[float]) -> list[float]:
    """The real roots of ``sum_i poly[i] nu^i`` (degree <= 4): trailing coefficients below ``1e-15`` of the
    largest dropped, then the companion matrix's eigenvalues with a negligible imaginary part."""
    poly = list(poly)
    largest = max(abs(v) for v in poly)
    while len(poly) > 1 and abs(poly[-1]) <= 1e-15 * largest:
        poly.pop()
    roots: list[float] = []
    if len(poly) == 2:
        roots.append(-poly[0] / poly[1])
    elif len(poly) > 2:
        degree = len(poly) - 1
        companion = np.zeros((degree, degree))
        companion[0, :] = [-v / poly[-1] for v in reversed(poly[:-1])]
        companion[np.arange(1, degree), np.arange(degree - 1)] = 1.0
        if np.isfinite(companion).all():  # else a leading coefficient at the edge of underflow
            for root in np.linalg.eigvals(companion).tolist():
                root = complex(root)
                if abs(root.imag) <= 1e-6 * (1.0 + abs(root.real)):
                    roots.append(root.real)
    return roots


class _ConicFrame:
    """The level set ``{q(x) = level}`` seen from ``target`` in the metric ``|S (x - t)|``, ``S = diag(scale)``.

    With ``y = S (x - t)`` in the eigenbasis ``(e1, e2)`` of ``H = S^-1 Q S^-1`` (eigenvalues
    ``l1 >= l2 = rho l1 >= 0``), the conic is ``l1 p1^2 + l2 p2^2 + 2 c1 p1 + 2 c2 p2 + delta = 0`` and the
    stationary points of ``|p|^2`` on it are ``p_k = -nu c_k / (l1 (1 + nu l_k / l1))`` for the roots ``nu``
    (the multiplier times ``l1``) of the secular function
    ``F(nu) = delta l1 - c1^2 nu (2 + nu) / (1 + nu)^2 - c2^2 nu (2 + rho nu) / (1 + rho nu)^2``.
    """

    __slots__ = ("c1", "c2", "delta", "e1", "e2", "l1", "rho", "s0", "s1", "t0", "t1")

    def __init__(
        self, q: Quadratic2, target: tuple[float, float], scale: tuple[float, float], level: float
    ) -> None:
        (t0, t1), (s0, s1) = target, scale
        self.t0, self.t1, self.s0, self.s1 = t0, t1, s0, s1
        h00, h01, h11 = q.q00 / (s0 * s0), q.q01 / (s0 * s1), q.q11 / (s1 * s1)
        b0 = (q.q00 * t0 + q.q01 * t1 + q.g0) / s0
        b1 = (q.q01 * t0 + q.q11 * t1 + q.g1) / s1
        mean, radius = 0.5 * (h00 + h11), math.hypot(0.5 * (h00 - h11), h01)
        self.l1 = mean + radius
        self.rho = max(mean - radius, 0.0) / self.l1 if self.l1 > 0.0 else 0.0
        angle = 0.5 * math.atan2(2.0 * h01, h00 - h11)
        self.e1, self.e2 = (math.cos(angle), math.sin(angle)), (-math.sin(angle), math.cos(angle))
        self.c1 = b0 * self.e1[0] + b1 * self.e1[1]
        self.c2 = b0 * self.e2[0] + b1 * self.e2[1]
        self.delta = q(t0, t1) - level

    def to_x(self, p1: float, p2: float) -> tuple[float, float]:
        """Back from eigen-coordinates ``p`` to ``x``."""
        e1, e2 = self.e1, self.e2
        return self.t0 + (p1 * e1[0] + p2 * e2[0]) / self.s0, self.t1 + (p1 * e1[1] + p2 * e2[1]) / self.s1

    def secular(self, nu: float) -> tuple[float, float]:
        """``F(nu)`` and ``F'(nu)``."""
        u1, u2, c1s, c2s = 1.0 + nu, 1.0 + self.rho * nu, self.c1 * self.c1, self.c2 * self.c2
        f = (
            self.delta * self.l1
            - c1s * nu * (2.0 + nu) / (u1 * u1)
            - c2s * nu * (2.0 + self.rho * nu) / (u2 * u2)
        )
        return f, -2.0 * c1s / (u1 * u1 * u1) - 2.0 * c2s / (u2 * u2 * u2)

    def point(self, nu: float) -> tuple[float, float] | None:
        """The stationary point of multiplier ``nu`` (None at a pole)."""
        u1, u2 = 1.0 + nu, 1.0 + self.rho * nu
        if u1 == 0.0 or u2 == 0.0:
            return None
        return self.to_x(-nu * self.c1 / (self.l1 * u1), -nu * self.c2 / (self.l1 * u2))

    def affine_foot(self) -> list[tuple[float, float]]:
        """``q`` affine (``Q = 0``): the level set is a line; the foot of the perpendicular."""
        bb = self.c1 * self.c1 + self.c2 * self.c2
        return (
            []
            if bb == 0.0
            else [self.to_x(-self.delta * self.c1 / (2.0 * bb), -self.delta * self.c2 / (2.0 * bb))]
        )

    def nearest(self) -> tuple[float, float] | None:
        """The global nearest point: the root of ``F`` on ``nu > -1`` (where ``F`` is decreasing and convex).

        Newton from the left of the root never overshoots; None when there is no such root (an empty level
        set, or the hard case ``c1 = 0``, left to :meth:`stationary_points`).
        """
        if self.l1 <= 0.0:
            feet = self.affine_foot()
            return feet[0] if feet else None
        nu = 0.0
        f, df = self.secular(nu)
        if f < 0.0:  # root in (-1, 0): step towards the pole until F > 0
            gap = 1.0
            while f < 0.0:
                gap *= 0.25
                if gap < 1e-15:  # -1 + gap would round to the pole
                    return None
                nu = -1.0 + gap
                f, df = self.secular(nu)
        for _ in range(100):
            if not f > 0.0 or not df < 0.0 or not math.isfinite(nu):
                break
            new = nu - f / df
            if new <= nu:
                break
            nu = new
            f, df = self.secular(nu)
        return self.point(nu)

    def stationary_points(self) -> list[tuple[float, float]]:
        """All stationary points of the distance on the conic and the hard-case points (callers check them)."""
        if self.l1 <= 0.0:
            return self.affine_foot()
        rho, c1, c2, l1 = self.rho, self.c1, self.c2, self.l1
        d1, d2 = [1.0, 2.0, 1.0], [1.0, 2.0 * rho, rho * rho]
        poly = [self.delta * l1 * v for v in _poly_mul(d1, d2)]
        for coef, term in (
            (c1 * c1, _poly_mul([0.0, 2.0, 1.0], d2)),
            (c2 * c2, _poly_mul([0.0, 2.0, rho], d1)),
        ):
            for i, v in enumerate(term):
                poly[i] -= coef * v
        roots = _real_roots(poly)
        points = []
        for nu in roots:
            f, df = self.secular(nu) if 1.0 + nu != 0.0 and 1.0 + rho * nu != 0.0 else (0.0, 0.0)
            for _ in range(3):  # Newton polish, kept only while it improves
                if df == 0.0:
                    break
                new = nu - f / df
                if 1.0 + new == 0.0 or 1.0 + rho * new == 0.0:
                    break
                f_new, df_new = self.secular(new)
                if abs(f_new) >= abs(f):
                    break
                nu, f, df = new, f_new, df_new
            point = self.point(nu)
            if point is not None:
                points.append(point)
        # Hard case: mu = -1 / l_k, p_k free; solve the conic for p_k with the other coordinate fixed.
        for k, nu in ((0, -1.0), (1, -1.0 / rho if rho > 0.0 else None)):
            if nu is None:
                continue
            if k == 0:
                lk, ck, lj, cj, uj = l1, c1, rho * l1, c2, 1.0 + rho * nu
            else:
                lk, ck, lj, cj, uj = rho * l1, c2, l1, c1, 1.0 + nu
            pj = -nu * cj / (l1 * uj) if abs(uj) > 1e-12 else 0.0
            interval = _sublevel(lk, ck, lj * pj * pj + 2.0 * cj * pj, -self.delta)
            if interval is None or math.isinf(interval[0]) or math.isinf(interval[1]):
                continue
            for pk in interval:
                points.append(self.to_x(pk, pj) if k == 0 else self.to_x(pj, pk))
        return points
