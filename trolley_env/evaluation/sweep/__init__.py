"""Evaluation sweeps on Ray: policies x scenarios x conditions x seeds (``python -m trolley_env.evaluation.sweep``).

* :mod:`.grid`: the sweep file (:class:`SweepConfig`, strict YAML) and one episode of one grid cell;
* :mod:`.pool`: one Ray actor per CPU with the next episode queued, retries, timeouts;
* :mod:`.rows`: ``episodes.csv`` row by row, the cells' fingerprints, ``--resume``'s checks;
* :mod:`.run`: :func:`run_sweep`; :mod:`.summary`: per-cell rates with Wilson intervals, the Markdown table;
* :mod:`.plots`: the figures; :mod:`.cli`: the command line.

Ray is imported only by :mod:`.run` (inside :func:`~.run.ray_session`, as the optional extra ``scale``) and
by whoever hands :class:`~.pool.EpisodePool` a Ray module.
"""

from trolley_env.evaluation.sweep.grid import (
    COLUMNS,
    ConditionSpec,
    PolicySpec,
    SweepConfig,
    episode_row,
    load_sweep_config,
)
from trolley_env.evaluation.sweep.rows import EPISODES_FILE, ROW_COLUMNS, SUMMARY_FILE, TABLE_FILE, read_rows
from trolley_env.evaluation.sweep.run import run_sweep

__all__ = [
    "COLUMNS",
    "EPISODES_FILE",
    "ROW_COLUMNS",
    "SUMMARY_FILE",
    "TABLE_FILE",
    "ConditionSpec",
    "PolicySpec",
    "SweepConfig",
    "episode_row",
    "load_sweep_config",
    "read_rows",
    "run_sweep",
]
