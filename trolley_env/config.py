"""Frozen configuration dataclasses with defaults and units, and strict YAML loading.

Every number the environment uses lives here, once. Load a YAML file with :func:`load_config`: an
unknown key, a wrong type or an invalid value raises :class:`ConfigError` naming the field by its
dotted path (``robot.mass``). Missing keys keep their defaults.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, TypeVar

import yaml


class ConfigError(ValueError):
    """A configuration or scenario file has an unknown key, a wrong type or an invalid value."""


def check_field(condition: bool, name: str, message: str) -> None:
    if not condition:
        raise ConfigError(f"{name}: {message}")


def check_positive(obj: Any, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        check_field(math.isfinite(value) and value > 0, name, f"must be a finite number > 0, got {value!r}")


def check_non_negative(obj: Any, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        check_field(math.isfinite(value) and value >= 0, name, f"must be a finite number >= 0, got {value!r}")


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

    def __post_init__(self) -> None:
        check_positive(self, "rate_hz", "solver_iterations", "gravity")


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
        check_field(
            self.cost.safe_angle_deg <= self.termination.angle_limit_deg,
            "cost.safe_angle_deg",
            f"must not exceed termination.angle_limit_deg={self.termination.angle_limit_deg}",
        )
        check_field(
            self.cost.safe_distance <= self.termination.distance_tolerance,
            "cost.safe_distance",
            f"must not exceed termination.distance_tolerance={self.termination.distance_tolerance}",
        )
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


T = TypeVar("T")


def _convert(value: Any, hint: Any, name: str) -> Any:
    """Convert a YAML value to the annotated type, or raise ConfigError naming the field."""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(hint)
        if value is None and type(None) in args:
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return _convert(value, inner, name)
    if dataclasses.is_dataclass(hint):
        return from_dict(hint, value, name)
    if hint is bool:
        check_field(isinstance(value, bool), name, f"must be true or false, got {value!r}")
        return value
    if hint is int:
        check_field(isinstance(value, int) and not isinstance(value, bool), name, f"must be an integer, got {value!r}")
        return value
    if hint is float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        check_field(ok, name, f"must be a number, got {value!r}")
        return float(value)
    if hint is str:
        check_field(isinstance(value, str), name, f"must be a string, got {value!r}")
        return value
    if origin is dict:  # a free-form mapping (e.g. keyword arguments checked by their consumer)
        check_field(isinstance(value, dict), name, f"must be a mapping, got {value!r}")
        return dict(value)
    if origin is tuple:
        args = typing.get_args(hint)
        check_field(isinstance(value, (list, tuple)), name, f"must be a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{name}[{i}]") for i, v in enumerate(value))
        check_field(len(value) == len(args), name, f"must have {len(args)} entries, got {len(value)}")
        return tuple(_convert(v, a, f"{name}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
    raise TypeError(f"{name}: unsupported annotation {hint!r}")  # a bug in this module, not in input


def from_dict(cls: type[T], data: Any, prefix: str = "") -> T:
    """Build dataclass ``cls`` from a mapping, strictly: unknown keys and bad values name the field."""
    where = prefix or cls.__name__
    check_field(isinstance(data, dict), where, f"must be a mapping, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - names)
    if unknown:
        dotted = ", ".join(f"{prefix + '.' if prefix else ''}{k}" for k in unknown)
        raise ConfigError(f"unknown key(s) {dotted}; allowed: {', '.join(sorted(names))}")
    kwargs = {}
    for key, value in data.items():
        kwargs[key] = _convert(value, hints[key], f"{prefix + '.' if prefix else ''}{key}")
    try:
        return cls(**kwargs)
    except ConfigError as err:
        raise ConfigError(f"{prefix + '.' if prefix else ''}{err}") from None


def read_yaml(path: str | Path) -> Any:
    """Read a YAML file, turning syntax errors into :class:`ConfigError` that name the file."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: no such file")
    try:
        return yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as err:
        raise ConfigError(f"{path}: invalid YAML: {err}") from None


def load_yaml_config(cls: type[T], source: str | Path | dict[str, Any] | T | None = None) -> T:
    """A ``cls`` config from a YAML path, a mapping, an existing ``cls``, or its defaults (None).

    Strict like :func:`from_dict`; errors from a file name the file once.
    """
    if source is None:
        return cls()
    if isinstance(source, cls):
        return source
    if isinstance(source, dict):
        return from_dict(cls, source)
    data = read_yaml(source)  # its errors name the file already
    try:
        return from_dict(cls, data)
    except ConfigError as err:
        raise ConfigError(f"{source}: {err}") from None


def merge(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    """``base`` with ``override``'s keys over it, nested mappings key by key (lists are replaced whole)."""
    out = dict(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge(out[key], value)
        else:
            out[key] = value
    return out


def layered_data(
    source: str | Path | Mapping[str, Any] | None, default_file: Path, what: str, fixed: tuple[str, ...] = ()
) -> tuple[dict[str, Any], str]:
    """The one defaults rule: the shipped YAML ``default_file`` is the default; a mapping or a YAML file
    overrides its keys (nested sections key by key). Returns the merged mapping and where it came from
    (for error messages: the file, or ``what`` for a mapping). ``fixed``: keys the source may not set.

    Raises:
        ConfigError: the source is neither a mapping nor a path, its file is missing, bad YAML or no
            mapping, or it sets a ``fixed`` key.
    """
    base = read_yaml(default_file)
    if source is None:
        return base, str(default_file)
    if isinstance(source, Mapping):
        data, where = dict(source), what
    elif isinstance(source, (str, Path)):
        data, where = read_yaml(source), str(source)
        if not isinstance(data, dict):
            raise ConfigError(f"{source}: must be a mapping of {what} keys, got {type(data).__name__}")
    else:
        raise ConfigError(f"{what}: must be a YAML path or a mapping, got {type(source).__name__}")
    banned = sorted(set(fixed) & set(data))
    if banned:
        raise ConfigError(f"{where}: {', '.join(banned)} cannot be set here")
    return merge(base, data), where


def load_layered(cls: type[T], source: str | Path | Mapping[str, Any] | T | None, default_file: Path, what: str) -> T:
    """A ``cls`` config by :func:`layered_data` (a ``cls`` instance is used as it is); strict, errors name
    the field and where it came from."""
    if isinstance(source, cls):
        return source
    data, where = layered_data(source, default_file, what)  # type: ignore[arg-type]
    try:
        return from_dict(cls, data)
    except ConfigError as err:
        raise ConfigError(f"{where}: {err}") from None


def default_config_file(name: str) -> Path:
    """A shipped YAML of ``configs/`` (packaged as ``trolley_env.configs``), e.g. ``env.yaml``."""
    return Path(str(resources.files("trolley_env.configs") / name))


def load_config(source: str | Path | dict[str, Any] | EnvConfig | None = None) -> EnvConfig:
    """An :class:`EnvConfig`: ``configs/env.yaml`` (the defaults), with a mapping's or a YAML file's keys over
    it (:func:`layered_data`), or an existing config as it is."""
    return load_layered(EnvConfig, source, default_config_file("env.yaml"), "env config")


def config_to_dict(config: Any) -> dict[str, Any]:
    """The plain mapping of a config dataclass (tuples as lists), as :func:`from_dict` reads it."""

    def plain(value: Any) -> Any:
        if dataclasses.is_dataclass(value):
            return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
        if isinstance(value, tuple):
            return [plain(v) for v in value]
        return value

    return plain(config)
