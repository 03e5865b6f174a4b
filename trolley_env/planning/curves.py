"""Paths made of constant-curvature pieces: sampling, Reeds-Shepp and Dubins connections.

Every path the planner builds is a chain of :class:`Piece` s, each a straight line or a circular
arc driven forward or in reverse, so poses along it are exact (no numerical integration) and the
curvature never exceeds the pieces' ``|curvature|``.

Reeds-Shepp connections come from ``rsplan``. ``rsplan.path()`` interpolates its answer and picks
it with a length tolerance; here we need every candidate, ranked by exact length (what
``length_tolerance=0`` means), without interpolating any of them, so we call the candidate
generator ``rsplan.planner._solve_path`` (its ``Path`` objects interpolate only on demand) and
read each candidate's segments. Forward-only, only the CSC words (``rsplan.curves.csc``) can
qualify, so only those are generated.

Dubins paths (forward only) are computed here in closed form, vectorized over poses: their
length is the planner's non-holonomic heuristic, and their words are its forward-only shots,
since rsplan's all-forward subset lacks the CCC words and arcs over half a turn (a system that
must loop back to a goal behind it found no shot: on 60 seeded dense halls, the worst plan took
1.2 s and 2206 expansions with rsplan's shots, 0.14 s and 230 with Dubins').
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray
from rsplan import curves as rs_curves
from rsplan import helpers as rs_helpers
from rsplan import planner as rs_planner

from trolley_env.model import wrap_angle

FloatArray = NDArray[np.float64]
TWO_PI = 2.0 * math.pi


class Piece(NamedTuple):
    """A straight line or circular arc.

    ``curvature`` (1/m) is ``d yaw / d sigma`` with ``sigma = direction * s`` the signed arc length
    (positive turns left when driving forward), ``length`` (m) is ``>= 0``, ``direction`` is +1
    forward, -1 reverse.
    """

    curvature: float
    length: float
    direction: int


def piece_end(pose: Sequence[float], piece: Piece) -> tuple[float, float, float]:
    """The pose ``(x, y, yaw)`` reached from ``pose`` after driving ``piece``."""
    x, y, yaw = pose
    sigma = piece.direction * piece.length
    if abs(piece.curvature) < 1e-12:
        return (x + sigma * math.cos(yaw), y + sigma * math.sin(yaw), yaw)
    end_yaw = yaw + piece.curvature * sigma
    return (
        x + (math.sin(end_yaw) - math.sin(yaw)) / piece.curvature,
        y - (math.cos(end_yaw) - math.cos(yaw)) / piece.curvature,
        float(wrap_angle(end_yaw)),
    )


def chain_ends(start: Sequence[float], pieces: Sequence[Piece]) -> list[tuple[float, float, float]]:
    """The poses at the start of every piece and the end of the last: ``len(pieces) + 1`` poses."""
    poses = [tuple(float(v) for v in start)]
    for piece in pieces:
        poses.append(piece_end(poses[-1], piece))
    return poses  # type: ignore[return-value]


def total_length(pieces: Sequence[Piece]) -> float:
    """Sum of the pieces' lengths (m)."""
    return float(sum(p.length for p in pieces))


def sample_pieces(
    start: Sequence[float], pieces: Sequence[Piece], spacing: float
) -> tuple[FloatArray, NDArray[np.int8]]:
    """Poses ``(K, 3)`` evenly spaced in arc length (at most ``spacing`` m apart) along ``pieces``,
    from ``start`` to the exact end, and the driving direction ``(K,)`` at each."""
    lengths = np.array([p.length for p in pieces], dtype=float)
    total = float(lengths.sum())
    count = max(2, math.ceil(total / spacing - 1e-9) + 1)
    s = np.linspace(0.0, total, count)
    cum = np.concatenate([[0.0], np.cumsum(lengths)])
    if not pieces:
        return np.repeat(np.asarray(start, dtype=float)[None], count, axis=0), np.ones(count, np.int8)
    k = np.minimum(np.searchsorted(cum, s, side="right") - 1, len(pieces) - 1)
    starts = np.array(chain_ends(start, pieces)[:-1])
    kappa = np.array([p.curvature for p in pieces])[k]
    sign = np.array([p.direction for p in pieces], dtype=float)[k]
    sigma = sign * np.minimum(s - cum[k], lengths[k])
    x0, y0, yaw0 = starts[k, 0], starts[k, 1], starts[k, 2]
    yaw = yaw0 + kappa * sigma
    curved = np.abs(kappa) > 1e-12
    safe = np.where(curved, kappa, 1.0)
    x = np.where(curved, x0 + (np.sin(yaw) - np.sin(yaw0)) / safe, x0 + sigma * np.cos(yaw0))
    y = np.where(curved, y0 - (np.cos(yaw) - np.cos(yaw0)) / safe, y0 + sigma * np.sin(yaw0))
    poses = np.stack([x, y, wrap_angle(yaw)], axis=-1)
    return poses, sign.astype(np.int8)


def reeds_shepp_candidates(
    start: Sequence[float], goal: Sequence[float], radius: float, forward_only: bool
) -> list[list[Piece]]:
    """Reeds-Shepp paths from ``start`` to ``goal`` with turning ``radius`` (m), shortest first.

    With ``forward_only`` only candidates whose every non-empty segment drives forward are kept.
    Empty segments are dropped. None of the candidates is interpolated.
    """
    try:
        if forward_only:  # only the CSC words can drive forward throughout: skip the other 40
            x, y, phi = rs_helpers.change_base(tuple(start), tuple(goal))
            candidates = rs_curves.csc(tuple(start), tuple(goal), 1.0, x, y, phi, radius)
        else:
            candidates = rs_planner._solve_path(tuple(start), tuple(goal), radius, 1.0)
    except (ValueError, ZeroDivisionError, FloatingPointError):
        return []
    out: list[tuple[float, int, list[Piece]]] = []
    kappa = {"left": 1.0 / radius, "right": -1.0 / radius, "straight": 0.0}
    for index, candidate in enumerate(candidates):
        pieces = [
            Piece(kappa[seg.type], abs(float(seg.length)), int(seg.direction))
            for seg in candidate.segments
            if abs(seg.length) > 1e-9
        ]
        if not pieces or (forward_only and any(p.direction < 0 for p in pieces)):
            continue
        out.append((total_length(pieces), index, pieces))
    out.sort(key=lambda item: (item[0], item[1]))
    return [pieces for _, _, pieces in out]


#: Curvature signs of the Dubins words LSL, LSR, RLR; their mirror images RSR, RSL, LRL are negated.
DUBINS_WORDS = ((1, 0, 1), (1, 0, -1), (-1, 1, -1))


def _dubins_words(start: ArrayLike, goal: Sequence[float], radius: float) -> list[tuple[FloatArray, ...]]:
    """Normalized segment lengths (arcs in rad, straights in m / radius) of the six Dubins words.

    Returns one ``(first, middle, last)`` triple per word family of :data:`DUBINS_WORDS`, each
    array ``(2, B)``: row 0 the word as listed, row 1 its mirror image; NaN where it does not exist.
    """
    p = np.atleast_2d(np.asarray(start, dtype=float))
    dx, dy = goal[0] - p[:, 0], goal[1] - p[:, 1]
    d = np.hypot(dx, dy) / radius
    theta = np.arctan2(dy, dx)
    a = np.mod(p[:, 2] - theta, TWO_PI)
    b = np.mod(goal[2] - theta, TWO_PI)
    sa, ca, sb, cb = np.sin(a), np.cos(a), np.sin(b), np.cos(b)
    cab, dd = np.cos(a - b), d * d
    sgn = np.array([[1.0], [-1.0]])
    with np.errstate(invalid="ignore"):
        # LSL (+) and RSR (-)
        tmp = np.arctan2(sgn * (cb - ca), d + sgn * (sa - sb))
        mid = np.sqrt(2.0 + dd - 2.0 * cab + 2.0 * sgn * d * (sa - sb))
        lsl = (np.mod(sgn * (tmp - a), TWO_PI), mid, np.mod(sgn * (b - tmp), TWO_PI))
        # LSR (+) and RSL (-)
        mid = np.sqrt(-2.0 + dd + 2.0 * cab + 2.0 * sgn * d * (sa + sb))
        tmp = np.arctan2(-sgn * (ca + cb), d + sgn * (sa + sb)) - np.arctan2(-2.0 * sgn, mid)
        lsr = (np.mod(sgn * (tmp - a), TWO_PI), mid, np.mod(sgn * (tmp - b), TWO_PI))
        # RLR (+) and LRL (-)
        mid = np.mod(TWO_PI - np.arccos((6.0 - dd + 2.0 * cab + 2.0 * sgn * d * (sa - sb)) / 8.0), TWO_PI)
        t = np.mod(sgn * a - np.arctan2(ca - cb, d - sgn * (sa - sb)) + 0.5 * mid, TWO_PI)
        rlr = (t, mid, np.mod(sgn * (a - b) - t + mid, TWO_PI))
    return [lsl, lsr, rlr]


def analytic_candidates(
    start: Sequence[float], goal: Sequence[float], radius: float, forward_only: bool
) -> list[list[Piece]]:
    """Obstacle-free connections from ``start`` to ``goal``, shortest first: Reeds-Shepp paths
    (``rsplan``) when reversing is allowed, Dubins paths when not.

    Forward-only, the all-forward Reeds-Shepp paths are only the CSC words with arcs of at most
    half a turn; Dubins' set adds the CCC words and longer arcs, which a forward-only system
    needs to turn around (a shot that loops back to a goal behind it).
    """
    if forward_only:
        return dubins_candidates(start, goal, radius)
    return reeds_shepp_candidates(start, goal, radius, forward_only=False)


def dubins_length(start: ArrayLike, goal: Sequence[float], radius: float) -> FloatArray:
    """Shortest forward-only path length (m) from poses ``start`` ``(B, 3)`` to ``goal`` ``(3,)``
    with turning ``radius`` (m), ignoring obstacles (Dubins' six words, vectorized): ``(B,)``."""
    lsl, lsr, rlr = (t + m + q for t, m, q in _dubins_words(start, goal, radius))
    return np.fmin(np.fmin(lsl, lsr), rlr).min(axis=0) * radius  # LSL and RSR always exist


def dubins_candidates(start: Sequence[float], goal: Sequence[float], radius: float) -> list[list[Piece]]:
    """The Dubins paths (forward only, arcs up to a full turn) from ``start`` to ``goal``, shortest
    first, as pieces (empty segments dropped)."""
    words = _dubins_words(start, goal, radius)
    out: list[tuple[float, int, list[Piece]]] = []
    for family, signs in enumerate(DUBINS_WORDS):
        for mirror, flip in enumerate((1.0, -1.0)):
            params = [float(segment[mirror, 0]) for segment in words[family]]
            if not all(math.isfinite(v) for v in params):
                continue
            pieces = [
                Piece(flip * sign / radius, param * radius, 1)
                for sign, param in zip(signs, params)
                if param * radius > 1e-9
            ]
            if pieces:
                out.append((total_length(pieces), 2 * family + mirror, pieces))
    out.sort(key=lambda item: (item[0], item[1]))
    return [pieces for _, _, pieces in out]
