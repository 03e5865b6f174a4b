"""Hybrid A* planner: paths are collision-free, inside the bounds, from start to goal, within the
turning radius; impossible scenarios raise PlanningError saying why; planning is deterministic.

Path checks here are independent of the planner's circle cover and grid: the footprint rectangle
is sampled densely and its points checked against the exact obstacle distances.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from trolley_env.config import ConfigError, EnvConfig, PlannerConfig
from trolley_env.model import reference_distance, wrap_angle
from trolley_env.planning import (
    Footprint,
    OccupancyMap,
    Path,
    PlanningError,
    build_map,
    footprint_collides,
    minimum_turning_radius,
    plan,
    plan_with_stats,
)
from trolley_env.planning.curves import chain_ends, dubins_candidates, dubins_length, reeds_shepp_candidates
from trolley_env.halls import random_hall
from trolley_env.planning.starts import EpisodePlans
from trolley_env.scenarios import BoxObstacle, CylinderObstacle, MapSpec, RandomHalls, Scenario, load_scenario

BUILTINS = ["straight", "right_angle", "u_turn"]
CONFIG = EnvConfig()


def with_planner(**changes: object) -> EnvConfig:
    return dataclasses.replace(CONFIG, planner=dataclasses.replace(CONFIG.planner, **changes))


def footprint_points(poses: np.ndarray, footprint: Footprint, spacing: float = 0.04) -> np.ndarray:
    """Points (K, M, 2) filling the (un-inflated) footprint rectangle at each pose."""
    u = np.linspace(-0.5 * footprint.length, 0.5 * footprint.length, math.ceil(footprint.length / spacing) + 1)
    v = np.linspace(-0.5 * footprint.width, 0.5 * footprint.width, math.ceil(footprint.width / spacing) + 1)
    uu, vv = (a.ravel() for a in np.meshgrid(u, v))
    c, s = np.cos(poses[:, 2:3]), np.sin(poses[:, 2:3])
    return np.stack([poses[:, 0:1] + c * uu - s * vv, poses[:, 1:2] + s * uu + c * vv], axis=-1)


def discrete_curvature(xy: np.ndarray) -> np.ndarray:
    """Curvature (1/m) of the circle through each three consecutive points."""
    a = np.hypot(*(xy[1:-1] - xy[:-2]).T)
    b = np.hypot(*(xy[2:] - xy[1:-1]).T)
    c = np.hypot(*(xy[2:] - xy[:-2]).T)
    d1, d2 = xy[1:-1] - xy[:-2], xy[2:] - xy[:-2]
    area2 = np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])
    return 2.0 * area2 / np.maximum(a * b * c, 1e-12)


def check_path(path: Path, scenario: Scenario, config: EnvConfig = CONFIG) -> None:
    """Every property the planner promises, checked independently."""
    cfg = config.planner
    poses = path.poses
    assert poses.ndim == 2 and poses.shape[1] == 3 and np.all(np.isfinite(poses))
    np.testing.assert_allclose(poses[0], scenario.start, atol=1e-9)
    assert math.dist(poses[-1, :2], scenario.goal[:2]) <= scenario.goal_radius
    assert abs(wrap_angle(poses[-1, 2] - scenario.goal[2])) <= 2 * math.pi / cfg.yaw_bins + 1e-9
    steps = np.diff(path.s)
    assert np.all(steps > 0) and np.all(steps <= cfg.waypoint_spacing + 1e-9)
    if cfg.forward_only:
        assert np.all(path.direction == 1)
    assert set(np.unique(path.direction)) <= {-1, 1}
    # turning radius, from the geometry and from the heading
    radius = minimum_turning_radius(scenario.trolleys, config)
    kappa_max = 1.0 / radius * 1.01 + 1e-3
    assert np.max(discrete_curvature(poses[:, :2])) <= kappa_max, "curvature above 1 / R"
    assert np.max(np.abs(wrap_angle(np.diff(poses[:, 2]))) / steps) <= kappa_max, "yaw rate above 1 / R"
    # the heading follows the motion (no sideways jumps), forward or in reverse: on an arc of radius R a step ds
    # leaves the tangent by ds / (2 R), at most by ds / (2 R_min) (0.053 rad for 3 trolleys' R_min, 0.95 m)
    motion = np.arctan2(*np.diff(poses[:, :2], axis=0).T[::-1])
    travel = wrap_angle(poses[:-1, 2] + np.where(path.direction[1:] < 0, np.pi, 0.0))
    assert np.all(np.abs(wrap_angle(motion - travel)) <= steps / (2.0 * radius) * 1.01 + 1e-6), "sideways step"
    # collision-free and inside the bounds, densely (2 cm) along the path
    occupancy, footprint = build_map(scenario, config)
    dense = path.pose_at(np.linspace(0.0, path.length, max(2, math.ceil(path.length / 0.02) + 1)))
    clearance = occupancy.exact_clearance(footprint_points(dense, footprint))
    assert np.min(clearance) >= footprint.margin - 0.01, f"footprint within {np.min(clearance):.3f} m of an obstacle"
    if scenario.map.bounds is not None:
        xmin, ymin, xmax, ymax = scenario.map.bounds
        pts = footprint_points(dense, footprint)
        assert np.all((pts[..., 0] > xmin) & (pts[..., 0] < xmax) & (pts[..., 1] > ymin) & (pts[..., 1] < ymax))


@pytest.mark.parametrize("name", BUILTINS + [f"{n}_mirror" for n in BUILTINS])
def test_builtin_scenarios_plan(name: str) -> None:
    scenario = load_scenario(name)
    path = plan(scenario)
    check_path(path, scenario)
    np.testing.assert_allclose(path.poses[-1], scenario.goal, atol=1e-6)  # ends exactly at the goal pose


def test_path_checks_catch_bad_paths() -> None:
    """The checks above fail on a path through an obstacle and on one that turns too sharply."""
    base = load_scenario("straight")
    blocked = dataclasses.replace(base, map=MapSpec(base.map.bounds, (CylinderObstacle((4.0, 0.0), 0.3),)))
    line = Path.from_poses(np.c_[np.linspace(0.0, 8.0, 81), np.zeros(81), np.zeros(81)])
    check_path(line, base)
    with pytest.raises(AssertionError, match="obstacle"):
        check_path(line, blocked)
    radius = 0.5 * minimum_turning_radius(5)
    t = np.linspace(0.0, np.pi / 2, 40)
    arc = Path.from_poses(np.c_[radius * np.sin(t), radius * (1 - np.cos(t)), t])
    sharp = Scenario("sharp", 5, (0.0, 0.0, 0.0), (radius, radius, np.pi / 2))
    with pytest.raises(AssertionError, match="curvature above"):
        check_path(arc, sharp)


def test_u_turn_is_tight() -> None:
    """The U-turn needs the planning steering angle: at 30 deg there is no forward path."""
    with pytest.raises(PlanningError, match="no path"):
        plan(load_scenario("u_turn"), with_planner(steer_deg=30.0))


# Which halls plan is exact (a search over a discrete lattice; every seed below plans here and under CI's
# other kernels): a hall that stops planning is a change to look at, not noise.
@pytest.mark.parametrize("seed", [*range(6), *range(100, 110)])
def test_random_halls_plan(seed: int) -> None:
    scenario = random_hall(np.random.default_rng(seed))
    check_path(plan(scenario), scenario)


@pytest.mark.parametrize("seed", range(3))
def test_dense_halls_with_more_trolleys(seed: int) -> None:
    scenario = random_hall(np.random.default_rng(seed), trolleys=8, n_pillars=(10, 14), n_counters=(4, 6))
    check_path(plan(scenario), scenario)


def test_open_floor() -> None:
    free = Scenario("open", 5, (0.0, 0.0, 0.0), (6.0, 4.0, math.pi))
    check_path(plan(free), free)
    blocked = dataclasses.replace(free, map=MapSpec(None, (CylinderObstacle((3.0, 2.0), 1.0),)))
    path = plan(blocked)
    check_path(path, blocked)
    assert path.length > plan(free).length - 1e-9


def test_reverse_allowed() -> None:
    """With reversing, a goal straight behind in a corridor is reached by backing up."""
    config = with_planner(forward_only=False)
    scenario = Scenario("back", 5, (0.0, 0.0, 0.0), (-4.0, 0.0, 0.0), map=MapSpec((-7.0, -1.2, 3.0, 1.2)))
    path = plan(scenario, config)
    check_path(path, scenario, config)
    assert np.all(path.direction[1:] == -1)
    with pytest.raises(PlanningError):
        plan(scenario)  # forward only, a 2.4 m corridor leaves no room to turn around


def test_goal_inside_obstacle() -> None:
    base = load_scenario("straight")
    scenario = dataclasses.replace(base, map=MapSpec(base.map.bounds, (BoxObstacle((8.0, 0.0), (1.0, 1.0)),)))
    with pytest.raises(PlanningError, match=r"goal pose .* in collision.*obstacle 0 \(box"):
        plan(scenario)


def test_start_in_collision_with_wall() -> None:
    scenario = dataclasses.replace(load_scenario("straight"), start=(-2.5, 0.0, 0.0))
    with pytest.raises(PlanningError, match="start pose .* in collision.*map boundary"):
        plan(scenario)


def test_start_outside_bounds() -> None:
    scenario = dataclasses.replace(load_scenario("straight"), start=(-5.0, 0.0, 0.0))
    with pytest.raises(PlanningError, match="start .* outside the map bounds"):
        plan(scenario)


def test_goal_walled_off() -> None:
    ring = (
        BoxObstacle((10.0, 4.0), (6.0, 0.3)),
        BoxObstacle((10.0, -4.0), (6.0, 0.3)),
        BoxObstacle((7.0, 0.0), (0.3, 8.0)),
        BoxObstacle((13.0, 0.0), (0.3, 8.0)),
    )
    scenario = Scenario("walled", 5, (0.0, 0.0, 0.0), (10.0, 0.0, 0.0), map=MapSpec((-3.0, -6.0, 16.0, 6.0), ring))
    with pytest.raises(PlanningError, match="goal unreachable"):
        plan(scenario)


def test_search_budget_exhausted() -> None:
    with pytest.raises(PlanningError, match="max_expansions=3"):
        plan(load_scenario("right_angle"), with_planner(max_expansions=3))


def test_deterministic() -> None:
    scenario = random_hall(np.random.default_rng(5))
    first, second = plan(scenario), plan(scenario)  # exact: one process, the same kernels
    assert np.array_equal(first.poses, second.poses) and np.array_equal(first.direction, second.direction)


def test_smoothing_never_lengthens() -> None:
    for name in ("right_angle", "u_turn"):
        _, stats = plan_with_stats(load_scenario(name))
        assert stats.length <= stats.raw_length + 1e-6
    path = plan(load_scenario("right_angle"), with_planner(smoothing_iterations=0))
    check_path(path, load_scenario("right_angle"), with_planner(smoothing_iterations=0))


def test_footprint_circles_cover_rectangle() -> None:
    footprint = Footprint.for_system(5, CONFIG)
    pose = np.array([[1.0, -2.0, 0.7]])
    pts = footprint_points(pose, footprint, spacing=0.01)[0]
    centers = footprint.circle_centers(pose)[0]
    dist = np.min(np.hypot(*(pts[:, None, :] - centers[None]).transpose(2, 0, 1)), axis=1)
    assert np.max(dist) <= footprint.radius - footprint.margin + 1e-9
    assert footprint.length == pytest.approx(1.98 + CONFIG.robot.length)


def test_grid_clearance_is_a_lower_bound() -> None:
    scenario = random_hall(np.random.default_rng(3))
    occupancy, _ = build_map(scenario)
    pts = np.random.default_rng(0).uniform([-1.0, -1.0], [25.0, 17.0], size=(20000, 2))
    exact = occupancy.exact_clearance(pts)
    lower = occupancy.clearance_lower_bound(pts)
    assert np.all(lower <= exact + 1e-12)
    inside = (pts[:, 0] > 0.0) & (pts[:, 0] < 24.0) & (pts[:, 1] > 0.0) & (pts[:, 1] < 16.0)
    assert np.all(np.isneginf(lower[~inside]))
    assert np.all(exact[inside] - lower[inside] <= 2 * occupancy.tolerance + 1e-9)


def test_box_distance_against_polygon() -> None:
    box = BoxObstacle((1.0, 2.0), (2.0, 0.6), 0.4)
    scenario = Scenario("b", 5, (5.0, 5.0, 0.0), (6.0, 5.0, 0.0), map=MapSpec(None, (box,)))
    occupancy = OccupancyMap.from_scenario(scenario)
    c, s = math.cos(box.yaw), math.sin(box.yaw)
    corners = np.array([[1.0, 0.3], [-1.0, 0.3], [-1.0, -0.3], [1.0, -0.3]]) @ np.array([[c, s], [-s, c]]) + box.center
    edges = np.linspace(0.0, 1.0, 2001)[:, None, None]
    boundary = (corners[None] * (1 - edges) + np.roll(corners, -1, axis=0)[None] * edges).reshape(-1, 2)
    pts = np.random.default_rng(1).uniform(-1.0, 3.0, size=(300, 2))
    brute = np.min(np.hypot(*(pts[:, None] - boundary[None]).transpose(2, 0, 1)), axis=1)
    exact = occupancy.exact_clearance(pts)
    np.testing.assert_allclose(np.abs(exact), np.minimum(brute, occupancy.max_clearance), atol=2e-3)
    local = (pts - box.center) @ np.array([[c, -s], [s, c]])
    inside = (np.abs(local[:, 0]) < 1.0) & (np.abs(local[:, 1]) < 0.3)
    assert np.array_equal(exact < 0, inside)


def test_footprint_collides() -> None:
    scenario = load_scenario("u_turn")
    assert not footprint_collides(scenario, scenario.start)
    assert footprint_collides(scenario, (-1.5, 1.35, 0.0))  # on the divider
    assert footprint_collides(scenario, (4.3, 0.0, 0.0))  # through the end wall


def test_swept_check_sees_between_samples() -> None:
    """Two poses either side of a thin wall: each is free, the motion between them is not."""
    wall = BoxObstacle((0.0, 0.0), (0.05, 6.0))
    scenario = Scenario("w", 5, (-3.0, 0.0, 0.0), (3.0, 0.0, 0.0), map=MapSpec(None, (wall,)))
    occupancy, footprint = build_map(scenario)
    poses = np.array([[-2.0, 0.0, 0.0], [2.0, 0.0, 0.0]])
    assert not occupancy.poses_in_collision(poses, footprint).any()
    assert occupancy.path_in_collision(poses, footprint)


def test_dubins_and_reeds_shepp_candidates() -> None:
    rng = np.random.default_rng(2)
    radius = 1.3
    with_forward = 0
    for _ in range(100):
        start = tuple(rng.uniform(-3.0, 3.0, 3))
        goal = (*rng.uniform(-3.0, 3.0, 2), rng.uniform(-math.pi, math.pi))
        dubins = dubins_candidates(start, goal, radius)
        for pieces in dubins:
            end = chain_ends(start, pieces)[-1]
            assert math.dist(end[:2], goal[:2]) < 1e-6 and abs(wrap_angle(end[2] - goal[2])) < 1e-6
            assert all(p.direction == 1 and abs(p.curvature) <= 1 / radius + 1e-12 for p in pieces)
        shortest = sum(p.length for p in dubins[0])
        assert dubins_length(np.array([start]), goal, radius)[0] == pytest.approx(shortest)
        forward = reeds_shepp_candidates(start, goal, radius, forward_only=True)
        if forward:  # all-forward Reeds-Shepp paths are Dubins paths
            with_forward += 1
            assert shortest <= sum(p.length for p in forward[0]) + 1e-9
            assert all(p.direction == 1 for pieces in forward for p in pieces)
        both_ways = reeds_shepp_candidates(start, goal, radius, forward_only=False)
        assert both_ways  # a Reeds-Shepp path joins any two poses
        lengths = [sum(p.length for p in pieces) for pieces in both_ways]
        assert lengths == sorted(lengths) and lengths[0] <= shortest + 1e-9  # reversing never makes it longer
        for pieces in both_ways[:3]:
            end = chain_ends(start, pieces)[-1]
            assert math.dist(end[:2], goal[:2]) < 1e-6 and abs(wrap_angle(end[2] - goal[2])) < 1e-6
    assert with_forward >= 20  # the forward-only branch was exercised (34 of these 100 pose pairs have a CSC word)


def test_planner_config_validation() -> None:
    with pytest.raises(ConfigError, match="steer_samples"):
        PlannerConfig(steer_samples=4)
    with pytest.raises(ConfigError, match="step_length"):
        PlannerConfig(cell_size=0.5, step_length=0.6)
    with pytest.raises(ConfigError, match="heuristic_weight"):
        PlannerConfig(heuristic_weight=0.5)


@pytest.mark.parametrize("n", [3, 5, 8])
def test_footprint_covers_robots_steered_to_the_break_angle(n: int) -> None:
    """The planner's covering circles contain each robot's chassis turned up to 60 deg on its hinge."""
    cfg = EnvConfig()
    footprint = Footprint.for_system(n, cfg)
    centres = footprint.circle_centers(np.zeros(3))
    half = 0.5 * reference_distance(n)
    hx, hy = 0.5 * cfg.robot.length, 0.5 * cfg.robot.width
    for end in (half, -half):
        for phi in np.radians(np.linspace(-60, 60, 13)):
            for sx in (-hx, hx):
                for sy in (-hy, hy):
                    corner = np.array(
                        [end + sx * np.cos(phi) - sy * np.sin(phi), sx * np.sin(phi) + sy * np.cos(phi)]
                    )
                    # inside the inflated circles with at least a fifth of the margin to spare
                    gap = footprint.radius - np.min(np.linalg.norm(centres - corner, axis=1))
                    assert gap >= 0.2 * cfg.planner.margin


def test_pose_at_of_one_arc_length_equals_the_interpolated_array_bit_for_bit() -> None:
    """``Path.pose_at(float)`` (Python floats, the env's hot path) is ``np.interp``'s result exactly: between
    knots, on knots, at and past both ends, on a path with a zero-length segment and yaw wrapping at pi."""
    rng = np.random.default_rng(0)
    for trial in range(20):
        poses = np.cumsum(rng.normal(0.0, 0.2, (int(rng.integers(2, 200)), 3)), axis=0)
        if trial % 4 == 0 and len(poses) > 3:
            poses[3] = poses[2]
        path = Path.from_poses(poses)
        arcs = np.concatenate([rng.uniform(-1.0, path.length + 1.0, 200), path.s, [0.0, path.length]])
        batched = path.pose_at(arcs)
        assert np.array_equal(np.array([path.pose_at(float(a)) for a in arcs]), batched)
        assert np.array_equal(np.array([path.pose_at(a) for a in arcs]), batched)  # numpy float64 scalars
    assert np.all(np.isnan(path.pose_at(float("nan"))))  # not finite: numpy's own path


def test_robots_that_cannot_be_placed_plan_from_where_they_stand_or_say_where() -> None:
    """plan_from (the real robots' reset): the plan starts at the pose given; a pose inside the goal's
    radius (the robots left at the goal by the episode before) and a pose no path leads from are refused,
    each naming where the robots stand."""
    from trolley_env.planning.starts import plan_from

    config, straight = EnvConfig(), load_scenario("straight")
    start = (straight.start[0] + 0.1, straight.start[1], straight.start[2])
    scenario, path = plan_from(straight, start, config)
    assert scenario.start == start and np.allclose(path.poses[0], start)
    at_goal = (straight.goal[0] - 0.05, straight.goal[1], straight.goal[2])
    with pytest.raises(PlanningError, match=r"the robots stand at \(.*\), 0.05 m from straight's goal, inside its "
                                            r"goal_radius 0.3 m: an episode there would end at once"):
        plan_from(straight, at_goal, config)
    outside = (straight.start[0] - 100.0, straight.start[1], straight.start[2])
    with pytest.raises(PlanningError, match=r"the robots stand at \(.*\), 108.00 m from straight.s goal \(each episode "
                                            r"starts where they stand\): start .* is outside the map bounds"):
        plan_from(straight, outside, config)


def test_episode_plans_reuse_a_fixed_scenarios_plan_only() -> None:
    plans = EpisodePlans(EnvConfig())
    straight, u_turn = load_scenario("straight"), load_scenario("u_turn")
    first = plans.plan(straight, np.random.default_rng(0))
    again = plans.plan(straight, np.random.default_rng(1))
    assert first[2] and not again[2] and again[1] is first[1]  # planned once, the same Path object after
    assert plans.plan(u_turn, np.random.default_rng(0))[2]  # another scenario plans
    assert plans.plan(straight, np.random.default_rng(0))[2]  # and the first plans again after it
    halls = [plans.plan(RandomHalls(), np.random.default_rng(seed)) for seed in (0, 0, 1)]
    assert all(planned for _, _, planned in halls)  # a random hall plans at every call, drawn from the generator
    assert halls[0][0] == halls[1][0] and halls[0][0] != halls[2][0]
    inside = dataclasses.replace(straight, start=(straight.goal[0], straight.goal[1], 0.0))
    with pytest.raises(PlanningError, match="goal_radius"):
        plans.plan(inside, np.random.default_rng(0))
