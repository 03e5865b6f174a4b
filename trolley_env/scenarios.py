"""Scenarios: start and goal poses, the map, and the number of trolleys.

A scenario file is YAML (DESIGN.md 5)::

    name: s_curve
    trolleys: 5
    start: [0.0, 0.0, 0.0]        # system pose x, y (m), yaw (deg)
    goal: [12.0, 4.0, 0.0]
    goal_radius: 0.3              # m
    map:                          # optional; open floor when absent
      bounds: [-2.0, -6.0, 18.0, 6.0]   # xmin, ymin, xmax, ymax (m); the border is a wall
      obstacles:
        - {type: box, center: [6.0, 4.0], size: [2.0, 1.0], yaw: 0.0}   # yaw in deg
        - {type: cylinder, center: [9.0, 1.0], radius: 0.4}

Inside Python every angle is in radians. Built-in scenarios (``straight``, ``right_angle``,
``u_turn``) ship as YAML files in the package's ``configs/scenarios``; append ``_mirror`` to any
name to reflect it about the x axis (left turns become right turns).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from collections.abc import Mapping
from typing import Any, TypeGuard, Union

from trolley_env.config import ConfigError, default_config_file, read_yaml

MIN_TROLLEYS = 3
MAX_TROLLEYS = 8
#: Longest queue a scenario may ask for.
MAX_QUEUE = 12


@dataclass(frozen=True)
class BoxObstacle:
    """A rectangular obstacle: centre (m), full side lengths (m), yaw (rad)."""

    center: tuple[float, float]
    size: tuple[float, float]
    yaw: float = 0.0


@dataclass(frozen=True)
class CylinderObstacle:
    """A round obstacle (a pillar): centre (m) and radius (m)."""

    center: tuple[float, float]
    radius: float


Obstacle = Union[BoxObstacle, CylinderObstacle]


def obstacle_extent(obstacle: Obstacle) -> tuple[float, float, float, float]:
    """Axis-aligned bounding box ``(xmin, ymin, xmax, ymax)`` (m) of an obstacle."""
    if isinstance(obstacle, CylinderObstacle):
        hx = hy = obstacle.radius
    else:
        c, s = abs(math.cos(obstacle.yaw)), abs(math.sin(obstacle.yaw))
        hx = 0.5 * (c * obstacle.size[0] + s * obstacle.size[1])
        hy = 0.5 * (s * obstacle.size[0] + c * obstacle.size[1])
    return (obstacle.center[0] - hx, obstacle.center[1] - hy, obstacle.center[0] + hx, obstacle.center[1] + hy)


@dataclass(frozen=True)
class MapSpec:
    """The floor: ``bounds = (xmin, ymin, xmax, ymax)`` (m, walls) or None for open floor."""

    bounds: tuple[float, float, float, float] | None = None
    obstacles: tuple[Obstacle, ...] = ()


@dataclass(frozen=True)
class Scenario:
    """A transport task. ``start`` and ``goal`` are system poses ``(x m, y m, yaw rad)``."""

    name: str
    trolleys: int
    start: tuple[float, float, float]
    goal: tuple[float, float, float]
    goal_radius: float = 0.3
    map: MapSpec = MapSpec()

    def __post_init__(self) -> None:
        if not (isinstance(self.trolleys, int) and 1 <= self.trolleys <= MAX_QUEUE):
            raise ConfigError(f"trolleys: must be an integer in [1, {MAX_QUEUE}], got {self.trolleys!r}")
        if not (math.isfinite(self.goal_radius) and self.goal_radius > 0):
            raise ConfigError(f"goal_radius: must be a number > 0, got {self.goal_radius!r}")
        for key in ("start", "goal"):
            if not all(math.isfinite(v) for v in getattr(self, key)):
                raise ConfigError(f"{key}: must be finite numbers, got {getattr(self, key)!r}")
        b = self.map.bounds
        if b is not None and not (b[0] < b[2] and b[1] < b[3]):
            raise ConfigError(f"map.bounds: need xmin < xmax and ymin < ymax, got {list(b)}")
        for i, obstacle in enumerate(self.map.obstacles if b is not None else ()):
            x0, y0, x1, y1 = obstacle_extent(obstacle)
            if x1 < b[0] or x0 > b[2] or y1 < b[1] or y0 > b[3]:
                cx, cy = obstacle.center
                raise ConfigError(f"map.obstacles[{i}]: centred at ({cx:g}, {cy:g}) m, it lies wholly outside "
                                  f"map.bounds {list(b)}: move it inside or drop it")

    def with_trolleys(self, n: int) -> Scenario:
        """The same task with ``n`` trolleys."""
        return dataclasses.replace(self, trolleys=int(n), name=f"{self.name}_n{n}")

    def mirrored(self) -> Scenario:
        """The task reflected about the x axis: every left turn becomes a right turn."""

        def pose(p: tuple[float, float, float]) -> tuple[float, float, float]:
            return (p[0], -p[1], -p[2])

        def obstacle(o: Obstacle) -> Obstacle:
            if isinstance(o, BoxObstacle):
                return BoxObstacle((o.center[0], -o.center[1]), o.size, -o.yaw)
            return CylinderObstacle((o.center[0], -o.center[1]), o.radius)

        b = self.map.bounds
        bounds = None if b is None else (b[0], -b[3], b[2], -b[1])
        new_map = MapSpec(bounds, tuple(obstacle(o) for o in self.map.obstacles))
        return dataclasses.replace(
            self, name=f"{self.name}_mirror", start=pose(self.start), goal=pose(self.goal), map=new_map
        )

    def to_dict(self) -> dict[str, Any]:
        """The YAML form (angles in degrees); ``scenario_from_dict(s.to_dict()) == s``."""
        out: dict[str, Any] = {
            "name": self.name,
            "trolleys": self.trolleys,
            "start": [self.start[0], self.start[1], math.degrees(self.start[2])],
            "goal": [self.goal[0], self.goal[1], math.degrees(self.goal[2])],
            "goal_radius": self.goal_radius,
        }
        if self.map.bounds is not None or self.map.obstacles:
            obstacles: list[dict[str, Any]] = []
            for o in self.map.obstacles:
                if isinstance(o, BoxObstacle):
                    obstacles.append(
                        {"type": "box", "center": list(o.center), "size": list(o.size), "yaw": math.degrees(o.yaw)}
                    )
                else:
                    obstacles.append({"type": "cylinder", "center": list(o.center), "radius": o.radius})
            out["map"] = {"bounds": None if self.map.bounds is None else list(self.map.bounds), "obstacles": obstacles}
        return out


@dataclass(frozen=True)
class RandomHalls:
    """Not one scenario but a family: a new :func:`random_hall` at every reset of the env.

    ``trolleys`` fixes the queue length (None: uniform in 3..8). ``scenario="random"`` means
    ``RandomHalls()``.
    """

    trolleys: int | None = None

    def __post_init__(self) -> None:
        if self.trolleys is not None and not (isinstance(self.trolleys, int) and 1 <= self.trolleys <= MAX_QUEUE):
            raise ConfigError(f"trolleys: must be an integer in [1, {MAX_QUEUE}] or None, got {self.trolleys!r}")


def _numbers(value: Any, n: int, name: str) -> tuple[float, ...]:
    ok = isinstance(value, (list, tuple)) and len(value) == n
    ok = ok and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
    if not ok:
        raise ConfigError(f"{name}: must be a list of {n} numbers, got {value!r}")
    out = tuple(float(v) for v in value)
    if not all(math.isfinite(v) for v in out):
        raise ConfigError(f"{name}: must be finite, got {value!r}")
    return out


def _keys(data: Any, allowed: set[str], required: set[str], name: str) -> None:
    if not isinstance(data, dict):
        raise ConfigError(f"{name}: must be a mapping, got {data!r}")
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise ConfigError(f"{name}: unknown key(s) {', '.join(unknown)}; allowed: {', '.join(sorted(allowed))}")
    missing = sorted(required - set(data))
    if missing:
        raise ConfigError(f"{name}: missing key(s) {', '.join(missing)}")


def _pose(value: Any, name: str) -> tuple[float, float, float]:
    x, y, yaw_deg = _numbers(value, 3, name)
    return (x, y, math.radians(yaw_deg))


def _obstacle(data: Any, name: str) -> Obstacle:
    if not isinstance(data, dict) or data.get("type") not in ("box", "cylinder"):
        raise ConfigError(f"{name}.type: must be 'box' or 'cylinder', got {data!r}")
    if data["type"] == "box":
        _keys(data, {"type", "center", "size", "yaw"}, {"type", "center", "size"}, name)
        size = _numbers(data["size"], 2, f"{name}.size")
        if min(size) <= 0:
            raise ConfigError(f"{name}.size: must be > 0, got {list(size)}")
        yaw = _numbers([data.get("yaw", 0.0)], 1, f"{name}.yaw")[0]
        return BoxObstacle(_numbers(data["center"], 2, f"{name}.center"), size, math.radians(yaw))  # type: ignore[arg-type]
    _keys(data, {"type", "center", "radius"}, {"type", "center", "radius"}, name)
    radius = _numbers([data["radius"]], 1, f"{name}.radius")[0]
    if radius <= 0:
        raise ConfigError(f"{name}.radius: must be > 0, got {radius}")
    return CylinderObstacle(_numbers(data["center"], 2, f"{name}.center"), radius)  # type: ignore[arg-type]


def scenario_from_dict(data: Any) -> Scenario:
    """Parse the YAML mapping of a scenario strictly (unknown keys and bad values name the field)."""
    _keys(data, {"name", "trolleys", "start", "goal", "goal_radius", "map"}, {"start", "goal"}, "scenario")
    trolleys = data.get("trolleys", 5)
    if not isinstance(trolleys, int) or isinstance(trolleys, bool):
        raise ConfigError(f"trolleys: must be an integer, got {trolleys!r}")
    map_data = data.get("map") or {}
    _keys(map_data, {"bounds", "obstacles"}, set(), "map")
    bounds_raw = map_data.get("bounds")
    bounds = None if bounds_raw is None else _numbers(bounds_raw, 4, "map.bounds")
    obstacles_raw = map_data.get("obstacles") or []
    if not isinstance(obstacles_raw, list):
        raise ConfigError(f"map.obstacles: must be a list, got {obstacles_raw!r}")
    obstacles = tuple(_obstacle(o, f"map.obstacles[{i}]") for i, o in enumerate(obstacles_raw))
    goal_radius = _numbers([data.get("goal_radius", 0.3)], 1, "goal_radius")[0]
    name = data.get("name", "custom")
    if not isinstance(name, str):
        raise ConfigError(f"name: must be a string, got {name!r}")
    return Scenario(
        name=name,
        trolleys=trolleys,
        start=_pose(data["start"], "start"),
        goal=_pose(data["goal"], "goal"),
        goal_radius=goal_radius,
        map=MapSpec(bounds, obstacles),  # type: ignore[arg-type]
    )


def _builtin_dir() -> Path:
    return default_config_file("scenarios")


def builtin_names() -> list[str]:
    """Names of the built-in scenarios (without the ``_mirror`` variants)."""
    return sorted(p.stem for p in _builtin_dir().glob("*.yaml"))


def names_random_halls(spec: object) -> TypeGuard[str]:
    """Whether ``spec`` is ``"random"`` or ``"random:N"``: random halls (:func:`scenario_spec`), not a scenario."""
    return isinstance(spec, str) and (spec == "random" or spec.startswith("random:"))


class UnknownScenario(ConfigError):
    """:func:`load_scenario` of a name that is neither a built-in nor a file (``random`` among them)."""


def names_a_file(spec: str | Path) -> bool:
    """Whether :func:`load_scenario` reads ``spec`` as a scenario file: a ``.yaml``/``.yml`` path, or a file
    that exists (else a built-in name)."""
    path = Path(spec)
    return path.suffix in (".yaml", ".yml") or path.is_file()


def load_scenario(spec: str | Path | Scenario | dict[str, Any]) -> Scenario:
    """A scenario from a built-in name (``u_turn``, ``u_turn_mirror``), a YAML path, or a mapping."""
    if isinstance(spec, Scenario):
        return spec
    if isinstance(spec, dict):
        return scenario_from_dict(spec)
    text = str(spec)
    path = Path(text)
    if names_a_file(text):
        data = read_yaml(path)  # its errors name the file already
        try:
            return scenario_from_dict(data)
        except ConfigError as err:
            raise ConfigError(f"{path}: {err}") from None
    mirror = text.endswith("_mirror")
    base = text[: -len("_mirror")] if mirror else text
    if base not in builtin_names():
        known = f"{', '.join(builtin_names())}, each also as NAME_mirror"
        if names_random_halls(text):  # random halls are drawn by an env at each reset, not one scenario
            raise UnknownScenario(
                f"scenario {text!r}: random halls are drawn per episode, by the env (gym.make, the evaluation and "
                f"training CLIs); here one fixed scenario is needed: a built-in ({known}) or a scenario file"
            )
        raise UnknownScenario(f"unknown scenario {text!r}: not a file, and not a built-in ({known})")
    scenario = scenario_from_dict(read_yaml(_builtin_dir() / f"{base}.yaml"))
    return scenario.mirrored() if mirror else scenario


ScenarioSpec = Union[str, Path, Scenario, "RandomHalls", dict[str, Any]]


def scenario_spec(spec: ScenarioSpec, trolleys: int | None = None) -> Scenario | RandomHalls:
    """What an env's ``scenario`` argument names, in every CLI and config of the project:

    ``"random"`` (random halls, 3-8 trolleys), ``"random:N"`` (random halls of N trolleys), a
    :class:`RandomHalls`, or anything :func:`load_scenario` takes (a built-in name, ``NAME_mirror``, a
    YAML path, a :class:`Scenario` or a mapping). ``trolleys`` overrides the queue length (None: keep).

    Raises:
        ConfigError: an unknown name, a bad file, or a bad trolley count, naming it.
    """
    if isinstance(spec, RandomHalls):
        return spec if trolleys is None else RandomHalls(trolleys)
    if names_random_halls(spec):
        count = spec.partition(":")[2]
        if spec != "random" and not count.isdigit():
            raise ConfigError(f"scenario {spec!r}: random:N needs a trolley count N")
        return RandomHalls(trolleys if trolleys is not None else (int(count) if count else None))
    try:
        scenario = load_scenario(spec)
    except UnknownScenario as err:
        raise ConfigError(f"{err}, or 'random' / 'random:N' (random halls)") from None
    return scenario if trolleys is None else scenario.with_trolleys(trolleys)


def reset_options(options: Any) -> dict[str, Any]:
    """A reset's ``options`` as a new dict (``{}`` for None).

    Raises:
        ValueError: ``options`` is not a mapping (or None).
    """
    if options is None:
        return {}
    if not isinstance(options, Mapping):
        raise ValueError(f"reset options must be a mapping such as {{'scenario': 'u_turn'}}, or None; got {options!r}")
    return dict(options)


def scenario_option(options: Any, current: Scenario | RandomHalls) -> Scenario | RandomHalls:
    """The scenario a reset's ``options`` ask for (``{"scenario": ...}``), else ``current``.

    Raises:
        ValueError: ``options`` is not a mapping (or None), or has another key.
        ConfigError: the scenario is not one (:func:`scenario_spec`).
    """
    chosen = reset_options(options)
    unknown = sorted(map(str, set(chosen) - {"scenario"}))
    if unknown:
        raise ValueError(f"unknown reset option(s) {unknown}; the only option is 'scenario'")
    return scenario_spec(chosen["scenario"]) if "scenario" in chosen else current
