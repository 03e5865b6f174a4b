"""The observation of ``TrolleyQueue-v0``: its space and how a measured snapshot becomes one vector.

Everything here is what a robot can know: the measured state (never the plant's), the planned path, the
goal, the previous action, and with ``config.observation.clearance`` the scenario's map around the
measured footprint (the robots have the map: it is what the planner planned on). The table of entries is
in :class:`trolley_env.env.TrolleyQueueEnv`'s docstring.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from trolley_env.compiled import jit
from trolley_env.config import EnvConfig
from trolley_env.planning.occupancy import OccupancyMap
from trolley_env.planning.path import Path
from trolley_env.planning.path import load_kernels as load_path_kernels
from trolley_env.planning.path_kernels import lookahead
from trolley_env.tracking import PathErrors, PathProgress

FloatArray = NDArray[np.float64]
#: Entries before the lookahead points.
HEAD = 16
#: The cap (m) of a clearance entry: obstacles farther away than this read as this far.
CLEARANCE_RANGE = 2.0
#: How far (m) the side probes sit outside the footprint's long sides and the front probes ahead of it.
SIDE_GAP, AHEAD = 0.05, (0.5, 1.0)


@dataclass(frozen=True)
class Snapshot:
    """What the env derives from one state: system pose (3,), steering angles (2,) rad, distance error
    ``L - L_ref`` (m) and the path errors."""

    pose: FloatArray
    phi: FloatArray
    l_error: float
    errors: PathErrors


def snapshot(state: FloatArray, l_ref: float, progress: PathProgress) -> Snapshot:
    """The :class:`Snapshot` of ``state`` (6,) for a queue whose reference distance is ``l_ref`` (m); moves
    ``progress``'s projection onto the path to the state's system pose."""
    geometry, errors = progress.follow(state)  # model.pose_angles_distance and progress.update, in one call
    return Snapshot(pose=geometry[0:3], phi=geometry[3:5], l_error=geometry[5].item() - l_ref, errors=errors)


def clearance_probes(length: float, width: float) -> FloatArray:
    """``(11, 2)`` probe points in the system frame (m; x along the queue toward the leader, y left).

    Eight along both long sides of the footprint (``length x width``), at its ends and thirds, just outside
    it, and three ahead of the leader: one on the axis, one ahead of each front corner.
    """
    a, b = 0.5 * length, 0.5 * width + SIDE_GAP
    sides = [(x, side * b) for x in (a, a / 3.0, -a / 3.0, -a) for side in (1.0, -1.0)]
    ahead = [(a + AHEAD[0], 0.0), (a + AHEAD[1], b), (a + AHEAD[1], -b)]
    return np.array(sides + ahead, dtype=float)


def observation_space(config: EnvConfig) -> spaces.Box:
    """``Box((16 + 4 K [+ 11],), float32)`` (K lookahead points; the clearance probes when configured)."""
    k = config.observation.lookahead_points
    reach = k * config.observation.lookahead_spacing + 20.0
    parts = [
        [20.0, np.pi, 10.0, np.pi, np.pi],
        [3.0] * 4,
        [1.0] * 4,
        [100.0, 100.0, 1.0],
        np.tile([reach, reach, 1.0, 1.0], k),
    ]
    if config.observation.clearance:
        parts.append([CLEARANCE_RANGE] * 11)
    high = np.concatenate(parts).astype(np.float32)
    low = -high
    low[15] = 0.0
    if config.observation.clearance:
        low[-11:] = -CLEARANCE_RANGE
    return spaces.Box(low, high, dtype=np.float32)


class ObservationBuilder:
    """Builds observations for one env: the space's bounds once, the map's clearance per episode."""

    def __init__(self, config: EnvConfig) -> None:
        self.config = config
        self.space = observation_space(config)
        self._low = self.space.low.astype(float)
        self._high = self.space.high.astype(float)
        self._scale = np.array(config.limits.command_scale)
        self._map: OccupancyMap | None = None
        self._probes = np.zeros((0, 2))
        self._out = np.empty(self.space.shape)  # the observation before its cast to float32
        self._no_clearance = np.zeros(0)

    def start_episode(self, occupancy: OccupancyMap | None, footprint_length: float, footprint_width: float) -> None:
        """The episode's map (None: no clearance entries) and footprint (m)."""
        self._map = occupancy
        self._probes = clearance_probes(footprint_length, footprint_width)

    def __call__(
        self,
        snap: Snapshot,
        velocity: FloatArray,
        prev_action: FloatArray,
        goal: tuple[float, float, float],
        progress: PathProgress,
    ) -> NDArray[np.float32]:
        """The observation of a measured ``snap`` (module docstring; units in the env's table).

        One compiled call, :func:`fill`, writes it into a float64 buffer; then the cast to float32.
        """
        cfg, errors = self.config, snap.errors
        extra = self.clearance(snap.pose) if cfg.observation.clearance else self._no_clearance
        head = (errors.lateral, errors.heading, snap.l_error / cfg.termination.distance_tolerance)
        fill(
            self._out, self._low, self._high, snap.pose, snap.phi, velocity, self._scale, prev_action,
            goal[0], goal[1], *head, errors.s / max(progress.path.length, 1e-9),
            progress.path.table, progress.s, cfg.observation.lookahead_spacing, extra,
        )
        return self._out.astype(np.float32)

    def load_kernels(self) -> None:
        """Load the compiled kernels every step calls (the projection onto the path, the observation's
        :func:`fill`) now, from numba's cache or by compiling them, with the argument types an episode passes:
        a process's first ``reset`` then spends nothing on it (~0.4 s here), between the robots' measurement
        and their first command. The observation buffer it writes is overwritten by the next observation."""
        load_path_kernels()
        path = Path.from_poses(np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]))
        progress = PathProgress(path)
        _, errors = progress.follow(np.array([1.0, 0.0, 0.0, -1.0, 0.0, 0.0]))  # the step's snapshot kernel
        extra = np.zeros(self.space.shape[0] - HEAD - 4 * self.config.observation.lookahead_points)
        fill(self._out, self._low, self._high, np.zeros(3), np.zeros(2), np.zeros(4), self._scale, np.zeros(4),
             1.0, 0.0, errors.lateral, errors.heading, 0.0, 0.0, path.table, progress.s,
             self.config.observation.lookahead_spacing, extra)

    def clearance(self, pose: FloatArray) -> FloatArray:
        """``(11,)`` signed distance (m) from each probe at ``pose`` to the nearest obstacle or wall, capped."""
        if self._map is None:
            raise RuntimeError("observation.clearance needs the episode's map: call start_episode() first")
        c, s = math.cos(pose[2]), math.sin(pose[2])
        p = self._probes
        world = np.column_stack([pose[0] + c * p[:, 0] - s * p[:, 1], pose[1] + s * p[:, 0] + c * p[:, 1]])
        return np.minimum(self._map.exact_clearance(world), CLEARANCE_RANGE)


@jit
def fill(
    out: FloatArray, low: FloatArray, high: FloatArray, pose: FloatArray, phi: FloatArray, velocity: FloatArray,
    scale: FloatArray, prev_action: FloatArray, goal_x: float, goal_y: float, lateral: float, heading: float,
    distance: float, progress: float, table: FloatArray, s: float, spacing: float, extra: FloatArray,
) -> None:
    """Into ``out`` (16 + 4 K + E,): the observation's entries (the env's table), then clipped to ``[low, high]``.

    ``distance`` is the scaled distance error, ``progress`` the path fraction, ``table``/``s``/``spacing`` the
    path for the K lookahead points (:func:`~trolley_env.planning.path_kernels.lookahead`), ``extra`` (E,) the
    clearance entries. The numpy code it replaced, operation for operation (``tests/test_observation.py``
    compares bit for bit): ``np.maximum``/``np.minimum`` keep a NaN and, of two equal values, return the bound.
    """
    c, sn = math.cos(pose[2]), math.sin(pose[2])
    gx, gy = goal_x - pose[0], goal_y - pose[1]
    out[0], out[1], out[2], out[3], out[4] = lateral, heading, distance, phi[0], phi[1]
    for i in range(4):
        out[5 + i] = velocity[i] / scale[i]
        out[9 + i] = prev_action[i]
    out[13] = c * gx + sn * gy
    out[14] = -sn * gx + c * gy
    out[15] = progress
    k = (out.shape[0] - HEAD - extra.shape[0]) // 4
    lookahead(out[HEAD : HEAD + 4 * k].reshape((k, 4)), table, pose, s, spacing)
    for i in range(extra.shape[0]):
        out[HEAD + 4 * k + i] = extra[i]
    for i in range(out.shape[0]):  # of two equal values np.maximum and np.minimum return the bound (a signed zero)
        if out[i] <= low[i]:
            out[i] = low[i]
        if out[i] >= high[i]:
            out[i] = high[i]
