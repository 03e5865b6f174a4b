"""Strict YAML loading of frozen config dataclasses: the one defaults rule, and errors that name the field.

* :func:`from_dict` builds a dataclass from a mapping: an unknown key, a wrong type or an invalid value
  raises :class:`ConfigError` naming the field by its dotted path (``robot.mass``);
* :func:`layered_data` / :func:`load_layered`: the shipped YAML is the default, and a mapping or a YAML file
  overrides its keys (nested sections key by key), for every config that ships one (env, controller,
  shield, link);
* ``check_*``: the field checks the dataclasses run in ``__post_init__``;
* ``positive_int``, ``non_negative_int``, ``positive_float``, ``non_negative_float``: the argparse types
  of the CLIs' numbers (where their files go: :mod:`trolley_env.files`).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import types
import typing
from collections.abc import Hashable, Mapping
from importlib import resources
from pathlib import Path
from typing import Any, TypeVar

import yaml


class ConfigError(ValueError):
    """A configuration or scenario file has an unknown key, a wrong type or an invalid value."""


def check_field(condition: bool, name: str, message: str) -> None:
    """Raise :class:`ConfigError` ``"name: message"`` unless ``condition`` holds."""
    if not condition:
        raise ConfigError(f"{name}: {message}")


def check_positive(obj: Any, *names: str) -> None:
    """Raise :class:`ConfigError` naming the first of ``obj``'s fields ``names`` that is not finite and > 0."""
    for name in names:
        value = getattr(obj, name)
        check_field(math.isfinite(value) and value > 0, name, f"must be a finite number > 0, got {value!r}")


def check_non_negative(obj: Any, *names: str) -> None:
    """Raise :class:`ConfigError` naming the first of ``obj``'s fields ``names`` that is not finite and >= 0."""
    for name in names:
        value = getattr(obj, name)
        check_field(math.isfinite(value) and value >= 0, name, f"must be a finite number >= 0, got {value!r}")


def check_bool(obj: Any, *names: str) -> None:
    """Raise :class:`ConfigError` naming the first of ``obj``'s fields ``names`` that is not a bool (a dataclass
    built directly, not from YAML: ``"false"`` is truthy)."""
    for name in names:
        value = getattr(obj, name)
        check_field(isinstance(value, bool), name, f"must be True or False, got {value!r}")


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
        check_field(abs(value) < 2**63, name, f"must be an integer of at most 63 bits, got one of {value.bit_length()}")
        return value
    if hint is float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        check_field(ok, name, f"must be a number, got {value!r}{_yaml_number_hint(value)}")
        check_field(not isinstance(value, int) or abs(value) < 2**63, name, "must be a number a float can hold")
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


def from_dict(cls: type[T], data: Any, prefix: str = "", unlisted: tuple[str, ...] = ()) -> T:
    """Build dataclass ``cls`` from a mapping, strictly: unknown keys and bad values name the field.
    ``unlisted``: fields an unknown key's message does not offer (a caller sets them, not the source)."""
    where = prefix or cls.__name__
    check_field(isinstance(data, dict), where, f"must be a mapping, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(str(k) for k in set(data) - names)  # keys may be numbers in YAML
    if unknown:
        dotted = ", ".join(f"{prefix + '.' if prefix else ''}{k}" for k in unknown)
        raise ConfigError(f"unknown key(s) {dotted}; allowed: {', '.join(sorted(names - set(unlisted)))}")
    kwargs = {}
    for key, value in data.items():
        kwargs[key] = _convert(value, hints[key], f"{prefix + '.' if prefix else ''}{key}")
    try:
        return cls(**kwargs)
    except ConfigError as err:
        raise ConfigError(f"{prefix + '.' if prefix else ''}{err}") from None


def _yaml_number_hint(value: Any) -> str:
    """Why a number may have come as a string: YAML 1.1 (PyYAML) reads ``4e1`` as one (``4.0e1`` is a float),
    and a quoted number is one."""
    if isinstance(value, str):
        try:
            float(value)
        except ValueError:
            return ""
        if "e" in value.lower() and "inf" not in value.lower():
            return " (YAML reads an exponent without a decimal point as text: write it as 4.0e1, not 4e1)"
        return " (a number in quotes is text: write it without the quotes)"
    return ""


class _UniqueKeyLoader(yaml.SafeLoader):
    """PyYAML's safe loader, refusing a key written twice in one mapping (PyYAML keeps the last one silently,
    so an edit lower in a file would undo one above it unseen); ``<<`` merges still override as YAML says."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        seen: set[Any] = set()
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":
                continue
            key = self.construct_object(key_node, deep=True)
            if not isinstance(key, Hashable):
                continue  # the mapping's own construction says what is wrong with it
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    "while reading a mapping", node.start_mark, f"found the key {key!r} twice", key_node.start_mark
                )
            seen.add(key)
        return super().construct_mapping(node, deep)


def read_yaml(path: str | Path) -> Any:
    """Read a YAML file, turning syntax errors and a key written twice into :class:`ConfigError` that name
    the file."""
    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"{path}: is a directory, not a YAML file")
    if not path.is_file():  # a relative path is the working directory's, as on the command line
        where = "" if path.is_absolute() else f" (relative to the working directory {Path.cwd()})"
        raise ConfigError(f"{path}: no such file{where}")
    try:
        data = yaml.load(path.read_text(), Loader=_UniqueKeyLoader)  # noqa: S506 (a SafeLoader)
    except yaml.YAMLError as err:
        raise ConfigError(f"{path}: invalid YAML: {err}") from None
    except UnicodeDecodeError as err:
        raise ConfigError(f"{path}: not a UTF-8 text file ({err.reason} at byte {err.start})") from None
    if data is None:  # an empty file (or only comments): it sets nothing
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: must be a mapping of keys to values, got a {type(data).__name__}")
    return data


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
    source: str | Path | Mapping[str, Any] | None,
    default_file: Path,
    what: str,
    fixed: tuple[str, ...] = (),
    fixed_why: str = "",
) -> tuple[dict[str, Any], str]:
    """The one defaults rule: the shipped YAML ``default_file`` is the default; a mapping or a YAML file
    overrides its keys (nested sections key by key). Returns the merged mapping and where it came from
    (for error messages: the file, or ``what`` for a mapping). ``fixed``: keys the source may not set, dotted
    for a section's (``safety.dt``); ``fixed_why`` says why, in the error.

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
    banned = sorted(key for key in fixed if _sets(data, key))
    if banned:
        raise ConfigError(f"{where}: {', '.join(banned)} cannot be set here{f' ({fixed_why})' if fixed_why else ''}")
    return merge(base, data), where


def _sets(data: Mapping[str, Any], dotted: str) -> bool:
    """Whether ``data`` sets the key ``dotted`` (``a.b``: key ``b`` of the mapping under ``a``)."""
    node: Any = data
    for part in dotted.split("."):
        if not isinstance(node, Mapping) or part not in node:
            return False
        node = node[part]
    return True


def load_layered(
    cls: type[T],
    source: str | Path | Mapping[str, Any] | T | None,
    default_file: Path,
    what: str,
    fixed: tuple[str, ...] = (),
    fixed_why: str = "",
) -> T:
    """A ``cls`` config by :func:`layered_data` (a ``cls`` instance is used as it is; ``fixed`` and
    ``fixed_why`` as there); strict, errors name the field and where it came from."""
    if isinstance(source, cls):
        return source
    data, where = layered_data(source, default_file, what, fixed, fixed_why)  # type: ignore[arg-type]
    try:
        return from_dict(cls, data)
    except ConfigError as err:
        raise ConfigError(f"{where}: {err}") from None


def default_config_file(name: str) -> Path:
    """A shipped YAML of ``configs/`` (packaged as ``trolley_env.configs``), e.g. ``env.yaml``."""
    return Path(str(resources.files("trolley_env.configs") / name))


def config_to_dict(config: Any) -> dict[str, Any]:
    """The plain mapping of a config dataclass (tuples as lists), as :func:`from_dict` reads it."""

    def plain(value: Any) -> Any:
        if dataclasses.is_dataclass(value):
            return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
        if isinstance(value, tuple):
            return [plain(v) for v in value]
        return value

    return plain(config)


#: the largest count or seed the CLIs take (2**63 - 1)
MAX_COUNT = 2**63 - 1


def non_negative_int(text: str) -> int:
    """An argparse ``type``: an integer >= 0 (a seed, a count that may be zero), else a clear usage error."""
    return _bounded_int(text, 0, ">= 0")


def positive_int(text: str) -> int:
    """An argparse ``type``: an integer >= 1 (a count of workers, of episodes)."""
    return _bounded_int(text, 1, ">= 1")


def _bounded_int(text: str, low: int, what: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer {what}, got {text!r}") from None
    if value < low:
        raise argparse.ArgumentTypeError(f"must be an integer {what}, got {value}")
    if value > MAX_COUNT:  # numpy's seeds and tqdm's totals are 64-bit: a larger one failed deep inside
        raise argparse.ArgumentTypeError(f"must be an integer {what} and at most {MAX_COUNT}, got {value}")
    return value


def non_negative_float(text: str) -> float:
    """An argparse ``type``: a finite number >= 0 (a duration in s)."""
    return _bounded_float(text, lambda v: v >= 0, ">= 0")


def finite_float(text: str) -> float:
    """An argparse ``type``: a finite number of either sign (an offset in m)."""
    return _bounded_float(text, lambda v: True, "")


def positive_float(text: str) -> float:
    """An argparse ``type``: a finite number > 0 (a radius in m, a speed in m/s)."""
    return _bounded_float(text, lambda v: v > 0, "> 0")


def _bounded_float(text: str, ok: typing.Callable[[float], bool], what: str) -> float:
    bound = f" {what}" if what else ""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number{bound}, got {text!r}") from None
    if not (math.isfinite(value) and ok(value)):
        raise argparse.ArgumentTypeError(f"must be a finite number{bound}, got {text!r}")
    return value
