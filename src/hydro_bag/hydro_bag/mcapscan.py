"""Read an MCAP file that was cut short (no summary, no footer) up to its last complete record.

The rosbags MCAP reader needs the footer a finalised file ends with. A recorder killed before it
closed the bag leaves the data section only: the header, then chunks (each holding schemas,
channels and messages), possibly a partial record at the end. :func:`scan_mcap` walks the records
from the start, keeps every complete chunk and stops at the first incomplete one;
:func:`iter_messages` then yields the messages of those chunks in log-time order.
"""

from __future__ import annotations

import heapq
import struct
import sys
from binascii import crc32
from collections import defaultdict
from collections.abc import Collection, Iterator
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import BinaryIO

from hydro_common.errors import CorruptBagError

if sys.version_info >= (3, 14):  # pragma: no cover
    from compression import zstd
else:
    from backports import zstd

MAGIC = b"\x89MCAP0\r\n"

_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
_OP_DATA_END = 0x0F
_U16, _U32, _U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")
_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_CHUNK_HEAD = struct.Struct("<QQQI")  # start time, end time, uncompressed size, crc


@dataclass(frozen=True)
class McapChannel:
    """A channel of the file: topic, message type, encoding, definition and offered QoS (YAML)."""

    id: int
    topic: str
    msgtype: str
    message_encoding: str
    schema_encoding: str
    msgdef: str
    offered_qos_profiles: str


@dataclass(frozen=True)
class _Chunk:
    start: int  # message start and end time [ns]
    end: int
    offset: int  # file offset of the compressed records
    compressed_size: int
    uncompressed_size: int
    compression: str
    crc: int


@dataclass
class McapScan:
    """What :func:`scan_mcap` found: channels, complete chunks, message counts and where it stopped.

    ``complete`` is true when the file ends with a valid footer; ``data_end`` is the offset after
    the last complete record; ``stop_reason`` says why the scan stopped before the end, if it did.
    """

    path: Path
    size: int
    channels: dict[int, McapChannel] = field(default_factory=dict)
    counts: dict[int, int] = field(default_factory=lambda: defaultdict(int))
    start_time: int | None = None
    end_time: int | None = None
    complete: bool = False
    data_end: int = 0
    stop_reason: str = ""
    _chunks: list[_Chunk] = field(default_factory=list)
    _loose: list[tuple[int, int, int]] = field(default_factory=list)  # (log time, offset, size)

    @property
    def message_count(self) -> int:
        """Messages in the complete part of the file."""
        return sum(self.counts.values())

    @property
    def chunk_count(self) -> int:
        """Complete chunks found."""
        return len(self._chunks)


def has_footer(path: str | Path) -> bool:
    """Whether ``path`` ends with an MCAP footer and magic (i.e. its writer finalised it)."""
    path = Path(path)
    with path.open("rb") as bio:
        size = bio.seek(0, 2)
        if size < 8 + 37:
            return False
        bio.seek(size - 37)
        tail = bio.read(37)
    return tail[:1] == bytes([_OP_FOOTER]) and tail[-8:] == MAGIC


def _decompress(data: bytes, compression: str, size: int) -> bytes:
    if compression == "":
        raw = data
    elif compression == "zstd":
        raw = zstd.decompress(data)
    elif compression == "lz4":
        from lz4.frame import decompress as lz4_decompress  # type: ignore[import-untyped]

        raw = lz4_decompress(data)
    else:
        raise ValueError(f"unsupported chunk compression {compression!r}")
    if len(raw) != size:
        raise ValueError(f"chunk holds {len(raw)} bytes, its header says {size}")
    return raw


def _string(buf: BytesIO) -> str:
    (n,) = _U32.unpack(buf.read(4))
    data = buf.read(n)
    if len(data) != n:
        raise ValueError("string runs past its record")
    return data.decode()


def _channel_metadata(raw: bytes) -> dict[str, str]:
    buf = BytesIO(raw)
    out: dict[str, str] = {}
    while buf.tell() < len(raw):
        key = _string(buf)
        out[key] = _string(buf)
    return out


class _Scanner:
    def __init__(self, scan: McapScan) -> None:
        self.scan = scan
        self.schemas: dict[int, tuple[str, str, str]] = {}
        self.pending_channels: dict[int, tuple[int, str, str, dict[str, str]]] = {}

    def record(self, op: int, body: bytes, offset: int, in_chunk: bool) -> None:
        buf = BytesIO(body)
        if op == _OP_SCHEMA:
            (sid,) = _U16.unpack(buf.read(2))
            name, encoding = _string(buf), _string(buf)
            (n,) = _U32.unpack(buf.read(4))
            self.schemas[sid] = (name, encoding, buf.read(n).decode())
        elif op == _OP_CHANNEL:
            cid, sid = struct.unpack("<HH", buf.read(4))
            topic, encoding = _string(buf), _string(buf)
            (n,) = _U32.unpack(buf.read(4))
            meta = _channel_metadata(buf.read(n))
            name, schema_encoding, msgdef = self.schemas.get(sid, ("", "", ""))
            self.scan.channels[cid] = McapChannel(cid, topic, name, encoding, schema_encoding, msgdef,
                                                  meta.get("offered_qos_profiles", ""))
        elif op == _OP_MESSAGE:
            if len(body) < _MESSAGE_HEAD.size:
                raise ValueError(f"message record of {len(body)} bytes")
            cid, _, log_time, _ = _MESSAGE_HEAD.unpack_from(body)
            self.scan.counts[cid] += 1
            s = self.scan
            s.start_time = log_time if s.start_time is None else min(s.start_time, log_time)
            s.end_time = log_time if s.end_time is None else max(s.end_time, log_time)
            if not in_chunk:
                s._loose.append((log_time, offset, len(body)))

    def chunk(self, body: bytes, body_offset: int) -> _Chunk:
        start, end, usize, crc = _CHUNK_HEAD.unpack_from(body)
        buf = BytesIO(body)
        buf.seek(_CHUNK_HEAD.size)
        compression = _string(buf)
        (csize,) = _U64.unpack(buf.read(8))
        data_offset = buf.tell()
        if data_offset + csize > len(body):
            raise ValueError("chunk data runs past its record")
        raw = _decompress(body[data_offset:data_offset + csize], compression, usize)
        if crc and crc32(raw) != crc:
            raise ValueError("chunk checksum mismatch")
        pos = 0
        while pos < len(raw):
            op = raw[pos]
            (n,) = _U64.unpack_from(raw, pos + 1)
            if pos + 9 + n > len(raw):
                raise ValueError("record runs past its chunk")
            self.record(op, raw[pos + 9:pos + 9 + n], 0, in_chunk=True)
            pos += 9 + n
        return _Chunk(start, end, body_offset + data_offset, csize, usize, compression, crc)


def scan_mcap(path: str | Path) -> McapScan:
    """Walk ``path`` from the start and index its complete records.

    Raises :class:`CorruptBagError` if it is not an MCAP file or a complete record is malformed;
    a record cut off by the end of the file ends the scan (``stop_reason`` says where).
    """
    path = Path(path)
    try:
        bio: BinaryIO = path.open("rb")
    except OSError as exc:
        raise CorruptBagError(str(path), f"cannot open: {exc.strerror}") from exc
    with bio:
        size = bio.seek(0, 2)
        bio.seek(0)
        if bio.read(8) != MAGIC:
            raise CorruptBagError(str(path), "not an MCAP file (bad magic)" if size else "the file is empty")
        scan = McapScan(path, size)
        scanner = _Scanner(scan)
        pos = 8
        while True:
            head = bio.read(9)
            if len(head) == 0:
                scan.stop_reason = f"file ends after {pos} bytes without a data-end record or footer"
                break
            if len(head) < 9:
                scan.stop_reason = f"record header cut off at byte {pos} of {size}"
                break
            op = head[0]
            (n,) = _U64.unpack_from(head, 1)
            if op == 0x00:
                scan.stop_reason = f"no record at byte {pos} of {size} (zero-filled tail)"
                break
            if pos + 9 + n > size:
                scan.stop_reason = f"record at byte {pos} cut off ({size - pos - 9} of {n} bytes present)"
                break
            body = bio.read(n)
            try:
                if op == _OP_CHUNK:
                    scan._chunks.append(scanner.chunk(body, pos + 9))
                elif op == _OP_DATA_END:
                    scan.data_end = pos + 9 + n
                    scan.complete = has_footer(path)
                    if not scan.complete:
                        scan.stop_reason = "the summary after the data section is incomplete"
                    return scan
                elif op == _OP_FOOTER:
                    scan.data_end = pos
                    scan.complete = True
                    return scan
                elif op != _OP_HEADER:
                    scanner.record(op, body, pos + 9, in_chunk=False)
            except (ValueError, RuntimeError, struct.error, UnicodeDecodeError, zstd.ZstdError) as exc:
                raise CorruptBagError(str(path), f"malformed record (opcode 0x{op:02x}) at byte {pos}: {exc}") \
                    from exc
            pos += 9 + n
            scan.data_end = pos
        return scan


def _chunk_messages(bio: BinaryIO, chunk: _Chunk, wanted: Collection[int] | None,
                    start: int | None, stop: int | None) -> list[tuple[int, int, bytes]]:
    """``(log time, channel id, data)`` of the chunk's wanted messages, in record order."""
    bio.seek(chunk.offset)
    raw = _decompress(bio.read(chunk.compressed_size), chunk.compression, chunk.uncompressed_size)
    found: list[tuple[int, int, bytes]] = []
    pos = 0
    while pos < len(raw):
        op = raw[pos]
        (n,) = _U64.unpack_from(raw, pos + 1)
        if op == _OP_MESSAGE:
            cid, _, log_time, _ = _MESSAGE_HEAD.unpack_from(raw, pos + 9)
            if (wanted is None or cid in wanted) and (start is None or log_time >= start) and \
                    (stop is None or log_time < stop):
                found.append((log_time, cid, raw[pos + 9 + _MESSAGE_HEAD.size:pos + 9 + n]))
        pos += 9 + n
    return found


def iter_messages(scan: McapScan, channels: Collection[int] | None = None, start: int | None = None,
                  stop: int | None = None) -> Iterator[tuple[int, int, bytes]]:
    """Yield ``(channel id, log time [ns], data)`` of the scanned part, in log-time order.

    ``channels`` restricts to those ids; ``start``/``stop`` [ns] to ``start <= t < stop``. Equal
    times keep file order. Chunks are read lazily: a chunk is loaded once the merge reaches its
    start time, so memory holds the chunks that overlap in time, not the file.
    """
    wanted = None if channels is None else set(channels)
    chunks = sorted((c for c in scan._chunks
                     if (start is None or c.end >= start) and (stop is None or c.start < stop)),
                    key=lambda c: (c.start, c.offset))
    heap: list[tuple[int, int, int, int, bytes]] = []  # (time, file order, index, channel, data)
    with scan.path.open("rb") as bio:
        for log_time, offset, size in scan._loose:
            bio.seek(offset)
            body = bio.read(size)
            (cid,) = _U16.unpack_from(body)
            if (wanted is None or cid in wanted) and (start is None or log_time >= start) and \
                    (stop is None or log_time < stop):
                heapq.heappush(heap, (log_time, offset, 0, cid, body[_MESSAGE_HEAD.size:]))
        i = 0
        while True:
            while i < len(chunks) and (not heap or chunks[i].start <= heap[0][0]):
                chunk = chunks[i]
                for index, (log_time, cid, data) in enumerate(_chunk_messages(bio, chunk, wanted, start, stop)):
                    heapq.heappush(heap, (log_time, chunk.offset, index, cid, data))
                i += 1
            if not heap:
                return
            log_time, _, _, cid, data = heapq.heappop(heap)
            yield cid, log_time, data
