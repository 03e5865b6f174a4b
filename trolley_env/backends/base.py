"""The interface between the environment and whatever moves the robots (simulation or hardware)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from trolley_env.scenarios import Scenario


@dataclass(frozen=True)
class Measurement:
    """What a backend reports after a reset or a control step (all in the travel frame).

    Attributes:
        state: ``(6,)`` measured robot state ``[x0, y0, th0, x1, y1, th1]`` (m, rad).
        velocity: ``(4,)`` measured ``[v0, w0, v1, w1]`` (m/s, rad/s).
        time: time since reset (s).
        collision: True if any part of the system touches an obstacle or wall.
    """

    state: NDArray[np.float64]
    velocity: NDArray[np.float64]
    time: float
    collision: bool = False


class BackendError(RuntimeError):
    """The backend cannot go on (lost link, stale data, closed simulation)."""


@runtime_checkable
class Backend(Protocol):
    """Moves the robots. ``TrolleyQueueEnv`` talks to the world only through this.

    ``reset`` places (or checks) the system at ``start_state`` in ``scenario``; ``step`` applies the
    travel-frame command ``u = [v0, w0, v1, w1]`` (already clipped to the limits) for one control
    period and returns the new measurement; ``render`` returns an ``(H, W, 3)`` uint8 frame or None;
    ``stop`` commands zero velocity at once; ``close`` stops and releases everything (idempotent).
    """

    def reset(self, scenario: Scenario, start_state: NDArray[np.float64]) -> Measurement: ...

    def step(self, command: NDArray[np.float64]) -> Measurement: ...

    def render(self) -> NDArray[np.uint8] | None: ...

    def stop(self) -> None: ...

    def close(self) -> None: ...
