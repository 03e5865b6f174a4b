"""The shipped zenoh-bridge-ros2dds config (configs/zenoh_bridge_ros2dds.json5), read by a strict JSON5 reader:
it parses, allows exactly the link's topics, and ships with the package."""

from __future__ import annotations

import json
import re
from importlib import resources
from typing import Any

import pytest

from tests.emulator_process import REPO_ROOT
from trolley_env.real.config import load_link_config

BRIDGE_CONFIG = REPO_ROOT / "configs" / "zenoh_bridge_ros2dds.json5"


# ---------------------------------------------------------------------------- a strict JSON5 reader
_TOKEN = re.compile(
    r"""(?P<space>\s+)|(?P<comment>//[^\n]*|/\*.*?\*/)|(?P<punct>[{}\[\]:,])
    |(?P<string>"(?:[^"\\\n]|\\["\\/bfnrt]|\\u[0-9a-fA-F]{4})*")
    |(?P<number>-?(?:0|[1-9][0-9]*)(?:\.[0-9]+)?(?:[eE][+-]?[0-9]+)?)|(?P<word>[A-Za-z_$][A-Za-z0-9_$]*)""",
    re.X | re.S,
)
_LITERALS = {"true": True, "false": False, "null": None}


def read_json5(text: str) -> Any:
    """The value of a JSON5 text, for the subset JSON5 shares with JSON plus comments, unquoted identifier keys
    and trailing commas (all JSON5, spec.json5.org); anything else (single quotes, hex, Infinity, a duplicate key,
    a missing comma) is a ValueError naming the offset, so what passes here is valid JSON5 for the bridge's parser."""
    tokens, pos = [], 0
    while pos < len(text):
        match = _TOKEN.match(text, pos)
        if match is None:
            raise ValueError(f"JSON5: unexpected {text[pos:pos + 20]!r} at offset {pos}")
        if match.lastgroup not in ("space", "comment"):
            tokens.append((match.lastgroup, match.group(), pos))
        pos = match.end()
    tokens.append(("end", "", len(text)))
    value, i = _value(tokens, 0)
    if tokens[i][0] != "end":
        raise ValueError(f"JSON5: trailing {tokens[i][1]!r} at offset {tokens[i][2]}")
    return value


def _value(tokens: list[tuple[str, str, int]], i: int) -> tuple[Any, int]:
    kind, text, at = tokens[i]
    if text == "{":
        return _members(tokens, i + 1, "}", keyed=True)
    if text == "[":
        return _members(tokens, i + 1, "]", keyed=False)
    if kind in ("string", "number"):
        return json.loads(text), i + 1
    if kind == "word" and text in _LITERALS:
        return _LITERALS[text], i + 1
    raise ValueError(f"JSON5: expected a value at offset {at}, got {text!r}")


def _members(tokens: list[tuple[str, str, int]], i: int, close: str, keyed: bool) -> tuple[Any, int]:
    items: dict[str, Any] = {}
    values: list[Any] = []
    while tokens[i][1] != close:
        if keyed:
            kind, text, at = tokens[i]
            if kind not in ("string", "word") or (kind == "word" and text in _LITERALS):
                raise ValueError(f"JSON5: expected a key at offset {at}, got {text!r}")
            key = json.loads(text) if kind == "string" else text
            if key in items or tokens[i + 1][1] != ":":
                raise ValueError(f"JSON5: duplicate key or missing ':' after {key!r} at offset {at}")
            items[key], i = _value(tokens, i + 2)
        else:
            value, i = _value(tokens, i)
            values.append(value)
        if tokens[i][1] == ",":
            i += 1
        elif tokens[i][1] != close:
            raise ValueError(f"JSON5: expected ',' or {close!r} at offset {tokens[i][2]}, got {tokens[i][1]!r}")
    return (items if keyed else values), i + 1


def test_the_json5_reader_is_strict() -> None:
    assert read_json5('// c\n{a: [1, "x",], /* b */ "b": {c: null,},}') == {"a": [1, "x"], "b": {"c": None}}
    for bad in ("{a: 1 b: 2}", "{a: 1, a: 2}", "{'a': 1}", "{a: 0x10}", "{a: Infinity}", "[1,,]", "{a: 1}}", "{a 1}"):
        with pytest.raises(ValueError, match="JSON5"):
            read_json5(bad)


# ---------------------------------------------------------------------------- the bridge config
# zenoh-plugin-ros2dds's config (eclipse-zenoh/zenoh-plugin-ros2dds, zenoh-plugin-ros2dds/src/config.rs, main at
# 09d68c0, 2026-08; struct Config is #[serde(deny_unknown_fields)] with allow/deny flattened in): every key the
# plugin accepts. Unknown keys would stop the bridge at start.
ROS2DDS_KEYS = {
    "namespace", "nodename", "domain", "ros_localhost_only", "ros_automatic_discovery_range", "ros_static_peers",
    "allow", "deny", "pub_max_frequencies", "shm_enabled", "transient_local_cache_multiplier", "queries_timeout",
    "reliable_routes_blocking", "pub_priorities", "work_thread_num", "max_block_thread_num",
}
# the same file's struct ROS2InterfacesRegex: the kinds of an allow list, each as seen from the ROS side
ALLOW_KINDS = {"publishers", "subscribers", "service_servers", "service_clients", "action_servers", "action_clients"}


def test_the_bridge_config_parses_and_allows_exactly_the_links_topics() -> None:
    config = read_json5(BRIDGE_CONFIG.read_text())
    link = load_link_config()  # configs/real_robot.yaml: the defaults the bridge must serve
    ros2dds = config["plugins"]["ros2dds"]
    assert set(ros2dds) <= ROS2DDS_KEYS
    assert set(config) <= {"plugins", "mode", "listen", "connect", "scouting", "id"}
    allow = ros2dds["allow"]
    assert set(allow) <= ALLOW_KINDS and "deny" not in ros2dds  # the plugin refuses both at once
    # DEFAULT_CONFIG.json5 (same repository, main): the names are full ROS names, "/" included, matched whole
    assert allow["publishers"] == ["/" + t for t in link.pose_topics]  # vrpn_mocap publishes the poses
    assert allow["subscribers"] == ["/" + t for t in link.cmd_vel_topics]  # the controllers subscribe to cmd_vel
    names = ["/" + t for t in (*link.pose_topics, *link.cmd_vel_topics)]
    for pattern in allow["publishers"] + allow["subscribers"]:  # the plugin wraps each regex in ^...$
        assert [n for n in names if re.fullmatch(pattern, n)] == [pattern]
    assert ros2dds["domain"] == link.domain_id
    assert ros2dds["namespace"] == "/" + link.namespace  # "/": keys are the topics without their leading slash
    assert config["mode"] == "router"  # what the env connects to as a client
    port = link.endpoint.rsplit(":", 1)[1]
    assert config["listen"]["endpoints"] == [f"tcp/0.0.0.0:{port}"]
    assert config["scouting"]["multicast"]["enabled"] is False


def test_the_bridge_config_ships_with_the_package() -> None:
    shipped = resources.files("trolley_env.configs").joinpath("zenoh_bridge_ros2dds.json5")
    assert shipped.is_file() and shipped.read_text() == BRIDGE_CONFIG.read_text()
    assert "-c configs/zenoh_bridge_ros2dds.json5" in BRIDGE_CONFIG.read_text()


# ---------------------------------------------------------------------------- the pose findings
