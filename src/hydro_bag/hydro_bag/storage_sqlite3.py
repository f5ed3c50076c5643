"""Read one sqlite3 storage file, rolling back a transaction its recorder left open."""

from __future__ import annotations

import shutil
import sqlite3
import tempfile
from collections.abc import Iterator
from pathlib import Path

from rosbags.rosbag2.storage_sqlite3 import Sqlite3Reader

from hydro_bag.bagerrors import LIBRARY_ERRORS, reason
from hydro_bag.bagrecords import BagMessage, BagTopic, connection_topic, merge_topic
from hydro_common.errors import CorruptBagError

__all__ = ["Sqlite3Storage", "recover_sqlite"]


class Sqlite3Storage:
    """An sqlite3 file read with rosbags' sqlite3 storage reader (a hot journal rolled back on a copy).

    Args:
        path: The storage file.
        label: The bag, as error messages name it.
        declared: The number of messages the bag's metadata lists (unused: sqlite3 counts its own).

    Raises:
        CorruptBagError: The file is not a readable rosbag2 sqlite3 file, or its journal cannot be
            rolled back.
    """

    def __init__(self, path: Path, label: str, declared: int | None = None) -> None:
        self.path = path
        self.label = label
        readable, self._tmp, note = recover_sqlite(path)
        self.truncation: str | None = (f"{path.name} was left inside a transaction (its recorder did not "
                                       f"finalise it){note}") if note else None
        try:
            self.reader = Sqlite3Reader(readable)
            self.reader.open()
        except LIBRARY_ERRORS as exc:
            self.close()
            raise CorruptBagError(label, f"{path.name} is not a readable rosbag2 sqlite3 file: {reason(exc)}") \
                from exc
        except Exception as exc:  # apsw raises its own classes, not sqlite3's
            self.close()
            raise CorruptBagError(label, f"{path.name} is not a readable rosbag2 sqlite3 file: {reason(exc)}") \
                from exc
        self.topics: dict[str, BagTopic] = {}
        self.connections = list(self.reader.connections)
        for conn in self.connections:
            merge_topic(self.topics, connection_topic(conn))
        meta = self.reader.metadata
        count = meta.message_count
        self.start_ns: int | None = meta.start_time if count else None
        self.end_ns: int | None = meta.end_time - 1 if count else None

    def messages(self, topics: set[str], start: int | None, stop: int | None) -> Iterator[BagMessage]:
        """:meth:`StorageReader.messages <hydro_bag.bagstorage.StorageReader.messages>`."""
        conns = [c for c in self.connections if c.topic in topics]
        if not conns:
            return
        try:
            for conn, timestamp, data in self.reader.messages(conns, start=start, stop=stop):
                yield BagMessage(conn.topic, conn.msgtype, timestamp, bytes(data))
        except Exception as exc:  # apsw's errors and the reader's
            raise CorruptBagError(self.label, f"{self.path.name}: corrupt message data: {reason(exc)}") from exc

    def close(self) -> None:
        """Close the file and remove a rolled-back copy (idempotent)."""
        reader = getattr(self, "reader", None)
        if reader is not None and reader.dbconn is not None:
            reader.close()
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None


def recover_sqlite(path: Path) -> tuple[Path, tempfile.TemporaryDirectory[str] | None, str]:
    """A readable copy of an sqlite3 file left inside a transaction (its hot journal rolled back).

    Args:
        path: The storage file.

    Returns:
        The file to read (``path`` itself without a hot journal), the folder of the copy to remove
        when done (or ``None``), and a note for the truncation message (``""`` if nothing was rolled back).

    Raises:
        CorruptBagError: The journal cannot be rolled back.
    """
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
