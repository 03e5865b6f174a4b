"""``TrackerResidual``: a policy's action as a correction on a simple path tracker's command.

::

    env = TrackerResidual(SafetyShield(gym.make("TrolleyQueue-v0", scenario="random")), scale=0.5)

Each step the wrapper asks :class:`~trolley_env.tracking.PursuitTracker` for its command on the measured
state (``info["state"]``, never the plant's) and the episode's path, and sends the env below it (the shield,
as a rule) ``clip(u_tracker / limits + scale * action, -1, 1)``: an action of zeros drives the tracker's
command, and the policy learns what to change. The tracker's normalised command is appended to the
observation (4 entries), so the policy sees what it corrects. ``info["tracker"]`` has ``u_tracker``
(m/s, rad/s) and ``action`` (the normalised action sent on). As in the env, an action outside [-1, 1] is
clipped and flagged (``info["action_clipped"]``), and a non-finite one stops the robots before it raises.

Put it *outside* the shield: the shield then certifies the sum, the command that reaches the robots.
"""

from __future__ import annotations

import math
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from trolley_env import model
from trolley_env.planning import Path
from trolley_env.tracking import PursuitTracker
from trolley_env.wrappers import appended_space, ends_on_error, flag_clipped


class ResidualArgumentError(ValueError):
    """A :class:`TrackerResidual` argument out of range: ``argument`` names it (``scale``, ``speed``,
    ``lookahead``), ``reason`` says what it must be; the message is both."""

    def __init__(self, argument: str, reason: str) -> None:
        super().__init__(f"{argument} {reason}")
        self.argument = argument
        self.reason = reason


def check_tracker_speed(speed: float | None, v_max: float) -> None:
    """Raise :class:`ResidualArgumentError` (``speed``) unless ``speed`` is None or in ``(0, v_max]`` (m/s)."""
    if speed is not None and not (0 < speed <= v_max):
        raise ResidualArgumentError("speed", f"must lie in (0, v_max={v_max}] m/s, got {speed!r}")


class TrackerResidual(
    gym.Wrapper[NDArray[np.float32], NDArray[np.float32], NDArray[np.float32], NDArray[np.float32]],
    gym.utils.RecordConstructorArgs,
):
    """The policy's action is ``scale`` times a correction on the tracker's normalised command (module docstring).

    Args:
        env: a ``TrolleyQueue`` env stack whose info has ``state`` and ``progress_measured`` and whose reset
            info has ``path``.
        scale: how far (normalised units) an action of +-1 moves the tracker's command; > 0.
        speed: the tracker's cruise speed (m/s; None: the env's ``v_max``).
        lookahead: the tracker's pure-pursuit lookahead (m).
    """

    def __init__(self, env: gym.Env[Any, Any], scale: float = 0.5, speed: float | None = None,
                 lookahead: float = 0.6) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, scale=scale, speed=speed, lookahead=lookahead)
        gym.Wrapper.__init__(self, env)
        if not (math.isfinite(scale) and scale > 0):
            raise ResidualArgumentError("scale", f"must be a finite number > 0, got {scale!r}")
        limits = env.unwrapped.config.limits  # type: ignore[attr-defined]
        check_tracker_speed(speed, limits.v_max)
        if not (math.isfinite(lookahead) and lookahead > 0):
            raise ResidualArgumentError("lookahead", f"must be a finite number > 0 m, got {lookahead!r}")
        self.scale = float(scale)
        self.tracker = PursuitTracker(limits.v_max, limits.w_max, limits.v_max if speed is None else speed, lookahead)
        self._limits = np.array(limits.command_scale)
        self.observation_space = appended_space(env.observation_space, 1.0)
        self._path: Path | None = None
        self._u = np.zeros(4)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        self._path = None  # until this reset succeeds: no step on the last episode's path or command
        with ends_on_error(self.env, reason="the last reset() failed"):  # the env's episode too, if it began
            obs, info = self.env.reset(seed=seed, options=options)
            observed = self._observe(obs, info, info["path"])
        self._path = info["path"]
        return observed, info

    def step(self, action: NDArray[np.float32]) -> tuple[NDArray[np.float32], SupportsFloat, bool, bool, dict[str, Any]]:
        if self._path is None:
            raise RuntimeError("call reset() before step()")
        with ends_on_error(self.env, passing=(ValueError,)):  # a Ctrl-C here too stops the robots and latches
            try:
                a = model.finite_vector(action, 4, "action [v0, w0, v1, w1]")
            except ValueError:
                self.env.unwrapped.halt()  # type: ignore[attr-defined]  # a bad action stops the robots
                raise
            sent = np.clip(self._u / self._limits + self.scale * np.clip(a, -1.0, 1.0), -1.0, 1.0).astype(np.float32)
            u_tracker = self._u.copy()
            obs, reward, terminated, truncated, info = self.env.step(sent)
        with ends_on_error(self.env):  # the command went out: whatever fails now ends the episode
            flag_clipped(info, a)  # clipped to [-1, 1] here; the env and the shield below only see the sum
            info["tracker"] = {"u_tracker": u_tracker, "action": sent}
            return self._observe(obs, info, self._path), reward, terminated, truncated, info

    def _observe(self, obs: NDArray[np.float32], info: dict[str, Any], path: Path) -> NDArray[np.float32]:
        """``obs`` with the tracker's next normalised command along ``path`` appended (on the measured state)."""
        state = np.asarray(info["state"], dtype=float)
        s = float(info["progress_measured"])  # the env's projection of this measured pose onto the path
        self._u = self.tracker.command(state, path, s, float(model.distance(state)))
        return np.concatenate([obs, (self._u / self._limits).astype(np.float32)]).astype(np.float32)
