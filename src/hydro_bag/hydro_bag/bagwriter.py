"""Storage files and ``metadata.yaml`` as rosbag2 on ROS 2 Jazzy writes them (metadata version 9).

* MCAP (:class:`McapSink`, the ``mcap`` library's writer): profile ``ros2``, one schema per
  type (``ros2msg``, the message definition with its dependencies), one channel per topic with the
  metadata rosbag2 Jazzy gives it: ``offered_qos_profiles`` (YAML string) and ``topic_type_hash``
  (RIHS01); chunks of about 1 MiB with message indexes, summary with chunk indexes and statistics.
  :meth:`McapSink.flush` ends the open chunk and hands it to the operating system (the library's
  public ``Writer.flush``), so a killed recorder leaves a file readable up to its last flush.
* sqlite3 (:class:`Sqlite3Sink`, the standard library): rosbag2's schema version 4 (tables
  ``schema``, ``metadata``, ``topics`` with QoS and type hash, ``message_definitions``,
  ``messages``); :meth:`Sqlite3Sink.flush` commits.
* :func:`metadata_document`: ``metadata.yaml`` with ``ros_distro: jazzy``, per-topic counts,
  ``files`` and ``custom_data``.

The rosbags Writer is not used: it writes ``ros_distro: rosbags``, gives MCAP channels no
``topic_type_hash``, and offers no public way to end a chunk early.
"""

from __future__ import annotations

import sqlite3
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from mcap.writer import CompressionType, Writer
from rosbags.interfaces import Qos

from hydro_bag.bagqos import profile_dicts, profiles_yaml

METADATA_VERSION = 9
ROS_DISTRO = "jazzy"
SQLITE_SCHEMA_VERSION = 4
MCAP_CHUNK_BYTES = 1 << 20
LIBRARY = "hydro_bag (mcap python)"

_SQLITE_SCHEMA = """
CREATE TABLE schema(schema_version INTEGER PRIMARY KEY, ros_distro TEXT NOT NULL);
CREATE TABLE metadata(id INTEGER PRIMARY KEY, metadata_version INTEGER NOT NULL, metadata TEXT NOT NULL);
CREATE TABLE topics(id INTEGER PRIMARY KEY, name TEXT NOT NULL, type TEXT NOT NULL,
                    serialization_format TEXT NOT NULL, offered_qos_profiles TEXT NOT NULL,
                    type_description_hash TEXT NOT NULL);
CREATE TABLE message_definitions(id INTEGER PRIMARY KEY, topic_type TEXT NOT NULL, encoding TEXT NOT NULL,
                                 encoded_message_definition TEXT NOT NULL, type_description_hash TEXT NOT NULL);
CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER NOT NULL, timestamp INTEGER NOT NULL,
                      data BLOB NOT NULL);
CREATE INDEX timestamp_idx ON messages (timestamp ASC);
"""


@dataclass(frozen=True)
class TopicSpec:
    """A topic as written: name, type, offered QoS, message definition (``ros2msg`` text) and RIHS01 hash."""

    name: str
    msgtype: str
    qos: tuple[Qos, ...]
    msgdef: str
    rihs01: str


class McapSink:
    """An MCAP storage file written the way rosbag2 Jazzy's MCAP plugin writes it."""

    suffix = ".mcap"

    def __init__(self, path: Path) -> None:
        self.path = path
        self._stream = path.open("xb")
        self._writer = Writer(self._stream, chunk_size=MCAP_CHUNK_BYTES, compression=CompressionType.NONE)
        self._writer.start(profile="ros2", library=LIBRARY)
        self._stream.flush()  # the magic and header on disk at once: a file that is never empty
        self._schemas: dict[str, int] = {}

    def add_topic(self, topic: TopicSpec) -> int:
        """Register ``topic`` (its schema once per type); return its channel id."""
        sid = self._schemas.get(topic.msgtype)
        if sid is None:
            sid = self._writer.register_schema(topic.msgtype, "ros2msg", topic.msgdef.encode())
            self._schemas[topic.msgtype] = sid
        return self._writer.register_channel(topic.name, "cdr", sid, {
            "offered_qos_profiles": profiles_yaml(topic.qos), "topic_type_hash": topic.rihs01})

    def write(self, channel: int, timestamp_ns: int, data: bytes | memoryview) -> None:
        """Append one message; rosbag2 sets publish time = log time and sequence 0."""
        self._writer.add_message(channel, timestamp_ns, bytes(data), timestamp_ns)

    def flush(self) -> None:
        """End the open chunk (with its message indexes) and hand it to the operating system."""
        self._writer.flush()

    def fileno(self) -> int:
        """The file descriptor (for fsync)."""
        return self._stream.fileno()

    def close(self, metadata_yaml: str) -> None:
        """Write the summary and footer, with a ``rosbag2`` metadata record as rosbag2 writes it."""
        self._writer.add_metadata("rosbag2", {"ROS_DISTRO": ROS_DISTRO, "serialized_metadata": metadata_yaml})
        self._writer.finish()
        self._stream.close()


class Sqlite3Sink:
    """An sqlite3 storage file in rosbag2's schema version 4 (Jazzy)."""

    suffix = ".db3"

    def __init__(self, path: Path) -> None:
        self.path = path
        if path.exists():
            raise FileExistsError(str(path))
        self._conn = sqlite3.connect(path)
        self._conn.execute("PRAGMA synchronous = OFF")  # a killed process still loses nothing committed
        self._conn.executescript(_SQLITE_SCHEMA)
        self._conn.execute("INSERT INTO schema (schema_version, ros_distro) VALUES (?, ?)",
                           (SQLITE_SCHEMA_VERSION, ROS_DISTRO))
        self._conn.commit()
        self._types: set[str] = set()

    def add_topic(self, topic: TopicSpec) -> int:
        """Insert ``topic`` (and its type's definition once); return its topic id."""
        if topic.msgtype not in self._types:
            self._conn.execute("INSERT INTO message_definitions (topic_type, encoding, encoded_message_definition, "
                               "type_description_hash) VALUES (?, ?, ?, ?)",
                               (topic.msgtype, "ros2msg", topic.msgdef, topic.rihs01))
            self._types.add(topic.msgtype)
        cur = self._conn.execute("INSERT INTO topics (name, type, serialization_format, offered_qos_profiles, "
                                 "type_description_hash) VALUES (?, ?, 'cdr', ?, ?)",
                                 (topic.name, topic.msgtype, profiles_yaml(topic.qos), topic.rihs01))
        assert cur.lastrowid is not None
        return cur.lastrowid

    def write(self, channel: int, timestamp_ns: int, data: bytes | memoryview) -> None:
        """Insert one message (committed by :meth:`flush`)."""
        self._conn.execute("INSERT INTO messages (topic_id, timestamp, data) VALUES (?, ?, ?)",
                           (channel, timestamp_ns, bytes(data)))

    def flush(self) -> None:
        """Commit what was written."""
        self._conn.commit()

    def fileno(self) -> int | None:
        """No descriptor to fsync (sqlite3 syncs on commit when asked to)."""
        return None

    def close(self, metadata_yaml: str) -> None:
        """Store the metadata in the file, as rosbag2 does, and commit."""
        self._conn.execute("INSERT INTO metadata (metadata_version, metadata) VALUES (?, ?)",
                           (METADATA_VERSION, metadata_yaml))
        self._conn.commit()
        self._conn.close()


#: Storage writers by the names ``ros2 bag record -s`` uses.
SINKS: dict[str, type[McapSink] | type[Sqlite3Sink]] = {"mcap": McapSink, "sqlite3": Sqlite3Sink}


@dataclass(frozen=True)
class WrittenTopic:
    """What :func:`metadata_document` needs of a topic: its spec and message count."""

    spec: TopicSpec
    count: int


def metadata_document(storage: str, file_name: str, topics: Sequence[WrittenTopic], start_ns: int | None,
                      end_ns: int | None, custom_data: Mapping[str, str]) -> dict[str, Any]:
    """``metadata.yaml`` of a one-file bag, version 9, as rosbag2 Jazzy writes it."""
    count = sum(t.count for t in topics)
    start = start_ns if start_ns is not None else 0
    duration = (end_ns - start_ns) if start_ns is not None and end_ns is not None else 0
    return {"rosbag2_bagfile_information": {
        "version": METADATA_VERSION,
        "storage_identifier": storage,
        "duration": {"nanoseconds": duration},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": count,
        "topics_with_message_count": [
            {"topic_metadata": {"name": t.spec.name, "type": t.spec.msgtype, "serialization_format": "cdr",
                                "offered_qos_profiles": profile_dicts(t.spec.qos),
                                "type_description_hash": t.spec.rihs01},
             "message_count": t.count} for t in topics],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [file_name],
        "files": [{"path": file_name, "starting_time": {"nanoseconds_since_epoch": start},
                   "duration": {"nanoseconds": duration}, "message_count": count}],
        "custom_data": dict(custom_data),
        "ros_distro": ROS_DISTRO,
    }}


def dump_metadata(document: Mapping[str, Any]) -> str:
    """``document`` as YAML text (block style, keys in rosbag2's order)."""
    return yaml.safe_dump(dict(document), sort_keys=False, default_flow_style=False)
