"""The eq. 7 problem of :mod:`baselines.mpc` in CasADi: the tracker's settings, the NLP and its solvers.

:class:`MpcConfig` holds the settings (weights, bounds, solvers, tolerances); :func:`build_problem` writes the
single-shooting NLP over the controls of the Euler unicycle model (:func:`symbolic_step`), its Gauss-Newton
Hessian, the rollout and the warm-start shift; :func:`make_solver` makes a quiet ``nlpsol`` of it. The
choices behind them are listed in :mod:`baselines.mpc`, which solves it every control step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from trolley_env.config import check_field, check_non_negative, check_positive

#: NLP solvers the tracker can use as its primary solver or its fallback.
SOLVERS = ("sqpmethod", "ipopt")
#: QP solvers for sqpmethod, with their quiet options; ``{n}`` gets the iteration limit.
QP_SOLVERS: dict[str, dict[str, object]] = {
    "daqp": {"error_on_fail": False, "daqp": {"iter_limit": "{n}"}},
    "qrqp": {
        "print_iter": False,
        "print_header": False,
        "print_info": False,
        "error_on_fail": False,
        "max_iter": "{n}",
    },
}


@dataclass(frozen=True)
class MpcConfig:
    """Settings of the eq. 7 tracker. Weights are diagonal; ``Q`` acts on the terminal pose error."""

    horizon: int = 10  #: prediction horizon N (steps)
    dt: float = 0.1  #: prediction step (s); the control period
    lookahead: float = 0.6  #: arc length from the midpoint's projection on the path to g_m (m)
    q_mpc: tuple[float, float, float] = (30.0, 30.0, 30.0)  #: Q_MPC on [x (1/m^2), y (1/m^2), psi (1/rad^2)]
    r_mpc: tuple[float, float, float, float] = (0.1, 0.1, 0.1, 0.1)  #: R_MPC on [v0, w0, v1, w1] (s^2/m^2, s^2/rad^2)
    v_max: float = 0.6  #: upper speed bound of each robot (m/s)
    v_min: float = 0.0  #: lower speed bound (m/s); 0 drives forward only, -v_max is eq. 7b
    w_max: float = 1.0  #: yaw-rate bound |w| (rad/s)
    solver: str = "sqpmethod"  #: primary NLP solver: "sqpmethod" or "ipopt"
    qpsol: str = "daqp"  #: QP solver of sqpmethod: "daqp" (dense dual active set) or "qrqp"
    fallback_solver: str | None = "ipopt"  #: retried when the primary fails; None: straight to the plan fallback
    max_iter: int = 30  #: SQP iterations of sqpmethod
    qp_max_iter: int = 200  #: active-set iterations of one QP solve
    ipopt_max_iter: int = 100  #: IPOPT iterations
    tol: float = 1e-4  #: primal (m^2) and dual tolerance of sqpmethod
    warm_start: bool = True  #: start each solve from the previous solution (primal, dual) shifted one step
    search_back: float = 0.5  #: with a progress hint, search the nearest pose from this far behind it (m)
    search_ahead: float = 3.0  #: ... to this far ahead of it (m)

    def __post_init__(self) -> None:
        check_positive(self, "horizon", "dt", "v_max", "w_max", "max_iter", "qp_max_iter", "tol")
        check_positive(self, "ipopt_max_iter", "search_ahead")
        check_non_negative(self, "lookahead", "search_back")
        for name in ("q_mpc", "r_mpc"):
            weights = getattr(self, name)
            check_field(
                all(math.isfinite(w) and w > 0 for w in weights), name, f"weights must be finite and > 0, got {weights!r}"
            )
        check_field(
            math.isfinite(self.v_min) and -self.v_max <= self.v_min < self.v_max,
            "v_min",
            f"must lie in [-v_max, v_max), got {self.v_min!r}",
        )
        for name, choices, optional in (
            ("solver", SOLVERS, False), ("fallback_solver", SOLVERS, True), ("qpsol", tuple(QP_SOLVERS), False)
        ):
            value = getattr(self, name)
            allowed = value in choices or (optional and value is None)
            check_field(allowed, name, f"must be one of {', '.join(choices)}, got {value!r}")
        check_field(
            ca.has_conic(self.qpsol),
            "qpsol",
            f"{self.qpsol!r} is not in the CasADi installed ({ca.__version__}; its wheels ship daqp from 3.6.6): "
            f"upgrade casadi or choose another of {', '.join(QP_SOLVERS)}",
        )


def symbolic_step(x: ca.SX | ca.MX, u: ca.SX | ca.MX, dt: float) -> ca.SX | ca.MX:
    """Euler unicycle step of eq. 4/6 on CasADi symbols: ``x (6,)``, ``u (4,)`` -> ``(6,)``.

    The same model as :func:`trolley_env.model.step`, without the heading wrap (the cost is
    wrap-free).
    """
    return ca.vertcat(
        x[0] + u[0] * ca.cos(x[2]) * dt,
        x[1] + u[0] * ca.sin(x[2]) * dt,
        x[2] + u[1] * dt,
        x[3] + u[2] * ca.cos(x[5]) * dt,
        x[4] + u[2] * ca.sin(x[5]) * dt,
        x[5] + u[3] * dt,
    )


def build_problem(cfg: MpcConfig) -> tuple[dict[str, ca.SX], ca.Function, ca.Function, ca.Function]:
    """The eq. 7 NLP, its Gauss-Newton Lagrangian Hessian, the rollout and the warm-start shift.

    ``rollout(p, vec(U)) -> X (6, N + 1)``; ``shift(vec(U), lam_x)`` drops the first step and repeats
    the last one (it runs on CasADi matrices: converting numpy arrays costs ~20 us each).

    Decision vector: ``vec(U)``, ``U (4, N)``, column-major, i.e. ``[u_0, u_1, ...]``. Parameters
    ``[x0 (6), g_m (3), L_ref]``.
    """
    n = cfg.horizon
    controls = ca.SX.sym("U", 4, n)
    params = ca.SX.sym("p", 10)
    x, goal, l_ref = params[:6], params[6:9], params[9]
    states = [x]
    for k in range(n):
        x = symbolic_step(x, controls[:, k], cfg.dt)
        states.append(x)
    d = x[0:2] - x[3:5]
    length_sq = ca.sumsqr(d)
    q, r = np.sqrt(cfg.q_mpc), np.sqrt(cfg.r_mpc)
    residual = ca.vertcat(
        q[0] * (0.5 * (x[0] + x[3]) - goal[0]),
        q[1] * (0.5 * (x[1] + x[4]) - goal[1]),
        q[2] * (d / ca.sqrt(length_sq) - ca.vertcat(ca.cos(goal[2]), ca.sin(goal[2]))),
        ca.vec(ca.diag(r) @ controls),
    )
    w = ca.vec(controls)
    jac = ca.jacobian(residual, w)
    lam_f, lam_g = ca.SX.sym("lam_f"), ca.SX.sym("lam_g")
    hessian = ca.Function("gn_hess", [w, params, lam_f, lam_g], [ca.densify(2.0 * lam_f * (jac.T @ jac))])
    rollout = ca.Function("rollout", [params, w], [ca.horzcat(*states)])
    lam = ca.SX.sym("lam", w.shape[0])
    shift = ca.Function("shift", [w, lam], [ca.vertcat(w[4:], w[-4:]), ca.vertcat(lam[4:], lam[-4:])])
    nlp = {"x": w, "p": params, "f": ca.sumsqr(residual), "g": length_sq - l_ref**2}
    return nlp, hessian, rollout, shift


def make_solver(name: str, nlp: dict[str, ca.SX], hessian: ca.Function, cfg: MpcConfig) -> ca.Function:
    """A quiet CasADi ``nlpsol`` that reports failure in its stats instead of raising."""
    opts: dict[str, object] = {"print_time": False, "error_on_fail": False}
    if name == "sqpmethod":
        opts.update(
            qpsol=cfg.qpsol,
            qpsol_options=_with_limit(QP_SOLVERS[cfg.qpsol], cfg.qp_max_iter),
            hess_lag=hessian,
            max_iter=cfg.max_iter,
            tol_pr=cfg.tol,
            tol_du=cfg.tol,
            print_header=False,
            print_iteration=False,
            print_status=False,
        )
    else:
        opts["ipopt"] = {
            "print_level": 0,
            "sb": "yes",
            "max_iter": cfg.ipopt_max_iter,
            "warm_start_init_point": "yes",
            "warm_start_bound_push": 1e-6,
            "warm_start_mult_bound_push": 1e-6,
            "mu_init": 1e-3,
        }
    return ca.nlpsol(f"mpc_{name}", name, nlp, opts)


def _with_limit(options: dict[str, object], limit: int) -> dict[str, object]:
    """``options`` with every ``"{n}"`` placeholder, also in nested dicts, replaced by ``limit``."""
    return {
        k: _with_limit(v, limit) if isinstance(v, dict) else (limit if v == "{n}" else v) for k, v in options.items()
    }
