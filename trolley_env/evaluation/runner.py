"""Run a policy for several episodes: the env stack it drives, a progress bar, one log per episode.

:func:`evaluate` is what ``baselines.evaluate`` and ``agents.evaluate`` do between parsing their arguments
and writing their outputs; any :class:`~trolley_env.evaluation.policy.Policy` works.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
from tqdm import tqdm

from trolley_env.backends.base import BackendError
from trolley_env.config import ConfigError, EnvConfig
from trolley_env.evaluation.episode import EpisodeLog, run_episode
from trolley_env.evaluation.policy import wrap_env
from trolley_env.evaluation.video import Recording
from trolley_env.factory import SIM_ID, LinkSource, make_env
from trolley_env.real.config import load_link_config
from trolley_env.wrappers import ScenarioMix


class EvaluationAborted(RuntimeError):
    """Episode ``episode`` of ``episodes`` (0-based) failed with ``error``; ``logs`` are those before it."""

    def __init__(self, logs: list[EpisodeLog], episode: int, episodes: int, error: Exception) -> None:
        done = f"the {len(logs)} episode(s) before it are reported"
        super().__init__(f"episode {episode + 1} of {episodes} failed ({done}): {error}")
        self.logs, self.episode, self.episodes, self.error = logs, episode, episodes, error

    def __reduce__(self) -> tuple[Any, ...]:  # pickled with its fields (a process or Ray boundary)
        return (type(self), (self.logs, self.episode, self.episodes, self.error))


def make_eval_env(
    policy: Any,
    scenarios: Sequence[str],
    env_config: EnvConfig,
    env_id: str = SIM_ID,
    link: LinkSource = None,
    render_mode: str | None = None,
    trolleys: int | None = None,
) -> gym.Env[Any, Any]:
    """The env stack ``policy`` drives on ``scenarios`` (one drawn per reset when there are several).

    ``trolleys`` overrides the queue length of a single scenario; ``link`` is for ``TrolleyQueueReal-v0``.

    Raises:
        ConfigError: no scenario, ``trolleys`` with several, or the policy's ``wrap_env`` refuses the env.
    """
    if not scenarios:
        raise ConfigError("--scenario: name at least one scenario")
    if trolleys is not None and len(scenarios) > 1:
        raise ConfigError("--trolleys: only with a single scenario")
    env = make_env(env_id, scenarios[0], env_config, link=link, render_mode=render_mode, trolleys=trolleys)
    if len(scenarios) > 1:
        env = ScenarioMix(env, scenarios)
    try:
        return wrap_env(policy, env)
    except BaseException:  # a policy that refuses the env (its observations): nothing left open
        env.close()
        raise


def evaluate(
    policy: Any,
    scenarios: Sequence[str],
    env_config: EnvConfig,
    episodes: int = 1,
    seed: int = 0,
    *,
    env_id: str = SIM_ID,
    link: LinkSource = None,
    trolleys: int | None = None,
    recording: Recording | None = None,
    progress: bool = True,
    record: str | Path | None = None,
) -> list[EpisodeLog]:
    """``episodes`` episodes of ``policy``, episode ``i`` reset with seed ``seed + i``; their logs.

    With ``recording`` the env renders (``rgb_array``) and the first episode's frames and the env's
    ``render_fps`` are kept in it; otherwise the env does not render. With ``record`` (a directory: absent or
    empty) every episode goes into one rosbag2 bag there (:mod:`trolley_env.evaluation.recording`; sim time
    in the simulation, the wall clock on ``TrolleyQueueReal-v0``). A progress bar over the episodes goes
    to stderr (none for a single episode, or with ``progress`` False).

    Raises:
        ConfigError: ``episodes < 1``, bad scenarios (:func:`make_eval_env`) or a bad ``record`` directory.
        EvaluationAborted: an episode after the first failed with what bad input or the robots raise (a
            ``ValueError``, ``ConfigError`` and ``PlanningError`` among them, an ``OSError``, a
            ``BackendError``: a reset that found no plan, a lost link): it holds the logs of the episodes
            before it. A failure in the first episode, or any other exception, raises as it is.
    """
    if episodes < 1:
        raise ConfigError(f"--episodes: must be >= 1, got {episodes}")
    render_mode = None if recording is None else "rgb_array"
    try:  # bad input (a scenario, a config) leaves no bag; robots that cannot be reached leave one saying so
        env = make_eval_env(policy, scenarios, env_config, env_id, link, render_mode, trolleys)
    except BackendError as err:
        failed = _bag_recorder(record, link, env_id)
        if failed is not None:
            failed.close(err)
        raise
    try:
        recorder = _bag_recorder(record, link, env_id)
    except BaseException:
        env.close()
        raise
    try:
        try:
            if recorder is not None:
                recorder.attach(env)  # the real link's traffic from the first reset on
            if recording is not None:
                recording.fps = float(env.metadata["render_fps"])
            bar = tqdm(range(episodes), desc=",".join(scenarios), unit="ep", disable=not progress or episodes == 1,
                       file=sys.stderr)
            return _episodes(env, policy, seed, bar, None if recording is None else recording.frames, recorder)
        finally:
            env.close()
    except BaseException as err:
        if recorder is not None:
            recorder.close(err)  # an episode under way ends with an ABORTED event naming err
        raise
    finally:
        if recorder is not None:
            recorder.close()


def _episodes(env: Any, policy: Any, seed: int, bar: Any, frames: list[Any] | None, recorder: Any) -> list[EpisodeLog]:
    """The logs of the episodes :func:`evaluate` counts through ``bar``, episode ``i`` of seed ``seed + i`` (the
    first's frames into ``frames``).

    Raises:
        EvaluationAborted: an episode after the first failed (:func:`evaluate`).
    """
    logs: list[EpisodeLog] = []
    for i in bar:
        try:
            logs.append(run_episode(env, policy, seed + i, frames if i == 0 else None, recorder))
        except (ValueError, OSError, BackendError) as err:  # a bug's TypeError still raises as it is
            if not logs:
                raise
            raise EvaluationAborted(logs, i, len(bar), err) from err  # keeps the episodes before it
    return logs


def _bag_recorder(record: str | Path | None, link: LinkSource, env_id: str) -> Any:
    """The :class:`~trolley_env.evaluation.recording.BagRecorder` of ``record`` (None: none), on the link's
    topics, stamped with the sim time in the simulation and the wall clock on the robots."""
    if record is None:
        return None
    from trolley_env.evaluation.recording import BagRecorder  # rosbags only when recording

    return BagRecorder(record, load_link_config(link), wall_clock=env_id != SIM_ID)
