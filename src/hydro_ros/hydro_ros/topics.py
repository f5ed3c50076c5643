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
