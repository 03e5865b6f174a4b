"""Building the PyBullet world: the system's multibody chain, obstacles, walls, and the camera.

The system is one multibody with a fixed (massless, shapeless) base at the origin and the links

====  ==================  ===========  =================================================
link  body                joint        joint coordinate
====  ==================  ===========  =================================================
0     dummy               prismatic x  robot 0's x (m)
1     dummy               prismatic y  robot 0's y (m)
2     robot 0 chassis     revolute z   robot 0's chassis yaw (rad)
3     trolley 1           revolute z   clamp hinge 0, at robot 0's rotation centre (rad)
4..   trolleys 2..N       prismatic    slide toward the leader along the queue axis (m)
N+3   robot 1 chassis     revolute z   clamp hinge 1, at robot 1's rotation centre (rad)
====  ==================  ===========  =================================================

Each trolley's and robot 1's link frame points along the queue axis (follower to leader); trolley 1's
frame sits at the hinge, its body ``gap + length / 2`` behind it. The robots' link frames are at
their rotation centres. Gravity is off (everything is planar), so no body touches a floor.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trolley_env.backends.queue_dynamics import ChainGeometry
from trolley_env.backends.quiet import pybullet
from trolley_env.config import EnvConfig, RenderConfig
from trolley_env.scenarios import BoxObstacle, MapSpec

#: Heights (m) of the boxes; all collision shapes overlap in z, the visuals stack for the top view.
ROBOT_HEIGHT, TROLLEY_HEIGHT, OBSTACLE_HEIGHT, WALL_THICKNESS = 0.45, 0.35, 1.0, 0.2
ROBOT_COLOURS = ((0.85, 0.25, 0.15, 1.0), (0.15, 0.35, 0.85, 1.0))
MARKER_COLOUR = (1.0, 0.9, 0.2, 1.0)
TROLLEY_COLOURS = ((0.62, 0.62, 0.65, 1.0), (0.5, 0.5, 0.53, 1.0))
OBSTACLE_COLOUR = (0.2, 0.2, 0.22, 1.0)
PATH_COLOUR = (0, 150, 60)  #: RGB of the planned path in frames and the GUI (green)
GOAL_COLOUR = (200, 0, 160)  #: RGB of the goal circle (magenta)
FLOOR = 255  #: the floor's grey level (white background): the plan is drawn under the bodies
_IDENTITY = (0.0, 0.0, 0.0, 1.0)
TINY_MASS = 1e-3  #: kg, the two massless dummy links (x and y slides)


def _yaw_quaternion(yaw: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw))


def _robot_visual(client: Any, config: EnvConfig, colour: tuple[float, ...]) -> int:
    """A robot box with a yellow marker at its chassis front (+x)."""
    r = config.robot
    half = [0.5 * r.length, 0.5 * r.width, 0.5 * ROBOT_HEIGHT]
    marker = [0.06, 0.4 * r.width, 0.02]
    return client.createVisualShapeArray(
        shapeTypes=[pybullet.GEOM_BOX, pybullet.GEOM_BOX],
        halfExtents=[half, marker],
        rgbaColors=[colour, MARKER_COLOUR],
        visualFramePositions=[[0, 0, half[2]], [half[0] - marker[0], 0, ROBOT_HEIGHT + marker[2]]],
    )


def build_system(client: Any, config: EnvConfig, geometry: ChainGeometry) -> int:
    """Create the system multibody in its zero pose (robot 0 at the origin, chassis yaw 0); its id."""
    r, t = config.robot, config.trolley
    robot_half = [0.5 * r.length, 0.5 * r.width, 0.5 * ROBOT_HEIGHT]
    trolley_half = [0.5 * t.length, 0.5 * t.width, 0.5 * TROLLEY_HEIGHT]
    head = geometry.trolley_offsets[0]  # trolley 1's centre in its (hinge) link frame
    robot_col = client.createCollisionShape(
        pybullet.GEOM_BOX, halfExtents=robot_half, collisionFramePosition=[0, 0, robot_half[2]]
    )
    head_col = client.createCollisionShape(
        pybullet.GEOM_BOX, halfExtents=trolley_half, collisionFramePosition=[head, 0, trolley_half[2]]
    )
    trolley_col = client.createCollisionShape(
        pybullet.GEOM_BOX, halfExtents=trolley_half, collisionFramePosition=[0, 0, trolley_half[2]]
    )
    trolley_vis = _trolley_visuals(client, geometry.n_trolleys, trolley_half, head)
    n = geometry.n_trolleys
    tiny = TINY_MASS
    pitch = geometry.pitch
    slides = [[head - pitch, 0, 0]] + [[-pitch, 0, 0]] * (n - 2) if n > 1 else []
    robot1 = geometry.robot1_offset - (geometry.trolley_offsets[-1] if n > 1 else 0.0)
    link_positions = [[0, 0, 0]] * 4 + slides + [[robot1, 0, 0]]
    body = client.createMultiBody(
        baseMass=0.0,
        baseCollisionShapeIndex=-1,
        baseVisualShapeIndex=-1,
        basePosition=[0, 0, 0],
        baseOrientation=_IDENTITY,
        linkMasses=[tiny, tiny, r.mass] + [t.mass] * n + [r.mass],
        linkCollisionShapeIndices=[-1, -1, robot_col, head_col] + [trolley_col] * (n - 1) + [robot_col],
        linkVisualShapeIndices=[-1, -1, _robot_visual(client, config, ROBOT_COLOURS[0])]
        + trolley_vis
        + [_robot_visual(client, config, ROBOT_COLOURS[1])],
        linkPositions=link_positions,
        linkOrientations=[_IDENTITY] * 3 + [_yaw_quaternion(math.pi)] + [_IDENTITY] * n,
        linkInertialFramePositions=[[0, 0, 0]] * 3 + [[head, 0, 0]] + [[0, 0, 0]] * n,
        linkInertialFrameOrientations=[_IDENTITY] * (n + 4),
        linkParentIndices=list(range(n + 4)),  # link k's parent is link k - 1 (0: the base)
        linkJointTypes=[pybullet.JOINT_PRISMATIC, pybullet.JOINT_PRISMATIC, pybullet.JOINT_REVOLUTE]
        + [pybullet.JOINT_REVOLUTE]
        + [pybullet.JOINT_PRISMATIC] * (n - 1)
        + [pybullet.JOINT_REVOLUTE],
        linkJointAxis=[[1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, 1]] + [[1, 0, 0]] * (n - 1) + [[0, 0, 1]],
    )
    client.changeDynamics(body, -1, linearDamping=0.0, angularDamping=0.0)
    for link, diagonal in enumerate(_inertias(config, n)):
        client.changeDynamics(
            body, link, localInertiaDiagonal=diagonal, jointDamping=0.0, lateralFriction=0.0, restitution=0.0
        )
    joints = list(range(geometry.n_joints))
    # Release the default velocity motors: all joint efforts come from TORQUE_CONTROL.
    client.setJointMotorControlArray(body, joints, pybullet.VELOCITY_CONTROL, forces=[0.0] * len(joints))
    return body


def _trolley_visuals(client: Any, n: int, half: list[float], head: float) -> list[int]:
    """The visual shapes of the ``n`` trolleys (half extents ``half``, m; trolley 1 ``head`` m ahead of its
    link frame), in alternating shades so that nested trolleys stay distinguishable."""
    return [
        client.createVisualShape(
            pybullet.GEOM_BOX,
            halfExtents=half,
            rgbaColor=TROLLEY_COLOURS[k % 2],
            visualFramePosition=[head if k == 0 else 0.0, 0, half[2] + 0.01 * (k % 2)],
        )
        for k in range(n)
    ]


def _inertias(config: EnvConfig, n: int) -> list[list[float]]:
    """Inertia diagonals (kg m^2) of the N + 4 links: two tiny dummies, robot 0, N trolleys, robot 1."""
    r, t = config.robot, config.trolley
    robot_yaw_inertia = r.mass * (r.length**2 + r.width**2) / 12.0
    trolley_yaw_inertia = t.mass * (t.length**2 + t.width**2) / 12.0
    inertia = [[TINY_MASS * 1e-3] * 3] * 2 + [[robot_yaw_inertia] * 3] + [[trolley_yaw_inertia] * 3] * n
    inertia.append([robot_yaw_inertia] * 3)
    return inertia


def set_masses(client: Any, body: int, config: EnvConfig, geometry: ChainGeometry) -> None:
    """Give the system built by :func:`build_system` the masses and yaw inertias of ``config``."""
    n = geometry.n_trolleys
    masses = [TINY_MASS, TINY_MASS, config.robot.mass] + [config.trolley.mass] * n + [config.robot.mass]
    for link, (mass, diagonal) in enumerate(zip(masses, _inertias(config, n))):
        client.changeDynamics(body, link, mass=mass, localInertiaDiagonal=diagonal)


def _static_box(client: Any, center: tuple[float, float], half: tuple[float, float], yaw: float) -> int:
    extents = [half[0], half[1], 0.5 * OBSTACLE_HEIGHT]
    return client.createMultiBody(
        baseMass=0.0,
        baseCollisionShapeIndex=client.createCollisionShape(pybullet.GEOM_BOX, halfExtents=extents),
        baseVisualShapeIndex=client.createVisualShape(
            pybullet.GEOM_BOX, halfExtents=extents, rgbaColor=OBSTACLE_COLOUR
        ),
        basePosition=[center[0], center[1], 0.5 * OBSTACLE_HEIGHT],
        baseOrientation=_yaw_quaternion(yaw),
    )


#: With ``physics.broadphase: auto``, worlds of at most this many static bodies (obstacles and walls) get Bullet's
#: simple broadphase, which tests every pair of bounding boxes at every physics step; larger ones its tree (dbvt,
#: PyBullet's default). In the env's moving worlds the tree's upkeep costs more than the few pair tests: with the
#: simple broadphase the env step takes 0.85-0.91x the time with 4-14 static bodies (the built-ins have 4-5,
#: random halls 7-13), 0.97x with 24, 1.06x with 44 and 1.38x with 84 (``benchmarks/bench_broadphase.py``). The
#: same contacts and results either way (``tests/test_broadphase.py``).
SIMPLE_BROADPHASE_MAX_STATIC = 16


def broadphase(kind: str, spec: MapSpec) -> str:
    """The broadphase (``"simple"`` or ``"dbvt"``) that ``physics.broadphase = kind`` gives a world of ``spec``."""
    if kind == "auto":
        return "simple" if len(static_shapes(spec)) <= SIMPLE_BROADPHASE_MAX_STATIC else "dbvt"
    return kind


def reset_flags(broadphase_kind: str) -> int:
    """``resetSimulation``'s flags for a world with broadphase ``"simple"`` or ``"dbvt"``."""
    return pybullet.RESET_USE_SIMPLE_BROADPHASE if broadphase_kind == "simple" else 0


#: Kinds of the rows of :func:`footprints`.
BOX_SHAPE, CYLINDER_SHAPE = 0.0, 1.0


def static_shapes(spec: MapSpec) -> list[tuple[float, float, float, float, float, float]]:
    """``(kind, x, y, yaw, half_x, half_y)`` (m, rad) of the static bodies :func:`build_obstacles` makes, in order.

    The map's obstacles (a cylinder has ``half_x = half_y =`` its radius), then with bounds four walls outside them.
    """
    shapes = []
    for obstacle in spec.obstacles:
        if isinstance(obstacle, BoxObstacle):
            half = (0.5 * obstacle.size[0], 0.5 * obstacle.size[1])
            shapes.append((BOX_SHAPE, obstacle.center[0], obstacle.center[1], obstacle.yaw, half[0], half[1]))
        else:
            r = obstacle.radius
            shapes.append((CYLINDER_SHAPE, obstacle.center[0], obstacle.center[1], 0.0, r, r))
    if spec.bounds is not None:
        x0, y0, x1, y1 = spec.bounds
        t = WALL_THICKNESS
        cx, cy, hx, hy = 0.5 * (x0 + x1), 0.5 * (y0 + y1), 0.5 * (x1 - x0) + t, 0.5 * (y1 - y0) + t
        for center, half in (
            ((cx, y0 - 0.5 * t), (hx, 0.5 * t)),
            ((cx, y1 + 0.5 * t), (hx, 0.5 * t)),
            ((x0 - 0.5 * t, cy), (0.5 * t, hy)),
            ((x1 + 0.5 * t, cy), (0.5 * t, hy)),
        ):
            shapes.append((BOX_SHAPE, center[0], center[1], 0.0, half[0], half[1]))
    return shapes


def footprints(spec: MapSpec) -> NDArray[np.float64]:
    """The static bodies' planar shapes, ``(M, 7)`` rows ``[kind, x, y, cos yaw, sin yaw, half_x, half_y]``."""
    rows = [(k, x, y, math.cos(yaw), math.sin(yaw), hx, hy) for k, x, y, yaw, hx, hy in static_shapes(spec)]
    return np.array(rows, dtype=np.float64).reshape(-1, 7)


def build_obstacles(client: Any, spec: MapSpec) -> list[int]:
    """Static (mass 0) bodies for the map's obstacles and, with bounds, four walls outside them; their ids."""
    ids = []
    for kind, x, y, yaw, half_x, half_y in static_shapes(spec):
        if kind == BOX_SHAPE:
            ids.append(_static_box(client, (x, y), (half_x, half_y), yaw))
            continue
        kwargs = {"radius": half_x, "height": OBSTACLE_HEIGHT}
        ids.append(
            client.createMultiBody(
                baseMass=0.0,
                baseCollisionShapeIndex=client.createCollisionShape(pybullet.GEOM_CYLINDER, **kwargs),
                baseVisualShapeIndex=client.createVisualShape(
                    pybullet.GEOM_CYLINDER, length=OBSTACLE_HEIGHT, radius=half_x, rgbaColor=OBSTACLE_COLOUR
                ),
                basePosition=[x, y, 0.5 * OBSTACLE_HEIGHT],
            )
        )
    return ids


def view_window(render: RenderConfig, spec: MapSpec, focus: tuple[float, float]) -> tuple[float, float, float, float]:
    """The top view's ``(center x, center y, half width, half height)`` (m), with the frame's aspect.

    It fits the map bounds plus walls and ``render.margin``, or, on open floor, follows ``focus``
    (m, the system's midpoint) ``render.follow_span`` wide.
    """
    aspect = render.width / render.height
    if spec.bounds is not None:
        x0, y0, x1, y1 = spec.bounds
        cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
        half_w = 0.5 * (x1 - x0) + render.margin + WALL_THICKNESS
        half_h = 0.5 * (y1 - y0) + render.margin + WALL_THICKNESS
    else:
        cx, cy = focus
        half_w, half_h = 0.5 * render.follow_span, 0.5 * render.follow_span / aspect
    return cx, cy, max(half_w, half_h * aspect), max(half_h, half_w / aspect)


def camera_matrices(window: tuple[float, float, float, float], aspect: float) -> tuple[list[float], list[float]]:
    """Top-down ``(view, projection)`` matrices (column-major 4x4) for a :func:`view_window`.

    A narrow-angle camera 100 m up: nearly orthographic (1 m of height shifts a box's top by 1 %),
    which TinyRenderer draws (it does not take a true orthographic matrix). +x right, +y up.
    """
    cx, cy, _, half_h = window
    height = 100.0
    fov = math.degrees(2.0 * math.atan(half_h / height))
    view = pybullet.computeViewMatrix([cx, cy, height], [cx, cy, 0.0], [0.0, 1.0, 0.0])
    projection = pybullet.computeProjectionMatrixFOV(fov, aspect, height - 5.0, height + 5.0)
    return list(view), list(projection)


def plan_overlay(
    path_xy: NDArray[np.float64], goal: tuple[float, float], radius: float, samples_per_m: float = 40.0
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """World points (m) of the planned path ``(K, 2)`` and of the goal circle, sampled densely enough
    (``samples_per_m``) to draw as connected lines at any window size the renderer uses."""
    xy = np.asarray(path_xy, dtype=float).reshape(-1, 2)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])  # arc length (m)
    at = np.linspace(0.0, s[-1], max(2, int(math.ceil(s[-1] * samples_per_m)) + 1))
    line = np.column_stack([np.interp(at, s, xy[:, 0]), np.interp(at, s, xy[:, 1])])
    angles = np.linspace(0.0, 2.0 * math.pi, max(24, int(2 * math.pi * radius * samples_per_m)))
    circle = np.column_stack([goal[0] + radius * np.cos(angles), goal[1] + radius * np.sin(angles)])
    return line, circle


def draw_points(
    frame: NDArray[np.uint8], window: tuple[float, float, float, float], points: NDArray[np.float64],
    colour: tuple[int, int, int], width_px: int = 2,
) -> None:
    """Paint world ``points`` (m) on the floor pixels of a :func:`camera_matrices` frame, in place.

    The camera looks straight down on the floor (z = 0) from a fixed height, so floor points map to pixels
    linearly: the window's ``(cx, cy, half_w, half_h)`` spans the whole frame, +x right, +y up. Only floor
    (white) pixels are painted: the plan lies under the bodies.
    """
    height, width = frame.shape[:2]
    cx, cy, half_w, half_h = window
    cols = np.floor((points[:, 0] - (cx - half_w)) / (2.0 * half_w) * width).astype(int)
    rows = np.floor(((cy + half_h) - points[:, 1]) / (2.0 * half_h) * height).astype(int)
    for dr in range(width_px):
        for dc in range(width_px):
            r, c = rows + dr, cols + dc
            ok = (r >= 0) & (r < height) & (c >= 0) & (c < width)
            r, c = r[ok], c[ok]
            floor = np.all(frame[r, c] == FLOOR, axis=1)
            frame[r[floor], c[floor]] = colour


def draw_plan_lines(client: Any, plan: tuple[NDArray[np.float64], NDArray[np.float64]]) -> None:
    """Show :func:`plan_overlay`'s path and goal points as debug lines in the GUI (replacing the last plan's)."""
    client.removeAllUserDebugItems()
    for points, colour in zip(plan, (PATH_COLOUR, GOAL_COLOUR)):
        rgb = [c / 255.0 for c in colour]
        step = max(1, len(points) // 200)  # a few hundred segments at most
        ends = points[::step]
        for a, b in zip(ends[:-1], ends[1:]):
            client.addUserDebugLine([a[0], a[1], 0.01], [b[0], b[1], 0.01], rgb, lineWidth=3.0)


def render_frame(
    client: Any,
    render: RenderConfig,
    window: tuple[float, float, float, float],
    plan: tuple[NDArray[np.float64], NDArray[np.float64]] | None,
) -> NDArray[np.uint8]:
    """A ``(render.height, render.width, 3)`` uint8 TinyRenderer frame of :func:`view_window`'s ``window``,
    with the plan's path and goal drawn on the floor (``plan`` None: none)."""
    view, projection = camera_matrices(window, render.width / render.height)
    _, _, rgba, _, _ = client.getCameraImage(
        render.width,
        render.height,
        viewMatrix=view,
        projectionMatrix=projection,
        renderer=pybullet.ER_TINY_RENDERER,
        flags=pybullet.ER_NO_SEGMENTATION_MASK,
        shadow=0,
    )
    frame = np.ascontiguousarray(np.asarray(rgba, dtype=np.uint8).reshape(render.height, render.width, 4)[:, :, :3])
    if plan is not None:
        draw_points(frame, window, plan[0], PATH_COLOUR)
        draw_points(frame, window, plan[1], GOAL_COLOUR)
    return frame
