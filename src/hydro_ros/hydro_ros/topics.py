"""The topic contract of docs/interfaces.md: every topic's name and message type, in one table.

ROS-free (plain strings), so the bag and analysis side read the same table as the nodes without
loading rclpy: :mod:`hydro_ros.msgs` re-exports the names, :mod:`hydro_bag.bagtopics` and
``hydro-stack --bag`` take the table from here.
"""

from __future__ import annotations

# Topic names (relative ones follow the node's namespace).
JOINT_STATES = "joint_states"
ACTUATOR_PRESSURES = "actuator_pressures"
REFERENCE = "reference"
VALVE_COMMAND = "valve_command"
CONTROLLER_SIGNALS = "controller/signals"
VALVE_STATES = "valve_states"
TRUE_JOINT_STATES = "plant/true_joint_states"
CLOCK = "/clock"
DIAGNOSTICS = "/diagnostics"
#: The plant's run: ``sensor_msgs/TimeReference``, transient-local, one message per run (docs/interfaces.md).
#: Not recorded (not in the table below): a bag's first sample stamp carries the same origin.
TIME_REFERENCE = "plant/time_reference"

#: Points one ``reference`` message carries at most (``JointTrajectory.points``): the trajectory node
#: splits a top-up with more due into several messages, and a reader drops a longer one (reason
#: ``points``; its size bound, ``hydro_ros.cdr.ReferenceCodec.max_bytes``, fits this many). 50 ms at 1 kHz.
REFERENCE_MAX_POINTS = 50

#: Topic (as the nodes name it: relative unless absolute) -> ROS 2 message type.
CONTRACT_TOPICS: dict[str, str] = {
    JOINT_STATES: "sensor_msgs/msg/JointState",
    ACTUATOR_PRESSURES: "sensor_msgs/msg/JointState",
    REFERENCE: "trajectory_msgs/msg/JointTrajectory",
    VALVE_COMMAND: "sensor_msgs/msg/JointState",
    CONTROLLER_SIGNALS: "std_msgs/msg/Float64MultiArray",
    VALVE_STATES: "sensor_msgs/msg/JointState",
    TRUE_JOINT_STATES: "sensor_msgs/msg/JointState",
    CLOCK: "rosgraph_msgs/msg/Clock",
    DIAGNOSTICS: "diagnostic_msgs/msg/DiagnosticArray",
}


# -- who reads what, in a hydro-stack run ---------------------------------------------------------------

#: When a reader of :data:`STACK_READERS` counts for a start barrier, by the run's set-up.
ALWAYS = "always"
LOCKSTEP = "lockstep"  # on sim time only
REALTIME = "realtime"  # on the wall clock only
RECORDING = "recording"  # with ``--bag``
RECORDING_LOCKSTEP = "recording lockstep"
LOCKSTEP_OR_RECORDING = "lockstep or recording"  # realtime readers of transient-local history need no wait
VALVE_READER = "valve reader"  # a controller with ``valve_states.use``

#: The stack's subscriptions that a publisher waits for before its first message (its start barrier),
#: per topic: (reading node, when it counts). ``monitor`` is hydro-stack's own, ``recorder`` the bag's.
STACK_READERS: dict[str, tuple[tuple[str, str], ...]] = {
    JOINT_STATES: (("controller", ALWAYS), ("monitor", ALWAYS), ("trajectory", REALTIME), ("recorder", RECORDING)),
    ACTUATOR_PRESSURES: (("controller", ALWAYS), ("recorder", RECORDING)),
    TRUE_JOINT_STATES: (("monitor", ALWAYS), ("recorder", RECORDING)),
    VALVE_STATES: (("controller", VALVE_READER), ("recorder", RECORDING)),
    CLOCK: (("trajectory", LOCKSTEP), ("controller", LOCKSTEP), ("recorder", RECORDING_LOCKSTEP)),
    REFERENCE: (("controller", LOCKSTEP_OR_RECORDING), ("monitor", LOCKSTEP_OR_RECORDING), ("recorder", RECORDING)),
    VALVE_COMMAND: (("plant", ALWAYS), ("recorder", RECORDING)),
    CONTROLLER_SIGNALS: (("recorder", RECORDING),),
}


def stack_readers(topic: str, lockstep: bool, recording: bool, valve_reader: bool) -> int:
    """How many of :data:`STACK_READERS`' subscriptions of ``topic`` a run of this set-up has."""
    holds = {ALWAYS: True, LOCKSTEP: lockstep, REALTIME: not lockstep, RECORDING: recording,
             RECORDING_LOCKSTEP: recording and lockstep, LOCKSTEP_OR_RECORDING: lockstep or recording,
             VALVE_READER: valve_reader}
    return sum(holds[when] for _, when in STACK_READERS[topic])
