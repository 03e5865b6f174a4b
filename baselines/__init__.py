"""The paper's reference controller stack (MPC -> DT-CLF -> CBF) and its evaluation; CasADi lives here.

* :class:`ReferencePolicy`: the whole stack as a policy for a plain Gymnasium loop (``baselines/policy.py``);
* :class:`MpcTracker`: the eq. 7 MPC path tracker (``baselines/mpc.py``);
* ``python -m baselines.evaluate``: the evaluation CLI (``baselines/evaluate.py``), figures in ``baselines/plots.py``.
"""

from baselines.mpc import MpcConfig, MpcResult, MpcTracker
from baselines.policy import (
    ControllerConfig,
    ReferencePolicy,
    StepRecord,
    load_controller_config,
)

__all__ = [
    "ControllerConfig",
    "MpcConfig",
    "MpcResult",
    "MpcTracker",
    "ReferencePolicy",
    "StepRecord",
    "load_controller_config",
]
