"""Frozen configuration dataclasses of the environment, with defaults and units.

Every number the environment uses lives here, once (``configs/env.yaml`` lists the same defaults). Load a
config with :func:`load_config`: ``configs/env.yaml`` with a mapping's or a YAML file's keys over it; an
unknown key, a wrong type or an invalid value raises :class:`ConfigError` naming the field by its dotted
path (``robot.mass``). The loading machinery is :mod:`trolley_env.strict` (its names are importable from
here too).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from trolley_env.strict import (
    ConfigError,
    check_bool,
    check_field,
    check_non_negative,
    check_positive,
    config_to_dict,
    default_config_file,
    from_dict,
    layered_data,
    load_layered,
    load_yaml_config,
    merge,
    read_yaml,
)

__all__ = [  # the loading names are re-exported: modules and users import them from here
    "ConfigError", "EnvConfig", "SPEED_ONLY_FIELDS", "check_bool", "check_field", "check_non_negative",
    "check_positive", "config_to_dict", "default_config_file", "from_dict", "layered_data", "load_config", "load_layered",
    "load_yaml_config", "merge", "read_yaml",
]


@dataclass(frozen=True)
class RobotConfig:
    """A differential-drive robot, modelled as a box chassis driven by force-limited wheels."""

    length: float = 0.60  #: chassis length (m)
    width: float = 0.50  #: chassis width (m)
    mass: float = 40.0  #: chassis mass (kg)
    drive_force_max: float = 250.0  #: total traction force of both wheels (N)
    track_width: float = 0.44  #: distance between the drive wheels (m)
    lateral_grip: float = 0.8  #: lateral friction coefficient of the wheels (-)
    speed_gain: float = 8.0  #: wheel-speed loop proportional gain, force = (mass / 2) * gain * error (1/s)
    speed_integral_gain: float = 8.0  #: wheel-speed loop integral gain (1/s^2); 0 for P only
    lateral_gain: float = 60.0  #: sideways tyre: F = -mass (gain v_slip + gain^2 / 4 z_slip) (1/s); < rate_hz

    def __post_init__(self) -> None:
        check_positive(self, "length", "width", "mass", "drive_force_max", "track_width")
        check_positive(self, "lateral_grip", "speed_gain", "lateral_gain")
        check_non_negative(self, "speed_integral_gain")


@dataclass(frozen=True)
class TrolleyConfig:
    """One luggage trolley of the nested queue."""

    length: float = 0.79  #: trolley length (m)
    width: float = 0.56  #: trolley width (m)
    mass: float = 15.0  #: trolley mass (kg)
    rolling_resistance: float = 0.02  #: rolling-resistance coefficient of the omni wheels (-)
    rolling_speed_eps: float = 0.02  #: speed below which rolling resistance fades to zero (m/s)

    def __post_init__(self) -> None:
        check_positive(self, "length", "width", "mass", "rolling_speed_eps")
        check_non_negative(self, "rolling_resistance")


@dataclass(frozen=True)
class CouplingConfig:
    """The compliant coupling between two nested trolleys, along the queue axis."""

    free_play: float = 0.01  #: total free play of one coupling (m), centred on the nominal pitch
    stiffness: float = 40000.0  #: spring stiffness past the free play (N/m)
    damping: float = 400.0  #: viscous damping of the sliding motion (N s/m)
    holding_force: float = 180.0  #: fastener holding force; past it the trolleys slide apart (N)

    def __post_init__(self) -> None:
        check_non_negative(self, "free_play", "damping")
        check_positive(self, "stiffness", "holding_force")


@dataclass(frozen=True)
class LimitsConfig:
    """Command limits of each robot (travel frame)."""

    v_max: float = 0.6  #: maximum linear speed (m/s)
    w_max: float = 1.0  #: maximum yaw rate (rad/s)

    def __post_init__(self) -> None:
        check_positive(self, "v_max", "w_max")

    @property
    def command_scale(self) -> tuple[float, float, float, float]:
        """What a normalised action ``[-1, 1]^4`` is multiplied by: ``(v_max, w_max, v_max, w_max)``."""
        return (self.v_max, self.w_max, self.v_max, self.w_max)


@dataclass(frozen=True)
class PhysicsConfig:
    """PyBullet settings."""

    rate_hz: int = 120  #: physics rate (Hz); an integer multiple of the control rate
    solver_iterations: int = 10  #: PyBullet numSolverIterations
    gravity: float = 9.81  #: used for normal forces (rolling resistance, grip) (m/s^2)
    #: Bullet's broadphase: ``dbvt`` (its tree, PyBullet's default), ``simple`` (every pair of bounding boxes
    #: tested), or ``auto``: ``simple`` for worlds of at most ``SIMPLE_BROADPHASE_MAX_STATIC`` static bodies
    #: (:mod:`trolley_env.backends.pybullet_scene`), else ``dbvt``. The same contacts and the same results bit
    #: for bit either way (``tests/test_broadphase.py``); only the speed differs.
    broadphase: str = "auto"

    def __post_init__(self) -> None:
        check_positive(self, "rate_hz", "solver_iterations", "gravity")
        kinds = ("auto", "dbvt", "simple")
        check_field(self.broadphase in kinds, "broadphase", f"must be one of {kinds}, got {self.broadphase!r}")


#: ``EnvConfig`` fields (section, name) that choose how the simulation is computed, not what it computes: the
#: same episodes bit for bit whatever their value (each tested so). A sweep's cell fingerprint leaves them out, so
#: rows run before such a field existed, or with another value of it, still belong to their cell.
SPEED_ONLY_FIELDS: tuple[tuple[str, str], ...] = (("physics", "broadphase"),)  # tests/test_broadphase.py


@dataclass(frozen=True)
class TerminationConfig:
    """When the formation counts as broken, and the time limit."""

    distance_tolerance: float = 0.05  #: |L - L_ref| beyond which the queue splits (m)
    angle_limit_deg: float = 60.0  #: |phi_i| beyond which the grasp device breaks (deg)
    time_limit_s: float | None = None  #: episode time limit (s); None: 3 x path length / v_max + 20 s

    def __post_init__(self) -> None:
        check_positive(self, "distance_tolerance", "angle_limit_deg")
        check_field(self.angle_limit_deg < 180, "angle_limit_deg", "must be below 180 deg")
        if self.time_limit_s is not None:
            check_positive(self, "time_limit_s")


@dataclass(frozen=True)
class RewardConfig:
    """Weights of the reward terms; each term is reported separately in ``info['reward_terms']``."""

    progress: float = 1.0  #: per metre of path progress, scaled by 1 / (v_max dt): 1 per step at full speed (-)
    tracking: float = 0.05  #: penalty weight on squared lateral error (1/m^2)
    heading: float = 0.05  #: penalty weight on squared heading error (1/rad^2)
    formation: float = 0.2  #: penalty weight on normalised squared distance and angle errors (-)
    effort: float = 0.01  #: penalty weight on the squared normalised action (-)
    success: float = 50.0  #: bonus when the goal is reached (-)
    failure: float = 20.0  #: penalty when the formation breaks or the system collides (-)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            check_non_negative(self, f.name)


@dataclass(frozen=True)
class ObservationConfig:
    """Shape of the observation."""

    lookahead_points: int = 5  #: reference-path points in the observation
    lookahead_spacing: float = 0.5  #: arc length between them (m)
    #: measured velocities in the simulation: "truth" (PyBullet's) or "pose_estimate" (filtered pose
    #: differences, :mod:`trolley_env.velocity`, what the real robots always use)
    velocity_source: str = "truth"
    velocity_filter_tau_s: float = 0.05  #: time constant of the pose-difference velocity filter (s)
    #: add the map's clearance (m, capped at 2) at 11 probes around the measured footprint: both long sides
    #: at their ends and thirds, and three ahead of the leader (:mod:`trolley_env.observation`)
    clearance: bool = False

    def __post_init__(self) -> None:
        check_positive(self, "lookahead_points", "lookahead_spacing")
        check_non_negative(self, "velocity_filter_tau_s")
        sources = ("truth", "pose_estimate")
        check_field(
            self.velocity_source in sources, "velocity_source", f"must be one of {sources}, got {self.velocity_source!r}"
        )


@dataclass(frozen=True)
class StartConfig:
    """Random perturbation of the start pose at reset (drawn from the env's ``np_random``)."""

    position_noise: float = 0.05  #: uniform +- noise on the system position (m)
    yaw_noise_deg: float = 2.0  #: uniform +- noise on the system yaw (deg)

    def __post_init__(self) -> None:
        check_non_negative(self, "position_noise", "yaw_noise_deg")


@dataclass(frozen=True)
class CostConfig:
    """The safety cost signal ``info['cost']`` (1 when the soft safe set is left, else 0)."""

    safe_angle_deg: float = 50.0  #: |phi_i| above this costs (deg), the CBF's phi_max
    safe_distance: float = 0.03  #: |L - L_ref| above this costs (m)

    def __post_init__(self) -> None:
        check_positive(self, "safe_angle_deg", "safe_distance")


@dataclass(frozen=True)
class PlannerConfig:
    """Hybrid A* settings (DESIGN.md 3.1); see ``trolley_env/planning``."""

    grid_resolution: float = 0.05  #: clearance-grid cell size (m); also the collision-sample spacing
    heuristic_resolution: float = 0.25  #: cell size of the holonomic-heuristic grid (m)
    cell_size: float = 0.3  #: position cell of the search's closed set (m)
    yaw_bins: int = 72  #: heading cells of the search's closed set
    steer_deg: float = 40.0  #: planning steering angle phi_plan (deg): 10 deg below the CBF's 50 for tracking
    steer_samples: int = 5  #: curvatures per primitive fan, straight included (odd)
    step_length: float = 0.6  #: arc length of one motion primitive (m)
    margin: float = 0.15  #: footprint inflation (m)
    waypoint_spacing: float = 0.1  #: spacing of the returned path poses (m)
    rs_expansion_every: int = 5  #: try an analytic shot every n expansions (every one within 2 R of the goal)
    forward_only: bool = True  #: the leader leads: no reversing
    max_expansions: int = 10000  #: give up after this many node expansions (about 0.1-0.5 ms each)
    smoothing_iterations: int = 50  #: most shortcut attempts of the path smoothing (0 disables)
    heuristic_weight: float = 1.5  #: weight on the heuristic (1 = A*, more = greedier, faster)
    turn_cost: float = 0.2  #: extra cost per metre driven at full curvature (-)
    reverse_cost: float = 1.0  #: extra cost per metre driven in reverse (-), when reversing is allowed
    switch_cost: float = 2.0  #: cost of a change of driving direction (m), when reversing is allowed

    def __post_init__(self) -> None:
        check_positive(self, "grid_resolution", "heuristic_resolution", "cell_size", "yaw_bins", "steer_deg")
        check_positive(self, "steer_samples", "step_length", "waypoint_spacing", "rs_expansion_every", "max_expansions")
        check_non_negative(self, "margin", "smoothing_iterations", "turn_cost", "reverse_cost", "switch_cost")
        check_field(self.steer_deg < 60, "steer_deg", "must be below the 60 deg mechanical limit")
        check_field(self.steer_samples % 2 == 1, "steer_samples", f"must be odd, got {self.steer_samples}")
        check_field(self.heuristic_weight >= 1, "heuristic_weight", f"must be >= 1, got {self.heuristic_weight!r}")
        check_field(
            self.step_length > math.sqrt(2.0) * self.cell_size,
            "step_length",
            f"must exceed the cell diagonal sqrt(2) * cell_size = {math.sqrt(2.0) * self.cell_size:.3f} m",
        )


@dataclass(frozen=True)
class RenderConfig:
    """Frames of ``render()``."""

    width: int = 480  #: frame width (px)
    height: int = 360  #: frame height (px)
    margin: float = 0.5  #: space around the map bounds in the frame (m)
    follow_span: float = 8.0  #: on open floor: the frame follows the system, this wide (m)

    def __post_init__(self) -> None:
        check_positive(self, "width", "height", "follow_span")
        check_non_negative(self, "margin")


#: A closed interval ``(low, high)`` a factor is drawn from uniformly at each reset (its unit is the field's).
Range = tuple[float, float]

#: Allowed bounds of each randomized factor: ``name: (lowest, highest, unit)``; a range outside them is a
#: config error (they are far wider than any real hall, only to catch unit mistakes such as ms for s).
RANDOMIZATION_BOUNDS: dict[str, tuple[float, float, str]] = {
    "trolley_mass": (1.0, 200.0, "kg"),
    "rolling_resistance": (0.0, 0.5, "-"),
    "free_play": (0.0, 0.1, "m"),
    "stiffness": (1e3, 1e6, "N/m"),
    "holding_force": (10.0, 5000.0, "N"),
    "drive_force_max": (10.0, 5000.0, "N"),
    "lateral_grip": (0.05, 2.0, "-"),
    "robot_mass": (5.0, 500.0, "kg"),
    "pose_noise": (0.0, 0.1, "m"),
    "yaw_noise_deg": (0.0, 10.0, "deg"),
    "latency_s": (0.0, 0.5, "s"),
    "dead_time_s": (0.0, 0.5, "s"),
    "jitter_s": (0.0, 0.05, "s"),
}


@dataclass(frozen=True)
class RandomizationConfig:
    """An imperfect world in the simulation (off by default; ``configs/randomized.yaml`` turns it on).

    Each factor is ``None`` (nominal, not drawn) or a range ``[low, high]`` drawn uniformly from the env's
    seeded ``np_random`` at every reset (``low == high`` fixes it); the draws are ``info["physics"]`` of
    the reset. Allowed bounds: :data:`RANDOMIZATION_BOUNDS`. Per reset, through the backend's
    ``set_physics`` (:mod:`trolley_env.randomization`): the queue's and robots' physical parameters. Per
    step, by :class:`trolley_env.backends.imperfect.ImperfectBackend`: noise, latency, dead time, jitter and
    pose-based velocities, at the levels drawn at reset. With ``enabled: false`` nothing changes at all.
    """

    enabled: bool = False  #: apply the section (False: bit-identical to an env without it)
    trolley_mass: Range | None = None  #: mass of every trolley (kg); nominal trolley.mass
    rolling_resistance: Range | None = None  #: rolling-resistance coefficient (-); nominal trolley.rolling_resistance
    free_play: Range | None = None  #: total free play of each nested coupling (m); nominal coupling.free_play
    stiffness: Range | None = None  #: coupling stiffness past the play (N/m); nominal coupling.stiffness
    holding_force: Range | None = None  #: fastener holding force (N); nominal coupling.holding_force
    drive_force_max: Range | None = None  #: traction force limit of both wheels (N); nominal robot.drive_force_max
    lateral_grip: Range | None = None  #: tyre friction coefficient (-); nominal robot.lateral_grip
    #: robot mass (kg); the wheel loop keeps its nominal gains in N per m/s (a controller tuned for
    #: robot.mass drives a heavier or lighter robot)
    robot_mass: Range | None = None
    pose_noise: Range | None = None  #: std of the Gaussian noise on each measured x, y (m), per step
    yaw_noise_deg: Range | None = None  #: std of the Gaussian noise on each measured heading (deg), per step
    latency_s: Range | None = None  #: age of each measurement when the controller gets it (s)
    dead_time_s: Range | None = None  #: delay from a command to the wheels acting on it (s)
    #: half-width of the uniform jitter of each control instant (s): it shifts both the sample and the
    #: actuation instant of that step, while the controller believes in the nominal period
    jitter_s: Range | None = None
    #: measured velocities from the (noisy, delayed) poses by :class:`trolley_env.velocity.PoseVelocityEstimator`
    #: (filter ``observation.velocity_filter_tau_s``) instead of the simulator's truth
    velocity_from_poses: bool = False

    def __post_init__(self) -> None:
        for name, (lowest, highest, unit) in RANDOMIZATION_BOUNDS.items():
            value = getattr(self, name)
            if value is None:
                continue
            low, high = value
            check_field(
                math.isfinite(low) and math.isfinite(high) and low <= high,
                name,
                f"must be a range [low, high] with low <= high, got {list(value)}",
            )
            check_field(
                lowest <= low and high <= highest,
                name,
                f"must lie within [{lowest:g}, {highest:g}] {unit}, got {list(value)}",
            )

    @property
    def factors(self) -> dict[str, Range]:
        """The randomized factors and their ranges (the fields that are not None)."""
        return {name: getattr(self, name) for name in RANDOMIZATION_BOUNDS if getattr(self, name) is not None}


@dataclass(frozen=True)
class EnvConfig:
    """Everything ``TrolleyQueue-v0`` needs, with defaults from DESIGN.md."""

    control_hz: int = 10  #: control rate (Hz)
    robot: RobotConfig = field(default_factory=RobotConfig)
    trolley: TrolleyConfig = field(default_factory=TrolleyConfig)
    coupling: CouplingConfig = field(default_factory=CouplingConfig)
    limits: LimitsConfig = field(default_factory=LimitsConfig)
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    termination: TerminationConfig = field(default_factory=TerminationConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    observation: ObservationConfig = field(default_factory=ObservationConfig)
    start: StartConfig = field(default_factory=StartConfig)
    cost: CostConfig = field(default_factory=CostConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    randomization: RandomizationConfig = field(default_factory=RandomizationConfig)

    def __post_init__(self) -> None:
        check_positive(self, "control_hz")
        check_field(
            self.physics.rate_hz % self.control_hz == 0,
            "physics.rate_hz",
            f"must be an integer multiple of control_hz={self.control_hz}, got {self.physics.rate_hz}",
        )
        check_field(
            self.robot.lateral_gain < self.physics.rate_hz,
            "robot.lateral_gain",
            f"must be below physics.rate_hz={self.physics.rate_hz} for a stable tyre model, got {self.robot.lateral_gain}",
        )
        limits = self.termination
        for name, value, limit_name, limit in (
            ("cost.safe_angle_deg", self.cost.safe_angle_deg, "angle_limit_deg", limits.angle_limit_deg),
            ("cost.safe_distance", self.cost.safe_distance, "distance_tolerance", limits.distance_tolerance),
        ):
            check_field(value <= limit, name, f"must not exceed termination.{limit_name}={limit}")
        check_field(
            self.planner.steer_deg < self.termination.angle_limit_deg,
            "planner.steer_deg",
            f"must be below termination.angle_limit_deg={self.termination.angle_limit_deg}",
        )

    @property
    def dt(self) -> float:
        """Control period (s)."""
        return 1.0 / self.control_hz

    @property
    def substeps(self) -> int:
        """Physics steps per control step."""
        return self.physics.rate_hz // self.control_hz

    def nominal(self) -> EnvConfig:
        """This config with its randomization off: the nominal world, every other section kept."""
        return dataclasses.replace(self, randomization=dataclasses.replace(self.randomization, enabled=False))


def load_config(source: str | Path | dict[str, Any] | EnvConfig | None = None) -> EnvConfig:
    """An :class:`EnvConfig`: ``configs/env.yaml`` (the defaults), with a mapping's or a YAML file's keys over
    it (:func:`layered_data`), or an existing config as it is."""
    return load_layered(EnvConfig, source, default_config_file("env.yaml"), "env config")
