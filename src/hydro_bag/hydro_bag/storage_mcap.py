"""Read one MCAP storage file: by its summary if it has a footer, else record by record."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any, BinaryIO

from mcap.reader import SeekingReader
from rosbags.rosbag2 import ReaderError
from rosbags.rosbag2.storage_mcap import McapReader

from hydro_bag.bagerrors import LIBRARY_ERRORS, reason
from hydro_bag.bagqos import parse_profiles
from hydro_bag.bagrecords import BagMessage, BagTopic, connection_topic, merge_topic
from hydro_bag.mcapscan import McapScan, has_footer, iter_messages, scan_mcap
from hydro_common.errors import BagError, CorruptBagError

__all__ = ["McapStorage"]


class McapStorage:
    """An MCAP file: a finalised one read by rosbags' MCAP storage reader, else by the ``mcap`` library.

    rosbags' reader, not the ``mcap`` library's, for the common case because it is faster: 409,000
    against 117,000 messages/s in log-time order on a bag of 120,000 lockstep messages, in the same
    run (load average 9). The ``mcap`` library's seeking reader takes a file rosbags does not take
    (e.g. another profile than ``ros2``). A file without its summary and footer (its recorder did
    not finalise it) is read record by record (:mod:`hydro_bag.mcapscan`) and ``truncation`` says
    what was read.

    Args:
        path: The storage file.
        label: The bag, as error messages name it.
        declared: The number of messages the bag's metadata lists, if it is this file's.

    Raises:
        CorruptBagError: The file is not a readable MCAP file.
        BagError: Another of the errors a storage file raises, named by the file.
    """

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
        except LIBRARY_ERRORS as exc:
            self.close()
            raise CorruptBagError(label, f"{path.name} is not a readable MCAP file: {reason(exc)}") from exc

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
            merge_topic(self.topics, connection_topic(conn))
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
            merge_topic(self.topics, BagTopic(ch.topic, msgtype, int(counts.get(cid, 0)),
                                              parse_profiles(meta.get("offered_qos_profiles", "")), msgdef,
                                              meta.get("topic_type_hash", ""), ch.message_encoding))

    def messages(self, topics: set[str], start: int | None, stop: int | None) -> Iterator[BagMessage]:
        """:meth:`StorageReader.messages <hydro_bag.bagstorage.StorageReader.messages>`."""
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
        except LIBRARY_ERRORS as exc:
            raise CorruptBagError(self.label, f"{self.path.name}: corrupt message data: {reason(exc)}") from exc

    def _rosbags_messages(self, topics: set[str], start: int | None, stop: int | None) -> Iterator[BagMessage]:
        assert self.rosbags is not None
        conns = [c for c in self.connections if c.topic in topics]
        if not conns:
            return
        try:
            for conn, timestamp, data in self.rosbags.messages(conns, start, stop):
                yield BagMessage(conn.topic, conn.msgtype, timestamp, bytes(data))
        except LIBRARY_ERRORS as exc:
            raise CorruptBagError(self.label, f"{self.path.name}: corrupt message data: {reason(exc)}") from exc

    def close(self) -> None:
        """Close the file (idempotent)."""
        if self.rosbags is not None and self.rosbags.bio is not None:
            self.rosbags.close()
        if self._file is not None:
            self._file.close()
            self._file = None
