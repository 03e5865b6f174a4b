"""What the shield met, counted: its infeasibilities reach an episode's summary under the names the reference
policy's own filter counts them by (``SafetyReport.events``)."""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np

import trolley_env  # noqa: F401  (registers the envs)
from trolley_env import model
from trolley_env.evaluation.episode import run_episode
from trolley_env.evaluation.metrics import summarize
from trolley_env.wrappers import SafetyShield


def test_an_episodes_summary_counts_the_shields_infeasibilities(kinematic_backend: Any) -> None:
    """A policy inside the shield: the summary's ``fallbacks`` count what the shield met, under the names the
    reference policy's own filter counts them by (they read 0 whatever the shield met, before)."""
    class TurnedAgainstTheQueue:  # the leader 55 deg against the queue from the first step on
        def reset(self, info: Any, env: Any) -> None:
            env.unwrapped.backend.state = model.state_from_pose(
                [0.0, 0.0, 0.0], env.unwrapped.reference_distance, phi=(math.radians(55.0), 0.0))

        def act(self, obs: Any, info: Any) -> np.ndarray:
            return np.array([0.5, 0.0, 0.5, 0.0], dtype=np.float32)

    class Reasons:  # an EpisodeRecorder: the shield's reasons, step by step
        def __init__(self) -> None:
            self.seen: list[str] = []

        def begin(self, *args: Any) -> None:
            pass

        def step(self, env: Any, info: dict[str, Any]) -> None:
            self.seen += info["shield"]["infeasible"]

        def end(self, log: Any) -> None:
            pass

    env, reasons = SafetyShield(gym.make("TrolleyQueue-v0", scenario="straight", backend=kinematic_backend),
                                 config={"mode": "decentralized"}), Reasons()
    log = run_episode(env, TurnedAgainstTheQueue(), seed=0, recorder=reasons)
    env.close()
    fallbacks = summarize([log])["fallbacks"]
    assert reasons.seen.count("cbf_split") >= 1 and set(reasons.seen) <= {"cbf_split"}
    assert fallbacks["cbf_split_fallback"] == reasons.seen.count("cbf_split")
    assert fallbacks["cbf_infeasible"] == fallbacks["clf_infeasible"] == 0
