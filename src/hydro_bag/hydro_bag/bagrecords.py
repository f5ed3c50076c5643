"""What a bag reader hands out: topics, messages, storage files and the metadata."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import NamedTuple

from rosbags.interfaces import Connection, ConnectionExtRosbag2, Qos

__all__ = ["BagFile", "BagInfo", "BagMessage", "BagTopic", "connection_topic", "merge_topic"]


@dataclass(frozen=True)
class BagTopic:
    """One topic of a bag: type, readable message count, offered QoS profiles, serialization format,
    message definition (text) and its RIHS01 type hash (``""`` where the bag has none)."""

    name: str
    msgtype: str
    count: int
    qos: tuple[Qos, ...] = ()
    msgdef: str = ""
    digest: str = ""
    serialization_format: str = "cdr"


class BagMessage(NamedTuple):
    """One message: topic, type, bag timestamp [ns] (receive time) and its serialized CDR bytes.

    A named tuple, not a dataclass: a bag holds millions of them, and this is 3x cheaper to make.
    """

    topic: str
    msgtype: str
    timestamp: int
    data: bytes


@dataclass(frozen=True)
class BagFile:
    """One storage file of a bag: its path (as the bag lists it), messages, first and last time [ns]."""

    path: str
    count: int
    start_ns: int | None
    end_ns: int | None


@dataclass
class BagInfo:
    """What ``metadata.yaml`` says about a bag (``version`` 0 and empty fields when it has none)."""

    version: int = 0
    storage_identifier: str = ""
    ros_distro: str = ""
    compression_format: str = ""
    compression_mode: str = ""
    message_count: int | None = None
    files: list[str] = field(default_factory=list)
    topics: dict[str, BagTopic] = field(default_factory=dict)
    custom_data: dict[str, str] = field(default_factory=dict)


def merge_topic(topics: dict[str, BagTopic], topic: BagTopic) -> None:
    """Add ``topic`` to ``topics``; a topic already there keeps its fields and adds the count.

    Args:
        topics: Topics by name, updated in place.
        topic: The topic as one storage file (or one channel of it) has it.
    """
    old = topics.get(topic.name)
    topics[topic.name] = topic if old is None else replace(old, count=old.count + topic.count)


def connection_topic(conn: Connection) -> BagTopic:
    """The topic of a connection of rosbags' storage readers (its QoS and format where it has them).

    Args:
        conn: A connection of one storage file.
    """
    ext = conn.ext
    qos = tuple(ext.offered_qos_profiles) if isinstance(ext, ConnectionExtRosbag2) else ()
    fmt = ext.serialization_format if isinstance(ext, ConnectionExtRosbag2) else "cdr"
    return BagTopic(conn.topic, conn.msgtype, conn.msgcount, qos, conn.msgdef.data, conn.digest, fmt)
