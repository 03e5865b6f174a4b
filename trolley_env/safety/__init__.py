"""The safety filter of the paper's control stack (section 3.2.2-3.2.3): DT-CLF, then CBF.

``u_safe, report = certify(state, u_nominal, l_ref, config)`` runs, each control step::

    u_nominal --clip to the bounds--> --DT-CLF (eq. 14)--> u_clf --CBF-QP (eq. 27 or 33)--> u_safe

* **DT-CLF** on the inter-robot distance, ``|e_{k+1}| <= sqrt(1 - c) |e_k|`` for ``e = L^2 - L_ref^2`` under
  the Euler model: a band between two conics in ``(v0, v1)``, not a QP, solved exactly
  (:mod:`trolley_env.safety.clf`, derivation there).
* **CBF** on both steering angles, ``A_i u <= gamma h_i`` for ``h_i = (phi_max^2 - phi_i^2) / 2``:
  one 4-variable QP (``mode='centralized'``, eq. 27) or one 2-variable QP per robot with its shares of both
  rows (``mode='decentralized'``, eqs. 28-33) (:mod:`trolley_env.safety.cbf`).
* **Robust variants** (``cbf='robust'``, ``clf='robust'``): the same conditions at the state predicted over
  the actuators' delay ``T = actuator_tau_s + dead_time_s + dt / 2`` under the commands still in the
  pipeline (:mod:`trolley_env.safety.pipeline`, derivation there).

The CBF may undo the CLF's correction: the report gives both constraints' values for the final command.
Infeasibility never raises: each stage returns its least-violating command (the CLF band widened to the
nearest reachable ``e_{k+1}``, a uniform slack on the CBF rows), inside the bounds, and flags it. The
decentralized CBF tells two infeasibilities apart (``report.cbf_infeasibility``): ``"split"``, a robot's
share cannot be met although the centralized constraints can (the centralized QP then decides the step,
``split_fallback="centralized"``, the default), and ``"constraint"``, the rows cannot be met together. Inputs that
are not finite or have the wrong shape raise ``ValueError`` naming the argument.

Modules: ``config`` (:class:`SafetyConfig`), ``filter`` (:func:`certify`: input checks and the stages in
order), ``clf``, ``cbf``, ``pipeline`` (:class:`CommandPipeline`, :func:`predict_pipeline`), ``report``
(:class:`SafetyReport`), and the exact solvers ``qp`` (box + two linear rows: the CBF-QPs) and ``qp_band``
(two variables, a band of a convex quadratic: the DT-CLF). Nothing here imports more of ``trolley_env`` than
``model`` and ``config``.
"""

from trolley_env.safety.cbf import decentralized_split
from trolley_env.safety.clf import clf_quadratic
from trolley_env.safety.config import (
    CBF_VARIANTS,
    CLF_VARIANTS,
    MEASURED_ACTUATOR_TAU_S,
    MODES,
    SPLIT_FALLBACKS,
    SafetyConfig,
    check_band,
)
from trolley_env.safety.filter import certify
from trolley_env.safety.pipeline import CommandPipeline, predict_pipeline
from trolley_env.safety.report import SafetyReport

__all__ = [
    "CBF_VARIANTS",
    "CLF_VARIANTS",
    "MEASURED_ACTUATOR_TAU_S",
    "MODES",
    "SPLIT_FALLBACKS",
    "CommandPipeline",
    "SafetyConfig",
    "SafetyReport",
    "certify",
    "check_band",
    "clf_quadratic",
    "decentralized_split",
    "predict_pipeline",
]
