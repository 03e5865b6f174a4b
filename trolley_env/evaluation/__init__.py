"""The evaluation layer: drive any policy, log its episodes, one set of metrics, outputs, sweeps.

It knows no particular policy: a policy is anything with ``reset(info, env)`` and ``act(obs, info)``
(:class:`Policy`), and a sweep names its policies by import path (``"baselines.policy:load"``,
``"agents.policy:load"``), so nothing here imports a policy package (DESIGN.md 4).

* :func:`run_episode` / :class:`EpisodeLog` (:mod:`.episode`): one episode as data;
* :func:`evaluate` (:mod:`.runner`): several episodes of a policy on scenarios;
* :func:`episode_metrics`, :func:`summarize`, :data:`BREAKS` (:mod:`.metrics`): the one definition of
  the metrics;
* :mod:`.outputs`, :mod:`.plots`, :mod:`.video`: JSON, figure panels, GIFs;
* :mod:`.sweep`: evaluation grids on Ray (``python -m trolley_env.evaluation.sweep``).
"""

from trolley_env.evaluation.episode import EpisodeLog, find_shield, rollout, run_episode
from trolley_env.evaluation.metrics import BREAKS, METRICS, episode_metrics, episode_row, summarize
from trolley_env.evaluation.policy import Policy, build_policy, load_entry_point, policy_name, wrap_env
from trolley_env.evaluation.runner import evaluate, make_eval_env

__all__ = [
    "BREAKS",
    "METRICS",
    "EpisodeLog",
    "Policy",
    "build_policy",
    "episode_metrics",
    "episode_row",
    "evaluate",
    "find_shield",
    "load_entry_point",
    "make_eval_env",
    "policy_name",
    "rollout",
    "run_episode",
    "summarize",
    "wrap_env",
]
