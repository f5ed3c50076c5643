"""Open rosbag2 bags for reading: a folder or one storage file, finalised or cut short."""

from __future__ import annotations

import heapq
import tempfile
import warnings
from collections.abc import Iterable, Iterator
from dataclasses import replace
from pathlib import Path
from types import TracebackType
from typing import Self

from hydro_bag.bagcompression import decompress_file, decompress_messages
from hydro_bag.bagmetadata import read_metadata
from hydro_bag.bagrecords import BagFile, BagInfo, BagMessage, BagTopic, merge_topic
from hydro_bag.bagstorage import STORAGE_SUFFIXES, StorageReader, open_storage
from hydro_common.errors import (
    BagError,
    CorruptBagError,
    MissingTopicsError,
    TruncatedBagError,
    TruncatedBagWarning,
)

__all__ = ["STORAGE_SUFFIXES", "Bag", "BagFile", "BagInfo", "BagMessage", "BagTopic", "open_bag", "read_metadata"]


class Bag:
    """An open bag: ``topics``, ``custom_data``, ``truncation`` and :meth:`messages` in log-time order.

    ``truncation`` is ``None`` for a finalised bag, else a sentence saying what was cut short and
    what could still be read. Close it, or use it as a context manager.
    """

    def __init__(self, path: Path, storages: list[StorageReader], info: BagInfo, truncation: str | None,
                 cleanup: tempfile.TemporaryDirectory[str] | None = None) -> None:
        self.path = path
        self.info = info
        self.truncation = truncation
        self._storages = storages
        self._cleanup = cleanup
        self._topics: dict[str, BagTopic] = {}
        for storage in storages:
            for topic in storage.topics.values():
                merge_topic(self._topics, topic)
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
        decompressed here.

        Args:
            topics: Bag topic names (all if ``None``).
            start_ns: The first bag time [ns] (``None``: from the start).
            stop_ns: The bag time [ns] to stop before (``None``: to the end).

        Raises:
            MissingTopicsError: A topic of ``topics`` is not in the bag.
            CorruptBagError: Data cannot be read (while iterating).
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
        return decompress_messages(merged, str(self.path), self.info.compression_format)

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


def open_bag(path: str | Path, *, warn: bool = True) -> Bag:
    """Open the bag at ``path`` (a rosbag2 folder, or one storage file) for reading.

    What rosbag2 writes (metadata versions 1-9, MCAP and sqlite3, zstd file or message
    compression), what our recorder writes, and bags cut short: ``metadata.yaml`` is parsed by
    :func:`~hydro_bag.bagmetadata.read_metadata`, each storage file is read by its storage reader
    (:mod:`hydro_bag.bagstorage`). A bag cut short is still read, up to what its recorder had
    flushed, and opens with ``truncation`` saying what is missing: an MCAP file without its summary
    and footer is read record by record; a folder without ``metadata.yaml`` is read from its
    storage files; an sqlite3 file left inside a transaction is read from a copy rolled back to its
    last commit.

    Args:
        path: A bag folder, or one storage file (``.mcap``, ``.db3``, or either with ``.zstd``).
        warn: Issue a :class:`TruncatedBagWarning` for a bag cut short.

    Raises:
        BagError: The path does not exist, or is not a bag.
        CorruptBagError: A file of the bag is corrupt, missing or of an unsupported compression.
        TruncatedBagError: The bag was cut short before anything was written.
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
            target = decompress_file(path, Path(tmp.name), label)
        storage = open_storage(target, label)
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
    storages: list[StorageReader] = []
    try:
        for f in files:
            target = decompress_file(f, Path(tmp.name), label) if tmp is not None and f.name.endswith(".zstd") else f
            declared = info.message_count if len(files) == 1 else None
            storages.append(open_storage(target, label, info.storage_identifier or None, declared))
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
