"""The storage readers of a bag, one per storage plugin, behind one protocol."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Protocol

from hydro_bag.bagrecords import BagMessage, BagTopic
from hydro_bag.storage_mcap import McapStorage
from hydro_bag.storage_sqlite3 import Sqlite3Storage
from hydro_common.errors import CorruptBagError

__all__ = ["STORAGE_READERS", "STORAGE_SUFFIXES", "StorageReader", "open_storage"]


class StorageReader(Protocol):
    """One storage file, open for reading.

    A topic's messages are read from the storage file, whatever QoS the metadata lists for it:
    rosbag2 writes equivalent profiles differently in the two places (:mod:`hydro_bag.bagqos`),
    which made rosbags' bag-level Reader drop such topics without a word.
    """

    #: The file read (a decompressed copy for a compressed file).
    path: Path
    #: Its topics by name, with the counts of this file.
    topics: dict[str, BagTopic]
    #: Bag time of its first and last message [ns] (``None`` without messages).
    start_ns: int | None
    end_ns: int | None
    #: ``None`` for a finalised file, else what was cut short and what could still be read.
    truncation: str | None

    def messages(self, topics: set[str], start: int | None, stop: int | None) -> Iterator[BagMessage]:
        """Messages of ``topics`` with ``start <= t < stop``, in log-time order.

        Args:
            topics: Topic names; a name the file does not have is ignored.
            start: The first bag time [ns] (``None``: from the start).
            stop: The bag time [ns] to stop before (``None``: to the end).

        Raises:
            CorruptBagError: Message data cannot be read.
        """
        ...

    def close(self) -> None:
        """Release the file."""
        ...


#: How a storage reader is made: the file, the bag as error messages name it, and the number of
#: messages the metadata lists if it is this file's.
StorageFactory = Callable[[Path, str, int | None], StorageReader]

#: The storage readers by rosbag2 storage identifier.
STORAGE_READERS: dict[str, StorageFactory] = {"mcap": McapStorage, "sqlite3": Sqlite3Storage}

#: Storage file suffixes by rosbag2 storage identifier.
STORAGE_SUFFIXES: dict[str, str] = {"mcap": ".mcap", "sqlite3": ".db3"}


def open_storage(path: Path, label: str, storage_id: str | None = None, declared: int | None = None) -> StorageReader:
    """The storage reader of ``path``, by its suffix (or the metadata's ``storage_identifier``).

    Args:
        path: The storage file (decompressed).
        label: The bag, as error messages name it.
        storage_id: The metadata's ``storage_identifier``, for a file whose suffix says nothing.
        declared: The number of messages the metadata lists, if it is this file's.

    Raises:
        CorruptBagError: Neither the suffix nor ``storage_id`` names a storage plugin, or the file
            does not read.
    """
    by_suffix = {suffix: ident for ident, suffix in STORAGE_SUFFIXES.items()}
    ident = by_suffix.get(path.suffix)
    if ident is None and storage_id in STORAGE_SUFFIXES:
        ident = storage_id
    factory = STORAGE_READERS.get(ident) if ident is not None else None
    if factory is None:
        raise CorruptBagError(label, f"{path.name} is not a rosbag2 storage file (expected .mcap or .db3"
                                     f"{', or storage mcap or sqlite3' if storage_id else ''})")
    return factory(path, label, declared)
