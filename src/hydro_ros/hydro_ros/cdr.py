"""Fast path for the contract's messages: CDR bytes built and read directly, no Python message objects.

rclpy turns every received message into Python objects field by field and builds every published
one the same way: 30-45 us per ``JointState`` or ``JointTrajectory`` on this machine, several times
a controller update. The hot topics of the loop (``joint_states``, ``actuator_pressures``,
``reference``, ``valve_command``, ``/clock``) are therefore published as serialized bytes
(``Publisher.publish(bytes)``) and taken raw (``create_subscription(..., raw=True)``). On the wire
nothing changes: the bytes are the standard types' CDR (XCDR1, little endian, as rmw_fastrtps
writes them), which ``test_ros_nodes`` checks against ``rclpy.serialization`` both ways, and every
other subscriber (RViz, robot_state_publisher, a bag recorder) sees the ordinary messages.

Kept because it wins clearly against both libraries that could do the job (``.venv/bin/python
benchmarks/bench_handwritten.py``, us per message, numpy arrays to bytes and back, load average 9 on
2 cores; the decode here also checks names, lengths and finiteness; ``valve_command`` is a
JointState too):

    message (3 joints)          hydro_ros.cdr     rosbags.serde     rclpy.serialization
                                encode  decode    encode  decode    encode  decode
    JointState                   2.2     3.7       7.3     6.9      11.3    13.4
    JointTrajectory, 1 point     1.5     3.1       9.4     9.5      15.7    18.6

Doubles go in and out as their exact IEEE-754 bytes. Decoding checks the contract (joint names,
lengths, finite values) and raises :class:`~hydro_common.errors.MessageError` (reason ``encoding``
for bytes that are no valid CDR of the type).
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
_ENCAPSULATIONS = (CDR_LE, b"\x00\x03\x00\x00")  # CDR_LE and PL_CDR_LE (same layout for these types)

_U32 = struct.Struct("<I")
_TIME = struct.Struct("<iI")
_DIM = struct.Struct("<II")
_JOINTS_LABEL = "joints"
T = TypeVar("T")
#: Bytes of ``header.frame_id`` a message may carry beyond the canonical layout (which has it empty).
MAX_FRAME_ID = 256


def _check_size(data: bytes, bound: int, what: str) -> None:
    """Raise ``MessageError`` (reason ``size``) for a message longer than the topic's bound, before decoding."""
    if len(data) > bound:
        raise MessageError("size", f"{what}: {len(data)} bytes, more than the {bound} bytes bound of its topic")


class _Writer:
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
        self.buf += _U32.pack(value)

    def time(self, sec: int, nanosec: int) -> None:
        self.align(4)
        self.buf += _TIME.pack(sec, nanosec)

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


class _Reader:
    """Reads CDR fields from the bytes of one message."""

    __slots__ = ("data", "pos")

    def __init__(self, data: bytes) -> None:
        if len(data) < 4 or bytes(data[:4]) not in _ENCAPSULATIONS:
            raise MessageError("encoding", f"not little-endian CDR (header {bytes(data[:4]).hex()})")
        self.data = data
        self.pos = 4

    def align(self, size: int) -> None:
        self.pos += -(self.pos - 4) % size

    def u32(self) -> int:
        self.align(4)
        (value,) = _U32.unpack_from(self.data, self.pos)
        self.pos += 4
        return value

    def time_ns(self) -> int:
        self.align(4)
        sec, nanosec = _TIME.unpack_from(self.data, self.pos)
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


def _decode(parse: Callable[[_Reader], T], data: bytes) -> T:
    try:
        return parse(_Reader(data))
    except (struct.error, UnicodeDecodeError, ValueError) as exc:
        raise MessageError("encoding", f"malformed message: {exc}") from exc


def _split(stamp_ns: int) -> tuple[int, int]:
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return sec, nanosec


class _Template:
    """The canonical layout of a message whose fields other than a stamp and ``k`` double arrays are fixed.

    ``head`` is everything before the first array's count (the stamp, if any, in bytes 4-12);
    after it come ``k`` arrays of ``n`` doubles (count, padding, doubles) and ``tail``. One
    ``struct`` format covers the arrays, so encoding and checking a message are one call each. Built
    with the generic writer, so the layout is the writer's. Padding is zeros here; bytes from other
    writers (their padding may hold anything) take the generic path of the codecs.
    """

    def __init__(self, head: bytes, n: int, k: int, tail: bytes = b"") -> None:
        w = _Writer()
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


def _names_head(names: Sequence[str], frame_id: str = "") -> bytes:
    w = _Writer()
    w.time(0, 0)
    w.string(frame_id)
    w.strings(names)
    return w.bytes()


# -- sensor_msgs/JointState -------------------------------------------------------------------------
class JointStateCodec:
    """``sensor_msgs/JointState`` with fixed joint names: encode and decode-and-check.

    The common case (empty ``frame_id``, these names, n values each) is encoded and checked against
    precomputed bytes; anything else goes through the generic reader, which also words the errors.
    """

    def __init__(self, names: Sequence[str], what: str = "joint_states") -> None:
        self.names = list(names)
        self.n = len(self.names)
        self.what = what
        self._t = _Template(_names_head(self.names), self.n, 3)
        self._fields = tuple(f"{what}.{f}" for f in ("position", "velocity", "effort"))
        #: the size bound [bytes]: the canonical message of these joints with a frame_id of MAX_FRAME_ID
        self.max_bytes = self._t.size + MAX_FRAME_ID + 8

    def encode(self, stamp_ns: int, position: np.ndarray, velocity: np.ndarray, effort: np.ndarray) -> bytes:
        first = CDR_LE + _TIME.pack(*_split(stamp_ns)) + self._t.head[12:]
        return self._t.pack(first, (position, velocity, effort))

    def decode(self, data: bytes) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
        """``(stamp_ns, position, velocity, effort)``; raises :class:`MessageError`."""
        if data[:4] == CDR_LE and self._t.matches(data, 12):
            sec, nanosec = _TIME.unpack_from(data, 4)
            q, v, tau = self._t.arrays(data, self._fields)
            return sec * 1_000_000_000 + nanosec, q, v, tau
        _check_size(data, self.max_bytes, self.what)
        return _decode(self._parse, data)

    def _parse(self, r: _Reader) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
        stamp = r.time_ns()
        r.string()  # frame_id
        names = r.strings()
        n, (fq, fv, fe) = self.n, self._fields
        if names == self.names:
            return stamp, r.doubles(n, fq), r.doubles(n, fv), r.doubles(n, fe)
        # the same joints in another order (a driver's own order): matched by name
        if len(set(names)) != len(names) or sorted(names) != sorted(self.names):
            raise MessageError("names", f"{self.what} names {names} differ from joint_names {self.names}")
        order = [names.index(name) for name in self.names]
        return stamp, r.doubles(n, fq)[order], r.doubles(n, fv)[order], r.doubles(n, fe)[order]


class ValveStatesCodec(JointStateCodec):
    """``valve_states``: a ``sensor_msgs/JointState`` of spool position, applied command and, in
    ``effort``, 1.0 where a joint's load-holding valve is locked (else 0.0)."""

    def __init__(self, names: Sequence[str], what: str = "valve_states") -> None:
        super().__init__(names, what)
        self._effort = 8 * self.n  # the effort doubles end the canonical layout
        self._unlocked = bytes(self._effort)

    def hold(self, data: bytes) -> tuple[int, bool]:
        """``(stamp_ns, any valve locked)``; raises :class:`MessageError`.

        Read in place for a message of the canonical size (the stamp at bytes 4-12, the ``effort``
        doubles last: all zero bytes unless a valve is locked), decoded and checked otherwise.
        """
        if len(data) == self._t.size and data[:4] == CDR_LE:
            sec, nanosec = _TIME.unpack_from(data, 4)
            return sec * 1_000_000_000 + nanosec, data[len(data) - self._effort:] != self._unlocked
        stamp, _, _, locked = self.decode(data)
        return stamp, bool(locked.any())


# -- trajectory_msgs/JointTrajectory (one point) ------------------------------------------------------
class ReferenceCodec:
    """``trajectory_msgs/JointTrajectory`` with one point, as ``reference`` carries it (jerk in ``effort``)."""

    _FIELDS = ("reference.positions", "reference.velocities", "reference.accelerations", "reference.effort (jerk)")

    def __init__(self, names: Sequence[str]) -> None:
        self.names = list(names)
        self.n = len(self.names)
        w = _Writer()
        w.buf = bytearray(_names_head(self.names))
        w.u32(1)  # one point
        self._t = _Template(bytes(w.buf), self.n, 4, _TIME.pack(0, 0))
        #: the size bound [bytes]: the canonical point of these joints with a frame_id of MAX_FRAME_ID
        self.max_bytes = self._t.size + MAX_FRAME_ID + 8

    def encode(self, stamp_ns: int, position: np.ndarray, velocity: np.ndarray, acceleration: np.ndarray,
               jerk: np.ndarray) -> bytes:
        first = CDR_LE + _TIME.pack(*_split(stamp_ns)) + self._t.head[12:]
        return self._t.pack(first, (position, velocity, acceleration, jerk))

    def decode(self, data: bytes) -> tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(stamp_ns, position, velocity, acceleration, jerk)``; raises :class:`MessageError`."""
        if data[:4] == CDR_LE and self._t.matches(data, 12):
            sec, nanosec = _TIME.unpack_from(data, 4)
            x, xd, xdd, xddd = self._t.arrays(data, self._FIELDS)
            return sec * 1_000_000_000 + nanosec, x, xd, xdd, xddd
        _check_size(data, self.max_bytes, "reference")
        return _decode(self._parse, data)

    def _parse(self, r: _Reader) -> tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        stamp = r.time_ns()
        r.string()
        names = r.strings()
        if names != self.names:
            raise MessageError("names", f"reference joint names {names} differ from joint_names {self.names}")
        points = r.u32()
        if points != 1:
            raise MessageError("points", f"reference has {points} points, expected exactly 1")
        n, f = self.n, self._FIELDS
        out = stamp, r.doubles(n, f[0]), r.doubles(n, f[1]), r.doubles(n, f[2]), r.doubles(n, f[3])
        r.time_ns()  # time_from_start: a message cut before it is not whole
        return out


# -- sensor_msgs/JointState (valve_command) ----------------------------------------------------------
class CommandCodec:
    """``valve_command``: a ``sensor_msgs/JointState`` whose stamp is that of the sample it answers,
    ``position`` the spool command u [-1, 1] per joint (``valve_states.position`` is the spool
    itself), ``velocity`` and ``effort`` empty. Joints are matched by name, in any order."""

    def __init__(self, names: Sequence[str]) -> None:
        self.names = list(names)
        self.n = len(self.names)
        self._t = _Template(_names_head(self.names), self.n, 1, _U32.pack(0) + _U32.pack(0))
        #: the size bound [bytes]: the canonical command with a frame_id of MAX_FRAME_ID and filled
        #: velocity and effort (which are read past, not used)
        self.max_bytes = self._t.size + MAX_FRAME_ID + 16 * self.n + 16

    def encode(self, stamp_ns: int, u: np.ndarray) -> bytes:
        first = CDR_LE + _TIME.pack(*_split(stamp_ns)) + self._t.head[12:]
        return self._t.pack(first, (u,))

    def decode(self, data: bytes) -> tuple[int, np.ndarray]:
        """``(stamp_ns, u)``; raises :class:`MessageError`.

        A spool command outside [-1, 1] raises it with reason ``range``: it is dropped, never
        clipped, since a sender that computes 3.0 is not one whose 1.0 can be trusted.
        """
        if data[:4] == CDR_LE and self._t.matches(data, 12):
            sec, nanosec = _TIME.unpack_from(data, 4)
            stamp, u = sec * 1_000_000_000 + nanosec, self._t.arrays(data, ("valve_command.position",))[0]
        else:
            _check_size(data, self.max_bytes, "valve_command")
            stamp, u = _decode(self._parse, data)
        if not all(-1.0 <= x <= 1.0 for x in u.tolist()):
            raise MessageError("range", f"valve_command.position {u.tolist()} outside [-1, 1]")
        return stamp, u

    def _parse(self, r: _Reader) -> tuple[int, np.ndarray]:
        stamp = r.time_ns()
        r.string()  # frame_id
        names = r.strings()
        u = r.doubles(len(names), "valve_command.position") if names else r.doubles(self.n, "valve_command.position")
        for what in ("velocity", "effort"):  # not used, but a message cut inside them is not whole
            count = r.u32()
            if count > len(r.data):
                raise MessageError("encoding", f"valve_command.{what}: {count} doubles in {len(r.data)} bytes")
            r.skip_doubles(count)
            if r.pos > len(r.data):
                raise MessageError("encoding", f"valve_command.{what} runs past the end of the message")
        if not names or names == self.names:
            return stamp, u
        if len(set(names)) != len(names) or sorted(names) != sorted(self.names):
            raise MessageError("names", f"valve_command names {names} differ from joint_names {self.names}")
        return stamp, u[[names.index(name) for name in self.names]]


# -- rosgraph_msgs/Clock -----------------------------------------------------------------------------
def encode_clock(stamp_ns: int) -> bytes:
    """``rosgraph_msgs/Clock`` at ``stamp_ns``."""
    return CDR_LE + _TIME.pack(*_split(stamp_ns))


# -- std_msgs/Float64MultiArray (controller/signals) -----------------------------------------------------
class SignalsCodec:
    """``controller/signals``: rows ``[signal][joint]``; names in ``dim[0].label``, the joints in ``dim[1]``."""

    def __init__(self, names: Sequence[str], n: int) -> None:
        self.names = list(names)
        self.n = n
        w = _Writer()
        w.u32(2)
        w.string(",".join(self.names))
        w.align(4)
        w.buf += _DIM.pack(len(self.names), len(self.names) * n)
        w.string(_JOINTS_LABEL)
        w.align(4)
        w.buf += _DIM.pack(n, n)
        w.u32(0)  # data_offset
        self._t = _Template(bytes(w.buf), len(self.names) * n, 1)

    def encode(self, rows: np.ndarray) -> bytes:
        """``rows``: ``(len(names), n)`` values."""
        return self._t.pack(self._t.head, (np.asarray(rows, dtype=np.float64).reshape(-1),))
