"""Laying recorded runs over each other: :func:`shift_bag` copies a bag with its times moved and its topics
under a namespace, so that a sim run and an emulator or real run of the same episode open side by side in one
viewer (docs/recording.md)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import yaml
from rosbags.highlevel import AnyReader

from trolley_env.real.bag import check_record_dir, clear_for_rosbags
from trolley_env.real.bag_storage import DistroWriter


def shift_bag(src: str | Path, dst: str | Path, offset_ns: int, namespace: str = "") -> Path:
    """Copy the bag ``src`` to ``dst`` (absent or empty) with every log time and every non-zero header stamp
    moved by ``offset_ns`` (ns) and ``namespace`` in front of every topic; its version, ``ros_distro``,
    QoS, message definitions and ``custom_data`` are kept (``trolley_env.shift_ns`` is added). Zero stamps
    (the cmd_vel twists') stay zero. Returns ``dst``.

    Raises:
        ConfigError: ``dst`` is not a usable bag directory.
    """
    out, source = check_record_dir(dst), Path(src)
    meta = yaml.safe_load((source / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    clear_for_rosbags(out)
    writer = DistroWriter(out, int(meta["version"]), str(meta.get("ros_distro", "rosbags")))
    for key, value in {**(meta.get("custom_data") or {}), "trolley_env.shift_ns": str(int(offset_ns))}.items():
        writer.set_custom_data(key, str(value))
    prefix = "/" + namespace.strip("/") if namespace.strip("/") else ""
    writer.open()
    with AnyReader([source]) as reader:
        connections = {
            c.id: writer.add_connection(
                prefix + c.topic, c.msgtype, msgdef=c.msgdef.data, rihs01=c.digest,
                offered_qos_profiles=getattr(c.ext, "offered_qos_profiles", ()),
            )
            for c in reader.connections
        }
        for c, log_ns, raw in reader.messages():
            message = reader.deserialize(raw, c.msgtype)
            _shift_stamps(message, int(offset_ns))
            cdr = bytes(reader.typestore.serialize_cdr(message, c.msgtype))
            writer.write(connections[c.id], log_ns + int(offset_ns), cdr)
    writer.close()
    return out


def _shift_stamps(message: Any, offset_ns: int) -> None:
    """Move every non-zero ``builtin_interfaces/msg/Time`` in ``message`` (nested, in lists too) by ``offset_ns``."""
    for item in dataclasses.fields(message):
        value = getattr(message, item.name)
        if getattr(value, "__msgtype__", "") == "builtin_interfaces/msg/Time":
            if value.sec or value.nanosec:
                sec, nanosec = divmod(value.sec * 1_000_000_000 + value.nanosec + offset_ns, 1_000_000_000)
                setattr(message, item.name, type(value)(sec=sec, nanosec=nanosec))
        elif dataclasses.is_dataclass(value):
            _shift_stamps(value, offset_ns)
        elif isinstance(value, list):
            for element in value:
                if dataclasses.is_dataclass(element):
                    _shift_stamps(element, offset_ns)
