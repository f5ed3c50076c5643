"""CDR primitives of :mod:`hydro_ros.cdr`: the field writer and reader, and precomputed layouts.

XCDR1, little endian, as rmw_fastrtps writes the ROS 2 types; alignment is relative to the payload
(after the 4-byte encapsulation header). ROS-free.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Sequence
from typing import TypeVar

import numpy as np

from hydro_common.errors import MessageError

#: Encapsulation header of CDR, little endian (what rmw_fastrtps writes for ROS 2 types).
CDR_LE = b"\x00\x01\x00\x00"
ENCAPSULATIONS = (CDR_LE, b"\x00\x03\x00\x00")  # CDR_LE and PL_CDR_LE (same layout for these types)

U32 = struct.Struct("<I")
TIME = struct.Struct("<iI")
DIM = struct.Struct("<II")
JOINTS_LABEL = "joints"
T = TypeVar("T")
#: Bytes of ``header.frame_id`` a message may carry beyond the canonical layout (which has it empty).
MAX_FRAME_ID = 256


def check_size(data: bytes, bound: int, what: str) -> None:
    """Raise ``MessageError`` (reason ``size``) for a message longer than the topic's bound, before decoding."""
    if len(data) > bound:
        raise MessageError("size", f"{what}: {len(data)} bytes, more than the {bound} bytes bound of its topic")


class Writer:
    """Appends CDR fields; alignment is relative to the start of the payload (after the header)."""

    __slots__ = ("buf",)

    def __init__(self) -> None:
        self.buf = bytearray(CDR_LE)

    def align(self, size: int) -> None:
        pad = -(len(self.buf) - 4) % size
        if pad:
            self.buf += b"\x00" * pad

    def u32(self, value: int) -> None:
        self.align(4)
        self.buf += U32.pack(value)

    def time(self, sec: int, nanosec: int) -> None:
        self.align(4)
        self.buf += TIME.pack(sec, nanosec)

    def string(self, text: str) -> None:
        data = text.encode()
        self.u32(len(data) + 1)
        self.buf += data + b"\x00"

    def strings(self, texts: Sequence[str]) -> None:
        self.u32(len(texts))
        for text in texts:
            self.string(text)

    def doubles(self, values: np.ndarray) -> None:
        data = np.ascontiguousarray(values, dtype="<f8")
        self.u32(data.size)
        if data.size:
            self.align(8)
            self.buf += data.tobytes()

    def bytes(self) -> bytes:
        return bytes(self.buf)


class Reader:
    """Reads CDR fields from the bytes of one message."""

    __slots__ = ("data", "pos")

    def __init__(self, data: bytes) -> None:
        if len(data) < 4 or bytes(data[:4]) not in ENCAPSULATIONS:
            raise MessageError("encoding", f"not little-endian CDR (header {bytes(data[:4]).hex()})")
        self.data = data
        self.pos = 4

    def align(self, size: int) -> None:
        self.pos += -(self.pos - 4) % size

    def u32(self) -> int:
        self.align(4)
        (value,) = U32.unpack_from(self.data, self.pos)
        self.pos += 4
        return value

    def time_ns(self) -> int:
        self.align(4)
        sec, nanosec = TIME.unpack_from(self.data, self.pos)
        self.pos += 8
        return sec * 1_000_000_000 + nanosec

    def string(self) -> str:
        n = self.u32()
        if n == 0 or self.pos + n > len(self.data):
            raise MessageError("encoding", "string runs past the end of the message")
        text = bytes(self.data[self.pos:self.pos + n - 1]).decode()
        self.pos += n
        return text

    def strings(self) -> list[str]:
        count = self.u32()
        if count > len(self.data):
            raise MessageError("encoding", f"sequence of {count} strings in {len(self.data)} bytes")
        return [self.string() for _ in range(count)]

    def doubles(self, n: int, what: str) -> np.ndarray:
        count = self.u32()
        if count != n:
            if count > len(self.data):
                raise MessageError("encoding", f"{what}: sequence of {count} doubles in {len(self.data)} bytes")
            self.skip_doubles(count)
            raise MessageError("length", f"{what} has {count} entries, expected {n}")
        if count:
            self.align(8)
        end = self.pos + 8 * count
        if end > len(self.data):
            raise MessageError("encoding", f"{what} runs past the end of the message")
        values = np.frombuffer(self.data, dtype="<f8", count=count, offset=self.pos).astype(np.float64)
        self.pos = end
        if not all(map(math.isfinite, values.tolist())):
            raise MessageError("non_finite", f"{what} holds NaN or inf: {values.tolist()}")
        return values

    def skip_doubles(self, count: int) -> None:
        if count:
            self.align(8)
        self.pos += 8 * count


def decode_with(parse: Callable[[Reader], T], data: bytes) -> T:
    try:
        return parse(Reader(data))
    except (struct.error, UnicodeDecodeError, ValueError) as exc:
        raise MessageError("encoding", f"malformed message: {exc}") from exc


def split_ns(stamp_ns: int) -> tuple[int, int]:
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return sec, nanosec


class Template:
    """The canonical layout of a message whose fields other than a stamp and ``k`` double arrays are fixed.

    ``head`` is everything before the first array's count (the stamp, if any, in bytes 4-12);
    after it come ``k`` arrays of ``n`` doubles (count, padding, doubles) and ``tail``. One
    ``struct`` format covers the arrays, so encoding and checking a message are one call each. Built
    with the generic writer, so the layout is the writer's. Padding is zeros here; bytes from other
    writers (their padding may hold anything) take the generic path of the codecs.
    """

    def __init__(self, head: bytes, n: int, k: int, tail: bytes = b"") -> None:
        w = Writer()
        w.buf = bytearray(head)
        fmt, counts = "<", []
        pos = len(w.buf)
        for _ in range(k):
            w.align(4)
            counts.append(len(w.buf))
            w.u32(n)
            if n:
                w.align(8)
            fmt += "x" * (counts[-1] - pos) + "I" + "x" * (len(w.buf) - counts[-1] - 4) + "d" * n
            w.buf += b"\x00" * (8 * n)
            pos = len(w.buf)
        w.buf += tail
        self.head, self.tail, self.n, self.k = head, tail, n, k
        self.size = len(w.buf)
        self.start = len(head)
        self._arrays = struct.Struct(fmt)
        self._counts = tuple(i * (n + 1) for i in range(k))

    def pack(self, first: bytes, arrays: Sequence[np.ndarray]) -> bytes:
        """``first`` (the head, its stamp filled in), the arrays in order, the tail."""
        values: list[float | int] = []
        n = self.n
        for array in arrays:
            row = array.tolist() if isinstance(array, np.ndarray) else list(array)
            if len(row) != n:
                raise ValueError(f"expected {n} values, got {len(row)}")
            values.append(n)
            values += row
        return first + self._arrays.pack(*values) + self.tail

    def matches(self, data: bytes, skip: int) -> bool:
        """True if ``data`` has this exact layout (the head from byte ``skip`` on, the size)."""
        return len(data) == self.size and data[skip:len(self.head)] == self.head[skip:]

    def arrays(self, data: bytes, what: Sequence[str]) -> list[np.ndarray]:
        """The ``k`` arrays (copies), checked: counts ``n``, finite; raises ``MessageError`` naming the field."""
        values = self._arrays.unpack_from(data, self.start)
        n = self.n
        out = []
        for i, c in enumerate(self._counts):
            if values[c] != n:
                raise MessageError("length", f"{what[i]} has {values[c]} entries, expected {n}")
            row = values[c + 1:c + 1 + n]
            if not all(map(math.isfinite, row)):
                raise MessageError("non_finite", f"{what[i]} holds NaN or inf: {list(row)}")
            out.append(np.array(row))
        return out


def names_head(names: Sequence[str], frame_id: str = "") -> bytes:
    w = Writer()
    w.time(0, 0)
    w.string(frame_id)
    w.strings(names)
    return w.bytes()
