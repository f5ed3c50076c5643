"""Fast path for the contract's messages: CDR bytes built and read directly, no Python message objects.

rclpy turns every received message into Python objects field by field and builds every published
one the same way: 30-45 us per ``JointState`` or ``JointTrajectory`` on this machine, several times
a controller update. The hot topics of the loop (``joint_states``, ``actuator_pressures``,
``reference``, ``valve_command``, ``/clock``) are therefore published as serialized bytes
(``Publisher.publish(bytes)``) and taken raw (``create_subscription(..., raw=True)``). On the wire
nothing changes: the bytes are the standard types' CDR (XCDR1, little endian, as rmw_fastrtps
writes them), which ``test_ros_nodes`` checks against ``rclpy.serialization`` both ways, and every
other subscriber (RViz, robot_state_publisher, a bag recorder) sees the ordinary messages.

It is kept because it is 2-6x faster than rosbags.serde and rclpy.serialization (docs/journal, entry
2026-12-24-the-start-and-the-type-lookup). Doubles go in and out as their exact IEEE-754 bytes.
Decoding checks the contract (joint names, lengths, finite values) and raises
:class:`~hydro_common.errors.MessageError` (reason ``encoding`` for bytes that are no valid CDR of
the type).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from hydro_common.errors import MessageError
from hydro_ros.cdr_base import (
    CDR_LE,
    DIM,
    JOINTS_LABEL,
    MAX_FRAME_ID,
    TIME,
    U32,
    Reader,
    Template,
    Writer,
    check_size,
    decode_with,
    names_head,
    split_ns,
)
from hydro_ros.cdr_reference import ReferenceCodec as ReferenceCodec  # re-exported: one module of codecs
from hydro_ros.cdr_reference import ReferencePoints as ReferencePoints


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
        self._t = Template(names_head(self.names), self.n, 3)
        self._fields = tuple(f"{what}.{f}" for f in ("position", "velocity", "effort"))
        #: the size bound [bytes]: the canonical message of these joints with a frame_id of MAX_FRAME_ID
        self.max_bytes = self._t.size + MAX_FRAME_ID + 8

    def encode(self, stamp_ns: int, position: np.ndarray, velocity: np.ndarray, effort: np.ndarray) -> bytes:
        first = CDR_LE + TIME.pack(*split_ns(stamp_ns)) + self._t.head[12:]
        return self._t.pack(first, (position, velocity, effort))

    def decode(self, data: bytes) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
        """``(stamp_ns, position, velocity, effort)``; raises :class:`MessageError`."""
        if data[:4] == CDR_LE and self._t.matches(data, 12):
            sec, nanosec = TIME.unpack_from(data, 4)
            q, v, tau = self._t.arrays(data, self._fields)
            return sec * 1_000_000_000 + nanosec, q, v, tau
        check_size(data, self.max_bytes, self.what)
        return decode_with(self._parse, data)

    def _parse(self, r: Reader) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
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
            sec, nanosec = TIME.unpack_from(data, 4)
            return sec * 1_000_000_000 + nanosec, data[len(data) - self._effort:] != self._unlocked
        stamp, _, _, locked = self.decode(data)
        return stamp, bool(locked.any())


# -- sensor_msgs/JointState (valve_command) ----------------------------------------------------------
class CommandCodec:
    """``valve_command``: a ``sensor_msgs/JointState`` whose stamp is that of the sample it answers,
    ``position`` the spool command u [-1, 1] per joint (``valve_states.position`` is the spool
    itself), ``velocity`` and ``effort`` empty. Joints are matched by name, in any order."""

    def __init__(self, names: Sequence[str]) -> None:
        self.names = list(names)
        self.n = len(self.names)
        self._t = Template(names_head(self.names), self.n, 1, U32.pack(0) + U32.pack(0))
        #: the size bound [bytes]: the canonical command with a frame_id of MAX_FRAME_ID and filled
        #: velocity and effort (which are read past, not used)
        self.max_bytes = self._t.size + MAX_FRAME_ID + 16 * self.n + 16

    def encode(self, stamp_ns: int, u: np.ndarray) -> bytes:
        first = CDR_LE + TIME.pack(*split_ns(stamp_ns)) + self._t.head[12:]
        return self._t.pack(first, (u,))

    def decode(self, data: bytes) -> tuple[int, np.ndarray]:
        """``(stamp_ns, u)``; raises :class:`MessageError`.

        A spool command outside [-1, 1] raises it with reason ``range``: it is dropped, never
        clipped, since a sender that computes 3.0 is not one whose 1.0 can be trusted.
        """
        if data[:4] == CDR_LE and self._t.matches(data, 12):
            sec, nanosec = TIME.unpack_from(data, 4)
            stamp, u = sec * 1_000_000_000 + nanosec, self._t.arrays(data, ("valve_command.position",))[0]
        else:
            check_size(data, self.max_bytes, "valve_command")
            stamp, u = decode_with(self._parse, data)
        if not all(-1.0 <= x <= 1.0 for x in u.tolist()):
            raise MessageError("range", f"valve_command.position {u.tolist()} outside [-1, 1]")
        return stamp, u

    def _parse(self, r: Reader) -> tuple[int, np.ndarray]:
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
    return CDR_LE + TIME.pack(*split_ns(stamp_ns))


# -- std_msgs/Float64MultiArray (controller/signals) -----------------------------------------------------
class SignalsCodec:
    """``controller/signals``: rows ``[signal][joint]``; names in ``dim[0].label``, the joints in ``dim[1]``."""

    def __init__(self, names: Sequence[str], n: int) -> None:
        self.names = list(names)
        self.n = n
        w = Writer()
        w.u32(2)
        w.string(",".join(self.names))
        w.align(4)
        w.buf += DIM.pack(len(self.names), len(self.names) * n)
        w.string(JOINTS_LABEL)
        w.align(4)
        w.buf += DIM.pack(n, n)
        w.u32(0)  # data_offset
        self._t = Template(bytes(w.buf), len(self.names) * n, 1)

    def encode(self, rows: np.ndarray) -> bytes:
        """``rows``: ``(len(names), n)`` values."""
        return self._t.pack(self._t.head, (np.asarray(rows, dtype=np.float64).reshape(-1),))


class SignalsWriter:
    """``controller/signals`` of a law whose set of signals may change between updates, and a last
    row named ``last`` with one value for every joint."""

    def __init__(self, n: int, last: str) -> None:
        self.n, self.last = n, last
        self._codec: SignalsCodec | None = None
        self._rows = np.empty((0, n))  # the rows of the current codec, filled in place

    def encode(self, signals: Mapping[str, np.ndarray], last_value: float) -> bytes:
        """The message of ``signals`` (each ``n`` values), then ``last_value`` in the last row."""
        if self._codec is None or self._codec.names[:-1] != list(signals):
            self._codec = SignalsCodec([*signals, self.last], self.n)
            self._rows = np.empty((len(signals) + 1, self.n))
        rows = self._rows
        for i, values in enumerate(signals.values()):
            rows[i] = values
        rows[-1] = last_value
        return self._codec.encode(rows)
