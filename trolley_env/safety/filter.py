"""The safety filter's entry point, :func:`certify`: input checks, then its stages in order.

::

    u_nominal --clip_command--> target --clf_stage--> u_clf --cbf_stage--> u_safe --make_report--> report

The stages live in :mod:`trolley_env.safety.clf` (DT-CLF), :mod:`trolley_env.safety.cbf` (CBF) and
:mod:`trolley_env.safety.report`; the robust variants' state prediction in :mod:`trolley_env.safety.pipeline`.
"""

from __future__ import annotations

import math
import time

import numpy as np
from numpy.typing import ArrayLike

from trolley_env import model
from trolley_env.model import FloatArray
from trolley_env.safety.cbf import cbf_constraints, cbf_stage
from trolley_env.safety.clf import clf_quadratic, clf_stage
from trolley_env.safety.config import SafetyConfig
from trolley_env.safety.pipeline import pending_commands, predicted_state
from trolley_env.safety.report import SafetyReport, make_report


def certify(
    state: ArrayLike,
    u_nominal: ArrayLike,
    l_ref: float,
    config: SafetyConfig | None = None,
    u_previous: ArrayLike | None = None,
) -> tuple[FloatArray, SafetyReport]:
    """Filter a command through the DT-CLF and the CBF (:mod:`trolley_env.safety`).

    Args:
        state: ``[x0, y0, th0, x1, y1, th1]`` (m, m, rad), shape ``(6,)``, travel frame.
        u_nominal: ``[v0, w0, v1, w1]`` (m/s, rad/s), shape ``(4,)``, e.g. the MPC's first command.
            Entries outside the bounds are clipped (and ``report.clipped`` set).
        l_ref: reference inter-robot distance (m), e.g. :func:`trolley_env.model.reference_distance`.
        config: filter parameters; defaults to ``SafetyConfig()``.
        u_previous: the commands ``[v0, w0, v1, w1]`` still in the pipeline: the last one sent ``(4,)`` or the
            last ``m`` ``(m, 4)``, oldest first (:class:`~trolley_env.safety.pipeline.CommandPipeline`); only
            the robust CBF and DT-CLF use them (their prediction, :mod:`trolley_env.safety.pipeline`); None:
            the system is at rest.

    Returns:
        ``(u_safe, report)``: ``u_safe`` shape ``(4,)``, always finite and within the bounds; a command that
        satisfies every enabled constraint comes back unchanged (``mode='decentralized'``: every robot's share
        of the CBF rows, eqs. 30-31, stricter than the rows themselves, which ``report.cbf_residuals`` gives).

    Raises:
        ValueError: a non-finite or wrong-shaped ``state`` / ``u_nominal``, a non-positive ``l_ref``, or a
            state with both robots at one point (the queue direction is undefined).
        TypeError: ``config`` is not a :class:`~trolley_env.safety.config.SafetyConfig`.
    """
    start = time.perf_counter()
    cfg = _checked_config(config)
    x, u_nom = _checked_inputs(state, u_nominal, l_ref)
    target = clip_command(u_nom.tolist(), cfg)
    # the robust stages' prediction replays the commands in the pipeline; the paper's filter never reads them
    pending = pending_commands(u_previous, cfg)

    t_clf = time.perf_counter()
    quad = clf_quadratic(predicted_state(x, pending, cfg.clf_horizon, cfg.dt), l_ref, cfg.dt)
    if quad.k + l_ref * l_ref < 1e-12:  # L^2 = e + L_ref^2
        raise ValueError(f"state has both robots at one point (L = 0), the queue direction is undefined: {x}")
    clf = clf_stage(quad, target, cfg)

    t_cbf = time.perf_counter()
    # the robust CBF: where the new command starts to act
    constraints = cbf_constraints(predicted_state(x, pending, cfg.prediction_horizon, cfg.dt), cfg)
    cbf = cbf_stage(clf.u, constraints, cfg)
    t_end = time.perf_counter()

    report = make_report(u_nom, target, clf, constraints, cbf, cfg, (start, t_clf, t_cbf, t_end))
    return report.u_safe, report


def clip_command(nominal: list[float], cfg: SafetyConfig) -> list[float]:
    """The first stage: ``[v0, w0, v1, w1]`` (m/s, rad/s) clipped entrywise to ``cfg.lower, cfg.upper``."""
    return [min(max(v, lo), hi) for v, lo, hi in zip(nominal, cfg.lower, cfg.upper)]


def _checked_config(config: SafetyConfig | None) -> SafetyConfig:
    """``config``, or the defaults for None; ``TypeError`` for anything else."""
    cfg = SafetyConfig() if config is None else config
    if not isinstance(cfg, SafetyConfig):
        raise TypeError(f"config must be a SafetyConfig, got {type(cfg).__name__}")
    return cfg


def _checked_inputs(state: ArrayLike, u_nominal: ArrayLike, l_ref: float) -> tuple[FloatArray, FloatArray]:
    """``state`` (6,) and ``u_nominal`` (4,) as finite float arrays; ``ValueError`` naming a bad argument."""
    x = model.finite_vector(state, 6, "state")
    u_nom = model.finite_vector(u_nominal, 4, "u_nominal")
    if isinstance(l_ref, bool) or not isinstance(l_ref, (int, float, np.floating, np.integer)):
        raise ValueError(f"l_ref must be a number (m), got {l_ref!r}")  # noqa: TRY004 (bad input: ValueError)
    if not (math.isfinite(l_ref) and l_ref > 0):
        raise ValueError(f"l_ref must be a finite distance > 0 (m), got {l_ref!r}")
    return x, u_nom
