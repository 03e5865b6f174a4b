"""The paper's reference controller stack (MPC -> DT-CLF -> CBF) and its CLI; CasADi lives here.

* :class:`ReferencePolicy`: the whole stack as a policy for a plain Gymnasium loop (``baselines/policy.py``),
  and :func:`baselines.policy.load`, its entry point for sweep files;
* :class:`MpcTracker`: the eq. 7 MPC path tracker (``baselines/mpc.py``), its NLP and :class:`MpcConfig`
  (``baselines/mpc_problem.py``);
* :class:`ControllerConfig`: the stack's settings, ``configs/controller.yaml`` (``baselines/config.py``);
* ``python -m baselines.evaluate``: the evaluation CLI (``baselines/evaluate.py``), on the evaluation layer
  :mod:`trolley_env.evaluation` (metrics, figures, videos, sweeps), which every policy shares.
"""

from baselines.config import ControllerConfig, load_controller_config
from baselines.mpc import MpcConfig, MpcResult, MpcTracker
from baselines.policy import ReferencePolicy, StepRecord

__all__ = [
    "ControllerConfig",
    "MpcConfig",
    "MpcResult",
    "MpcTracker",
    "ReferencePolicy",
    "StepRecord",
    "load_controller_config",
]
