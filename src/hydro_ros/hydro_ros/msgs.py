"""The topic contract of docs/interfaces.md: topic names, sample stamps, and the messages as objects.

The nodes write and read the loop's topics as CDR bytes (:mod:`hydro_ros.cdr`, which also
checks them); the builders here give the same messages as rclpy objects, for tools and tests that
publish or inspect them the ordinary way. Float64 arrays go into messages as raw IEEE-754 bytes
(``array('d')`` from ``ndarray.tobytes()``), so every value crosses ROS unchanged.

Sample times (the :class:`SampleGrid` of a run) are in the ROS-free :mod:`hydro_ros.grid`.
"""

from __future__ import annotations

from array import array
from collections.abc import Mapping, Sequence

import numpy as np
from builtin_interfaces.msg import Duration, Time
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState, TimeReference
from std_msgs.msg import Float64MultiArray, MultiArrayDimension
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from hydro_common.errors import MessageError

# the sample grid and the run test, re-exported from their ROS-free module
from hydro_ros.grid import SampleGrid, is_new_run  # noqa: F401

# the topic names, re-exported from their one table (hydro_ros.topics)
from hydro_ros.topics import (  # noqa: F401
    ACTUATOR_PRESSURES,
    CLOCK,
    CONTROLLER_SIGNALS,
    DIAGNOSTICS,
    JOINT_STATES,
    REFERENCE,
    TIME_REFERENCE,
    TRUE_JOINT_STATES,
    VALVE_COMMAND,
    VALVE_STATES,
)

#: Label of the joint dimension of ``controller/signals``.
JOINTS_LABEL = "joints"
#: Name of the last row of ``controller/signals``: wall time of the update [s].
COMPUTE_TIME = "compute_time"


def to_array(values: np.ndarray | Sequence[float]) -> array:
    """``array('d')`` with the exact bytes of ``values`` (the message setters' fast path)."""
    return array("d", np.ascontiguousarray(values, dtype=np.float64).tobytes())


def from_array(values: array | Sequence[float]) -> np.ndarray:
    """A float64 ndarray (a copy) with the exact values of a message array."""
    if isinstance(values, array) and values.typecode == "d":
        return np.frombuffer(values, dtype=np.float64).copy()
    return np.asarray(values, dtype=np.float64).copy()


# -- time stamps ----------------------------------------------------------------------------
def stamp_to_ns(stamp: Time) -> int:
    """``builtin_interfaces/Time`` as integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int) -> Time:
    """Integer nanoseconds as ``builtin_interfaces/Time`` (exact)."""
    sec, nanosec = divmod(int(ns), 1_000_000_000)
    return Time(sec=sec, nanosec=nanosec)


# -- plant/time_reference ------------------------------------------------------------------------
def decode_run(data: bytes) -> TimeReference:
    """A ``plant/time_reference`` from its CDR bytes; raises :class:`MessageError` (reason ``encoding``)."""
    try:
        msg: TimeReference = deserialize_message(data, TimeReference)
    except Exception as exc:  # rclpy raises a bare RuntimeError or TypeError for malformed bytes
        raise MessageError("encoding", f"a plant/time_reference that does not decode: {exc}") from exc
    return msg


def run_reference(origin_ns: int, started_ns: int, source: str = "plant") -> TimeReference:
    """The plant's run on ``plant/time_reference``: ``header.stamp`` = the stamp of its sample 0 (the
    origin of its :class:`SampleGrid`, sim time 0 in lockstep), ``time_ref`` = the system time the run
    started (it tells two runs apart when, in lockstep, both start at stamp 0)."""
    msg = TimeReference()
    msg.header.stamp = ns_to_stamp(origin_ns)
    msg.time_ref = ns_to_stamp(started_ns)
    msg.source = source
    return msg


def read_run_reference(msg: TimeReference) -> tuple[int, int]:
    """``(origin_ns, started_ns)`` of a ``plant/time_reference`` message (see :func:`run_reference`)."""
    return stamp_to_ns(msg.header.stamp), stamp_to_ns(msg.time_ref)


# -- joint_states / actuator_pressures ---------------------------------------------------------
def joint_state(names: Sequence[str], stamp_ns: int, position: np.ndarray, velocity: np.ndarray,
                effort: np.ndarray) -> JointState:
    """A ``sensor_msgs/JointState`` with the exact values given."""
    msg = JointState()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.name = list(names)
    msg.position = to_array(position)
    msg.velocity = to_array(velocity)
    msg.effort = to_array(effort)
    return msg


# -- reference ----------------------------------------------------------------------------------
def reference_msg(names: Sequence[str], stamp_ns: int, position: np.ndarray, velocity: np.ndarray,
                  acceleration: np.ndarray, jerk: np.ndarray) -> JointTrajectory:
    """``trajectory_msgs/JointTrajectory`` with one point at ``stamp_ns``; ``effort`` carries the jerk."""
    return reference_points_msg(names, stamp_ns, [0], [position], [velocity], [acceleration], [jerk])


def reference_points_msg(names: Sequence[str], stamp_ns: int, offsets_ns: Sequence[int],
                         position: Sequence[np.ndarray], velocity: Sequence[np.ndarray],
                         acceleration: Sequence[np.ndarray], jerk: Sequence[np.ndarray]) -> JointTrajectory:
    """``trajectory_msgs/JointTrajectory`` with point ``i`` at ``stamp_ns + offsets_ns[i]``
    (``time_from_start`` [ns]), its rows ``position[i]`` etc.; ``effort`` carries the jerk."""
    msg = JointTrajectory()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.joint_names = list(names)
    points = []
    for i, offset in enumerate(offsets_ns):
        point = JointTrajectoryPoint()
        point.positions = to_array(position[i])
        point.velocities = to_array(velocity[i])
        point.accelerations = to_array(acceleration[i])
        point.effort = to_array(jerk[i])
        sec, nanosec = divmod(int(offset), 1_000_000_000)
        point.time_from_start = Duration(sec=sec, nanosec=nanosec)
        points.append(point)
    msg.points = points
    return msg


# -- valve_command --------------------------------------------------------------------------------
def command_msg(names: Sequence[str], stamp_ns: int, u: np.ndarray) -> JointState:
    """``valve_command``: ``sensor_msgs/JointState`` stamped with the sample it answers, ``position`` = u."""
    msg = JointState()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.name = list(names)
    msg.position = to_array(u)
    return msg


# -- controller/signals -----------------------------------------------------------------------------
def signals_msg(signals: Mapping[str, np.ndarray], n: int, compute_time: float) -> Float64MultiArray:
    """``controller/signals``: rows ``[signal][joint]``, names in ``dim[0].label``, last ``compute_time``."""
    names = [*signals, COMPUTE_TIME]
    rows = [np.asarray(v, dtype=np.float64).reshape(n) for v in signals.values()]
    rows.append(np.full(n, compute_time))
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=",".join(names), size=len(names), stride=len(names) * n),
                      MultiArrayDimension(label=JOINTS_LABEL, size=n, stride=n)]
    msg.data = to_array(np.concatenate(rows) if rows else np.zeros(0))
    return msg


def read_signals(msg: Float64MultiArray) -> dict[str, np.ndarray]:
    """``{name: values per joint}`` of a ``controller/signals`` message."""
    if len(msg.layout.dim) != 2:
        raise MessageError("layout", f"signals need 2 dimensions, got {len(msg.layout.dim)}")
    names = msg.layout.dim[0].label.split(",") if msg.layout.dim[0].label else []
    n = msg.layout.dim[1].size
    data = from_array(msg.data)
    if len(names) != msg.layout.dim[0].size or data.size != len(names) * n:
        raise MessageError("length", f"signals layout {len(names)} x {n} does not match {data.size} values")
    return {name: data[i * n:(i + 1) * n] for i, name in enumerate(names)}
