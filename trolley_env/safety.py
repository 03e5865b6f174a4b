"""The safety filter of the paper's control stack (section 3.2.2-3.2.3): DT-CLF, then CBF.

``u_safe, report = certify(state, u_nominal, l_ref, config)`` runs, each control step::

    u_nominal --clip to the bounds--> --DT-CLF (eq. 14)--> u_clf --CBF-QP (eq. 27 or 33)--> u_safe

* **DT-CLF** on the inter-robot distance: ``e = L^2 - L_ref^2``, ``V = e^2`` and
  ``V(e_{k+1}) <= (1 - c) V(e_k)`` with ``x_{k+1} = step(x, u, dt)``, the Euler model. Under that model only
  ``v0, v1`` move the positions (``w`` turns the headings), so the stage keeps ``w0, w1`` and solves for
  ``(v0, v1)``: ``e_{k+1}`` is an exact quadratic in them, and the constraint reads
  ``-sqrt(1 - c)|e_k| <= e_{k+1} <= sqrt(1 - c)|e_k|``, the region between two conics (an annulus in the
  next-step displacement): not convex, not a QP. :func:`trolley_env.qp.project_onto_quadratic_band` solves
  it exactly (stationary points on both conics from a quartic, feasible intervals on the box edges, the
  nearest feasible candidate; see there).
* **CBF** on both steering angles, ``h_i = (phi_max^2 - phi_i^2) / 2`` and ``h_i_dot + gamma h_i >= 0``,
  which is ``A_i u <= gamma h_i`` with the rows of :func:`trolley_env.model.cbf_rows` (the corrected leader
  sign of DESIGN.md 3.4). ``mode='centralized'``: one 4-variable QP (eq. 27). ``mode='decentralized'``:
  each robot solves a 2-variable QP in its own ``(v_i, w_i)`` with its shares of both rows (eqs. 28-33,
  :func:`decentralized_split`); the shares add up to the centralized constraint, so two feasible robots
  together satisfy it. Both QPs are solved exactly by :func:`trolley_env.qp.project_onto_polytope`.

The CBF may undo the CLF's correction: the report gives both constraints' values for the final command.
Infeasibility never raises: each stage returns its least-violating command (the CLF band widened to the
nearest reachable ``e_{k+1}``, a uniform slack on the CBF rows), inside the bounds, and flags it. The
decentralized CBF tells two infeasibilities apart (``report.cbf_infeasibility``): ``"split"``, a robot's
share cannot be met although the centralized constraints can (the centralized QP then decides the step,
``split_fallback="centralized"``, the default), and ``"constraint"``, the rows cannot be met together. Inputs that
are not finite or have the wrong shape raise ``ValueError`` naming the argument.

Robust CBF (``cbf='robust'``)
-----------------------------
The paper's condition holds on the kinematic model, where the commanded velocity is the velocity. On the
plant it is not: the wheels follow a command through a lag (measured on the PyBullet robots: the yaw rate
rises with a time constant of ~0.11 s, the loaded speed ~0.2 s, then a PI overshoot), a real link adds a
dead time ``d`` (and the pose arrives ``l`` late), and the command is held for a period ``dt``. The angle
``phi_i`` integrates the velocities, ``phi_i_dot = C_i(x) nu`` (``A_i = phi_i C_i``), so what matters is
the *integral* of the actuators' response. For a first-order lag ``tau`` after a dead time ``d``, a command
``u`` applied from ``t = 0`` onto velocities ``nu_0`` that were following the previous command
``u_prev`` gives (frozen ``C_i``, for ``t`` past a few ``tau``)::

    integral_0^t nu = u_prev d + tau (nu_0 - u_prev)(1 - e^{-d/tau}) + tau nu_d + u (t - d - tau)

With ``nu_0 = u_prev`` (the velocities had caught up; the filter has no velocity measurement) this is
``u_prev T + u (t - T)`` with ``T = d + tau``: for the angles, lag and dead time act as a pure delay
``T``, plus ``dt / 2`` for the zero-order hold of a sampled command. The robust filter therefore applies the
paper's condition where the new command really starts to act: at the state predicted ``T`` ahead with the
command still in the pipeline,

    x_hat = x advanced T under the commands in the pipeline,   T = actuator_tau_s + dead_time_s + dt / 2,
    A(x_hat) u <= gamma h(x_hat; phi_max - robust_margin_deg),

the same linear rows, so the same centralized or decentralized QPs solve it. ``T = 0`` is the paper's
filter. ``dead_time_s`` should hold the link's dead time plus its measurement latency (both delay the
loop). Under the pure delay ``T`` the velocities over the next ``T`` are the commands sent over the last
``T``: the newest for the last ``dt`` of it, the one before for the ``dt`` before, the oldest known for
the rest (:func:`predict_pipeline`; ``certify``'s ``u_previous``, the last commands sent, oldest first,
kept by a :class:`CommandPipeline`; a single command fills all of ``T``; None: at rest). For ``T > dt``
the older commands matter: a prediction with the newest alone mistakes a bang-bang sequence's next
``T`` and drives the robust DT-CLF below into a 3 cm oscillation (tested). Each piece is an Euler step
(frozen geometry); ``robust_margin_deg`` absorbs what is left (pose noise, the PI overshoot).

Robust DT-CLF (``clf='robust'``)
--------------------------------
The same delay breaks the DT-CLF: the distance error integrates the speed difference, so a command meets
the plant ``T`` late, when the commands still in the pipeline have already moved ``e``. Under 40 ms pose
latency and 45 ms dead time the paper's condition on the measured ``e_k`` lets a policy's bang-bang speeds
through that overshoot from -3 cm to +5 cm in four steps (a ``distance_break``: the error oscillates
with a growing amplitude, the classic delay instability). The robust variant applies the condition where
the command acts, on the same prediction as the robust CBF::

    e_hat = e(x_hat),   |e(step(x_hat, u, dt))| <= sqrt(1 - c) |e_hat|.

The same exact quadratic band, on ``x_hat``. The pure delay is an approximation of the lag, so the robust
DT-CLF is not exact either: on a kinematic plant with the measured lag and 80 ms dead time driven by a
bang-bang policy (``tests/test_robust_clf.py``), the paper's DT-CLF drifts into a growing oscillation
(8 cm in 20 s, and 5-9 cm with 2 mm pose noise), the robust one keeps a bounded one (at most 2 cm).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from trolley_env import model
from trolley_env.config import check_field, check_non_negative, check_positive
from trolley_env.qp import Projection, project_onto_polytope
from trolley_env.qp_band import Quadratic2, project_onto_quadratic_band

if TYPE_CHECKING:
    from trolley_env.config import EnvConfig

FloatArray = NDArray[np.float64]
MODES = ("decentralized", "centralized")
SPLIT_FALLBACKS = ("centralized", "least_violating")
CBF_VARIANTS = ("paper", "robust")
CLF_VARIANTS = ("paper", "robust")
#: PyBullet's measured yaw-rate time constant (s): the default actuator lag of the robust CBF
MEASURED_ACTUATOR_TAU_S = 0.11


@dataclass(frozen=True)
class SafetyConfig:
    """Parameters of the safety filter (paper Table I and DESIGN.md 1 defaults)."""

    c: float = 0.5  #: DT-CLF decay rate per step, 0 < c <= 1 (-): V(e_{k+1}) <= (1 - c) V(e_k)
    gamma: float = 5.0  #: CBF rate (1/s): h_dot >= -gamma h
    phi_max_deg: float = 50.0  #: steering-angle bound kept by the CBF (deg)
    dt: float = 0.1  #: control period of the Euler model used by the DT-CLF (s)
    v_max: float = 0.6  #: bound on |v_i| (m/s)
    w_max: float = 1.0  #: bound on |w_i| (rad/s)
    #: diagonal of R_CLF on (v0, v1) ((s/m)^2); the paper's w entries do not matter: the CLF keeps w
    r_clf: tuple[float, float] = (1.0, 1.0)
    #: diagonal of R_CBF on (v0, w0, v1, w1) ((s/m)^2, (s/rad)^2); the decentralized QPs use their halves
    r_cbf: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    #: split weights eta[i][k] > 0 of robot k in constraint i (eqs. 30-32): robot k gets
    #: eta[i][k] / (eta[i][0] + eta[i][1]) of gamma h_i; default equal halves
    eta: tuple[tuple[float, float], tuple[float, float]] = ((1.0, 1.0), (1.0, 1.0))
    mode: str = "decentralized"  #: 'decentralized' (eq. 33, one QP per robot) or 'centralized' (eq. 27)
    #: what the decentralized CBF does when a robot's share is infeasible although the constraints together
    #: are not (a split infeasibility, e.g. phi0 = 55 deg with the follower aligned: the follower's columns of
    #: the leader's row are zero, yet it gets a share of a negative right-hand side): 'centralized' solves the
    #: centralized QP for that step; 'least_violating' keeps each robot's least-violating command
    split_fallback: str = "centralized"
    enable_clf: bool = True  #: run the DT-CLF stage
    enable_cbf: bool = True  #: run the CBF stage
    tolerance: float = 1e-9  #: feasibility tolerance on e (m^2) and on the CBF rows (rad^2/s)
    #: 'paper' (eq. 16-33 on the measured state) or 'robust' (on the state predicted over the actuators'
    #: delay, module docstring)
    cbf: str = "paper"
    actuator_tau_s: float = MEASURED_ACTUATOR_TAU_S  #: robust CBF: first-order actuator lag (s)
    dead_time_s: float = 0.0  #: robust CBF: command dead time plus measurement latency (s)
    #: robust CBF: tightening of phi_max (deg) for what the first-order prediction misses (the lag of the
    #: velocities behind the last command, pose noise); on the lagged model (tests) 0 leaves up to 0.5 deg
    robust_margin_deg: float = 1.0
    #: 'paper' (the DT-CLF on the measured state) or 'robust' (on the state predicted like the robust CBF's)
    clf: str = "paper"

    def __post_init__(self) -> None:
        check_positive(self, "c", "gamma", "phi_max_deg", "dt", "v_max", "w_max", "tolerance")
        check_field(self.cbf in CBF_VARIANTS, "cbf", f"must be one of {', '.join(CBF_VARIANTS)}, got {self.cbf!r}")
        check_field(self.clf in CLF_VARIANTS, "clf", f"must be one of {', '.join(CLF_VARIANTS)}, got {self.clf!r}")
        check_non_negative(self, "actuator_tau_s", "dead_time_s", "robust_margin_deg")
        check_field(
            self.robust_margin_deg < self.phi_max_deg,
            "robust_margin_deg",
            f"must be below phi_max_deg={self.phi_max_deg}, got {self.robust_margin_deg!r}",
        )
        check_field(self.c <= 1.0, "c", f"must be in (0, 1], got {self.c!r}")
        check_field(self.phi_max_deg < 180.0, "phi_max_deg", f"must be below 180 deg, got {self.phi_max_deg!r}")
        check_field(self.mode in MODES, "mode", f"must be one of {', '.join(MODES)}, got {self.mode!r}")
        check_field(
            self.split_fallback in SPLIT_FALLBACKS,
            "split_fallback",
            f"must be one of {', '.join(SPLIT_FALLBACKS)}, got {self.split_fallback!r}",
        )
        for name, size in (("r_clf", 2), ("r_cbf", 4)):
            values = getattr(self, name)
            check_field(len(values) == size, name, f"must have {size} entries, got {len(values)}")
            check_field(
                all(math.isfinite(v) and v > 0 for v in values), name, f"entries must be > 0, got {values!r}"
            )
        ok = len(self.eta) == 2 and all(len(row) == 2 for row in self.eta)
        check_field(ok, "eta", f"must be 2 x 2, got {self.eta!r}")
        ok = all(math.isfinite(v) and v > 0 for row in self.eta for v in row)
        check_field(ok, "eta", f"entries must be > 0, got {self.eta!r}")

    @cached_property
    def phi_max(self) -> float:
        """Steering-angle bound (rad)."""
        return math.radians(self.phi_max_deg)

    @cached_property
    def delay(self) -> float:
        """``T = tau + d + dt / 2`` (s): how late a command acts on the plant (module docstring)."""
        return self.actuator_tau_s + self.dead_time_s + 0.5 * self.dt

    @cached_property
    def pipeline_length(self) -> int:
        """How many of the last commands the robust prediction needs: ``ceil(T / dt)`` (0: no stage is robust)."""
        horizon = max(self.prediction_horizon, self.clf_horizon)
        return math.ceil(horizon / self.dt - 1e-9) if horizon > 0 else 0

    @cached_property
    def prediction_horizon(self) -> float:
        """How far ahead (s) the CBF evaluates its condition: 0 for the paper's, :attr:`delay` robust."""
        return self.delay if self.cbf == "robust" else 0.0

    @cached_property
    def clf_horizon(self) -> float:
        """How far ahead (s) the DT-CLF evaluates its condition: 0 for the paper's, :attr:`delay` robust."""
        return self.delay if self.clf == "robust" else 0.0

    @cached_property
    def cbf_phi_max(self) -> float:
        """The bound (rad) the CBF keeps: ``phi_max``, less ``robust_margin_deg`` for the robust variant."""
        margin = self.robust_margin_deg if self.cbf == "robust" else 0.0
        return math.radians(self.phi_max_deg - margin)

    @cached_property
    def shares(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """``shares[i][k]``: robot k's fraction of constraint i (rows sum to 1), eq. 32."""
        return tuple((a / (a + b), b / (a + b)) for a, b in self.eta)  # type: ignore[return-value]

    @cached_property
    def lower(self) -> tuple[float, float, float, float]:
        """Lower bounds on ``[v0, w0, v1, w1]`` (m/s, rad/s)."""
        return (-self.v_max, -self.w_max, -self.v_max, -self.w_max)

    @cached_property
    def upper(self) -> tuple[float, float, float, float]:
        """Upper bounds on ``[v0, w0, v1, w1]`` (m/s, rad/s)."""
        return (self.v_max, self.w_max, self.v_max, self.w_max)

    @classmethod
    def from_env(cls, env: EnvConfig, **overrides: Any) -> SafetyConfig:
        """Defaults taken from an environment config (``dt``, command limits, ``cost.safe_angle_deg``)."""
        values: dict[str, Any] = {
            "dt": env.dt,
            "v_max": env.limits.v_max,
            "w_max": env.limits.w_max,
            "phi_max_deg": env.cost.safe_angle_deg,
        }
        values.update(overrides)
        return cls(**values)


@dataclass(frozen=True, eq=False)
class SafetyReport:
    """What :func:`certify` did. Commands are ``[v0, w0, v1, w1]`` (m/s, rad/s), shape ``(4,)``.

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


def _relative_position(vec: Sequence[float]) -> tuple[float, float]:
    """``D vec`` of paper eq. 11: leader minus follower position components of a state-shaped vector."""
    return vec[0] - vec[3], vec[1] - vec[4]


def predict_pipeline(state: FloatArray, pending: FloatArray, horizon: float, dt: float) -> FloatArray:
    """The state ``horizon`` (s) ahead when the velocities replay ``pending`` (m, 4), oldest first, each for
    ``dt`` (s), the newest last and the oldest also for whatever of ``horizon`` is left (module docstring)."""
    spans: list[tuple[FloatArray, float]] = []
    remaining = horizon
    for i in range(len(pending) - 1, -1, -1):
        if remaining <= 0.0:
            break
        span = remaining if i == 0 else min(dt, remaining)
        spans.append((pending[i], span))
        remaining -= span
    x = state
    for u, span in reversed(spans):
        x = model.step(x, u, span)
    return x


class CommandPipeline:
    """The last commands sent, oldest first: what the robust filter's prediction replays (``certify``'s
    ``u_previous``). :meth:`push` every command sent, :meth:`clear` at every reset."""

    def __init__(self, config: SafetyConfig) -> None:
        self._commands: deque[FloatArray] = deque(maxlen=max(config.pipeline_length, 1))

    def push(self, u: ArrayLike) -> None:
        """Record the command ``[v0, w0, v1, w1]`` (4,) sent this step."""
        self._commands.append(np.array(u, dtype=float))

    def clear(self) -> None:
        """Forget every command (the system is at rest)."""
        self._commands.clear()

    @property
    def commands(self) -> FloatArray | None:
        """``(m, 4)``, oldest first, or None before the first command."""
        return np.array(self._commands) if self._commands else None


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
class _CbfOutcome:
    u: list[float]
    active: tuple[bool, bool]
    feasible: bool
    relaxation: float
    infeasibility: str = ""  # "", "split" or "constraint"
    fallback: bool = False


def _cbf_stage(target: list[float], rows: list[list[float]], rhs: list[float], cfg: SafetyConfig) -> _CbfOutcome:
    """Solve eq. 27 or eqs. 33, telling a split infeasibility from an infeasible constraint."""
    central = None
    if cfg.mode == "centralized":
        central = project_onto_polytope(target, cfg.r_cbf, rows, rhs, cfg.lower, cfg.upper, cfg.tolerance)
        return _CbfOutcome(
            list(central.x),
            (central.active[0], central.active[1]),
            central.feasible,
            central.relaxation,
            "" if central.feasible else "constraint",
        )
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
    outcome = _CbfOutcome(u, active, all(s.feasible for s in solutions), max(s.relaxation for s in solutions))
    if outcome.feasible:
        return outcome
    central = project_onto_polytope(target, cfg.r_cbf, rows, rhs, cfg.lower, cfg.upper, cfg.tolerance)
    reason = "split" if central.feasible else "constraint"
    if cfg.split_fallback == "centralized":
        return _CbfOutcome(
            list(central.x),
            (central.active[0], central.active[1]),
            central.feasible,
            central.relaxation,
            reason,
            fallback=central.feasible,
        )
    return dataclasses.replace(outcome, infeasibility=reason)


def certify(
    state: ArrayLike,
    u_nominal: ArrayLike,
    l_ref: float,
    config: SafetyConfig | None = None,
    u_previous: ArrayLike | None = None,
) -> tuple[FloatArray, SafetyReport]:
    """Filter a command through the DT-CLF and the CBF (module docstring).

    Args:
        state: ``[x0, y0, th0, x1, y1, th1]`` (m, m, rad), shape ``(6,)``, travel frame.
        u_nominal: ``[v0, w0, v1, w1]`` (m/s, rad/s), shape ``(4,)``, e.g. the MPC's first command.
            Entries outside the bounds are clipped (and ``report.clipped`` set).
        l_ref: reference inter-robot distance (m), e.g. :func:`trolley_env.model.reference_distance`.
        config: filter parameters; defaults to ``SafetyConfig()``.
        u_previous: the commands ``[v0, w0, v1, w1]`` still in the pipeline: the last one sent ``(4,)`` or the
            last ``m`` ``(m, 4)``, oldest first (:class:`CommandPipeline`); only the robust CBF and DT-CLF use
            them (their prediction, module docstring); None: the system is at rest.

    Returns:
        ``(u_safe, report)``: ``u_safe`` shape ``(4,)``, always finite and within the bounds; a command that
        satisfies every enabled constraint comes back unchanged.

    Raises:
        ValueError: a non-finite or wrong-shaped ``state`` / ``u_nominal``, a non-positive ``l_ref``, or a
            state with both robots at one point (the queue direction is undefined).
        TypeError: ``config`` is not a :class:`SafetyConfig`.
    """
    start = time.perf_counter()
    cfg = SafetyConfig() if config is None else config
    if not isinstance(cfg, SafetyConfig):
        raise TypeError(f"config must be a SafetyConfig, got {type(cfg).__name__}")
    x = model.finite_vector(state, 6, "state")
    u_nom = model.finite_vector(u_nominal, 4, "u_nominal")
    if isinstance(l_ref, bool) or not isinstance(l_ref, (int, float, np.floating, np.integer)):
        raise ValueError(f"l_ref must be a number (m), got {l_ref!r}")  # noqa: TRY004 (bad input: ValueError)
    if not (math.isfinite(l_ref) and l_ref > 0):
        raise ValueError(f"l_ref must be a finite distance > 0 (m), got {l_ref!r}")
    lower, upper, tol = cfg.lower, cfg.upper, cfg.tolerance
    nominal = u_nom.tolist()
    target = [min(max(v, lo), hi) for v, lo, hi in zip(nominal, lower, upper)]

    # the robust stages' prediction replays the commands in the pipeline; the paper's filter never reads them
    predicts = cfg.clf_horizon > 0 or cfg.prediction_horizon > 0
    pending = np.clip(_pending_commands(u_previous), lower, upper) if predicts else np.zeros((1, 4))

    def predicted(horizon: float) -> FloatArray:
        """The state ``horizon`` (s) ahead under the commands in the pipeline (0: the state)."""
        return predict_pipeline(x, pending, horizon, cfg.dt) if horizon > 0 else x

    t_clf = time.perf_counter()
    quad = clf_quadratic(predicted(cfg.clf_horizon), l_ref, cfg.dt)
    e_now = quad.k
    if e_now + l_ref * l_ref < 1e-12:  # L^2 = e + L_ref^2
        raise ValueError(f"state has both robots at one point (L = 0), the queue direction is undefined: {x}")
    radius = math.sqrt(1.0 - cfg.c) * abs(e_now)
    u_clf, clf_feasible, clf_relaxation = list(target), True, 0.0
    if cfg.enable_clf:
        sol = project_onto_quadratic_band(
            (target[0], target[2]),
            cfg.r_clf,
            quad,
            (-radius, radius),
            (lower[0], lower[2]),
            (upper[0], upper[2]),
            tol,
        )
        u_clf[0], u_clf[2] = sol.x
        clf_feasible, clf_relaxation = sol.feasible, sol.relaxation

    t_cbf = time.perf_counter()
    x_cbf = predicted(cfg.prediction_horizon)  # the robust CBF: where the new command starts to act
    rows = model.cbf_rows(x_cbf).tolist()
    barrier = model.barrier(x_cbf, cfg.cbf_phi_max).tolist()
    rhs = [cfg.gamma * h for h in barrier]
    cbf = _cbf_stage(u_clf, rows, rhs, cfg) if cfg.enable_cbf else _CbfOutcome(list(u_clf), (False, False), True, 0.0)
    u_safe = cbf.u
    t_end = time.perf_counter()

    e_next = quad(u_safe[0], u_safe[2])
    residual_0, residual_1 = (sum(a * v for a, v in zip(row, u_safe)) - b for row, b in zip(rows, rhs))
    u_safe_arr = np.array(u_safe)
    report = SafetyReport(
        u_nominal=u_nom.copy(),
        u_clf=np.array(u_clf),
        u_safe=u_safe_arr,
        mode=cfg.mode,
        clipped=target != nominal,
        distance_error=e_now,
        barrier=(barrier[0], barrier[1]),
        clf_residual=e_next * e_next - (1.0 - cfg.c) * e_now * e_now,
        cbf_residuals=(residual_0, residual_1),
        clf_active=u_clf != target,
        cbf_active=cbf.active,
        clf_feasible=clf_feasible,
        cbf_feasible=cbf.feasible,
        cbf_infeasibility=cbf.infeasibility,
        cbf_fallback=cbf.fallback,
        clf_relaxation=clf_relaxation,
        cbf_relaxation=cbf.relaxation,
        correction=math.sqrt(sum((a - b) ** 2 for a, b in zip(u_safe, nominal))),
        clf_time_ms=(t_cbf - t_clf) * 1e3,
        cbf_time_ms=(t_end - t_cbf) * 1e3,
        total_time_ms=(time.perf_counter() - start) * 1e3,
        tolerance=tol,
    )
    return u_safe_arr, report


def _pending_commands(u_previous: ArrayLike | None) -> FloatArray:
    """``u_previous`` as ``(m, 4)`` finite commands (None: one zero command, at rest)."""
    if u_previous is None:
        return np.zeros((1, 4))
    pending = np.asarray(u_previous, dtype=float)
    if pending.ndim == 1:
        return model.finite_vector(pending, 4, "u_previous")[None, :]
    if pending.ndim != 2 or pending.shape[1] != 4 or len(pending) == 0 or not np.all(np.isfinite(pending)):
        raise ValueError(f"u_previous must be (4,) or (m, 4) finite commands, got shape {pending.shape}")
    return pending
