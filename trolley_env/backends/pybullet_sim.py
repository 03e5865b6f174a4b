"""PyBullet simulation backend: actuator-limited robots carrying a compliant queue of trolleys.

Reduced model (DESIGN.md 2)
---------------------------
The whole system is ONE planar multibody chain with a fixed dummy base (layout in
:mod:`trolley_env.backends.pybullet_scene`)::

    base -> prismatic x -> prismatic y -> revolute z (robot 0 chassis)
         -> revolute hinge 0 (trolley 1) -> prismatic couplings (trolleys 2..N)
         -> revolute hinge 1 (robot 1 chassis)

PyBullet's Featherstone solver integrates the exact rigid-body dynamics of this chain (masses and yaw inertias
of the boxes); gravity is zero in PyBullet and there is no floor contact. Every other force is modelled in
:mod:`trolley_env.backends.queue_dynamics` (the scalar reference), computed by its compiled twin
:mod:`trolley_env.backends.compiled_forces` (the same results, bit for bit) from the joint state, and applied
as generalized forces with one ``TORQUE_CONTROL`` call per physics step (velocity motors released at build):

* robots: a box chassis (``robot.length x width``, ``robot.mass``) driven by two force-limited PI wheel-speed
  loops (``drive_force_max``, ``track_width``, ``speed_gain``, ``speed_integral_gain``) and tyres with a
  friction circle of ``lateral_grip * m * g`` (a stiff, damped bristle spring below it, ``lateral_gain``, so a
  robot pushed sideways holds; past it the tyre slides), so heavy loads slow the robots and sharp manoeuvres
  skid. The leader faces backward: commands and measurements convert through :func:`model.travel_to_chassis`;
* trolleys: boxes (``trolley.length x width``, ``trolley.mass``) with rolling resistance
  ``rolling_resistance * m * g`` opposing their velocity, faded out below ``rolling_speed_eps``;
* nested couplings: free play, a stiff spring and damper, and an elasto-plastic fastener that
  slips at ``holding_force`` (pulling the robots apart splits the queue);
* clamp hinges: free in yaw at each robot's rotation centre (their angles are ``-phi_0``, ``phi_1``),
  with no mechanical stop: the env ends the episode at the 60 deg limit.

With zero coupling displacement the robots stand exactly ``reference_distance(N)`` apart
(:func:`model.queue_layout`). ``L`` and ``phi`` are measured: each step reports the robot links'
world poses and velocities read back from PyBullet, converted to the travel frame. Obstacles and the
map's walls are static bodies; any contact point between the system and them sets ``collision``.

What a control step costs (:mod:`trolley_env.backends.physics_loop`): per physics step PyBullet's three
calls (read joint states, write torques, step) and the compiled forces and contact gate, made from compiled code
through PyBullet's C API (:mod:`trolley_env.backends.bullet_capi`; where it cannot be reached, through pybullet's
Python functions, with the same results); a contact query only on physics steps where the system may be within
``CONTACT_SLACK`` (0.1 m) of a static body, until a contact is found; then the measurement in one compiled call
(:mod:`trolley_env.backends.link_states`). A world is rebuilt only when the map or the trolley count changes,
with Bullet's simple broadphase up to :data:`~trolley_env.backends.pybullet_scene.SIMPLE_BROADPHASE_MAX_STATIC`
static bodies, its tree above (``physics.broadphase``; the same results). ``PyBulletBackend(config,
compiled=False)`` runs the reference (Python forces, a contact query every physics step), for comparisons.
Frames come from a near-orthographic top camera and TinyRenderer (~10 ms for 480 x 360): leader red, follower
blue (yellow bar: chassis front), trolleys grey, obstacles dark, floor white, and the planned path (green)
and the goal circle (magenta) drawn on the floor (:meth:`PyBulletBackend.show_plan`; debug lines in the GUI).

Stability: the couplings, the tyres and the wheel loops are explicit forces, stable with margin at 120 Hz and
240 Hz; ``robot.lateral_gain`` must stay below ``physics.rate_hz`` (checked at load), so 60 Hz physics needs a
softer tyre, e.g. ``lateral_gain: 30``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trolley_env import model
from trolley_env.backends import bullet_capi
from trolley_env.backends import pybullet_scene as scene
from trolley_env.backends.base import BackendError, Measurement
from trolley_env.backends.display import gui_can_open
from trolley_env.backends.physics_loop import (
    CONTACT_SLACK,
    CLoop,
    CompiledQueueDynamics,
    run_compiled,
    run_reference,
    touching,
)
from trolley_env.backends.queue_dynamics import JOINT_YAW0, ChainGeometry, QueueDynamics
from trolley_env.backends.quiet import BulletClient, pybullet, silenced
from trolley_env.config import EnvConfig
from trolley_env.scenarios import MapSpec, Scenario
from trolley_env.velocity import PoseVelocityEstimator

FloatArray = NDArray[np.float64]
_LOG = logging.getLogger(__name__)


def _yaw(quaternion: tuple[float, float, float, float]) -> float:
    """Yaw (rad) of an ``(x, y, z, w)`` quaternion."""
    x, y, z, w = quaternion
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


class PyBulletBackend:
    """The simulated system behind ``TrolleyQueue-v0`` (see the module docstring for the model).

    It can place the robots anywhere at reset (``can_place``). Velocities are PyBullet's, or with
    ``observation.velocity_source: pose_estimate`` the filtered pose differences the real robots use.

    Args:
        config: environment configuration (robot, trolley, coupling, physics, render, control rate).
        gui: open the PyBullet GUI instead of a headless (DIRECT) connection.
        compiled: the compiled force model and the contact gate (default); False runs the reference, the
            scalar Python :class:`QueueDynamics` with a contact query every physics step, for comparisons.
        c_api: with ``compiled``, run the physics steps through PyBullet's C API where it can be reached
            (:mod:`~trolley_env.backends.bullet_capi`, the default); False makes the same calls through
            pybullet's Python functions. The same results either way; :attr:`physics_path` says which runs. The
            attribute may be switched off and on between steps (a benchmark times PyBullet's calls that way).

    With ``gui=True`` but no display (headless Linux, where PyBullet's GUI would exit the process)
    the backend logs a warning and simulates headless; :meth:`render` still returns None.
    """

    def __init__(self, config: EnvConfig, gui: bool = False, *, compiled: bool = True, c_api: bool = True) -> None:
        self.config = config
        self.gui = gui
        self.compiled = compiled
        self.c_api = c_api and compiled
        self._loop: CLoop | None = None  # the C API loop of the current world, if it can be reached
        #: why the C API loop does not run (None while it does, or before the first world build)
        self.c_api_unavailable: str | None = None if self.c_api else "c_api=False"
        #: m, see :data:`CONTACT_SLACK`; ``math.inf`` queries contacts at every physics step
        self.contact_slack = CONTACT_SLACK
        self.contact_queries = 0  #: PyBullet contact queries made in steps, for tests and benchmarks
        self.can_place = True  #: reset teleports the robots to the start state
        self._client: Any = None  # set first, so __del__ works even if connecting fails
        self._cid = -1  # the raw client id: pybullet's functions called with it skip BulletClient's partials
        #: True when the GUI window is really open (``gui`` requested and a display available).
        self.gui_open = gui_can_open(gui)  # else PyBullet would exit the process ("cannot connect to X server")
        with silenced(1):  # PyBullet prints "argv[0]=" on stdout at every connect
            self._client = BulletClient(pybullet.GUI if self.gui_open else pybullet.DIRECT)
        self._cid = self._client._client
        self._world: tuple[MapSpec, int] | None = None
        self._body = -1
        self._geometry: ChainGeometry | None = None
        self._dynamics: QueueDynamics | None = None
        self._joints: list[int] = []
        self._footprints = scene.footprints(MapSpec())  # the static bodies' shapes, for the contact gate
        self._time = 0.0
        self._last: Measurement | None = None
        self._plan: tuple[FloatArray, FloatArray] | None = None  # path and goal points drawn in frames
        obs = config.observation
        #: pose-difference velocities instead of PyBullet's (``observation.velocity_source``)
        self._estimator = (
            PoseVelocityEstimator(obs.velocity_filter_tau_s) if obs.velocity_source == "pose_estimate" else None
        )
        self.world_builds = 0  #: how many times the world was (re)built, for tests and benchmarks
        #: the current world's broadphase, ``"simple"`` or ``"dbvt"`` (``physics.broadphase``; None before a build)
        self.broadphase: str | None = None

    # ------------------------------------------------------------------ life cycle
    @property
    def closed(self) -> bool:
        """True after :meth:`close`."""
        return self._client is None

    @property
    def client(self) -> Any:
        """The PyBullet client (a ``BulletClient``), for inspection and tests."""
        return self._require_client()

    @property
    def body(self) -> int:
        """PyBullet id of the system multibody (-1 before the first reset)."""
        return self._body

    def close(self) -> None:
        """Release the PyBullet connection (idempotent)."""
        client, self._client = self._client, None
        if client is not None:
            with contextlib.suppress(pybullet.error):  # already gone (e.g. the GUI window was closed)
                client.disconnect()

    def __del__(self) -> None:
        with contextlib.suppress(Exception):  # never raise from a finalizer
            self.close()

    def _require_client(self) -> Any:
        if self._client is None:
            raise BackendError("the PyBullet backend is closed")
        return self._client

    # ------------------------------------------------------------------ world
    def _build(self, scenario: Scenario) -> None:
        """(Re)build the world for ``scenario``'s map and trolley count."""
        p = self._require_client()
        geometry = ChainGeometry.build(scenario.trolleys, self.config.trolley.length)  # raises before any change
        self._world, self._dynamics = None, None  # a failed build leaves no stale world behind
        self.broadphase = scene.broadphase(self.config.physics.broadphase, scenario.map)
        p.resetSimulation(scene.reset_flags(self.broadphase))
        p.setGravity(0.0, 0.0, 0.0)
        physics = self.config.physics
        p.setPhysicsEngineParameter(
            fixedTimeStep=1.0 / physics.rate_hz,
            numSolverIterations=physics.solver_iterations,
            numSubSteps=0,
            deterministicOverlappingPairs=1,
        )
        if self.gui_open:
            p.configureDebugVisualizer(pybullet.COV_ENABLE_GUI, 0)
        self._body = scene.build_system(p, self.config, geometry)
        scene.build_obstacles(p, scenario.map)
        self._footprints = scene.footprints(scenario.map)
        self._geometry = geometry
        self._dynamics = self._model(self.config, geometry)
        self._loop = self._c_loop(self._dynamics)
        self._joints = list(range(geometry.n_joints))
        self._world = (scenario.map, scenario.trolleys)
        self.world_builds += 1

    def _c_loop(self, dynamics: QueueDynamics) -> CLoop | None:
        """The C API loop for the world just built, or None (then :attr:`c_api_unavailable` says why)."""
        if not (self.c_api and isinstance(dynamics, CompiledQueueDynamics)):
            return None
        links = (JOINT_YAW0, dynamics.geometry.hinge1)
        connection = bullet_capi.connect(self._cid, self._body, dynamics.geometry.n_joints, links)
        if isinstance(connection, str):
            if self.c_api_unavailable != connection:
                _LOG.info("physics steps through pybullet's Python API: %s", connection)
            self.c_api_unavailable = connection
            return None
        self.c_api_unavailable = None
        return CLoop(connection, dynamics)

    @property
    def physics_path(self) -> str:
        """What runs the physics steps: ``"c_api"`` (:class:`CLoop`), ``"python_calls"`` (:func:`run_compiled`)
        or ``"reference"`` (:func:`run_reference`); ``"none"`` before the first world build."""
        if self._dynamics is None:
            return "none"
        if not isinstance(self._dynamics, CompiledQueueDynamics):
            return "reference"
        return "c_api" if self._loop is not None and self.c_api else "python_calls"

    def _model(self, config: EnvConfig, geometry: ChainGeometry) -> QueueDynamics:
        return (CompiledQueueDynamics if self.compiled else QueueDynamics)(config, geometry)

    def set_physics(self, config: EnvConfig) -> None:
        """Use the physical parameters of ``config`` from the next :meth:`reset` on (``PhysicsConfigurable``).

        Masses, inertias, rolling resistance, couplings, drive limits and grip change; the world is kept.

        Raises:
            ValueError: ``config`` differs from the current one in anything but robot, trolley and coupling
                parameters, or in the body sizes (they need a new backend).
        """
        current = self.config
        same = dataclasses.replace(config, robot=current.robot, trolley=current.trolley, coupling=current.coupling)
        sizes = ("length", "width")
        if (
            dataclasses.replace(same, randomization=current.randomization) != current
            or any(getattr(config.robot, k) != getattr(current.robot, k) for k in sizes + ("track_width",))
            or any(getattr(config.trolley, k) != getattr(current.trolley, k) for k in sizes)
        ):
            raise ValueError("set_physics may change only masses and forces (robot, trolley, coupling), not sizes")
        self.config = config
        if self._world is not None and self._geometry is not None:
            scene.set_masses(self._require_client(), self._body, config, self._geometry)
            self._dynamics = self._model(config, self._geometry)

    def reset(self, scenario: Scenario, start_state: FloatArray) -> Measurement:
        """Place the system at rest with the robots at travel-frame ``start_state`` (6,), straight queue.

        The world is reused when the map and trolley count match the last reset (only the joint
        states and the controller and coupling states are reset), rebuilt otherwise.
        """
        p = self._require_client()
        state = model.finite_vector(start_state, 6, "start_state")
        if self._world != (scenario.map, scenario.trolleys):
            self._build(scenario)
        assert self._geometry is not None and self._dynamics is not None
        q = self._geometry.joint_positions(state)
        n = len(q)
        p.resetJointStatesMultiDof(
            self._body, self._joints, targetValues=[[v] for v in q], targetVelocities=[[0.0]] * n
        )
        self._dynamics.reset(q)
        self._time = 0.0
        p.performCollisionDetection()
        self._last = self._measure(touching(p.getContactPoints(bodyA=self._body)))
        if self._estimator is not None:
            self._last = dataclasses.replace(self._last, velocity=self._estimator.reset(self._last.state, 0.0))
        return self._last

    # ------------------------------------------------------------------ stepping
    def step(self, command: FloatArray) -> Measurement:
        """Apply travel-frame ``command = [v0, w0, v1, w1]`` (m/s, rad/s) for one control period.

        Raises:
            ValueError: the command is not 4 finite numbers.
            BackendError: the backend is closed or was never reset.
        """
        p = self._require_client()
        u = model.finite_floats(command, 4, "command")
        dynamics = self._dynamics
        if dynamics is None:
            raise BackendError("step() before reset()")
        dynamics.set_command(u)
        loop = self._loop if self.c_api and isinstance(dynamics, CompiledQueueDynamics) else None
        if loop is not None:
            collision, queries = loop.run(self.config.substeps, dynamics, self._footprints, self.contact_slack)
        elif isinstance(dynamics, CompiledQueueDynamics):
            collision, queries = run_compiled(
                self._cid, self._body, self.config.substeps, dynamics, self._footprints, self.contact_slack
            )
        else:
            collision, queries = run_reference(p, self._body, self.config.substeps, dynamics)
        self.contact_queries += queries
        self._time += self.config.dt
        if loop is not None:  # the loop measured through the C API what _measure reads: the same floats
            measured = loop.measured
            self._last = Measurement(measured[:6].copy(), measured[6:].copy(), self._time, bool(collision))
        else:
            self._last = self._measure(collision)
        if self._estimator is not None:
            estimate = self._estimator.update(self._last.state, self._time)
            self._last = dataclasses.replace(self._last, velocity=estimate)
        return self._last

    def stop(self) -> None:
        """Command zero velocity; the robots brake under their actuator limits in the next steps."""
        self._require_client()
        if self._dynamics is not None:
            self._dynamics.set_command(np.zeros(4))

    def _measure(self, collision: bool) -> Measurement:
        """The robots' travel-frame state and velocity read from PyBullet's link states.

        :func:`model.chassis_to_travel` written out with :func:`model.wrap_angle`: the leader faces backward.
        """
        assert self._geometry is not None
        leader, follower = pybullet.getLinkStates(self._body, [JOINT_YAW0, self._geometry.hinge1], 1, 1, self._cid)
        (x0, y0, _), (vx, vy, _), (_, _, w0) = leader[4], leader[6], leader[7]
        yaw = _yaw(leader[5])
        th0, v0 = model.wrap_angle(yaw + math.pi), -(vx * math.cos(yaw) + vy * math.sin(yaw))
        (x1, y1, _), (vx, vy, _), (_, _, w1) = follower[4], follower[6], follower[7]
        yaw = _yaw(follower[5])
        th1, v1 = model.wrap_angle(yaw), vx * math.cos(yaw) + vy * math.sin(yaw)
        state, velocity = np.array([x0, y0, th0, x1, y1, th1]), np.array([v0, w0, v1, w1])
        return Measurement(state, velocity, self._time, bool(collision))

    # ------------------------------------------------------------------ inspection
    def diagnostics(self) -> dict[str, FloatArray]:
        """Internal forces of the last physics step (for tests and debugging).

        Keys: ``coupling_tension`` (N - 1,) N, tension > 0; ``coupling_slip`` (N - 1,) m;
        ``lateral_speed`` (2,) m/s sideways slip of each robot; ``lateral_force`` (2,) N;
        ``wheel_forces`` (2, 2) N, (left, right) traction per robot, chassis frame.
        """
        if self._dynamics is None:
            raise BackendError("diagnostics() before reset()")
        return self._dynamics.diagnostics()

    # ------------------------------------------------------------------ rendering
    def show_plan(self, path_poses: FloatArray, goal: tuple[float, ...], goal_radius: float) -> None:
        """Draw the planned path (``(K, 3)`` poses, m and rad: their xy) and the goal circle (m) in frames and
        the GUI until the next plan."""
        path_xy = np.asarray(path_poses, dtype=float)[:, :2]
        self._plan = scene.plan_overlay(path_xy, (float(goal[0]), float(goal[1])), goal_radius)
        if self.gui_open:
            scene.draw_plan_lines(self._require_client(), self._plan)

    def render(self) -> NDArray[np.uint8] | None:
        """A top-down ``(H, W, 3)`` uint8 frame (TinyRenderer), or None in GUI mode (the GUI shows it).

        The floor is the white background (a floor body would cost TinyRenderer ~30 ms a frame).
        """
        p = self._require_client()
        if self._last is None or self._world is None:
            raise BackendError("render() before reset()")
        midpoint = model.system_pose(self._last.state)[:2]
        window = scene.view_window(self.config.render, self._world[0], (float(midpoint[0]), float(midpoint[1])))
        if self.gui:
            if self.gui_open:
                p.resetDebugVisualizerCamera(
                    cameraDistance=2.0 * max(window[2], window[3]),
                    cameraYaw=0.0,
                    cameraPitch=-89.0,
                    cameraTargetPosition=[window[0], window[1], 0.0],
                )
            return None
        return scene.render_frame(p, self.config.render, window, self._plan)
