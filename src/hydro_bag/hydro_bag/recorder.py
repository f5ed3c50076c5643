"""Write serialized messages into a rosbag2 bag as they arrive, without ROS (the ``rosbags`` Writer).

:class:`BagRecorder` is the core of the recorder node: the node hands it the CDR bytes its raw
subscriptions receive, and it writes them unchanged. MCAP storage by default, sqlite3 on request,
rosbag2 metadata version 9 (what ROS 2 Jazzy's rosbag2 0.26 writes).

Durability: the rosbags MCAP writer keeps the open chunk (up to 1 MiB) in memory until it is full.
:meth:`BagRecorder.flush` (called by :meth:`write` every ``flush_interval`` seconds, and by the node
from a timer) closes that chunk and hands it to the operating system; for sqlite3 it commits. A
recorder killed with SIGKILL therefore leaves a bag readable up to its last flush; only
:meth:`close` writes the MCAP summary and ``metadata.yaml`` (see :mod:`hydro_bag.bagio` for
reading a bag that was cut short).
"""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Final, Self

from rosbags.interfaces import Connection, Qos
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
from rosbags.rosbag2.storage_mcap import McapWriter
from rosbags.rosbag2.storage_sqlite3 import Sqlite3Writer
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Typestore

from hydro_common.errors import BagError, BagExistsError

#: Storage plugins by the names ``ros2 bag record -s`` uses.
STORAGES: dict[str, StoragePlugin] = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}

#: rosbag2 metadata version written: 9 is what ROS 2 Jazzy (rosbag2 0.26) writes and reads.
METADATA_VERSION: Final = 9

#: Names a bag folder written by rosbag2 or rosbags may contain (anything else: not ours to delete).
_BAG_FILE_SUFFIXES = (".mcap", ".db3", ".db3-journal", ".db3-wal", ".db3-shm", ".yaml", ".yaml.tmp")

_TYPESTORE: Typestore | None = None


def default_typestore() -> Typestore:
    """The rosbags type store of ROS 2 Jazzy (message definitions and RIHS01 hashes)."""
    global _TYPESTORE
    if _TYPESTORE is None:
        _TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
    return _TYPESTORE


@dataclass
class TopicStats:
    """What was written on one topic: type, message count, first and last bag timestamp [ns]."""

    msgtype: str
    count: int = 0
    first_ns: int | None = None
    last_ns: int | None = None


def prepare_bag_path(path: str | Path, overwrite: bool) -> Path:
    """Make room for a new bag at ``path``.

    An existing empty folder is reused. An existing bag is removed only with ``overwrite``, and only
    when the folder holds nothing but bag files; otherwise raises :class:`BagExistsError`.
    """
    path = Path(path)
    if not path.exists() and not path.is_symlink():
        return path
    if not path.is_dir():
        raise BagExistsError(str(path), "exists and is not a folder; not overwriting")
    entries = list(path.iterdir())
    if not entries:
        path.rmdir()
        return path
    if not overwrite:
        raise BagExistsError(str(path), "exists already; not overwriting (pass overwrite to replace it)")
    foreign = [e.name for e in entries if e.is_dir() or not e.name.endswith(_BAG_FILE_SUFFIXES)]
    if foreign:
        raise BagExistsError(str(path), f"does not look like a bag (it holds {', '.join(sorted(foreign)[:5])}); "
                                        "not removing it")
    shutil.rmtree(path)
    return path


class BagRecorder:
    """A rosbag2 bag open for writing serialized messages, counted per topic.

    ``path`` is the bag folder to create (see :func:`prepare_bag_path` for ``overwrite``);
    ``storage`` is ``mcap`` or ``sqlite3``; ``flush_interval`` [s] bounds what a killed recorder
    loses (0 flushes after every message; ``None`` only when a chunk is full). ``custom_data`` goes
    into ``metadata.yaml`` (``custom_data``), as ``ros2 bag record --custom-data`` does.
    Use as a context manager or call :meth:`close`.
    """

    def __init__(self, path: str | Path, *, storage: str = "mcap", overwrite: bool = False,
                 flush_interval: float | None = 1.0, custom_data: Mapping[str, str] | None = None,
                 typestore: Typestore | None = None, clock: Callable[[], float] = time.monotonic) -> None:
        if storage not in STORAGES:
            raise BagError(str(path), f"unknown storage {storage!r}; expected one of {', '.join(STORAGES)}")
        if flush_interval is not None and flush_interval < 0.0:
            raise BagError(str(path), f"flush_interval must be >= 0 or None, got {flush_interval}")
        self.path = prepare_bag_path(path, overwrite)
        self.storage = storage
        self.flush_interval = flush_interval
        self._typestore = typestore or default_typestore()
        self._clock = clock
        self._writer = Writer(self.path, version=METADATA_VERSION, storage_plugin=STORAGES[storage])
        for key, value in (custom_data or {}).items():
            self.set_custom_data(key, value)
        try:
            self._writer.open()
        except (WriterError, OSError) as exc:
            raise BagError(str(self.path), f"cannot create the bag: {exc}") from exc
        self._connections: dict[str, Connection] = {}
        self._stats: dict[str, TopicStats] = {}
        self._last_flush = clock()
        self._pending = 0
        self._closed = False

    # -- topics -----------------------------------------------------------------------------------

    def add_topic(self, topic: str, msgtype: str, *, qos: Sequence[Qos] = (), msgdef: str | None = None,
                  rihs01: str | None = None) -> None:
        """Register ``topic`` of ``msgtype`` with the publishers' offered QoS profiles.

        The message definition and its RIHS01 hash come from the Jazzy type store unless given.
        A topic can be added once; raises :class:`BagError` for a second add or an unknown type.
        """
        self._check_open()
        if topic in self._connections:
            raise BagError(str(self.path), f"topic {topic} was added already")
        kwargs: dict[str, object] = {}
        if msgdef is None or rihs01 is None:
            if msgtype not in self._typestore.types:
                raise BagError(str(self.path), f"no message definition known for {msgtype} (topic {topic}); "
                                               "pass msgdef and rihs01")
            kwargs["typestore"] = self._typestore
        else:
            kwargs.update(msgdef=msgdef, rihs01=rihs01)
        try:
            conn = self._writer.add_connection(topic, msgtype, serialization_format="cdr",
                                               offered_qos_profiles=list(qos), **kwargs)  # type: ignore[arg-type]
        except WriterError as exc:
            raise BagError(str(self.path), f"cannot add topic {topic}: {exc}") from exc
        self._connections[topic] = conn
        self._stats[topic] = TopicStats(msgtype)

    def has_topic(self, topic: str) -> bool:
        """Whether ``topic`` was added."""
        return topic in self._connections

    def set_custom_data(self, key: str, value: str) -> None:
        """Set ``custom_data[key] = value`` in the bag's metadata (written on :meth:`close`)."""
        try:
            self._writer.set_custom_data(key, value)
        except WriterError as exc:
            raise BagError(str(self.path), f"custom_data {key}: {exc}") from exc

    # -- messages ---------------------------------------------------------------------------------

    def write(self, topic: str, timestamp_ns: int, data: bytes | memoryview) -> None:
        """Append one serialized message, unchanged, at bag time ``timestamp_ns``; flush if due."""
        conn = self._connections.get(topic)
        if conn is None or self._closed:
            self._check_open()
            raise BagError(str(self.path), f"topic {topic} was not added")
        self._writer.write(conn, timestamp_ns, data)
        stats = self._stats[topic]
        stats.count += 1
        if stats.first_ns is None:
            stats.first_ns = timestamp_ns
        stats.last_ns = timestamp_ns
        self._pending += 1
        self.flush_if_due()

    def flush_if_due(self) -> bool:
        """Flush when messages are pending and ``flush_interval`` has passed; return whether it did."""
        if self._pending and self.flush_interval is not None and \
                self._clock() - self._last_flush >= self.flush_interval:
            self.flush()
            return True
        return False

    def flush(self, fsync: bool = False) -> None:
        """Make everything written so far survive a killed process (and, with ``fsync``, a crash).

        MCAP: closes the open chunk (with its message indexes) and flushes the file; sqlite3: commits.
        """
        self._check_open()
        storage = self._writer.storage
        if isinstance(storage, McapWriter):
            if storage.chunk.msgs:
                storage.close_chunk()
            storage.bio.flush()
            if fsync:
                os.fsync(storage.bio.fileno())
        elif isinstance(storage, Sqlite3Writer):
            storage.conn.commit()
        self._pending = 0
        self._last_flush = self._clock()

    # -- state ------------------------------------------------------------------------------------

    @property
    def counts(self) -> dict[str, int]:
        """Messages written per topic (every added topic, zero included)."""
        return {topic: s.count for topic, s in self._stats.items()}

    @property
    def stats(self) -> dict[str, TopicStats]:
        """Per-topic :class:`TopicStats` (copies)."""
        return {topic: TopicStats(s.msgtype, s.count, s.first_ns, s.last_ns) for topic, s in self._stats.items()}

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` was called."""
        return self._closed

    def close(self) -> dict[str, int]:
        """Finalise the bag (MCAP summary and footer, ``metadata.yaml``); return the per-topic counts.

        Calling it again does nothing.
        """
        if not self._closed:
            self._closed = True
            try:
                self._writer.close()
            except (WriterError, OSError) as exc:
                raise BagError(str(self.path), f"cannot finalise the bag: {exc}") from exc
        return self.counts

    def _check_open(self) -> None:
        if self._closed:
            raise BagError(str(self.path), "the bag is closed")

    def __enter__(self) -> Self:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()
