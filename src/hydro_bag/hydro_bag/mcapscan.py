"""Read an MCAP file that was cut short (no summary, no footer) with the ``mcap`` library's StreamReader.

A recorder killed before it closed its bag leaves the data section only: the header, then chunks
(each holding schemas, channels and messages, followed by their message indexes), and possibly a
partial record at the end. The summary and footer the seeking readers need are missing.
:func:`scan_mcap` reads the file record by record with :class:`mcap.stream_reader.StreamReader`
and keeps everything up to the first record that is cut off; :func:`iter_messages` reads the same
records again and yields the messages in log-time order.

Why StreamReader, not a repair: the other way to read such a file is to append what is missing
(data end, summary with schemas, channels, statistics and chunk indexes, footer), after which every
standard reader takes it. ``benchmarks/bench_cut_short.py --size-mb 20 --repeats 5`` measures both
on a 23 MB bag of the stack's lockstep messages cut at 90 % (103,306 readable messages; medians,
2 cores shared with other work, load average 7.8-10.1):

============================================================  =======
StreamReader, in place: scan, then read every message          3.28 s
repair: copy the file, scan it, append the summary and footer  1.58 s
then read every message: mcap's SeekingReader                  3.68 s
then read every message: rosbags' storage-level McapReader     1.04 s
============================================================  =======

Repairing and reading with the faster reader takes 2.63 s, 0.80 of reading in place. The tools
still read in place: a repair must not touch the bag (it is the evidence of the crash, may be on
read-only media, or shared), so it would go to a copy, made again on every open, which needs free
space as large as the bag; the in-place read writes nothing, and a cut-short bag is the rare case.
``mcap`` itself reads such a file the same way (``StreamReader``), which is why a killed
recorder's bag stays readable by the ``mcap`` library.
"""

from __future__ import annotations

import io
import struct
from collections.abc import Collection, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

from mcap.exceptions import EndOfFile, McapError
from mcap.records import Channel, DataEnd, Footer, Message, Schema
from mcap.stream_reader import StreamReader

from hydro_common.errors import CorruptBagError

MAGIC = b"\x89MCAP0\r\n"
_FOOTER_OPCODE = 0x02
_FOOTER_RECORD = 1 + 8 + 20  # opcode, length, summary start, summary offset start, summary crc

#: What a record cut off, or malformed, makes the StreamReader raise.
_STREAM_ERRORS = (EndOfFile, McapError, struct.error, ValueError, UnicodeDecodeError, MemoryError, OverflowError)


@dataclass
class McapScan:
    """What :func:`scan_mcap` found: channels and schemas by id, message counts per channel,
    first and last log time [ns], whether the messages are in log-time order in the file, and
    why the scan stopped before a footer (``stop_reason``; empty if it reached one)."""

    path: Path
    size: int
    channels: dict[int, Channel] = field(default_factory=dict)
    schemas: dict[int, Schema] = field(default_factory=dict)
    counts: dict[int, int] = field(default_factory=dict)
    start_time: int | None = None
    end_time: int | None = None
    in_order: bool = True
    complete: bool = False
    good_bytes: int = 0
    stop_reason: str = ""

    @property
    def message_count(self) -> int:
        """Messages in the readable part of the file."""
        return sum(self.counts.values())


def has_footer(path: str | Path) -> bool:
    """Whether ``path`` ends with an MCAP footer and magic (i.e. its writer finalised it)."""
    path = Path(path)
    with path.open("rb") as bio:
        size = bio.seek(0, 2)
        if size < 2 * len(MAGIC) + _FOOTER_RECORD:
            return False
        bio.seek(size - len(MAGIC) - _FOOTER_RECORD)
        tail = bio.read(len(MAGIC) + _FOOTER_RECORD)
    return tail[0] == _FOOTER_OPCODE and tail[-len(MAGIC):] == MAGIC


class BoundedReads:
    """A binary file whose ``read(n)`` never asks for more than what is left of the file.

    The ``mcap`` library reads a string or record of a length taken from the file with one
    ``read(length)``; a buffered file allocates ``length`` bytes first, so one corrupt length
    (2^31) allocated gigabytes for a file of kilobytes. Reading through this, a read allocates at
    most the bytes the file still holds. Not an ``io.RawIOBase``: the library would wrap that in a
    ``BufferedReader``, which allocates before it reads.
    """

    def __init__(self, bio: BinaryIO) -> None:
        self._bio = bio
        self._size = bio.seek(0, io.SEEK_END)
        bio.seek(0)

    def readable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def seek(self, offset: int, whence: int = io.SEEK_SET) -> int:
        return self._bio.seek(offset, whence)

    def tell(self) -> int:
        return self._bio.tell()

    def read(self, size: int | None = -1) -> bytes:
        left = max(0, self._size - self._bio.tell())
        return self._bio.read(left if size is None or size < 0 else min(size, left))

    def readinto(self, buffer: Any) -> int:
        data = self.read(len(buffer))
        buffer[:len(data)] = data
        return len(data)


def _records(bio: BinaryIO) -> Iterator[object]:
    # no record is larger than the file: a corrupt length must not make the reader allocate for it
    bounded = BoundedReads(bio)
    return StreamReader(bounded, record_size_limit=max(bounded._size, 1)).records  # type: ignore[arg-type]


def scan_mcap(path: str | Path) -> McapScan:
    """Read ``path`` from the start up to its footer, or to the first record that is cut off.

    Raises :class:`CorruptBagError` if it is not an MCAP file.
    """
    path = Path(path)
    try:
        bio: BinaryIO = path.open("rb")
    except OSError as exc:
        raise CorruptBagError(str(path), f"cannot open: {exc.strerror}") from exc
    with bio:
        size = bio.seek(0, 2)
        bio.seek(0)
        if bio.read(len(MAGIC)) != MAGIC:
            raise CorruptBagError(str(path), "not an MCAP file (bad magic)" if size else "the file is empty")
        bio.seek(0)
        scan = McapScan(path, size, good_bytes=len(MAGIC))
        last = -1
        try:
            for record in _records(bio):
                scan.good_bytes = bio.tell()
                if isinstance(record, Message):
                    cid = record.channel_id
                    scan.counts[cid] = scan.counts.get(cid, 0) + 1
                    t = record.log_time
                    if t < last:
                        scan.in_order = False
                    last = max(last, t)
                    scan.start_time = t if scan.start_time is None else min(scan.start_time, t)
                    scan.end_time = t if scan.end_time is None else max(scan.end_time, t)
                elif isinstance(record, Channel):
                    scan.channels[record.id] = record
                elif isinstance(record, Schema):
                    scan.schemas[record.id] = record
                elif isinstance(record, (DataEnd, Footer)):
                    scan.complete = isinstance(record, Footer)
            scan.complete = True
        except _STREAM_ERRORS as exc:
            scan.stop_reason = _stop_reason(bio, scan.good_bytes, size, exc)
        return scan


def _stop_reason(bio: BinaryIO, pos: int, size: int, exc: BaseException) -> str:
    """Why the stream stopped at ``pos``: the file ends inside the record there, or the record is malformed."""
    bio.seek(pos)
    head = bio.read(9)
    if len(head) == 0:
        return f"the file is cut short: it ends after {pos} bytes, without a footer"
    if len(head) < 9:
        return f"the file is cut short: a record header at byte {pos} of {size} is incomplete"
    opcode, length = head[0], struct.unpack_from("<Q", head, 1)[0]
    if opcode == 0 and length == 0:
        return f"the file is cut short: zeros from byte {pos} of {size} on"
    if pos + 9 + length > size:
        present = size - pos - 9
        return f"the file is cut short: the record at byte {pos} is cut off ({present} of {length} bytes present)"
    return f"malformed record (opcode 0x{opcode:02x}) at byte {pos}: {type(exc).__name__}: {exc}"


def iter_messages(scan: McapScan, channels: Collection[int] | None = None, start: int | None = None,
                  stop: int | None = None) -> Iterator[tuple[int, int, bytes]]:
    """Yield ``(channel id, log time [ns], data)`` of the scanned part, in log-time order.

    ``channels`` restricts to those ids; ``start``/``stop`` [ns] to ``start <= t < stop``. Equal
    times keep file order. A file written in log-time order (ours) is streamed; one that is not is
    sorted in memory (it holds the selected messages).
    """
    wanted = None if channels is None else set(channels)
    budget = scan.message_count
    found: list[tuple[int, int, bytes]] = []
    with scan.path.open("rb") as bio:
        try:
            for record in _records(bio):
                if not isinstance(record, Message):
                    continue
                if budget == 0:
                    break
                budget -= 1
                t = record.log_time
                if (wanted is not None and record.channel_id not in wanted) or \
                        (start is not None and t < start) or (stop is not None and t >= stop):
                    continue
                if scan.in_order:
                    yield record.channel_id, t, record.data
                else:
                    found.append((t, record.channel_id, record.data))
        except _STREAM_ERRORS:
            pass  # the scan stopped at the same record
    found.sort(key=lambda item: item[0])  # stable: equal times keep file order
    for t, cid, data in found:
        yield cid, t, data
