"""The interface between the environment and whatever moves the robots (simulation or hardware)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from trolley_env.scenarios import Scenario

if TYPE_CHECKING:
    from trolley_env.config import EnvConfig


@dataclass(frozen=True)
class Measurement:
    """What a backend reports after a reset or a control step (all in the travel frame).

    Attributes:
        state: ``(6,)`` measured robot state ``[x0, y0, th0, x1, y1, th1]`` (m, rad).
        velocity: ``(4,)`` measured ``[v0, w0, v1, w1]`` (m/s, rad/s).
        time: time since reset (s).
        collision: True if any part of the system touches an obstacle or wall (on hardware: the
            measured footprint overlaps the scenario's map, as the planner checks it).
        info: extra per-step facts the env merges into its ``info`` (e.g. the real backend's
            ``step_duration_s`` and ``overrun_s``, s); empty for :class:`PyBulletBackend`
            (:class:`ImperfectBackend` adds ``true_state`` and ``physics``).
    """

    state: NDArray[np.float64]
    velocity: NDArray[np.float64]
    time: float
    collision: bool = False
    info: Mapping[str, Any] = field(default_factory=dict)


class BackendError(RuntimeError):
    """The backend cannot go on (lost link, stale data, closed simulation).

    Attributes:
        reason: a short machine-readable cause; inside ``step`` the env ends the episode with it
            as ``info["termination"]`` (``stale_pose``, ``rejected_pose``, ``link_lost``,
            ``backend_exception``, ...); at ``reset`` it is the error's (the real backend's ``no_pose``,
            ``formation_break``, ``no_subscriber``, ...), and no episode starts.
    """

    def __init__(self, message: str, reason: str = "backend_error") -> None:
        super().__init__(message)
        self.reason = reason


@runtime_checkable
class Backend(Protocol):
    """Moves the robots. ``TrolleyQueueEnv`` talks to the world only through this.

    ``reset`` places the system at ``start_state`` in ``scenario`` when ``can_place`` is True; when
    it is False (real robots) it cannot move them there, so it only waits for and checks a fresh
    measurement and returns it, and the env plans from that measured pose to the scenario's goal.
    ``step`` applies the travel-frame command ``u = [v0, w0, v1, w1]`` (already clipped to the
    limits) for one control period and returns the new measurement; it raises
    :class:`BackendError` (with a ``reason``) when it cannot go on, having stopped the robots.
    ``render`` returns an ``(H, W, 3)`` uint8 frame or None; ``stop`` commands zero velocity at once
    (the env calls it at every episode end); ``close`` stops and releases everything (idempotent).
    A backend that shows the plan may also have ``show_plan(path_poses, goal_pose, goal_radius)``: the env
    calls it after planning at every reset, with the path's ``(K, 3)`` system poses and the goal pose (m, m,
    rad), to draw them (the simulation) or publish them (the real robots, with ``link.publish_plan``).
    """

    #: whether ``reset`` can place (teleport) the robots at ``start_state``
    can_place: bool

    def reset(self, scenario: Scenario, start_state: NDArray[np.float64]) -> Measurement:
        """Place the system at ``start_state`` ``(6,)`` in ``scenario`` (or, unless ``can_place``, check where
        it is); the first measurement. Raises :class:`BackendError` when it cannot."""
        ...

    def step(self, command: NDArray[np.float64]) -> Measurement:
        """Apply ``command`` ``[v0, w0, v1, w1]`` (m/s, rad/s, travel frame, within the limits) for one control
        period; the new measurement. Raises :class:`BackendError` (robots stopped) when it cannot go on."""
        ...

    def render(self) -> NDArray[np.uint8] | None:
        """An ``(H, W, 3)`` uint8 frame of the world, or None when the backend draws nothing."""
        ...

    def stop(self) -> None:
        """Command zero velocity at once (the env calls it at every episode end)."""
        ...

    def close(self) -> None:
        """Stop and release everything (the simulation, the link); idempotent."""
        ...


@runtime_checkable
class PhysicsConfigurable(Protocol):
    """A backend whose physical parameters can change between episodes (the simulation, not hardware).

    ``set_physics(config)`` takes effect at the next ``reset``: masses, rolling resistance, couplings,
    drive force limit and grip come from ``config`` (its geometry, rates and limits must equal those the
    backend was built with). :class:`~trolley_env.backends.imperfect.ImperfectBackend` calls it with the
    episode's drawn physics (``EnvConfig.randomization``).
    """

    def set_physics(self, config: EnvConfig) -> None:
        """Use ``config``'s physical parameters from the next ``reset`` on (its geometry, rates and limits
        unchanged)."""
        ...
