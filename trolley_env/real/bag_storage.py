"""The MCAP storage under every bag (:class:`~trolley_env.real.bag.BagWriter`, :func:`~.bag_shift.shift_bag`):
rosbags' writer as rosbag2 writes a distribution's bags, and made to survive a process that is killed outright.

rosbags' writer keeps the messages of its open chunk (up to 1 MiB) in memory and writes the MCAP summary and
``metadata.yaml`` when it closes, so a ``kill -9`` leaves nothing readable. :meth:`DistroWriter.checkpoint`
(after every recorded episode, and every second on the emulator's side) closes the chunk and syncs the file;
while the bag is open, :data:`UNFINISHED_FILE` beside it names its version, distribution and custom data (and
says how to recover it), and closing the bag removes it: what
:func:`~trolley_env.real.bag_recover.recover_bag` needs to make a whole bag of what such a file holds. The MCAP
file itself is as rosbags writes it (its records, indexes and statistics), a sidecar rather than a record of
its own.
"""

from __future__ import annotations

import os
import re
from io import BytesIO
from pathlib import Path
from typing import Any

import yaml
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.storage_mcap import Channel, McapWriter, write_channel, write_string

from trolley_env.files import write_text_whole

#: distributions whose rosbag2 has no type hashes (Humble's), so its MCAP channels carry no ``topic_type_hash``
NO_TYPE_HASH = ("humble",)
#: in the bag directory while the bag is open (YAML: ``version``, ``ros_distro``, ``custom_data``); closing the
#: bag removes it, so a directory that still has it holds a bag its process never closed
UNFINISHED_FILE = "trolley_env_unfinished.yaml"
_UNFINISHED_NOTE = """\
# This bag was not closed: the process writing it was killed. Its MCAP file has no summary and there is no
# metadata.yaml; what it holds, up to the last checkpoint (each episode's end), can be made a complete bag with
#   python -m trolley_env.real.bag_recover THIS_DIRECTORY NEW_DIRECTORY
"""


class TypeHashMcapWriter(McapWriter):
    """rosbags' MCAP storage whose channels carry the type's RIHS01 hash as ``topic_type_hash`` beside their
    ``offered_qos_profiles``, as rosbag2's MCAP plugin writes them since Iron (``MCAPStorage::create_topic``
    puts the topic's ``type_description_hash`` there), for readers that match a channel to a live topic by hash;
    rosbags writes the QoS only."""

    def add_connection(self, connection: Any, offered_qos_profiles: str) -> None:
        metadata = BytesIO()
        for key, value in (("offered_qos_profiles", offered_qos_profiles), ("topic_type_hash", connection.digest)):
            write_string(metadata, key)
            write_string(metadata, value)
        self.channels.append(
            Channel(connection.id, connection.msgtype, connection.topic, connection.ext.serialization_format,
                    metadata.getvalue())
        )
        self.channel_stats[connection.id] = 0
        write_channel(self.chunk.bio, self.channels[-1], self.schemas)


class DistroWriter(Writer):
    """rosbags' MCAP writer that names ``ros_distro`` (rosbags writes ``rosbags``) in ``metadata.yaml`` and
    in the MCAP file's ``rosbag2`` metadata record (``serialized_metadata``), where rosbag2 keeps it, and, but
    for Humble's bags, each channel's ``topic_type_hash`` (:class:`TypeHashMcapWriter`)."""

    def __init__(self, path: Path, version: int, ros_distro: str) -> None:
        super().__init__(path, version=8 if version == 8 else 9, storage_plugin=StoragePlugin.MCAP)
        self.ros_distro = ros_distro
        if ros_distro not in NO_TYPE_HASH:
            self.STORAGE_PLUGINS = {**Writer.STORAGE_PLUGINS, StoragePlugin.MCAP: TypeHashMcapWriter}

    def open(self) -> None:
        """Open the bag and write :data:`UNFINISHED_FILE` beside it (set the custom data before)."""
        super().open()
        fields = {"version": self.version, "ros_distro": self.ros_distro, "custom_data": dict(self.custom_data)}
        write_text_whole(self.path / UNFINISHED_FILE, _UNFINISHED_NOTE + yaml.safe_dump(fields, sort_keys=False))

    def checkpoint(self) -> None:
        """Put every message written so far into the file, as a closed chunk, and sync it to the disk: a process
        killed after this leaves them for :func:`~trolley_env.real.bag_recover.recover_bag`."""
        storage = self.storage
        if not isinstance(storage, McapWriter):
            raise RuntimeError("the bag is not open")
        if storage.chunk.bio.tell():
            storage.close_chunk()
        storage.bio.flush()
        os.fsync(storage.bio.fileno())

    def close(self) -> None:
        storage = self.storage
        assert storage is not None
        close_storage = storage.close
        storage.close = lambda version, text: close_storage(version, self._named(text))  # type: ignore[method-assign]
        super().close()
        tmp = self.metapath.with_suffix(".yaml.tmp")
        tmp.write_text(self._named(self.metapath.read_text()))
        tmp.replace(self.metapath)
        (self.path / UNFINISHED_FILE).unlink(missing_ok=True)  # the bag is whole

    def _named(self, metadata: str) -> str:
        """``metadata`` (rosbag2's YAML) with the ``ros_distro`` line naming the distribution."""
        return re.sub(r"(?m)^(\s*)ros_distro: rosbags$", rf"\g<1>ros_distro: {self.ros_distro}", metadata)
