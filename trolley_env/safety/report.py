"""The report stage of the safety filter: :class:`SafetyReport`, what :func:`~trolley_env.safety.certify` did.

Both constraints are evaluated for the final command ``u_safe``, each where its stage evaluates it (the
measured state, or the robust variants' prediction): the CBF may undo the DT-CLF's correction, so the report
gives both. Commands are ``[v0, w0, v1, w1]`` (m/s, rad/s).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from trolley_env.model import FloatArray
from trolley_env.safety.cbf import CbfConstraints, CbfOutcome
from trolley_env.safety.clf import ClfOutcome, clf_residual
from trolley_env.safety.config import SafetyConfig


#: the names :attr:`SafetyReport.events` gives the filter's infeasibilities
INFEASIBILITY_EVENTS = ("clf_infeasible", "cbf_infeasible", "cbf_split_fallback")


@dataclass(frozen=True, eq=False)
class SafetyReport:
    """What :func:`~trolley_env.safety.certify` did. Commands are ``[v0, w0, v1, w1]`` (m/s, rad/s), shape ``(4,)``.

    The residuals are for the final command ``u_safe``; a constraint holds when its residual is <= 0 (up to
    ``tolerance``).
    """

    u_nominal: FloatArray  #: the command as given
    u_clf: FloatArray  #: after clipping and the DT-CLF stage
    u_safe: FloatArray  #: after the CBF stage: the output
    mode: str  #: the CBF mode used
    clipped: bool  #: the nominal command was outside the bounds and was clipped
    distance_error: float  #: e_k = L^2 - L_ref^2 now (m^2); the robust DT-CLF: at its predicted state
    barrier: tuple[float, float]  #: h_i now (rad^2); the robust CBF: at its predicted state
    clf_residual: float  #: V(e_{k+1}) - (1 - c) V(e_k) for u_safe (m^4)
    cbf_residuals: tuple[float, float]  #: A_i u_safe - gamma h_i (rad^2/s), where the CBF evaluates them
    clf_active: bool  #: the DT-CLF stage changed the command
    cbf_active: tuple[bool, bool]  #: constraint i (or a robot's share of it) binds in the CBF solution
    clf_feasible: bool  #: the DT-CLF condition can be met within the bounds (else least-violating)
    cbf_feasible: bool  #: the CBF QP(s) were feasible (decentralized: both robots') (else least-violating)
    #: why the CBF stage was infeasible: "" (it was not), "split" (a robot's decentralized share was, the
    #: centralized constraints were not) or "constraint" (the constraints cannot be met together in the bounds)
    cbf_infeasibility: str
    cbf_fallback: bool  #: a split infeasibility was resolved by the centralized QP (``split_fallback``)
    clf_relaxation: float  #: how far the CLF band was widened when infeasible (m^2), else 0
    cbf_relaxation: float  #: the uniform slack added to the CBF rows when infeasible (rad^2/s), else 0
    correction: float  #: |u_safe - u_nominal| (Euclidean norm over the four entries)
    clf_time_ms: float  #: DT-CLF stage: building e_{k+1}(v0, v1) and solving (ms)
    cbf_time_ms: float  #: CBF stage: rows, barriers and the QP(s) (ms)
    total_time_ms: float  #: the whole call, validation and report included (ms)
    tolerance: float  #: the feasibility tolerance used

    @property
    def events(self) -> tuple[str, ...]:
        """The step's infeasibility events, under the names an episode's summary counts them by
        (:data:`~trolley_env.evaluation.metrics.FALLBACKS`): ``clf_infeasible``, ``cbf_infeasible`` (least
        violating), ``cbf_split_fallback`` (a robot's share was, the centralized QP decided the step)."""
        flags = (not self.clf_feasible, not self.cbf_feasible, self.cbf_fallback)
        return tuple(name for name, flag in zip(INFEASIBILITY_EVENTS, flags) if flag)

    @property
    def clf_satisfied(self) -> bool:
        """The DT-CLF condition holds for ``u_safe`` (up to the tolerance)."""
        return self.clf_residual <= self._clf_slack

    @property
    def cbf_satisfied(self) -> bool:
        """Both CBF conditions hold for ``u_safe`` (up to the tolerance)."""
        return max(self.cbf_residuals) <= self.tolerance

    @property
    def intervened(self) -> bool:
        """The filter changed the nominal command."""
        return bool(np.any(self.u_safe != self.u_nominal))

    @property
    def _clf_slack(self) -> float:
        # |e'| <= r + tol  <=>  e'^2 - r^2 <= tol (2 r + tol)
        return self.tolerance * (2.0 * abs(self.distance_error) + self.tolerance)

    def as_dict(self) -> dict[str, Any]:
        """Plain Python values (lists, floats, bools), e.g. for an ``info`` dict or JSON."""
        out = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            out[f.name] = value.tolist() if isinstance(value, np.ndarray) else value
        out.update(
            clf_satisfied=self.clf_satisfied, cbf_satisfied=self.cbf_satisfied, intervened=self.intervened
        )
        return out


def make_report(
    u_nominal: FloatArray,
    target: list[float],
    clf: ClfOutcome,
    constraints: CbfConstraints,
    cbf: CbfOutcome,
    cfg: SafetyConfig,
    times: tuple[float, float, float, float],
) -> SafetyReport:
    """The report on one call: both constraints' values for the final command ``cbf.u``.

    Args:
        u_nominal: the command as given, shape ``(4,)``.
        target: ``u_nominal`` clipped to the bounds (4 floats), the DT-CLF stage's input.
        clf: the DT-CLF stage's outcome (with its quadratic ``e_{k+1}(v0, v1)``, at its state).
        constraints: the CBF rows at the CBF stage's state.
        cbf: the CBF stage's outcome.
        cfg: the filter's parameters.
        times: ``time.perf_counter()`` (s) at the call's start, at the DT-CLF and the CBF stages' starts and
            at the CBF stage's end; the total runs to the report's construction.
    """
    start, t_clf, t_cbf, t_end = times
    nominal = u_nominal.tolist()
    u_safe = cbf.u
    return SafetyReport(
        u_nominal=u_nominal.copy(),
        u_clf=np.array(clf.u),
        u_safe=np.array(u_safe),
        mode=cfg.mode,
        clipped=target != nominal,
        distance_error=clf.quadratic.k,
        barrier=(constraints.barrier[0], constraints.barrier[1]),
        clf_residual=clf_residual(clf.quadratic, u_safe, cfg.c),
        cbf_residuals=constraints.residuals(u_safe),
        clf_active=clf.u != target,
        cbf_active=cbf.active,
        clf_feasible=clf.feasible,
        cbf_feasible=cbf.feasible,
        cbf_infeasibility=cbf.infeasibility,
        cbf_fallback=cbf.fallback,
        clf_relaxation=clf.relaxation,
        cbf_relaxation=cbf.relaxation,
        correction=math.hypot(*(a - b for a, b in zip(u_safe, nominal))),  # no OverflowError on a huge nominal
        clf_time_ms=(t_cbf - t_clf) * 1e3,
        cbf_time_ms=(t_end - t_cbf) * 1e3,
        total_time_ms=(time.perf_counter() - start) * 1e3,
        tolerance=cfg.tolerance,
    )
