"""The CBF stage (paper eqs. 16-33) of the safety filter: centralized or decentralized, paper or robust.

CBF on both steering angles, ``h_i = (phi_max^2 - phi_i^2) / 2`` (rad^2) and ``h_i_dot + gamma h_i >= 0``,
which is ``A_i u <= gamma h_i`` (rad^2/s) with the rows of :func:`trolley_env.model.cbf_rows` (the corrected
leader sign of DESIGN.md 3.4). ``mode='centralized'``: one 4-variable QP (eq. 27). ``mode='decentralized'``:
each robot solves a 2-variable QP in its own ``(v_i, w_i)`` with its shares of both rows (eqs. 28-33,
:func:`decentralized_split`); the shares add up to the centralized constraint, so two feasible robots
together satisfy it. Both QPs are solved exactly by :func:`trolley_env.safety.qp.project_onto_polytope`.

Infeasibility never raises: the stage returns the least-violating command (a uniform slack on the rows),
inside the bounds, and flags it. The decentralized CBF tells two infeasibilities apart
(``CbfOutcome.infeasibility``): ``"split"``, a robot's share cannot be met although the centralized
constraints can (the centralized QP then decides the step, ``split_fallback="centralized"``, the default), and
``"constraint"``, the rows cannot be met together. The robust variant (``cbf='robust'``) builds the same rows
at the predicted state with ``phi_max`` tightened (:mod:`trolley_env.safety.pipeline`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

from trolley_env import model
from trolley_env.model import FloatArray
from trolley_env.safety.config import SafetyConfig
from trolley_env.safety.qp import Projection, project_onto_polytope


def decentralized_split(
    rows: Sequence[Sequence[float]],
    rhs: Sequence[float],
    shares: Sequence[Sequence[float]],
) -> tuple[tuple[tuple[tuple[float, float], tuple[float, float]], tuple[float, float]], ...]:
    """Split the centralized CBF rows ``A u <= b`` (2 x 4, 2) into each robot's 2-variable constraints.

    Robot ``k`` gets the columns ``2k, 2k + 1`` of both rows (``A_ik``, eq. 28-29) and the right-hand sides
    ``shares[i][k] b_i`` (eqs. 30-32), so ``sum_k A_ik u_k = A_i u`` and ``sum_k shares[i][k] b_i = b_i``.
    Returns ``((rows_0, rhs_0), (rows_1, rhs_1))`` with ``rows_k`` 2 x 2 and ``rhs_k`` of length 2.
    """
    return tuple(
        (
            ((rows[0][2 * k], rows[0][2 * k + 1]), (rows[1][2 * k], rows[1][2 * k + 1])),
            (shares[0][k] * rhs[0], shares[1][k] * rhs[1]),
        )
        for k in (0, 1)
    )


@dataclass(frozen=True)
class CbfConstraints:
    """The centralized CBF constraints ``A u <= b`` (eq. 27) at the state where the stage evaluates them."""

    rows: list[list[float]]  #: ``A`` (2 x 4): row i is ``A_i`` of :func:`trolley_env.model.cbf_rows`
    barrier: list[float]  #: ``h_i`` (rad^2), with the stage's bound ``cfg.cbf_phi_max``
    rhs: list[float]  #: ``b_i = gamma h_i`` (rad^2/s)

    def residuals(self, u: Sequence[float]) -> tuple[float, float]:
        """``A_i u - gamma h_i`` (rad^2/s) for the command ``u`` (4 entries): <= 0 where the CBF holds."""
        residual_0, residual_1 = (sum(a * v for a, v in zip(row, u)) - b for row, b in zip(self.rows, self.rhs))
        return residual_0, residual_1


def cbf_constraints(state: FloatArray, cfg: SafetyConfig) -> CbfConstraints:
    """The rows, barriers and right-hand sides at ``state`` (the measured state or the robust prediction)."""
    rows = model.cbf_rows(state).tolist()
    barrier = model.barrier(state, cfg.cbf_phi_max).tolist()
    return CbfConstraints(rows, barrier, [cfg.gamma * h for h in barrier])


@dataclass(frozen=True)
class CbfOutcome:
    """What the CBF stage did: its command ``[v0, w0, v1, w1]`` (m/s, rad/s) and how it got there."""

    u: list[float]  #: the stage's command, within the bounds
    active: tuple[bool, bool]  #: constraint i (or a robot's share of it) binds
    feasible: bool  #: the QP(s) were feasible (decentralized: both robots') (else least-violating)
    relaxation: float  #: the uniform slack added to the rows when infeasible (rad^2/s), else 0
    infeasibility: str = ""  #: "", "split" or "constraint" (module docstring)
    fallback: bool = False  #: a split infeasibility was resolved by the centralized QP


def cbf_stage(target: list[float], constraints: CbfConstraints, cfg: SafetyConfig) -> CbfOutcome:
    """The CBF stage on the DT-CLF's command ``target``: ``target`` unchanged when the stage is disabled."""
    if not cfg.enable_cbf:
        return CbfOutcome(list(target), (False, False), True, 0.0)
    return solve_cbf(target, constraints.rows, constraints.rhs, cfg)


def solve_cbf(target: list[float], rows: list[list[float]], rhs: list[float], cfg: SafetyConfig) -> CbfOutcome:
    """Solve eq. 27 or eqs. 33, telling a split infeasibility from an infeasible constraint."""
    if cfg.mode == "centralized":
        central = _centralized(target, rows, rhs, cfg)
        return _from_projection(central, "" if central.feasible else "constraint")
    u: list[float] = []
    solutions: list[Projection] = []
    for k, (rows_k, rhs_k) in enumerate(decentralized_split(rows, rhs, cfg.shares)):
        part = slice(2 * k, 2 * k + 2)
        sol = project_onto_polytope(
            target[part], cfg.r_cbf[part], rows_k, rhs_k, cfg.lower[part], cfg.upper[part], cfg.tolerance
        )
        u += sol.x
        solutions.append(sol)
    active = (
        solutions[0].active[0] or solutions[1].active[0],
        solutions[0].active[1] or solutions[1].active[1],
    )
    outcome = CbfOutcome(u, active, all(s.feasible for s in solutions), max(s.relaxation for s in solutions))
    if outcome.feasible:
        return outcome
    central = _centralized(target, rows, rhs, cfg)
    reason = "split" if central.feasible else "constraint"
    if cfg.split_fallback == "centralized":
        return _from_projection(central, reason, fallback=central.feasible)
    return dataclasses.replace(outcome, infeasibility=reason)


def _centralized(target: list[float], rows: list[list[float]], rhs: list[float], cfg: SafetyConfig) -> Projection:
    """The centralized QP of eq. 27 in all four variables."""
    return project_onto_polytope(target, cfg.r_cbf, rows, rhs, cfg.lower, cfg.upper, cfg.tolerance)


def _from_projection(central: Projection, infeasibility: str, fallback: bool = False) -> CbfOutcome:
    """The outcome of the centralized QP's solution ``central``."""
    return CbfOutcome(
        list(central.x),
        (central.active[0], central.active[1]),
        central.feasible,
        central.relaxation,
        infeasibility,
        fallback,
    )
