"""The DT-CLF stage (paper eqs. 10-14) of the safety filter, paper and robust.

DT-CLF on the inter-robot distance: ``e = L^2 - L_ref^2`` (m^2), ``V = e^2`` and
``V(e_{k+1}) <= (1 - c) V(e_k)`` with ``x_{k+1} = step(x, u, dt)``, the Euler model. Under that model only
``v0, v1`` move the positions (``w`` turns the headings), so the stage keeps ``w0, w1`` and solves for
``(v0, v1)``: ``e_{k+1}`` is an exact quadratic in them (:func:`clf_quadratic`), and the constraint reads
``-sqrt(1 - c)|e_k| <= e_{k+1} <= sqrt(1 - c)|e_k|``, the region between two conics (an annulus in the
next-step displacement): not convex, not a QP. :func:`trolley_env.safety.qp_band.project_onto_quadratic_band`
solves it exactly (stationary points on both conics from a quartic, feasible intervals on the box edges, the
nearest feasible candidate; see there). Infeasible: the band is widened to the nearest reachable ``e_{k+1}``
and flagged.

Robust DT-CLF (``clf='robust'``)
--------------------------------
The delay of :mod:`trolley_env.safety.pipeline` breaks the DT-CLF too: the distance error integrates the speed
difference, so a command meets the plant ``T`` late, when the commands still in the pipeline have already
moved ``e``. Under 40 ms pose latency and 45 ms dead time the paper's condition on the measured ``e_k`` lets
a policy's bang-bang speeds through that overshoot from -3 cm to +5 cm in four steps (a ``distance_break``:
the error oscillates with a growing amplitude, the classic delay instability). The robust variant applies the
condition where the command acts, on the same prediction as the robust CBF::

    e_hat = e(x_hat),   |e(step(x_hat, u, dt))| <= sqrt(1 - c) |e_hat|.

The same exact quadratic band, on ``x_hat``. The pure delay is an approximation of the lag, so the robust
DT-CLF is not exact either: on a kinematic plant with the measured lag and 80 ms dead time driven by a
bang-bang policy (``tests/test_robust_clf.py``), the paper's DT-CLF drifts into a growing oscillation
(8 cm in 20 s, and 5-9 cm with 2 mm pose noise), the robust one keeps a bounded one (at most 2 cm).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from trolley_env import model
from trolley_env.safety.config import SafetyConfig
from trolley_env.safety.qp_band import Quadratic2, project_onto_quadratic_band


def _relative_position(vec: Sequence[float]) -> tuple[float, float]:
    """``D vec`` of paper eq. 11: leader minus follower position components of a state-shaped vector."""
    return vec[0] - vec[3], vec[1] - vec[4]


def clf_quadratic(state: ArrayLike, l_ref: float, dt: float) -> Quadratic2:
    """``e_{k+1} = L_{k+1}^2 - L_ref^2`` (m^2) as an exact quadratic in ``(v0, v1)`` (m/s).

    With the Euler model ``x_{k+1} = x + B(x) u dt`` (:func:`trolley_env.model.step`),
    ``D x_{k+1} = D x + dt (v0 D B_v0 + v1 D B_v1)``, so ``e_{k+1} = |D x + M z|^2 - L_ref^2`` with
    ``z = (v0, v1)``, ``M = dt [D B_v0, D B_v1]``; ``w0, w1`` do not enter. ``B``'s columns come from
    :func:`trolley_env.model.state_derivative` (one call with unit speeds: each speed moves only its own
    robot) and ``e_k`` from :func:`trolley_env.model.distance_error_sq`.
    """
    x = np.asarray(state, dtype=float)
    column = model.state_derivative(x, np.array([1.0, 0.0, 1.0, 0.0])).tolist()
    m0 = (dt * column[0], dt * column[1])  # D B_v0 dt: moves the leader
    m1 = (-dt * column[3], -dt * column[4])  # D B_v1 dt: moves the follower, D takes it with a minus
    d = _relative_position(x.tolist())
    return Quadratic2(
        q00=m0[0] * m0[0] + m0[1] * m0[1],
        q01=m0[0] * m1[0] + m0[1] * m1[1],
        q11=m1[0] * m1[0] + m1[1] * m1[1],
        g0=m0[0] * d[0] + m0[1] * d[1],
        g1=m1[0] * d[0] + m1[1] * d[1],
        k=float(model.distance_error_sq(x, l_ref)),
    )


@dataclass(frozen=True)
class ClfOutcome:
    """What the DT-CLF stage did: its command ``[v0, w0, v1, w1]`` (m/s, rad/s) and whether it was feasible."""

    quadratic: Quadratic2  #: ``e_{k+1}(v0, v1)`` (m^2) at the stage's state, ``e_k = quadratic.k``
    u: list[float]  #: the stage's command: the target with ``(v0, v1)`` projected into the band
    feasible: bool  #: the band could be met within the bounds (else least-violating)
    relaxation: float  #: how far the band was widened when infeasible (m^2), else 0


def clf_stage(quad: Quadratic2, target: Sequence[float], cfg: SafetyConfig) -> ClfOutcome:
    """Project ``target`` (clipped, 4 entries) onto the DT-CLF band ``|e_{k+1}| <= sqrt(1 - c) |e_k|``.

    ``quad`` is :func:`clf_quadratic` at the state the stage evaluates (the measured one, or the robust
    variant's prediction), ``e_k = quad.k``. Only ``(v0, v1)`` move (weights ``cfg.r_clf``); a disabled stage
    returns ``target`` unchanged.
    """
    u_clf = list(target)
    if not cfg.enable_clf:
        return ClfOutcome(quad, u_clf, True, 0.0)
    radius = math.sqrt(1.0 - cfg.c) * abs(quad.k)
    lower, upper = cfg.lower, cfg.upper
    sol = project_onto_quadratic_band(
        (target[0], target[2]),
        cfg.r_clf,
        quad,
        (-radius, radius),
        (lower[0], lower[2]),
        (upper[0], upper[2]),
        cfg.tolerance,
    )
    u_clf[0], u_clf[2] = sol.x
    return ClfOutcome(quad, u_clf, sol.feasible, sol.relaxation)


def clf_residual(quad: Quadratic2, u: Sequence[float], c: float) -> float:
    """``V(e_{k+1}) - (1 - c) V(e_k)`` (m^4) for the command ``u`` (4 entries): <= 0 where the DT-CLF holds."""
    e_now, e_next = quad.k, quad(u[0], u[2])
    return e_next * e_next - (1.0 - c) * e_now * e_now
