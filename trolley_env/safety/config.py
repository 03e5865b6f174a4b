"""The safety filter's parameters: :class:`SafetyConfig` (paper Table I, DESIGN.md 1 defaults).

Units: lengths in m, times in s, angles in deg where a name says so (``phi_max_deg``) and rad in the derived
properties (``phi_max``, ``cbf_phi_max``); the variants (``cbf``, ``clf``: 'paper' or 'robust') and the
prediction horizon of the robust ones are derived in :mod:`trolley_env.safety.pipeline`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Any

from trolley_env.config import ConfigError, EnvConfig, check_field, check_non_negative, check_positive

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
    #: split weights ``eta[i][k] > 0`` of robot k in constraint i (eqs. 30-32): robot k gets
    #: ``eta[i][k] / (eta[i][0] + eta[i][1])`` of ``gamma h_i``; default equal halves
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
    #: delay, :mod:`trolley_env.safety.pipeline`)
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
        """``T = tau + d + dt / 2`` (s): how late a command acts on the plant (:mod:`trolley_env.safety.pipeline`)."""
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


def check_band(config: SafetyConfig, angle_limit_deg: float, where: str) -> SafetyConfig:
    """``config``, whose CBF band (``phi_max_deg``) must lie below the env's break angle (deg): a band at or
    past it would certify commands that break the queue. Without the CBF stage there is no band to check.

    Raises:
        ConfigError: naming ``where`` and both angles.
    """
    if config.enable_cbf and config.phi_max_deg >= angle_limit_deg:
        raise ConfigError(f"{where}: phi_max_deg: must be below the env's termination.angle_limit_deg="
                          f"{angle_limit_deg} (the break), got {config.phi_max_deg}")
    return config
