"""Random airport halls: walls, pillars and counters, a start and a goal, drawn from a seeded generator.

``scenario="random"`` (:class:`~trolley_env.scenarios.RandomHalls`) draws one at every reset
(:func:`~trolley_env.planning.starts.plannable_random_hall`: the first plannable of a few).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from trolley_env.model import reference_distance
from trolley_env.scenarios import (
    MAX_TROLLEYS,
    MIN_TROLLEYS,
    BoxObstacle,
    CylinderObstacle,
    MapSpec,
    Obstacle,
    Scenario,
)


def _place(
    rng: np.random.Generator,
    count: tuple[int, int],
    draw: Callable[[], Obstacle],
    clear: Callable[[Obstacle], bool],
    attempts: int = 20,
) -> list[Obstacle]:
    """Between ``count[0]`` and ``count[1]`` obstacles from ``draw``, each the first of ``attempts`` draws
    that is ``clear``; an obstacle none of whose draws is clear is left out."""
    placed: list[Obstacle] = []
    for _ in range(int(rng.integers(count[0], count[1] + 1))):
        for _attempt in range(attempts):
            obstacle = draw()
            if clear(obstacle):
                placed.append(obstacle)
                break
    return placed


def random_hall(
    rng: np.random.Generator,
    trolleys: int | None = None,
    size: tuple[float, float] = (24.0, 16.0),
    n_pillars: tuple[int, int] = (2, 6),
    n_counters: tuple[int, int] = (1, 3),
    robot_length: float = 0.6,
) -> Scenario:
    """A random airport hall: walls, pillars (cylinders) and counters (boxes), start and goal.

    Start and goal keep a clear disc (radius: the system length ``L_ref + robot_length`` plus 1 m,
    in m) free of obstacles, so the
    scenario is well posed; whether it is plannable is for the planner to say. ``rng`` drives
    every draw, so the same seed gives the same hall. Trolley counts are uniform in 3..8 when
    ``trolleys`` is None.
    """
    n = int(rng.integers(MIN_TROLLEYS, MAX_TROLLEYS + 1)) if trolleys is None else int(trolleys)
    width, height = size
    bounds = (0.0, 0.0, width, height)
    clear = reference_distance(n) + robot_length + 1.0
    margin = clear + 0.2

    def sample_pose() -> tuple[float, float, float]:
        x = float(rng.uniform(margin, width - margin))
        y = float(rng.uniform(margin, height - margin))
        return (x, y, float(rng.uniform(-np.pi, np.pi)))

    start = sample_pose()
    goal = sample_pose()
    for _ in range(50):
        if math.dist(start[:2], goal[:2]) > 0.4 * width:
            break
        goal = sample_pose()

    def clear_of_poses(obstacle: Obstacle) -> bool:
        reach = obstacle.radius if isinstance(obstacle, CylinderObstacle) else 0.5 * math.hypot(*obstacle.size)
        return all(math.dist(obstacle.center, p[:2]) > clear + reach for p in (start, goal))

    def pillar() -> Obstacle:
        c = (float(rng.uniform(1.0, width - 1.0)), float(rng.uniform(1.0, height - 1.0)))
        return CylinderObstacle(c, float(rng.uniform(0.25, 0.5)))

    def counter() -> Obstacle:
        c = (float(rng.uniform(2.0, width - 2.0)), float(rng.uniform(2.0, height - 2.0)))
        s = (float(rng.uniform(1.0, 4.0)), float(rng.uniform(0.5, 1.2)))
        return BoxObstacle(c, s, float(rng.choice([0.0, 0.5 * np.pi])))

    obstacles = _place(rng, n_pillars, pillar, clear_of_poses) + _place(rng, n_counters, counter, clear_of_poses)
    seed_tag = int(rng.integers(0, 1_000_000))
    return Scenario(
        name=f"random_hall_{seed_tag:06d}",
        trolleys=n,
        start=start,
        goal=goal,
        goal_radius=0.3,
        map=MapSpec(bounds, tuple(obstacles)),
    )
