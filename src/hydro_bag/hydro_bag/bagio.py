"""Open rosbag2 bags for reading: what rosbag2 writes (metadata versions 1-9, MCAP and sqlite3,
zstd file or message compression), what our recorder writes, and bags cut short.

:func:`open_bag` accepts a bag folder, or one storage file (``.mcap``, ``.db3``, or either with
``.zstd``), and returns a :class:`Bag`: its topics, its ``custom_data`` and its messages in
log-time order, as raw CDR bytes.

* ``metadata.yaml`` is parsed here, for every version rosbag2 has written; each storage file is
  read by a storage-level reader: a finalised MCAP file by rosbags' MCAP storage reader (the
  ``mcap`` library's seeking reader for a file rosbags does not take, e.g. another profile than
  ``ros2``), sqlite3 by rosbags' sqlite3 storage reader. rosbags' reader, not the ``mcap``
  library's, for the common case because it is faster: 409,000 against 117,000 messages/s in
  log-time order on a bag of 120,000 lockstep messages, in the same run (load average 9). A topic's
  messages are read from the storage it is in, whatever QoS the metadata lists for it: rosbag2
  writes equivalent profiles differently in the two places (:mod:`hydro_bag.bagqos`), which made
  rosbags' bag-level Reader drop such topics without a word.
* A bag cut short is still read, up to what its recorder had flushed, and ``Bag.truncation`` says
  what is missing (a :class:`TruncatedBagWarning` is issued too): an MCAP file without its summary
  and footer is read record by record (:mod:`hydro_bag.mcapscan`); a folder without
  ``metadata.yaml`` is read from its storage files; an sqlite3 file left inside a transaction is
  read from a copy rolled back to its last commit.
* Anything else raises a :class:`~hydro_common.errors.BagError` subclass with a message naming the
  bag and the problem: not there, not a bag, corrupt, unsupported, or (:meth:`Bag.require`)
  missing topics.
"""

from __future__ import annotations

import heapq
import shutil
import sqlite3
import struct
import tempfile
import warnings
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO, NamedTuple, Protocol, Self

import yaml
import zstandard
from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from rosbags.interfaces import ConnectionExtRosbag2, Qos
from rosbags.rosbag2 import ReaderError
from rosbags.rosbag2.storage_mcap import McapReader
from rosbags.rosbag2.storage_sqlite3 import Sqlite3Reader

from hydro_bag.bagqos import parse_profiles
from hydro_bag.mcapscan import McapScan, has_footer, iter_messages, scan_mcap
from hydro_common.errors import (
    BagError,
    CorruptBagError,
    MissingTopicsError,
    TruncatedBagError,
    TruncatedBagWarning,
)

#: Errors the storage libraries raise on a malformed file (turned into a :class:`CorruptBagError`).
_LIBRARY_ERRORS = (McapError, ReaderError, OSError, EOFError, KeyError, ValueError, IndexError, TypeError,
                   struct.error, UnicodeDecodeError, zstandard.ZstdError, sqlite3.Error, MemoryError)

#: Storage file suffixes by rosbag2 storage identifier.
STORAGE_SUFFIXES = {"mcap": ".mcap", "sqlite3": ".db3"}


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


class _Storage(Protocol):
    path: Path
    topics: dict[str, BagTopic]
    start_ns: int | None
    end_ns: int | None
    truncation: str | None

    def messages(self, topics: set[str], start: int | None, stop: int | None) -> Iterator[BagMessage]: ...

    def close(self) -> None: ...


def _reason(exc: BaseException) -> str:
    text = str(exc.args[0]) if exc.args and str(exc.args[0]) else type(exc).__name__
    return text.rstrip(".")


def _add_topic(topics: dict[str, BagTopic], topic: BagTopic) -> None:
    old = topics.get(topic.name)
    topics[topic.name] = topic if old is None else replace(old, count=old.count + topic.count)


class _McapStorage:
    """An MCAP file read with the ``mcap`` library: its summary if it has a footer, else record by record."""

    def __init__(self, path: Path, label: str, declared: int | None = None) -> None:
        self.path = path
        self.label = label
        self.declared = declared
        self.truncation: str | None = None
        self.scan: McapScan | None = None
        self.rosbags: McapReader | None = None
        self._file: BinaryIO | None = None
        self.topics: dict[str, BagTopic] = {}
        self.channels: dict[int, tuple[str, str]] = {}  # channel id -> (topic, type)
        try:
            if has_footer(path):
                self._open_indexed()
            else:
                self._open_scan()
        except BagError as exc:  # named by the file it read, which may be a decompressed copy
            self.close()
            raise type(exc)(label, f"{path.name}: {exc.message}") from exc
        except _LIBRARY_ERRORS as exc:
            self.close()
            raise CorruptBagError(label, f"{path.name} is not a readable MCAP file: {_reason(exc)}") from exc

    def _open_indexed(self) -> None:
        try:
            self._open_rosbags()
            return
        except ReaderError:  # not the ros2 profile, or an index rosbags does not take: the mcap library
            self.rosbags = None
        self._file = self.path.open("rb")
        self.reader = SeekingReader(self._file, record_size_limit=1 << 30)
        summary = self.reader.get_summary()
        if summary is None or summary.statistics is None:
            self._file.close()
            self._file = None
            self._open_scan("its summary has no statistics")
            return
        stats = summary.statistics
        self._register(summary.channels, summary.schemas, stats.channel_message_counts)
        count = stats.message_count
        self.start_ns: int | None = stats.message_start_time if count else None
        self.end_ns: int | None = stats.message_end_time if count else None

    def _open_rosbags(self) -> None:
        reader = McapReader(self.path)
        reader.open()
        self.rosbags = reader
        self.connections = list(reader.connections)
        for conn in self.connections:
            ext = conn.ext
            qos = tuple(ext.offered_qos_profiles) if isinstance(ext, ConnectionExtRosbag2) else ()
            fmt = ext.serialization_format if isinstance(ext, ConnectionExtRosbag2) else "cdr"
            _add_topic(self.topics, BagTopic(conn.topic, conn.msgtype, conn.msgcount, qos, conn.msgdef.data,
                                             conn.digest, fmt))
        meta = reader.metadata
        count = meta.message_count
        self.start_ns = meta.start_time if count else None
        self.end_ns = meta.end_time - 1 if count else None

    def _open_scan(self, why: str = "") -> None:
        scan = scan_mcap(self.path)
        self.scan = scan
        self._register(scan.channels, scan.schemas, scan.counts)
        self.start_ns, self.end_ns = scan.start_time, scan.end_time
        if why:
            return  # complete but without statistics: read record by record, nothing is missing
        span = ""
        if scan.start_time is not None and scan.end_time is not None:
            span = f", {1e-9 * (scan.end_time - scan.start_time):.3f} s"
        of = f" of the {self.declared} its metadata lists" if self.declared is not None else ""
        self.truncation = (f"{self.path.name} has no summary and footer (its recorder did not finalise it): "
                           f"read {scan.message_count} messages{of}{span} ({scan.stop_reason or 'no footer'})")

    def _register(self, channels: dict[int, Any], schemas: dict[int, Any], counts: dict[int, int]) -> None:
        for cid, ch in channels.items():
            schema = schemas.get(ch.schema_id)
            msgtype = schema.name if schema is not None else ""
            self.channels[cid] = (ch.topic, msgtype)
            msgdef = schema.data.decode(errors="replace") if schema is not None else ""
            meta = ch.metadata or {}
            _add_topic(self.topics, BagTopic(ch.topic, msgtype, int(counts.get(cid, 0)),
                                             parse_profiles(meta.get("offered_qos_profiles", "")), msgdef,
                                             meta.get("topic_type_hash", ""), ch.message_encoding))

    def messages(self, topics: set[str], start: int | None, stop: int | None) -> Iterator[BagMessage]:
        if self.rosbags is not None:
            yield from self._rosbags_messages(topics, start, stop)
            return
        ids = [cid for cid, (topic, _) in self.channels.items() if topic in topics]
        if not ids:
            return
        try:
            if self.scan is not None:
                for cid, t, data in iter_messages(self.scan, ids, start, stop):
                    topic, msgtype = self.channels[cid]
                    yield BagMessage(topic, msgtype, t, data)
                return
            wanted = sorted({self.channels[cid][0] for cid in ids})
            for _, channel, msg in self.reader.iter_messages(topics=wanted, starting_at=start, ending_before=stop,
                                                             log_time_order=True):
                topic, msgtype = self.channels[channel.id]
                yield BagMessage(topic, msgtype, msg.log_time, msg.data)
        except _LIBRARY_ERRORS as exc:
            raise CorruptBagError(self.label, f"{self.path.name}: corrupt message data: {_reason(exc)}") from exc

    def _rosbags_messages(self, topics: set[str], start: int | None, stop: int | None) -> Iterator[BagMessage]:
        assert self.rosbags is not None
        conns = [c for c in self.connections if c.topic in topics]
        if not conns:
            return
        try:
            for conn, timestamp, data in self.rosbags.messages(conns, start, stop):
                yield BagMessage(conn.topic, conn.msgtype, timestamp, bytes(data))
        except _LIBRARY_ERRORS as exc:
            raise CorruptBagError(self.label, f"{self.path.name}: corrupt message data: {_reason(exc)}") from exc

    def close(self) -> None:
        if self.rosbags is not None and self.rosbags.bio is not None:
            self.rosbags.close()
        if self._file is not None:
            self._file.close()
            self._file = None


class _SqliteStorage:
    """An sqlite3 file read with rosbags' sqlite3 storage reader (a hot journal rolled back on a copy)."""

    def __init__(self, path: Path, label: str) -> None:
        self.path = path
        self.label = label
        readable, self._tmp, note = _recover_sqlite(path)
        self.truncation: str | None = (f"{path.name} was left inside a transaction (its recorder did not "
                                       f"finalise it){note}") if note else None
        try:
            self.reader = Sqlite3Reader(readable)
            self.reader.open()
        except _LIBRARY_ERRORS as exc:
            self.close()
            raise CorruptBagError(label, f"{path.name} is not a readable rosbag2 sqlite3 file: {_reason(exc)}") \
                from exc
        except Exception as exc:  # apsw raises its own classes, not sqlite3's
            self.close()
            raise CorruptBagError(label, f"{path.name} is not a readable rosbag2 sqlite3 file: {_reason(exc)}") \
                from exc
        self.topics: dict[str, BagTopic] = {}
        self.connections = list(self.reader.connections)
        for conn in self.connections:
            ext = conn.ext
            qos = tuple(ext.offered_qos_profiles) if isinstance(ext, ConnectionExtRosbag2) else ()
            fmt = ext.serialization_format if isinstance(ext, ConnectionExtRosbag2) else "cdr"
            _add_topic(self.topics, BagTopic(conn.topic, conn.msgtype, conn.msgcount, qos, conn.msgdef.data,
                                             conn.digest, fmt))
        meta = self.reader.metadata
        count = meta.message_count
        self.start_ns: int | None = meta.start_time if count else None
        self.end_ns: int | None = meta.end_time - 1 if count else None

    def messages(self, topics: set[str], start: int | None, stop: int | None) -> Iterator[BagMessage]:
        conns = [c for c in self.connections if c.topic in topics]
        if not conns:
            return
        try:
            for conn, timestamp, data in self.reader.messages(conns, start=start, stop=stop):
                yield BagMessage(conn.topic, conn.msgtype, timestamp, bytes(data))
        except Exception as exc:  # apsw's errors and the reader's
            raise CorruptBagError(self.label, f"{self.path.name}: corrupt message data: {_reason(exc)}") from exc

    def close(self) -> None:
        reader = getattr(self, "reader", None)
        if reader is not None and reader.dbconn is not None:
            reader.close()
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None


def _recover_sqlite(path: Path) -> tuple[Path, tempfile.TemporaryDirectory[str] | None, str]:
    """A readable copy of an sqlite3 file left inside a transaction (its hot journal rolled back)."""
    journal = path.with_name(path.name + "-journal")
    if not journal.exists() or journal.stat().st_size == 0:
        return path, None, ""
    tmp = tempfile.TemporaryDirectory(prefix="hydro-bag-")
    copy = Path(tmp.name) / path.name
    shutil.copy2(path, copy)
    shutil.copy2(journal, copy.with_name(journal.name))
    try:
        conn = sqlite3.connect(copy)
        conn.execute("SELECT count(*) FROM sqlite_master").fetchone()  # rolls the hot journal back
        conn.close()
    except sqlite3.DatabaseError as exc:
        tmp.cleanup()
        raise CorruptBagError(str(path), f"cannot recover the interrupted sqlite3 transaction: {exc}") from exc
    return copy, tmp, "; its last, unfinished transaction was rolled back"


def _open_storage(path: Path, label: str, storage_id: str | None = None, declared: int | None = None) -> _Storage:
    """The storage reader of ``path``, by its suffix (or the metadata's ``storage_identifier``)."""
    suffix = path.suffix
    if suffix not in STORAGE_SUFFIXES.values() and storage_id in STORAGE_SUFFIXES:
        suffix = STORAGE_SUFFIXES[storage_id]
    if suffix == ".mcap":
        return _McapStorage(path, label, declared)
    if suffix == ".db3":
        return _SqliteStorage(path, label)
    raise CorruptBagError(label, f"{path.name} is not a rosbag2 storage file (expected .mcap or .db3"
                                 f"{', or storage mcap or sqlite3' if storage_id else ''})")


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


class Bag:
    """An open bag: ``topics``, ``custom_data``, ``truncation`` and :meth:`messages` in log-time order.

    ``truncation`` is ``None`` for a finalised bag, else a sentence saying what was cut short and
    what could still be read. Close it, or use it as a context manager.
    """

    def __init__(self, path: Path, storages: list[_Storage], info: BagInfo, truncation: str | None,
                 cleanup: tempfile.TemporaryDirectory[str] | None = None) -> None:
        self.path = path
        self.info = info
        self.truncation = truncation
        self._storages = storages
        self._cleanup = cleanup
        self._topics: dict[str, BagTopic] = {}
        for storage in storages:
            for topic in storage.topics.values():
                _add_topic(self._topics, topic)
        for name, declared in info.topics.items():  # the metadata's type and QoS where it has them
            have = self._topics.get(name)
            if have is None:
                self._topics[name] = replace(declared, count=0)
            else:
                self._topics[name] = replace(have, msgtype=declared.msgtype or have.msgtype,
                                             qos=declared.qos or have.qos, digest=declared.digest or have.digest)
        starts = [s.start_ns for s in storages if s.start_ns is not None]
        ends = [s.end_ns for s in storages if s.end_ns is not None]
        self._start = min(starts) if starts else None
        self._end = max(ends) if ends else None

    @property
    def storage(self) -> str:
        """The storage identifier: ``mcap`` or ``sqlite3``."""
        if self.info.storage_identifier:
            return self.info.storage_identifier
        suffix = self._storages[0].path.suffix if self._storages else ""
        return {v: k for k, v in STORAGE_SUFFIXES.items()}.get(suffix, suffix.lstrip("."))

    @property
    def custom_data(self) -> dict[str, str]:
        """``custom_data`` of ``metadata.yaml`` (empty without one)."""
        return self.info.custom_data

    @property
    def files(self) -> list[BagFile]:
        """The storage files read, in the bag's order."""
        return [BagFile(name, sum(t.count for t in s.topics.values()), s.start_ns, s.end_ns)
                for name, s in zip(self.info.files or [s.path.name for s in self._storages], self._storages,
                                   strict=False)]

    @property
    def topics(self) -> dict[str, BagTopic]:
        """Topics by resolved name (``/joint_states``)."""
        return self._topics

    @property
    def start_ns(self) -> int | None:
        """Bag time of the first readable message [ns] (``None`` if there is none)."""
        return self._start

    @property
    def end_ns(self) -> int | None:
        """Bag time of the last readable message [ns] (``None`` if there is none)."""
        return self._end

    @property
    def cut_short(self) -> bool:
        """Whether the bag was not finalised (see ``truncation``)."""
        return self.truncation is not None

    @property
    def message_count(self) -> int:
        """Messages that can be read."""
        return sum(t.count for t in self.topics.values())

    @property
    def name(self) -> str:
        """The bag's folder name (its storage file's stem for a lone file)."""
        return self.path.name if self.path.is_dir() else self.path.name.split(".")[0]

    def resolve(self, name: str) -> str | None:
        """The bag topic that ``name`` refers to: itself, ``/name``, or the one ``*/name`` if unique."""
        if name in self.topics:
            return name
        if not name.startswith("/"):
            if "/" + name in self.topics:
                return "/" + name
            matches = [t for t in self.topics if t.endswith("/" + name)]
            if len(matches) == 1:
                return matches[0]
        return None

    def require(self, names: Iterable[str]) -> dict[str, str]:
        """Map each of ``names`` to its bag topic; raise :class:`MissingTopicsError` naming the absent ones.

        A topic with no readable message counts as absent.
        """
        found: dict[str, str] = {}
        missing: list[str] = []
        for name in names:
            topic = self.resolve(name)
            if topic is None or self.topics[topic].count == 0:
                missing.append(name)
            else:
                found[name] = topic
        if missing:
            have = sorted(t for t, info in self.topics.items() if info.count)
            raise MissingTopicsError(str(self.path), missing, have)
        return found

    def messages(self, topics: Iterable[str] | None = None, start_ns: int | None = None,
                 stop_ns: int | None = None) -> Iterator[BagMessage]:
        """Messages of ``topics`` (bag topic names; all if ``None``) with ``start_ns <= t < stop_ns``.

        In log-time (bag-time) order across the storage files; equal times keep their recorded
        order. A bag whose metadata says ``compression_mode: message`` has each message
        decompressed here. Raises :class:`CorruptBagError` on data that cannot be read.
        """
        wanted = set(self.topics) if topics is None else set(topics)
        unknown = wanted - set(self.topics)
        if unknown:
            raise MissingTopicsError(str(self.path), sorted(unknown), sorted(self.topics))
        streams = [s.messages(wanted, start_ns, stop_ns) for s in self._storages]
        merged: Iterator[BagMessage] = streams[0] if len(streams) == 1 else \
            heapq.merge(*streams, key=lambda m: m.timestamp)
        if self.info.compression_mode != "message":
            return merged
        return self._decompressed(merged)

    def _decompressed(self, messages: Iterator[BagMessage]) -> Iterator[BagMessage]:
        dctx = zstandard.ZstdDecompressor()
        for msg in messages:
            try:
                data = dctx.decompressobj().decompress(msg.data)  # one frame per message
            except zstandard.ZstdError as exc:
                raise CorruptBagError(str(self.path), f"{msg.topic}: a message at bag time {msg.timestamp} ns does "
                                                      f"not decompress ({self.info.compression_format}): {exc}") \
                    from exc
            yield msg._replace(data=data)

    def close(self) -> None:
        """Release the storage files (and decompressed or recovered copies, if any were made)."""
        for storage in self._storages:
            storage.close()
        if self._cleanup is not None:
            self._cleanup.cleanup()
            self._cleanup = None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


def _text(value: Any, what: str, label: str) -> str:
    if value is None:
        return ""
    if not isinstance(value, (str, int, float)):
        raise CorruptBagError(label, f"metadata.yaml: {what} is not a string")
    return str(value)


def read_metadata(folder: Path) -> BagInfo | None:
    """Parse ``folder/metadata.yaml`` (``None`` if there is none); raise :class:`CorruptBagError` if malformed.

    Accepts every version rosbag2 writes (1-9): the QoS profiles as a YAML string (up to 8) or list
    (9), the type hash from version 7, ``files`` from 5, ``custom_data`` from 6, ``ros_distro`` from 8.
    """
    path = folder / "metadata.yaml"
    label = str(folder)
    if not path.exists():
        return None
    try:
        doc = yaml.safe_load(path.read_text())
    except UnicodeDecodeError as exc:
        raise CorruptBagError(label, f"metadata.yaml is not text (byte {exc.start} is not UTF-8): it is damaged or "
                              "not a rosbag2 metadata file; move it aside and the storage files are read "
                              "without it") from exc
    except (OSError, yaml.YAMLError) as exc:
        raise CorruptBagError(label, f"unreadable metadata.yaml: {_reason(exc)}") from exc
    info = doc.get("rosbag2_bagfile_information") if isinstance(doc, dict) else None
    if not isinstance(info, dict):
        raise CorruptBagError(label, "metadata.yaml has no rosbag2_bagfile_information mapping")
    version = info.get("version")
    if not isinstance(version, int) or version < 1:
        raise CorruptBagError(label, f"metadata.yaml: version must be a positive integer, got {version!r}")
    files = info.get("relative_file_paths")
    if not isinstance(files, list) or not all(isinstance(f, str) and f for f in files):
        raise CorruptBagError(label, "metadata.yaml: relative_file_paths must be a list of file names")
    topics: dict[str, BagTopic] = {}
    entries = info.get("topics_with_message_count") or []
    if not isinstance(entries, list):
        raise CorruptBagError(label, "metadata.yaml: topics_with_message_count must be a list")
    for i, entry in enumerate(entries):
        meta = entry.get("topic_metadata") if isinstance(entry, dict) else None
        if not isinstance(meta, dict) or not isinstance(meta.get("name"), str) or not isinstance(meta.get("type"), str):
            raise CorruptBagError(label, f"metadata.yaml: topic entry {i + 1} has no topic_metadata name and type")
        count = entry.get("message_count", 0)
        topics[meta["name"]] = BagTopic(meta["name"], meta["type"], count if isinstance(count, int) else 0,
                                        parse_profiles(meta.get("offered_qos_profiles")), "",
                                        _text(meta.get("type_description_hash"), "type_description_hash", label),
                                        _text(meta.get("serialization_format"), "serialization_format", label)
                                        or "cdr")
    custom = info.get("custom_data") or {}
    count = info.get("message_count")
    return BagInfo(version, _text(info.get("storage_identifier"), "storage_identifier", label),
                   _text(info.get("ros_distro"), "ros_distro", label),
                   _text(info.get("compression_format"), "compression_format", label),
                   _text(info.get("compression_mode"), "compression_mode", label).lower(),
                   count if isinstance(count, int) else None, [str(f) for f in files], topics,
                   {str(k): str(v) for k, v in custom.items()} if isinstance(custom, dict) else {})


def _decompress_file(path: Path, tmp: Path, label: str) -> Path:
    """``path`` (a zstd-compressed storage file, as rosbag2's file compression writes it) decompressed into ``tmp``."""
    out = tmp / path.name.removesuffix(".zstd")
    try:
        with path.open("rb") as src, out.open("wb") as dst:
            dobj = zstandard.ZstdDecompressor().decompressobj()
            while chunk := src.read(1 << 20):
                dst.write(dobj.decompress(chunk))
    except (zstandard.ZstdError, OSError) as exc:
        raise CorruptBagError(label, f"{path.name} does not decompress as zstd: {_reason(exc)}") from exc
    if not dobj.eof:
        raise CorruptBagError(label, f"{path.name} does not decompress as zstd: it ends inside its zstd frame "
                                     "(cut short)")
    return out


def open_bag(path: str | Path, *, warn: bool = True) -> Bag:
    """Open the bag at ``path`` (a rosbag2 folder, or one storage file) for reading.

    A bag that was cut short opens with ``truncation`` set and, if ``warn``, a
    :class:`TruncatedBagWarning`. Raises :class:`BagError` (not there, not a bag),
    :class:`CorruptBagError` or :class:`TruncatedBagError` (cut short before anything was written).
    """
    path = Path(path)
    label = str(path)
    if not path.exists():
        raise BagError(label, "no such bag (the path does not exist)")
    bag = _open_file(path, label) if path.is_file() else _open_folder(path, label)
    if bag.truncation and warn:
        warnings.warn(f"{label}: {bag.truncation}", TruncatedBagWarning, stacklevel=2)
    return bag


def _open_file(path: Path, label: str) -> Bag:
    tmp = None
    try:
        target = path
        if path.name.endswith(".zstd"):
            tmp = tempfile.TemporaryDirectory(prefix="hydro-bag-")
            target = _decompress_file(path, Path(tmp.name), label)
        storage = _open_storage(target, label)
    except BaseException:
        if tmp is not None:
            tmp.cleanup()
        raise
    bag = Bag(path, [storage], BagInfo(files=[path.name]), storage.truncation, tmp)
    _check_readable(bag, label)
    return bag


def _check_readable(bag: Bag, label: str) -> None:
    if bag.truncation and bag.message_count == 0:
        bag.close()
        raise TruncatedBagError(label, f"{bag.truncation}; nothing to read")


def _open_folder(path: Path, label: str) -> Bag:
    info = read_metadata(path)
    notes: list[str] = []
    if info is None:
        files = sorted(p for p in path.iterdir() if p.suffix in (".mcap", ".db3"))
        if not files:
            raise BagError(label, "not a rosbag2 bag: no metadata.yaml and no .mcap or .db3 file")
        info = BagInfo(files=[f.name for f in files])
        notes.append("metadata.yaml is missing (the recorder did not finalise the bag)")
    else:
        files = [path / Path(p).name for p in info.files]
        missing = [f.name for f in files if not f.exists()]
        if missing:
            raise CorruptBagError(label, f"storage file(s) listed in metadata.yaml are missing: {', '.join(missing)}")
    mode = info.compression_mode if info.compression_mode not in ("none",) else ""
    info.compression_mode = mode
    if mode and mode not in ("file", "message"):
        raise CorruptBagError(label, f"unknown compression_mode {info.compression_mode!r} (expected file or message)")
    if mode and info.compression_format != "zstd":
        raise CorruptBagError(label, f"compression format {info.compression_format!r} is not supported "
                                     "(rosbag2 compresses with zstd)")
    tmp = tempfile.TemporaryDirectory(prefix="hydro-bag-") if mode == "file" else None
    storages: list[_Storage] = []
    try:
        for f in files:
            target = _decompress_file(f, Path(tmp.name), label) if tmp is not None and f.name.endswith(".zstd") else f
            declared = info.message_count if len(files) == 1 else None
            storages.append(_open_storage(target, label, info.storage_identifier or None, declared))
    except BaseException:
        for s in storages:
            s.close()
        if tmp is not None:
            tmp.cleanup()
        raise
    notes += [s.truncation for s in storages if s.truncation]
    bag = Bag(path, storages, info, "; ".join(notes) or None, tmp)
    _check_readable(bag, label)
    return bag
