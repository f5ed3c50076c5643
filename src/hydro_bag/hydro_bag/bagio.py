"""Open rosbag2 bags for reading with ``rosbags``: finalised, or cut short by a killed recorder.

:func:`open_bag` accepts a bag folder, or one ``.mcap`` / ``.db3`` storage file, and returns a
:class:`Bag`: its topics, its ``custom_data`` and its messages in time order, as raw CDR bytes.

* A finalised bag is read by the rosbags rosbag2 Reader.
* A bag cut short is still read, up to what its recorder had flushed, and ``Bag.truncation`` says
  what is missing (a :class:`TruncatedBagWarning` is issued too): an MCAP file without its summary
  and footer (killed recorder, or a file cut off) is read up to its last complete chunk
  (:mod:`hydro_bag.mcapscan`); a folder without ``metadata.yaml`` is read from its storage file;
  an sqlite3 file left inside a transaction is read from a copy rolled back to its last commit.
* Anything else raises a :class:`~hydro_common.errors.BagError` subclass with a message naming the
  bag and the problem: not there, not a bag, corrupt, or (:meth:`Bag.require`) missing topics.
"""

from __future__ import annotations

import shutil
import sqlite3
import tempfile
import warnings
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, Protocol, Self

import yaml
from rosbags.interfaces import Connection, ConnectionExtRosbag2, Qos
from rosbags.rosbag2 import Reader, ReaderError
from rosbags.rosbag2.metadata import parse_qos

from hydro_bag.mcapscan import McapScan, has_footer, iter_messages, scan_mcap
from hydro_common.errors import (
    BagError,
    CorruptBagError,
    MissingTopicsError,
    TruncatedBagError,
    TruncatedBagWarning,
)


@dataclass(frozen=True)
class BagTopic:
    """One topic of a bag: type, message count, offered QoS profiles, definition and RIHS01 hash."""

    name: str
    msgtype: str
    count: int
    qos: tuple[Qos, ...] = ()
    msgdef: str = ""
    digest: str = ""


@dataclass(frozen=True)
class BagMessage:
    """One message: topic, type, bag timestamp [ns] (receive time) and its serialized CDR bytes."""

    topic: str
    msgtype: str
    timestamp: int
    data: bytes


class _Source(Protocol):
    topics: dict[str, BagTopic]
    start_ns: int | None
    end_ns: int | None

    def messages(self, topics: set[str], start: int | None, stop: int | None) -> Iterator[BagMessage]: ...

    def close(self) -> None: ...


class _ReaderSource:
    """A storage the rosbags Reader opens (a finalised bag folder, MCAP or sqlite3 file)."""

    def __init__(self, path: Path, label: str) -> None:
        self.label = label
        try:
            self.reader = Reader(path)
            self.reader.open()
        except (ReaderError, OSError, KeyError, ValueError) as exc:
            raise CorruptBagError(label, f"not a readable rosbag2 bag: {_reason(exc)}") from exc
        conns: dict[str, list[Connection]] = {}
        for conn in self.reader.connections:
            conns.setdefault(conn.topic, []).append(conn)
        self.connections = conns
        self.topics = {}
        for topic, group in conns.items():
            first = group[0]
            qos = first.ext.offered_qos_profiles if isinstance(first.ext, ConnectionExtRosbag2) else []
            self.topics[topic] = BagTopic(topic, first.msgtype, sum(c.msgcount for c in group), tuple(qos),
                                          first.msgdef.data, first.digest)
        count = self.reader.message_count
        self.start_ns: int | None = self.reader.start_time if count else None
        self.end_ns: int | None = self.reader.end_time - 1 if count else None

    def messages(self, topics: set[str], start: int | None, stop: int | None) -> Iterator[BagMessage]:
        conns = [c for t in topics for c in self.connections.get(t, [])]
        if not conns:
            return
        try:
            for conn, timestamp, data in self.reader.messages(conns, start=start, stop=stop):
                yield BagMessage(conn.topic, conn.msgtype, timestamp, bytes(data))
        except (ReaderError, OSError, KeyError, ValueError) as exc:
            raise CorruptBagError(self.label, f"corrupt message data: {_reason(exc)}") from exc

    def close(self) -> None:
        if self.reader.is_open:
            self.reader.close()


class _ScanSource:
    """An MCAP file without its summary, read record by record up to its last complete chunk."""

    def __init__(self, scan: McapScan) -> None:
        self.scan = scan
        self.topics: dict[str, BagTopic] = {}
        self.channel_topic: dict[int, tuple[str, str]] = {}
        for cid, ch in scan.channels.items():
            self.channel_topic[cid] = (ch.topic, ch.msgtype)
            try:
                qos = tuple(parse_qos(ch.offered_qos_profiles)) if ch.offered_qos_profiles else ()
            except (ReaderError, KeyError, TypeError):
                qos = ()
            old = self.topics.get(ch.topic)
            count = scan.counts.get(cid, 0) + (old.count if old else 0)
            self.topics[ch.topic] = BagTopic(ch.topic, ch.msgtype, count, qos, ch.msgdef)
        self.start_ns: int | None = scan.start_time
        self.end_ns: int | None = scan.end_time

    def messages(self, topics: set[str], start: int | None, stop: int | None) -> Iterator[BagMessage]:
        ids = [cid for cid, (topic, _) in self.channel_topic.items() if topic in topics]
        if not ids:
            return
        try:
            for cid, timestamp, data in iter_messages(self.scan, ids, start, stop):
                topic, msgtype = self.channel_topic[cid]
                yield BagMessage(topic, msgtype, timestamp, data)
        except (ValueError, OSError) as exc:
            raise CorruptBagError(str(self.scan.path), f"corrupt chunk: {exc}") from exc

    def close(self) -> None:
        pass


def _reason(exc: BaseException) -> str:
    text = str(exc.args[0]) if exc.args else type(exc).__name__
    return text.rstrip(".")


class Bag:
    """An open bag: ``topics``, ``custom_data``, ``truncation`` and :meth:`messages` in time order.

    ``truncation`` is ``None`` for a finalised bag, else a sentence saying what was cut short and
    what could still be read. Close it, or use it as a context manager.
    """

    def __init__(self, path: Path, source: _Source, storage: str, custom_data: dict[str, str],
                 truncation: str | None, cleanup: tempfile.TemporaryDirectory[str] | None = None) -> None:
        self.path = path
        self.storage = storage
        self.custom_data = custom_data
        self.truncation = truncation
        self._source = source
        self._cleanup = cleanup

    @property
    def topics(self) -> dict[str, BagTopic]:
        """Topics by resolved name (``/joint_states``)."""
        return self._source.topics

    @property
    def start_ns(self) -> int | None:
        """Bag time of the first readable message [ns] (``None`` if there is none)."""
        return self._source.start_ns

    @property
    def end_ns(self) -> int | None:
        """Bag time of the last readable message [ns] (``None`` if there is none)."""
        return self._source.end_ns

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
        return self.path.name if self.path.is_dir() else self.path.stem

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

        In bag-time order; messages with equal times keep their recorded order.
        """
        wanted = set(self.topics) if topics is None else set(topics)
        unknown = wanted - set(self.topics)
        if unknown:
            raise MissingTopicsError(str(self.path), sorted(unknown), sorted(self.topics))
        return self._source.messages(wanted, start_ns, stop_ns)

    def close(self) -> None:
        """Release the storage files (and a recovery copy, if one was made)."""
        self._source.close()
        if self._cleanup is not None:
            self._cleanup.cleanup()
            self._cleanup = None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


def _read_metadata(folder: Path) -> dict[str, Any] | None:
    path = folder / "metadata.yaml"
    if not path.exists():
        return None
    try:
        doc = yaml.safe_load(path.read_text())
        info = doc["rosbag2_bagfile_information"]
    except (OSError, yaml.YAMLError, KeyError, TypeError) as exc:
        raise CorruptBagError(str(folder), f"unreadable metadata.yaml: {_reason(exc)}") from exc
    if not isinstance(info, dict):
        raise CorruptBagError(str(folder), "metadata.yaml has no rosbag2_bagfile_information mapping")
    return info


def _custom_data(info: dict[str, Any] | None) -> dict[str, str]:
    data = (info or {}).get("custom_data") or {}
    return {str(k): str(v) for k, v in data.items()} if isinstance(data, dict) else {}


def _storage_files(folder: Path, info: dict[str, Any] | None) -> list[Path]:
    if info is not None and isinstance(info.get("relative_file_paths"), list):
        return [folder / Path(str(p)).name for p in info["relative_file_paths"]]
    return sorted(p for p in folder.iterdir() if p.suffix in (".mcap", ".db3"))


def _open_mcap_scan(path: Path, label: str, why: str) -> _ScanSource:
    scan = scan_mcap(path)
    if scan.message_count == 0:
        raise TruncatedBagError(label, f"{why}, and no complete chunk was written before it was cut short "
                                       f"({scan.stop_reason}); nothing to read")
    return _ScanSource(scan)


def _scan_note(source: _ScanSource, why: str, declared: int | None) -> str:
    scan = source.scan
    span = ""
    if scan.start_time is not None and scan.end_time is not None:
        span = f", {1e-9 * (scan.end_time - scan.start_time):.3f} s"
    of = f" of the {declared} its metadata lists" if declared is not None else ""
    return (f"{why}: read {scan.message_count} messages{of} in {scan.chunk_count} complete chunk(s){span} "
            f"({scan.stop_reason})")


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


def _open_storage_file(path: Path, label: str, why: str | None, declared: int | None,
                       custom: dict[str, str]) -> Bag:
    """A bag from one storage file; ``why`` says why the folder's metadata cannot be used, if so."""
    folder = path.parent
    if path.suffix == ".mcap":
        where = folder if why else path
        if has_footer(path):
            note = f"{why}; read the MCAP file's own index" if why else None
            return Bag(where, _ReaderSource(path, label), "mcap", custom, note)
        what = why or "the MCAP file has no summary and footer (its recorder did not finalise it)"
        scan_source = _open_mcap_scan(path, label, what)
        return Bag(where, scan_source, "mcap", custom, _scan_note(scan_source, what, declared))
    if path.suffix == ".db3":
        readable, tmp, note = _recover_sqlite(path)
        try:
            source: _Source = _ReaderSource(readable, label)
        except BagError:
            if tmp is not None:
                tmp.cleanup()
            raise
        truncation = f"{why}: read {sum(t.count for t in source.topics.values())} committed messages{note}" \
            if why else (note.lstrip("; ") or None)
        return Bag(folder if why else path, source, "sqlite3", custom, truncation, tmp)
    suffix = path.suffix or "no suffix"
    raise CorruptBagError(label, f"not a rosbag2 storage file (expected .mcap or .db3, got {suffix})")


def open_bag(path: str | Path, *, warn: bool = True) -> Bag:
    """Open the bag at ``path`` (a rosbag2 folder, or a ``.mcap`` / ``.db3`` file) for reading.

    A bag that was cut short opens with ``truncation`` set and, if ``warn``, a
    :class:`TruncatedBagWarning`. Raises :class:`BagError` (not there, not a bag),
    :class:`CorruptBagError` or :class:`TruncatedBagError` (cut short before anything was written).
    """
    path = Path(path)
    label = str(path)
    if not path.exists():
        raise BagError(label, "no such bag (the path does not exist)")
    bag = _open_storage_file(path, label, None, None, {}) if path.is_file() else _open_folder(path, label)
    if bag.truncation and warn:
        warnings.warn(f"{label}: {bag.truncation}", TruncatedBagWarning, stacklevel=2)
    return bag


def _open_folder(path: Path, label: str) -> Bag:
    info = _read_metadata(path)
    files = _storage_files(path, info)
    custom = _custom_data(info)
    if info is None:
        if not files:
            raise BagError(label, "not a rosbag2 bag: no metadata.yaml and no .mcap or .db3 file")
        if len(files) > 1:
            raise CorruptBagError(label, f"no metadata.yaml to order its {len(files)} storage files")
        return _open_storage_file(files[0], label, "metadata.yaml is missing (the recorder did not finalise "
                                                   "the bag)", None, custom)
    missing = [f.name for f in files if not f.exists()]
    if missing:
        raise CorruptBagError(label, f"storage file(s) listed in metadata.yaml are missing: {', '.join(missing)}")
    declared = info.get("message_count") if isinstance(info.get("message_count"), int) else None
    mcaps = [f for f in files if f.suffix == ".mcap"]
    if len(files) == 1 and mcaps and not has_footer(mcaps[0]):
        what = "the MCAP file is cut short (no summary and footer)"
        source = _open_mcap_scan(mcaps[0], label, what)
        return Bag(path, source, "mcap", custom, _scan_note(source, what, declared))
    storage = str(info.get("storage_identifier", ""))
    return Bag(path, _ReaderSource(path, label), storage, custom, None)
