"""Recover the bag of a run that was killed outright (`kill -9`): a whole rosbag2 bag of what its file holds.

``python -m trolley_env.real.bag_recover DIR OUT``. A process killed with ``kill -9`` (or by the out-of-memory
killer, or a power cut) never closes its bag: ``DIR`` has an MCAP file without its summary and no
``metadata.yaml``, which ``ros2 bag``, Foxglove and rosbags do not open. Every bag this project writes puts what
it recorded into the file as closed chunks at each :meth:`~trolley_env.real.bag_storage.DistroWriter.checkpoint`
(each episode's end; every second on the emulator's side), and keeps its version, distribution and custom data in
:data:`~trolley_env.real.bag_storage.UNFINISHED_FILE` beside it until it closes. :func:`recover_bag` reads the
file from its start up to where it stops being whole and writes those messages, their channels, QoS and type
hashes as a complete bag ``OUT``; ``DIR`` is left as it is. The episode under way when the process died was
still in memory: it is not in the file, nor in the recovered bag.
"""

from __future__ import annotations

import argparse
import contextlib
import shutil
import struct
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
import yaml
from rosbags.rosbag2.metadata import parse_qos

from trolley_env.config import ConfigError
from trolley_env.real.bag import bag_typestore, check_record_dir, clear_for_rosbags
from trolley_env.real.bag_storage import UNFINISHED_FILE, DistroWriter


def recover_bag(src: str | Path, dst: str | Path) -> dict[str, int]:
    """Write the messages of the unclosed bag ``src`` (a directory without ``metadata.yaml``) as the complete
    bag ``dst`` (absent or empty): the same topics, types, message definitions, QoS, type hashes, version,
    ``ros_distro`` and custom data (``trolley_env.recovered_from`` added), the messages in the order written.
    Returns the number of messages recovered per topic.

    Raises:
        ConfigError: ``src`` is a complete bag, has no :data:`~trolley_env.real.bag_storage.UNFINISHED_FILE`
            (not a bag this project was writing) or not one MCAP file; ``dst`` is not a usable bag directory.
    """
    source = Path(src)
    if (source / "metadata.yaml").exists():
        raise ConfigError(f"{source} is a complete bag (it has metadata.yaml): nothing to recover")
    if not (source / UNFINISHED_FILE).is_file():
        raise ConfigError(f"{source}: no {UNFINISHED_FILE}: not a bag directory trolley_env was writing (or one "
                          "written before 2026-12-24), which this cannot recover")
    files = sorted(source.glob("*.mcap"))
    if len(files) != 1:
        raise ConfigError(f"{source}: expected one .mcap file in the bag directory, found {len(files)}")
    about = yaml.safe_load((source / UNFINISHED_FILE).read_text())
    if not (isinstance(about, dict) and {"version", "ros_distro", "custom_data"} <= set(about)):
        raise ConfigError(f"{source / UNFINISHED_FILE}: expected version, ros_distro and custom_data, got {about!r}")
    out = check_record_dir(dst, "OUT")
    clear_for_rosbags(out)
    writer = DistroWriter(out, int(about["version"]), str(about["ros_distro"]))
    for key, value in {**about["custom_data"], "trolley_env.recovered_from": str(files[0])}.items():
        writer.set_custom_data(key, str(value))
    writer.open()
    try:
        with files[0].open("rb") as fh:
            counts = _copy_messages(_whole_records(fh), writer)
    except BaseException:  # nothing half-done in OUT's place
        with contextlib.suppress(Exception):
            writer.close()
        shutil.rmtree(out, ignore_errors=True)
        raise
    writer.close()
    return counts


def _whole_records(fh: Any) -> Iterator[Any]:
    """The file's records (chunks opened) up to its end, or up to the first record that is not whole."""
    # EndOfFile where the summary would begin; inside a torn record, EndOfFile or struct's error on its cut field
    with contextlib.suppress(McapError, struct.error):
        yield from StreamReader(fh, skip_magic=False).records


def _copy_messages(records: Iterator[Any], writer: DistroWriter) -> dict[str, int]:
    """Write ``records``' messages to ``writer``, each channel's connection added at its first; the counts."""
    store = bag_typestore(writer.ros_distro)
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    connections: dict[int, Any] = {}
    counts: dict[str, int] = {}
    for record in records:
        if isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Channel):
            channels[record.id] = record
        elif isinstance(record, Message):
            if record.channel_id not in connections:
                channel = channels[record.channel_id]
                schema = schemas[channel.schema_id]
                digest = channel.metadata.get("topic_type_hash")  # none in Humble's bags: from the type store
                definition = {"msgdef": schema.data.decode(), "rihs01": digest} if digest else {"typestore": store}
                connections[record.channel_id] = writer.add_connection(
                    channel.topic, schema.name, **definition,
                    offered_qos_profiles=parse_qos(channel.metadata.get("offered_qos_profiles", "")),
                )
            connection = connections[record.channel_id]
            writer.write(connection, record.log_time, record.data)
            counts[connection.topic] = counts.get(connection.topic, 0) + 1
    return counts


def build_parser() -> argparse.ArgumentParser:
    """The CLI's arguments."""
    parser = argparse.ArgumentParser(prog="python -m trolley_env.real.bag_recover", description=__doc__.splitlines()[0])
    parser.add_argument("bag", metavar="DIR", help="the bag directory a killed run left (no metadata.yaml)")
    parser.add_argument("out", metavar="OUT", help="where the recovered bag goes (absent or empty)")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """The CLI; returns 0 when a bag was written, 2 for bad input."""
    args = build_parser().parse_args(argv)
    try:
        counts = recover_bag(args.bag, args.out)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"recovered {sum(counts.values())} messages on {len(counts)} topics into {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
