"""The paper's figure panels (Fig. 5 / Fig. 6) for one evaluated episode, as PNG files (matplotlib Agg).

:func:`plot_episode` writes, into a folder:

* ``path.png``: the map, the planned path, both robots' traces and the queue at a few instants;
* ``distance_error.png``: ``|L - L_ref|`` over time with its mean and the mean +- std band;
* ``steering.png``: both steering angles with the safe band (+-phi_max, green) and the break line;
* ``controls.png``: ``v`` and ``w`` of both robots (the sent command; the MPC's command dotted);
* ``overview.png``: all of the above in one figure.

Figures are built with :class:`matplotlib.figure.Figure` directly (no pyplot state, no display needed).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path as FilePath
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Polygon, Rectangle

from trolley_env import model
from trolley_env.scenarios import BoxObstacle

if TYPE_CHECKING:
    from trolley_env.evaluation.episode import EpisodeLog

#: Robot colours: leader, follower.
COLORS = ("tab:blue", "tab:orange")
LABELS = ("leader (robot 0)", "follower (robot 1)")


def _box_corners(center: tuple[float, float], size: tuple[float, float], yaw: float) -> np.ndarray:
    """``(4, 2)`` corners (m) of a ``size`` box at ``center`` turned by ``yaw`` (rad)."""
    half = 0.5 * np.array(size)
    local = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * half
    c, s = math.cos(yaw), math.sin(yaw)
    return local @ np.array([[c, s], [-s, c]]) + np.asarray(center)


def draw_path(ax: Axes, log: EpisodeLog, snapshots: int = 6) -> None:
    """Map, planned path, robot traces and the queue (as a box between the hinges) at ``snapshots`` instants.

    The queue box is as wide as a trolley of the episode's env config.
    """
    scenario = log.scenario
    queue_width = log.env_config.trolley.width
    bounds = scenario.map.bounds
    if bounds is not None:
        ax.add_patch(Rectangle(bounds[:2], bounds[2] - bounds[0], bounds[3] - bounds[1], fill=False, lw=2, ec="k"))
    for obstacle in scenario.map.obstacles:
        if isinstance(obstacle, BoxObstacle):
            patch = Polygon(_box_corners(obstacle.center, obstacle.size, obstacle.yaw), fc="0.6", ec="k")
        else:
            patch = Circle(obstacle.center, obstacle.radius, fc="0.6", ec="k")
        ax.add_patch(patch)
    goal = Circle(scenario.goal[:2], scenario.goal_radius, fc="tab:green", alpha=0.5, zorder=5, label="goal region")
    ax.add_patch(goal)
    ax.plot(log.path.poses[:, 0], log.path.poses[:, 1], "k--", lw=1, label="planned path")
    for i in (0, 1):
        ax.plot(log.states[:, 3 * i], log.states[:, 3 * i + 1], color=COLORS[i], lw=1.5, label=LABELS[i])
    for k in np.linspace(0, len(log.states) - 1, snapshots).round().astype(int):
        x = log.states[k]
        pose = model.system_pose(x)
        queue = _box_corners(pose[:2], (model.distance(x), queue_width), pose[2])
        ax.add_patch(Polygon(queue, fc="0.85", ec="0.3", alpha=0.6))
        ax.plot([x[0], x[3]], [x[1], x[4]], "k-", lw=0.8)
        ax.plot(x[0], x[1], "o", color=COLORS[0], ms=4)
        ax.plot(x[3], x[4], "o", color=COLORS[1], ms=4)
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"path: {scenario.name}, {scenario.trolleys} trolleys ({log.termination})")
    ax.legend(loc="best", fontsize=7)


def draw_distance(ax: Axes, log: EpisodeLog) -> None:
    """``|L - L_ref|`` (cm) over time with the mean and the mean +- std band (the paper's statistics)."""
    err = 100.0 * np.abs(log.l_error)
    samples = err[1:] if len(err) > 1 else err
    mean, std = float(np.mean(samples)), float(np.std(samples))
    ax.plot(log.times, err, color="tab:purple", lw=1.2, label="|L - L_ref|")
    ax.axhline(mean, color="k", ls="--", lw=1, label=f"mean {mean:.2f} cm")
    ax.axhspan(max(mean - std, 0.0), mean + std, color="tab:purple", alpha=0.15, label=f"mean +- std ({std:.2f} cm)")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("distance error (cm)")
    ax.set_title(f"distance maintenance (max {float(np.max(err)):.2f} cm)")
    ax.legend(loc="upper right", fontsize=7)


def draw_steering(ax: Axes, log: EpisodeLog, break_deg: float | None = None) -> None:
    """Both steering angles (deg) with the safe band +-phi_max and the break line.

    ``break_deg`` defaults to the episode's env config ``termination.angle_limit_deg``.
    """
    phi_max = log.safety.phi_max_deg
    if break_deg is None:
        break_deg = log.env_config.termination.angle_limit_deg
    ax.axhspan(-phi_max, phi_max, color="tab:green", alpha=0.12, label=f"safe region (+-{phi_max:g} deg)")
    for bound in (-phi_max, phi_max):
        ax.axhline(bound, color="tab:green", lw=1)
    for bound in (-break_deg, break_deg):
        ax.axhline(bound, color="tab:red", ls="--", lw=1, label=f"break (+-{break_deg:g} deg)" if bound > 0 else None)
    phi = np.degrees(log.phi)
    for i in (0, 1):
        ax.plot(log.times, phi[:, i], color=COLORS[i], lw=1.2, label=f"phi_{i} {LABELS[i].split()[0]}")
    ax.set_ylim(-break_deg - 10, break_deg + 10)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("steering angle (deg)")
    ax.set_title("angle maintenance")
    ax.legend(loc="lower left", fontsize=7)


def draw_control(ax: Axes, log: EpisodeLog, column: int) -> None:
    """Linear (``column`` 0) or angular (1) command of both robots: sent (solid) and the policy's (dotted)."""
    times = log.times[:-1]
    for i in (0, 1):
        name = LABELS[i].split()[0]
        ax.plot(times, log.commands[:, 2 * i + column], color=COLORS[i], lw=1.2, label=f"{name} sent")
        ax.plot(times, log.nominal[:, 2 * i + column], color=COLORS[i], lw=0.8, ls=":", label=f"{name} {log.policy}")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("v (m/s)" if column == 0 else "w (rad/s)")
    ax.set_title("linear velocity" if column == 0 else "angular velocity")
    ax.legend(loc="best", fontsize=7)


def _save(path: FilePath, draw: Callable[[Figure], None], size: tuple[float, float]) -> FilePath:
    fig = Figure(figsize=size, layout="constrained")
    draw(fig)
    fig.savefig(path, dpi=110)
    return path


def plot_episode(log: EpisodeLog, directory: str | FilePath) -> list[FilePath]:
    """Write the panels of ``log`` as PNG files into ``directory`` (created); returns their paths."""
    out = FilePath(directory)
    out.mkdir(parents=True, exist_ok=True)

    def controls(fig: Figure) -> None:
        ax_v, ax_w = fig.subplots(2, 1, sharex=True)
        draw_control(ax_v, log, 0)
        draw_control(ax_w, log, 1)

    def overview(fig: Figure) -> None:
        axes = fig.subplots(2, 3)
        draw_path(axes[0, 0], log)
        draw_distance(axes[0, 1], log)
        draw_steering(axes[0, 2], log)
        draw_control(axes[1, 0], log, 0)
        draw_control(axes[1, 1], log, 1)
        axes[1, 2].axis("off")
        axes[1, 2].text(0.0, 0.5, _caption(log), fontsize=9, family="monospace", va="center")

    return [
        _save(out / "path.png", lambda fig: draw_path(fig.subplots(), log), (6.0, 5.0)),
        _save(out / "distance_error.png", lambda fig: draw_distance(fig.subplots(), log), (6.0, 3.5)),
        _save(out / "steering.png", lambda fig: draw_steering(fig.subplots(), log), (6.0, 3.5)),
        _save(out / "controls.png", controls, (6.0, 5.0)),
        _save(out / "overview.png", overview, (16.0, 9.0)),
    ]


def _caption(log: EpisodeLog) -> str:
    """A short text summary of the episode for the overview figure."""
    safety = log.safety
    err = 100.0 * np.abs(log.l_error[1:])
    phi = np.degrees(np.max(np.abs(log.phi), axis=0))
    stages = [name for name, on in (("CLF", safety.enable_clf), ("CBF", safety.enable_cbf)) if on]
    return "\n".join(
        [
            f"scenario     {log.scenario.name}",
            f"trolleys     {log.scenario.trolleys} (L_ref {log.l_ref:.3f} m)",
            f"filter       {log.policy} -> {' -> '.join(stages) or 'none'} ({safety.mode})",
            f"termination  {log.termination}",
            f"steps        {log.steps} ({log.times[-1]:.1f} s)",
            f"|L - L_ref|  mean {np.mean(err):.2f} / max {np.max(err):.2f} cm" if err.size else "",
            f"max |phi|    {phi[0]:.1f} / {phi[1]:.1f} deg",
        ]
    )
