"""Write serialized messages into a rosbag2 bag as they arrive, without ROS, in log-time order.

:class:`BagRecorder` is the core of the recorder node: the node hands it the CDR bytes its raw
subscriptions receive, and it writes them unchanged, in the layout rosbag2 on ROS 2 Jazzy writes
(:mod:`hydro_bag.bagwriter`: MCAP by default, sqlite3 on request, metadata version 9,
``ros_distro: jazzy``, channel metadata ``offered_qos_profiles`` and ``topic_type_hash``).

Log-time order: the node empties its subscriptions' queues one after the other, so the messages
reach :meth:`BagRecorder.write` topic by topic, not in the order they were received. With
``reorder`` the recorder holds them and writes, sorted by bag time, those older than the time
the node says it has everything before (:meth:`BagRecorder.release`); :meth:`close` writes the
rest. A message older than one already written (it came later than the node promised) is still
written, and counted in :attr:`BagRecorder.late`.

Durability: :meth:`BagRecorder.flush` (called by :meth:`write` every ``flush_interval`` seconds,
and by the node from a timer) ends the open MCAP chunk and hands it to the operating system; for
sqlite3 it commits. A recorder killed with SIGKILL therefore leaves a bag readable up to its last
flush; only :meth:`close` writes the MCAP summary and ``metadata.yaml`` (see
:mod:`hydro_bag.bagio` for reading a bag that was cut short).
"""

from __future__ import annotations

import os
import shutil
import sqlite3
import time
from collections.abc import Callable, Mapping, Sequence
from contextlib import suppress
from dataclasses import dataclass
from operator import itemgetter
from pathlib import Path
from types import TracebackType
from typing import Self

from rosbags.interfaces import Qos
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Typestore

from hydro_bag.bagwriter import (
    METADATA_VERSION,
    SINKS,
    McapSink,
    Sqlite3Sink,
    TopicSpec,
    WrittenTopic,
    dump_metadata,
    metadata_document,
)
from hydro_common.errors import BagError, BagExistsError

#: Storage plugins by the names ``ros2 bag record -s`` uses.
STORAGES: tuple[str, ...] = tuple(SINKS)

__all__ = ["METADATA_VERSION", "STORAGES", "BagRecorder", "TopicStats", "default_typestore", "prepare_bag_path"]

#: Names a bag folder written by rosbag2 or rosbags may contain (anything else: not ours to delete).
_BAG_FILE_SUFFIXES = (".mcap", ".db3", ".db3-journal", ".db3-wal", ".db3-shm", ".yaml", ".yaml.tmp")

_TYPESTORE: Typestore | None = None
_BAG_TIME = itemgetter(0)
#: What a storage file raises when it cannot be written (a full disk, a removed folder).
_WRITE_ERRORS = (OSError, sqlite3.Error)


def _why(exc: BaseException) -> str:
    return (exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)) or type(exc).__name__


def default_typestore() -> Typestore:
    """The rosbags type store of ROS 2 Jazzy (message definitions and RIHS01 hashes)."""
    global _TYPESTORE
    if _TYPESTORE is None:
        _TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
    return _TYPESTORE


@dataclass
class TopicStats:
    """One topic: type, messages taken (written, or held to be written in order), first and last
    bag timestamp [ns] written."""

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

    ``path`` is the bag folder to create (see :func:`prepare_bag_path` for ``overwrite``); its
    storage file is ``<folder name>_0.mcap`` (or ``.db3``), as rosbag2 names it. ``storage`` is
    ``mcap`` or ``sqlite3``; ``flush_interval`` [s] bounds what a killed recorder loses (0 flushes
    after every message; ``None`` only when a chunk is full). ``custom_data`` goes into
    ``metadata.yaml`` (``custom_data``), as ``ros2 bag record --custom-data`` does. ``reorder``
    holds messages until :meth:`release` (see the module doc); without it they are written as
    they come. Use as a context manager or call :meth:`close`.
    """

    def __init__(self, path: str | Path, *, storage: str = "mcap", overwrite: bool = False,
                 flush_interval: float | None = 1.0, custom_data: Mapping[str, str] | None = None,
                 typestore: Typestore | None = None, clock: Callable[[], float] = time.monotonic,
                 reorder: bool = False) -> None:
        if storage not in SINKS:
            raise BagError(str(path), f"unknown storage {storage!r}; expected one of {', '.join(SINKS)}")
        if flush_interval is not None and flush_interval < 0.0:
            raise BagError(str(path), f"flush_interval must be >= 0 or None, got {flush_interval}")
        self.path = prepare_bag_path(path, overwrite)
        self.storage = storage
        self.flush_interval = flush_interval
        self.reorder = reorder
        self._typestore = typestore or default_typestore()
        self._clock = clock
        self._custom: dict[str, str] = {}
        for key, value in (custom_data or {}).items():
            self.set_custom_data(key, value)
        sink_class = SINKS[storage]
        try:
            self.path.mkdir(parents=True)
            self._sink: McapSink | Sqlite3Sink = sink_class(self.path / f"{self.path.name}_0{sink_class.suffix}")
        except _WRITE_ERRORS as exc:
            raise BagError(str(self.path), f"cannot create the bag: {_why(exc)}") from exc
        self._topics: dict[str, tuple[int, TopicSpec]] = {}
        self._stats: dict[str, TopicStats] = {}
        self._held: list[tuple[int, str, bytes | memoryview]] = []  # (bag time, topic, data), arrival order
        self._last_written = -1
        self.late = 0
        self._start: int | None = None  # earliest bag time written [ns]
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
        if topic in self._topics:
            raise BagError(str(self.path), f"topic {topic} was added already")
        if msgdef is None or rihs01 is None:
            if msgtype not in self._typestore.types:
                raise BagError(str(self.path), f"no message definition known for {msgtype} (topic {topic}); "
                                               "pass msgdef and rihs01")
            msgdef, _ = self._typestore.generate_msgdef(msgtype, ros_version=2)
            rihs01 = self._typestore.hash_rihs01(msgtype)
        spec = TopicSpec(topic, msgtype, tuple(qos), msgdef, rihs01)
        try:
            channel = self._sink.add_topic(spec)
        except (*_WRITE_ERRORS, ValueError) as exc:
            raise BagError(str(self.path), f"cannot add topic {topic}: {exc}") from exc
        self._topics[topic] = (channel, spec)
        self._stats[topic] = TopicStats(msgtype)

    def has_topic(self, topic: str) -> bool:
        """Whether ``topic`` was added."""
        return topic in self._topics

    def set_custom_data(self, key: str, value: str) -> None:
        """Set ``custom_data[key] = value`` in the bag's metadata (written on :meth:`close`)."""
        if not isinstance(key, str) or not isinstance(value, str) or not key:
            raise BagError(str(self.path), f"custom_data {key!r}: key and value must be strings (a non-empty key)")
        self._custom[key] = value

    # -- messages ---------------------------------------------------------------------------------

    def write(self, topic: str, timestamp_ns: int, data: bytes | memoryview) -> None:
        """Take one serialized message, unchanged, at bag time ``timestamp_ns``; flush if due.

        With ``reorder`` it is held until :meth:`release` passes its time.
        """
        if topic not in self._topics or self._closed:
            self._check_open()
            raise BagError(str(self.path), f"topic {topic} was not added")
        self._stats[topic].count += 1  # counted when taken: a held message is the recorder's to write
        if self.reorder:
            self._held.append((timestamp_ns, topic, data))
        else:
            self._put(topic, timestamp_ns, data)
        self.flush_if_due()

    def release(self, before_ns: int | None = None) -> int:
        """Write the held messages older than ``before_ns`` (all if ``None``), sorted by bag time; return how many.

        The caller promises that no message older than ``before_ns`` will come any more.
        """
        held = self._held
        if not held:
            return 0
        if before_ns is None:
            ready, self._held = held, []
        else:
            ready = [m for m in held if m[0] < before_ns]
            if len(ready) < len(held):
                self._held = [m for m in held if m[0] >= before_ns]
            else:
                self._held = []
        ready.sort(key=_BAG_TIME)  # stable: equal times keep arrival order
        for timestamp_ns, topic, data in ready:
            self._put(topic, timestamp_ns, data)
        return len(ready)

    @property
    def held(self) -> int:
        """Messages taken but not written yet (waiting for :meth:`release`)."""
        return len(self._held)

    def _put(self, topic: str, timestamp_ns: int, data: bytes | memoryview) -> None:
        channel, _ = self._topics[topic]
        try:
            self._sink.write(channel, timestamp_ns, data)
        except _WRITE_ERRORS as exc:  # a full disk, a vanished folder: one line, not a traceback
            raise BagError(str(self.path), f"cannot write the bag: {_why(exc)}") from exc
        if timestamp_ns < self._last_written:
            self.late += 1
            if self._start is None or timestamp_ns < self._start:
                self._start = timestamp_ns
        else:
            self._last_written = timestamp_ns
        if self._start is None:
            self._start = timestamp_ns
        stats = self._stats[topic]
        if stats.first_ns is None:
            stats.first_ns = timestamp_ns
        stats.last_ns = timestamp_ns
        self._pending += 1

    def flush_if_due(self) -> bool:
        """Flush when messages are pending and ``flush_interval`` has passed; return whether it did."""
        if self._pending and self.flush_interval is not None and \
                self._clock() - self._last_flush >= self.flush_interval:
            self.flush()
            return True
        return False

    def flush(self, fsync: bool = False) -> None:
        """Make everything written so far survive a killed process (and, with ``fsync``, a crash).

        MCAP: ends the open chunk (with its message indexes) and flushes the file; sqlite3: commits.
        Held messages (``reorder``) are not written by a flush: :meth:`release` writes them.
        """
        self._check_open()
        try:
            self._sink.flush()
            fd = self._sink.fileno()
            if fsync and fd is not None:
                os.fsync(fd)
        except _WRITE_ERRORS as exc:
            raise BagError(str(self.path), f"cannot write the bag: {_why(exc)}") from exc
        self._pending = 0
        self._last_flush = self._clock()

    # -- state ------------------------------------------------------------------------------------

    @property
    def counts(self) -> dict[str, int]:
        """Messages taken per topic (every added topic, zero included): written, or held to be
        written by :meth:`release` or :meth:`close` (see :attr:`held`)."""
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
        """Write what is held, finalise the bag (MCAP summary and footer, ``metadata.yaml``); return the counts.

        Calling it again does nothing.
        """
        if not self._closed:
            self.release()
            self._closed = True
            topics = [WrittenTopic(spec, self._stats[name].count) for name, (_, spec) in self._topics.items()]
            end = self._last_written if self._start is not None else None  # the latest time written
            doc = metadata_document(self.storage, self._sink.path.name, topics, self._start, end, self._custom)
            try:
                self._sink.close(dump_metadata(doc["rosbag2_bagfile_information"]))
                tmp = self.path / "metadata.yaml.tmp"
                tmp.write_text(dump_metadata(doc))
                tmp.replace(self.path / "metadata.yaml")
            except _WRITE_ERRORS as exc:
                raise BagError(str(self.path), f"cannot finalise the bag: {_why(exc)}") from exc
        return self.counts

    def _check_open(self) -> None:
        if self._closed:
            raise BagError(str(self.path), "the bag is closed")

    def __enter__(self) -> Self:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if exc is None:
            self.close()
            return
        with suppress(BagError):  # finalise what can be, but let the first error be the one reported
            self.close()
