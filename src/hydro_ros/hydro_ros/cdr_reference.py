"""The ``reference`` topic's ``trajectory_msgs/JointTrajectory`` as CDR bytes: 1 to N points a message.

Part of :mod:`hydro_ros.cdr` (which re-exports it); ROS-free. The layout: ``header`` (stamp, empty
``frame_id``), ``joint_names``, then per point ``positions``, ``velocities``, ``accelerations``,
``effort`` (the jerk) and ``time_from_start``.
"""

from __future__ import annotations

import math
import re
import struct
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from hydro_common.errors import MessageError
from hydro_ros.cdr_base import (
    CDR_LE,
    MAX_FRAME_ID,
    TIME,
    U32,
    Reader,
    Writer,
    check_size,
    decode_with,
    names_head,
    split_ns,
)
from hydro_ros.topics import REFERENCE_MAX_POINTS

#: Points as the encoder takes them: an ``(m, n)`` array, or ``m`` rows of ``n``.
Rows = np.ndarray | Sequence[np.ndarray]


@dataclass(frozen=True)
class ReferencePoints:
    """The points of one ``reference`` message, checked: ``stamps_ns[i]`` = ``header.stamp`` +
    ``points[i].time_from_start`` [ns], strictly increasing; ``position`` [rad], ``velocity`` [rad/s],
    ``acceleration`` [rad/s^2], ``jerk`` [rad/s^3] (in ``effort``) are ``(m, n)``, row ``i`` point ``i``."""

    stamps_ns: tuple[int, ...]
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray

    def __len__(self) -> int:
        return len(self.stamps_ns)

    def point(self, i: int) -> tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(stamp_ns, position, velocity, acceleration, jerk)`` of point ``i``."""
        return self.stamps_ns[i], self.position[i], self.velocity[i], self.acceleration[i], self.jerk[i]


class _PointsTemplate:
    """The canonical layout of a ``reference`` message of ``m`` points (the point count ends ``head``):
    per point four arrays of ``n`` doubles (count, padding, doubles) and ``time_from_start`` (int32
    sec, uint32 nanosec). One ``struct`` format covers the points, as :class:`Template`."""

    def __init__(self, head: bytes, n: int, m: int) -> None:
        w = Writer()
        w.buf = bytearray(head)
        fmt, pos = "<", len(w.buf)
        for _ in range(m):
            for _ in range(4):
                w.align(4)
                count = len(w.buf)
                w.u32(n)
                if n:
                    w.align(8)
                fmt += "x" * (count - pos) + "I" + "x" * (len(w.buf) - count - 4) + "d" * n
                w.buf += b"\x00" * (8 * n)
                pos = len(w.buf)
            w.align(4)
            fmt += "x" * (len(w.buf) - pos) + "iI"
            w.buf += b"\x00" * 8
            pos = len(w.buf)
        self.head, self.n, self.m = head, n, m
        self.size = len(w.buf)
        # runs as counts ("4x3d", not "xxxxddd"): the same layout in half the memory
        self._struct = struct.Struct(re.sub(r"x+|d+", lambda run: f"{len(run[0])}{run[0][0]}", fmt))
        self._stride = 4 * (n + 1) + 2  # values per point

    def pack(self, first: bytes, offsets_ns: Sequence[int], arrays: Sequence[Rows]) -> bytes:
        """``first`` (the head, its stamp filled in), then the points: rows of ``arrays`` (position,
        velocity, acceleration, jerk; each ``(m, n)``) and ``offsets_ns`` (time_from_start)."""
        n = self.n
        rows = [np.asarray(a, dtype=np.float64).reshape(self.m, n).tolist() for a in arrays]
        values: list[float | int] = []
        for i, offset in enumerate(offsets_ns):
            for array in rows:
                values.append(n)
                values += array[i]
            values += split_ns(offset)
        return first + self._struct.pack(*values)

    def matches(self, data: bytes) -> bool:
        """True if ``data`` has this exact layout (the head after the stamp, the size)."""
        return len(data) == self.size and data[12:len(self.head)] == self.head[12:]

    def unpack(self, data: bytes, fields: Sequence[str]) -> tuple[list[int], list[np.ndarray]]:
        """``(time_from_start [ns] per point, the four (m, n) arrays)``, the counts and finiteness checked."""
        values = self._struct.unpack_from(data, len(self.head))
        n, stride = self.n, self._stride
        if not all(map(math.isfinite, values)):  # (the counts and durations are integers: finite)
            for j in range(self.m):
                for i in range(4):
                    c = j * stride + i * (n + 1)
                    row = values[c + 1:c + 1 + n]
                    if not all(map(math.isfinite, row)):
                        raise MessageError("non_finite", f"{fields[i]} of point {j} holds NaN or inf: {list(row)}")
        offsets = []
        for j in range(self.m):
            base = j * stride
            for i in range(4):
                if values[base + i * (n + 1)] != n:
                    raise MessageError("length", f"{fields[i]} of point {j} has {values[base + i * (n + 1)]} "
                                                 f"entries, expected {n}")
            offsets.append(values[base + stride - 2] * 1_000_000_000 + values[base + stride - 1])
        table = np.array(values, dtype=np.float64).reshape(self.m, stride)[:, :stride - 2]
        table = table.reshape(self.m, 4, n + 1)[:, :, 1:]
        return offsets, [np.ascontiguousarray(table[:, i, :]) for i in range(4)]


class ReferenceCodec:
    """``trajectory_msgs/JointTrajectory`` as ``reference`` carries it: 1 to ``max_points`` points of
    these joints, each its position, velocity, acceleration and (in ``effort``) jerk, at
    ``header.stamp + time_from_start``. The trajectory node's messages have ``time_from_start`` =
    ``i * dt`` (the first point at ``header.stamp``); one-point messages (``time_from_start`` 0) are
    the same layout with ``m = 1``.

    Decoding checks, besides names, lengths and finite values: at least one point and at most
    ``max_points`` (reason ``points``), ``time_from_start`` not negative and strictly increasing
    (reason ``points``). The grid is not known here: the controller checks the stamps against it.
    """

    _FIELDS = ("reference.positions", "reference.velocities", "reference.accelerations", "reference.effort (jerk)")

    def __init__(self, names: Sequence[str], max_points: int = REFERENCE_MAX_POINTS) -> None:
        self.names = list(names)
        self.n = len(self.names)
        self.max_points = max_points
        self._head = names_head(self.names)
        self._count_at = len(self._head) + (-(len(self._head) - 4) % 4)  # the point count (aligned to 4)
        self._templates: dict[int, _PointsTemplate] = {}
        #: the size bound [bytes]: the canonical message of ``max_points`` points of these joints with a
        #: frame_id of MAX_FRAME_ID
        self.max_bytes = self._template(max_points).size + MAX_FRAME_ID + 8

    def _template(self, m: int) -> _PointsTemplate:
        t = self._templates.get(m)
        if t is None:  # at most max_points of them
            w = Writer()
            w.buf = bytearray(self._head)
            w.u32(m)
            t = self._templates[m] = _PointsTemplate(bytes(w.buf), self.n, m)
        return t

    def encode(self, stamp_ns: int, position: np.ndarray, velocity: np.ndarray, acceleration: np.ndarray,
               jerk: np.ndarray) -> bytes:
        """One point at ``stamp_ns`` (``time_from_start`` 0)."""
        return self.encode_points(stamp_ns, (0,), (position,), (velocity,), (acceleration,), (jerk,))

    def encode_points(self, stamp_ns: int, offsets_ns: Sequence[int], position: Rows, velocity: Rows,
                      acceleration: Rows, jerk: Rows) -> bytes:
        """Points ``i`` at ``stamp_ns + offsets_ns[i]`` (``time_from_start`` = ``offsets_ns[i]`` [ns]); the
        arrays ``(m, n)`` (or ``m`` rows). Raises ``ValueError`` for 0 or more than ``max_points`` points."""
        m = len(offsets_ns)
        if not 1 <= m <= self.max_points:
            raise ValueError(f"a reference message carries 1 to {self.max_points} points, not {m}")
        t = self._template(m)
        first = CDR_LE + TIME.pack(*split_ns(stamp_ns)) + t.head[12:]
        return t.pack(first, offsets_ns, (position, velocity, acceleration, jerk))

    def decode(self, data: bytes) -> ReferencePoints:
        """The message's points, checked; raises :class:`MessageError`."""
        if data[:4] == CDR_LE and len(data) >= self._count_at + 4:
            (m,) = U32.unpack_from(data, self._count_at)
            if 1 <= m <= self.max_points and (t := self._template(m)).matches(data):
                sec, nanosec = TIME.unpack_from(data, 4)
                offsets, arrays = t.unpack(data, self._FIELDS)
                return self._points(sec * 1_000_000_000 + nanosec, offsets, arrays)
        check_size(data, self.max_bytes, "reference")
        return decode_with(self._parse, data)

    def _parse(self, r: Reader) -> ReferencePoints:
        stamp = r.time_ns()
        r.string()
        names = r.strings()
        if names != self.names:
            raise MessageError("names", f"reference joint names {names} differ from joint_names {self.names}")
        m = r.u32()
        if not 1 <= m <= self.max_points:
            raise MessageError("points", f"reference has {m} points, expected 1 to {self.max_points}")
        n, f = self.n, self._FIELDS
        arrays = [np.empty((m, n)) for _ in f]
        offsets = []
        for j in range(m):
            for i, what in enumerate(f):
                arrays[i][j] = r.doubles(n, f"{what} of point {j}")
            offsets.append(r.time_ns())  # time_from_start: a message cut before it is not whole
        return self._points(stamp, offsets, arrays)

    @staticmethod
    def _points(stamp: int, offsets: list[int], arrays: Sequence[np.ndarray]) -> ReferencePoints:
        """The points, their ``time_from_start`` checked: not negative, strictly increasing."""
        if offsets[0] < 0:
            raise MessageError("points", f"reference point 0 has a negative time_from_start ({offsets[0]} ns)")
        for i in range(1, len(offsets)):
            if offsets[i] <= offsets[i - 1]:
                raise MessageError("points", f"reference point {i}'s time_from_start ({offsets[i]} ns) is not "
                                             f"after point {i - 1}'s ({offsets[i - 1]} ns)")
        return ReferencePoints(tuple(stamp + o for o in offsets), *arrays)
