"""The PyBullet backend's physics: checks that fail when the physics is wrong, not just when it crashes."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator

import numpy as np
import pytest

from trolley_env import model
from trolley_env.backends.base import Backend, Measurement
from trolley_env.backends.pybullet_sim import PyBulletBackend
from trolley_env.backends.queue_dynamics import jacobian_transpose
from trolley_env.config import EnvConfig, RobotConfig
from trolley_env.scenarios import BoxObstacle, CylinderObstacle, MapSpec
from tests.backend_helpers import drive, open_floor, start_state

TOLERANCE = 0.05  # m, the formation's distance tolerance
ANGLE_LIMIT = math.radians(60.0)


def distance_error(m: Measurement, n: int) -> float:
    return abs(float(model.distance(m.state)) - model.reference_distance(n))


@pytest.fixture
def backend() -> Iterator[PyBulletBackend]:
    sim = PyBulletBackend(EnvConfig())
    yield sim
    sim.close()


def make(config: EnvConfig) -> PyBulletBackend:
    return PyBulletBackend(config)


def test_implements_the_backend_protocol(backend: PyBulletBackend) -> None:
    assert isinstance(backend, Backend)


@pytest.mark.parametrize("n", [1, 3, 5, 8])
def test_reset_places_robots_at_start(backend: PyBulletBackend, n: int) -> None:
    scenario = open_floor(n, start=(1.5, -2.0, 0.7))
    for phi in [(0.0, 0.0), (0.3, -0.4)]:
        x = start_state(scenario, phi)
        m = backend.reset(scenario, x)
        assert m.time == 0.0 and not m.collision
        np.testing.assert_allclose(m.state[[0, 1, 3, 4]], x[[0, 1, 3, 4]], atol=1e-4)
        np.testing.assert_allclose(model.wrap_angle(m.state[[2, 5]] - x[[2, 5]]), 0.0, atol=1e-4)
        assert distance_error(m, n) < 1e-3
        np.testing.assert_allclose(model.steering_angles(m.state), phi, atol=1e-4)
        np.testing.assert_allclose(m.velocity, 0.0, atol=1e-9)


def test_leader_chassis_faces_backward(backend: PyBulletBackend) -> None:
    """The leader's chassis yaw is th0 - pi and it drives chassis-backward when v0 > 0."""
    scenario = open_floor(5, start=(0.0, 0.0, 0.4))
    backend.reset(scenario, start_state(scenario))
    m = drive(backend, [0.4, 0.0, 0.4, 0.0], 2.0)[-1]
    p = backend.client
    leader = p.getLinkState(backend.body, 2, computeLinkVelocity=1)
    chassis_yaw = p.getEulerFromQuaternion(leader[5])[2]
    assert abs(model.wrap_angle(chassis_yaw - (m.state[2] - math.pi))) < 1e-4
    forward = np.array([math.cos(chassis_yaw), math.sin(chassis_yaw)])
    assert np.dot(leader[6][:2], forward) < -0.3  # chassis moves backward
    assert m.velocity[0] > 0.3 and m.velocity[2] > 0.3  # both travel forward


def test_straight_drive_keeps_formation(backend: PyBulletBackend) -> None:
    scenario = open_floor(5, start=(0.0, 0.0, 0.3))
    x0 = start_state(scenario)
    backend.reset(scenario, x0)
    trace = drive(backend, [0.5, 0.0, 0.5, 0.0], 10.0)
    # the break is at TOLERANCE; driving straight stays deep inside the couplings' free play
    assert max(distance_error(m, 5) for m in trace) < 0.1 * TOLERANCE
    travelled = np.hypot(*(model.system_pose(trace[-1].state)[:2] - model.system_pose(x0)[:2]))
    assert 0.85 * 5.0 < travelled < 5.0 + 0.05  # a bit less than v t: the robots must first speed up
    heading = model.system_pose(trace[-1].state)[2]
    assert abs(model.wrap_angle(heading - 0.3)) < math.radians(1.0)
    assert np.max(np.abs(model.steering_angles(trace[-1].state))) < math.radians(1.0)


@pytest.mark.parametrize("radius", [3.0, -3.0])
def test_steady_turn_settles_on_the_kinematic_steering_angles(backend: PyBulletBackend, radius: float) -> None:
    """The kinematic model's steady turn (phi = +-atan((L / 2) / R)) is one in the physics too."""
    scenario = open_floor(5)
    length = model.reference_distance(5)
    phi = math.atan(0.5 * length / radius)
    backend.reset(scenario, start_state(scenario, (phi, -phi)))
    trace = drive(backend, model.steady_turn_control(length, radius, 0.5), 8.0)
    assert max(distance_error(m, 5) for m in trace) < TOLERANCE
    angles = np.array([model.steering_angles(m.state) for m in trace])
    np.testing.assert_allclose(angles, np.tile([phi, -phi], (len(trace), 1)), atol=math.radians(2.0))
    turned = model.wrap_angle(model.system_pose(trace[-1].state)[2] - scenario.start[2])
    # omega t: measured 0.6 mrad short at r = 3 m (and within 4 mrad at 2 and 4 m) on 2026-12-24, the actuators'
    # rise; 0.02 rad fails a turn rate off by 1.5%, and no CPU moves a closed loop's pose by that much
    assert turned == pytest.approx(0.5 / radius * 8.0, abs=0.02)


def test_velocity_tracks_command_after_a_rise(backend: PyBulletBackend) -> None:
    scenario = open_floor(5)
    backend.reset(scenario, start_state(scenario))
    u = np.array([0.5, 0.3, 0.5, 0.3])
    trace = drive(backend, u, 4.0)
    first = trace[0].velocity
    assert np.all(first > 0.05) and np.all(first < 0.8 * u), "the actuators respond, but not instantly"
    np.testing.assert_allclose(trace[-1].velocity, u, atol=0.01)  # measured within 2.6e-3 (m/s, rad/s) after 4 s


def test_driving_apart_breaks_the_queue(backend: PyBulletBackend) -> None:
    scenario = open_floor(5)
    backend.reset(scenario, start_state(scenario))
    trace = drive(backend, [0.6, 0.0, -0.6, 0.0], 3.0)
    assert distance_error(trace[-1], 5) > TOLERANCE
    diag = backend.diagnostics()
    holding = backend.config.coupling.holding_force
    # the fastener yields at its holding force: the tension saturates there (to rounding: approx's 1e-6 relative)
    assert np.max(diag["coupling_tension"]) == pytest.approx(holding)
    assert np.max(diag["coupling_slip"]) > 0.01


def test_strong_fasteners_hold_the_queue_together() -> None:
    """With a holding force above the drives' force, pulling apart only takes up play and spring."""
    config = dataclasses.replace(EnvConfig(), coupling=dataclasses.replace(EnvConfig().coupling, holding_force=2000.0))
    sim = make(config)
    try:
        scenario = open_floor(5)
        sim.reset(scenario, start_state(scenario))
        trace = drive(sim, [0.6, 0.0, -0.6, 0.0], 3.0)
        play = 4 * (config.coupling.free_play + config.robot.drive_force_max / config.coupling.stiffness)
        assert 0.02 < distance_error(trace[-1], 5) < play
    finally:
        sim.close()


@pytest.mark.parametrize("robot", [0, 1])
@pytest.mark.parametrize("direction", [1.0, -1.0])
def test_spinning_in_place_breaks_the_angle(backend: PyBulletBackend, robot: int, direction: float) -> None:
    scenario = open_floor(5)
    backend.reset(scenario, start_state(scenario))
    u = np.zeros(4)
    u[2 * robot + 1] = direction * 1.0
    trace = drive(backend, u, 2.0)
    phi = np.array([model.steering_angles(m.state) for m in trace])
    assert np.max(np.abs(phi[:, robot])) > ANGLE_LIMIT
    assert np.sign(phi[-1, robot]) == direction
    assert np.max(np.abs(phi[:, 1 - robot])) < math.radians(10.0)  # the free hinge barely turns the queue
    assert max(distance_error(m, 5) for m in trace) < TOLERANCE


@pytest.mark.parametrize(
    "obstacle",
    [BoxObstacle((3.2, 0.0), (0.6, 2.0), 0.3), CylinderObstacle((3.2, 0.0), 0.3), None],
    ids=["box", "cylinder", "wall"],
)
def test_driving_into_an_obstacle_collides(backend: PyBulletBackend, obstacle: object) -> None:
    if obstacle is None:
        spec = MapSpec(bounds=(-3.0, -2.0, 3.5, 2.0))
    else:
        spec = MapSpec(obstacles=(obstacle,))  # type: ignore[arg-type]
    scenario = open_floor(5, map=spec)
    assert not backend.reset(scenario, start_state(scenario)).collision
    trace = drive(backend, [0.5, 0.0, 0.5, 0.0], 8.0)
    hit = [m.collision for m in trace]
    assert any(hit)
    first = hit.index(True)
    assert 1.0 < trace[first].state[0] + 0.3 < 3.6  # the leader's back reached the obstacle's face
    # The contact gate skips queries far from the obstacle, yet finds the same collisions at the same steps as
    # a query at every physics step and as the reference backend (Python forces), with the same states.
    every_step, reference = make(EnvConfig()), PyBulletBackend(EnvConfig(), compiled=False)
    every_step.contact_slack = math.inf
    try:
        for other in (every_step, reference):
            other.reset(scenario, start_state(scenario))
            again = drive(other, [0.5, 0.0, 0.5, 0.0], 8.0)
            assert [m.collision for m in again] == hit
            np.testing.assert_array_equal([m.state for m in again], [m.state for m in trace])
        assert backend.contact_queries < 0.5 * every_step.contact_queries
    finally:
        every_step.close()
        reference.close()


def test_starting_inside_an_obstacle_reports_collision(backend: PyBulletBackend) -> None:
    scenario = open_floor(5, map=MapSpec(obstacles=(CylinderObstacle((0.0, 0.0), 0.2),)))
    assert backend.reset(scenario, start_state(scenario)).collision
    clear = open_floor(5, map=MapSpec(obstacles=(CylinderObstacle((0.0, 1.0), 0.2),)))
    assert not backend.reset(clear, start_state(clear)).collision


def test_heavier_queue_accelerates_slower() -> None:
    speeds = {}
    for n in (3, 8):
        sim = make(EnvConfig())
        scenario = open_floor(n)
        sim.reset(scenario, start_state(scenario))
        speeds[n] = [m.velocity[0] for m in drive(sim, [0.5, 0.0, 0.5, 0.0], 4.0)]
        sim.close()
    assert speeds[8][2] < speeds[3][2] - 0.05  # after 0.3 s
    assert abs(speeds[8][-1] - 0.5) < 0.01 and abs(speeds[3][-1] - 0.5) < 0.01  # both settle: measured within 1.1e-3


def with_grip(grip: float) -> EnvConfig:
    return dataclasses.replace(EnvConfig(), robot=dataclasses.replace(RobotConfig(), lateral_grip=grip))


def grip_limit(grip: float) -> float:
    """Sideways tyre force limit (N) of a robot on a floor with friction coefficient ``grip``."""
    return grip * RobotConfig().mass * EnvConfig().physics.gravity


def lateral_trace(grip: float) -> tuple[np.ndarray, np.ndarray]:
    """|sideways slip speed| (m/s) and |tyre force| (N) of both robots, per step, in a sharp S turn at speed."""
    sim = make(with_grip(grip))
    try:
        scenario = open_floor(5)
        sim.reset(scenario, start_state(scenario))
        drive(sim, [0.6, 0.0, 0.6, 0.0], 5.0)
        speeds, forces = [], []
        for _ in range(9):
            sim.step(np.array([0.6, 1.0, 0.6, -1.0]))
            d = sim.diagnostics()
            speeds.append(d["lateral_speed"])
            forces.append(d["lateral_force"])
        return np.abs(speeds), np.abs(forces)
    finally:
        sim.close()


def test_sharp_turn_at_speed_skids_within_the_grip_limit() -> None:
    slip_grippy, force_grippy = lateral_trace(RobotConfig().lateral_grip)
    slip_icy, force_icy = lateral_trace(0.1)
    assert np.max(force_grippy) <= grip_limit(RobotConfig().lateral_grip) + 1e-6
    assert np.max(force_icy) <= grip_limit(0.1) + 1e-6  # the friction circle caps the tyre force
    assert np.max(force_icy) > 0.95 * grip_limit(0.1)  # and this turn saturates it
    assert np.max(slip_icy) > 2.0 * np.max(slip_grippy)  # so on a slippery floor the robots skid


@pytest.mark.parametrize("grip", [RobotConfig().lateral_grip, 0.4])
def test_sideways_push_holds_below_grip_and_slides_above(grip: float) -> None:
    """The follower pushes the queue into the side of the leader, turned 90 deg, with its full force."""
    sim = make(with_grip(grip))
    try:
        scenario = open_floor(5)
        m0 = sim.reset(scenario, start_state(scenario, (0.5 * math.pi, 0.0)))
        forces = []
        for _ in range(30):
            m = sim.step(np.array([0.0, 0.0, 0.6, 0.0]))
            forces.append(abs(sim.diagnostics()["lateral_force"][0]))
        pushed = float(np.hypot(*(m.state[:2] - m0.state[:2])))
        assert max(forces) <= grip_limit(grip) + 1e-6
        push = RobotConfig().drive_force_max  # the follower's traction limit, below the default grip
        if grip_limit(grip) > push:
            assert pushed < 0.02 and abs(sim.diagnostics()["lateral_speed"][0]) < 1e-3  # holds, no creep
            # N: 250.001 against 250 measured (AMD EPYC, 2026-12-24); 5% for the contact solver on another CPU
            assert forces[-1] == pytest.approx(push, rel=0.05)
        else:
            assert pushed > 0.08  # slides
    finally:
        sim.close()


def test_jacobian_transpose_matches_pybullet(backend: PyBulletBackend) -> None:
    """tau = J^T F by hand equals PyBullet's own Jacobians, for random poses and loads."""
    rng = np.random.default_rng(3)
    for n in (1, 2, 5):
        scenario = open_floor(n)
        backend.reset(scenario, start_state(scenario))
        geo = backend._geometry  # white box: the chain layout
        assert geo is not None
        p, body, dof = backend.client, backend.body, geo.n_joints
        for _ in range(3):
            q = rng.uniform(-1.0, 1.0, dof)
            q[4 : 4 + geo.n_couplings] *= 0.05
            p.resetJointStatesMultiDof(body, list(range(dof)), [[v] for v in q], [[0.0]] * dof)
            links = p.getLinkStates(body, list(range(dof)), computeForwardKinematics=1)
            queue_yaw = q[2] + math.pi + q[3]
            slide = np.concatenate(([0.0], np.cumsum(q[4 : 4 + geo.n_couplings])))
            axial = geo.trolley_offsets + slide
            robot1_axial = geo.robot1_offset + slide[-1]
            e = np.array([math.cos(queue_yaw), math.sin(queue_yaw)])
            for k, s in enumerate(axial):  # forward kinematics agrees with PyBullet
                np.testing.assert_allclose(links[3 + k][0][:2], q[:2] + s * e, atol=1e-5)
            np.testing.assert_allclose(links[geo.hinge1][4][:2], q[:2] + robot1_axial * e, atol=1e-5)
            f0, f1 = rng.normal(size=3) * 50, rng.normal(size=3) * 50
            ft = rng.normal(size=(n, 2)) * 20
            tau = jacobian_transpose(queue_yaw, axial, robot1_axial, tuple(f0), ft[:, 0], ft[:, 1], tuple(f1))
            expected = np.zeros(dof)
            loads = [(2, f0)] + [(3 + k, np.array([*ft[k], 0.0])) for k in range(n)] + [(geo.hinge1, f1)]
            for link, (fx, fy, tz) in loads:  # at each body's centre (PyBullet wants it in the link frame)
                centre = list(links[link][2])
                jl, ja = p.calculateJacobian(body, link, centre, list(q), [0.0] * dof, [0.0] * dof)
                expected += np.array(jl).T @ [fx, fy, 0.0] + np.array(ja).T @ [0.0, 0.0, tz]
            np.testing.assert_allclose(tau, expected, rtol=1e-5, atol=1e-6)


def test_the_trolleys_stay_where_the_robots_poses_place_them() -> None:
    """:func:`model.nominal_trolley_poses` (the queue a real run records, where only the robots are measured)
    against the simulation's trolleys after every step of a drive through a turn and a pull on the queue: within
    3 cm (measured 1.0-2.1 cm under random driving into walls and breaks; the fasteners' slides are what it
    leaves out) and 0.5 deg."""
    from trolley_env.real.bag import trolley_poses

    config = EnvConfig()
    sim = PyBulletBackend(config)
    try:
        scenario = open_floor(5)
        sim.reset(scenario, start_state(scenario))
        worst = (0.0, 0.0)
        for u, steps in (([0.5, 0.0, 0.5, 0.0], 20), ([0.5, 0.2, 0.5, 0.2], 30), ([0.3, 0.0, 0.6, 0.0], 10)):
            for _ in range(steps):
                m = sim.step(np.array(u))
                true = trolley_poses(sim, 5)
                estimate = model.nominal_trolley_poses(m.state, 5, config.trolley.length)
                offset = float(np.hypot(*(true[:, :2] - estimate[:, :2]).T).max())
                turn = float(np.abs(model.wrap_angle(true[:, 2] - estimate[:, 2])).max())
                worst = (max(worst[0], offset), max(worst[1], turn))
        assert worst[0] < 0.03 and worst[1] < math.radians(0.5), worst
    finally:
        sim.close()
