"""A driver written against docs/interfaces.md and docs/hardware.md, in plain rclpy, drives the stack.

The driver below imports nothing of hydro: it is what a lab would write for its own arm. It runs at
200 Hz (``control_rate_hz`` set for every node), on the wall clock, under its own node name (the
controller told with ``sources.plant``), publishes its joints in the reverse of the URDF's order,
stamps each sample 0.1 ms after its grid instant (a driver stamps when it read the sensors), and
announces its run on ``plant/time_reference``. Its arm is a toy (each joint's velocity follows the
valve command): the test is of the contract, not of tracking. The real controller and trajectory
nodes run as ``ros2 run`` starts them.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState, TimeReference

from ros_helpers import CONFIG, PYTHON, NodeProcess, processes, ros_context, ros_domain, ros_env, spin_until

RATE_HZ = 200.0
PERIOD_NS = int(1e9 / RATE_HZ)
URDF_ORDER = ["joint1", "joint2", "joint3"]
SAMPLES = 400  # 2 s


def reliable(depth: int, transient_local: bool = False) -> QoSProfile:
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if transient_local else DurabilityPolicy.VOLATILE)


class Driver:
    """The plant's side of the contract for a toy arm: samples out, commands in."""

    def __init__(self, context: Any, clock_offset_ns: int = 0) -> None:
        self.node = Node("arm_driver", context=context)
        self.offset = clock_offset_ns  # this host's clock minus the controller's
        self.names = list(reversed(URDF_ORDER))  # any order: joints are matched by name
        self.q = np.array([0.0, 0.05, -0.05])  # in self.names order
        self.v = np.zeros(3)
        self.u = np.zeros(3)
        self.js = self.node.create_publisher(JointState, "joint_states", reliable(100))
        self.ap = self.node.create_publisher(JointState, "actuator_pressures", reliable(100))
        self.run = self.node.create_publisher(TimeReference, "plant/time_reference", reliable(1, True))
        self.answers: dict[int, np.ndarray] = {}  # sample stamp -> command, in self.names order
        self.node.create_subscription(JointState, "valve_command", self.on_command, reliable(10))
        self.status: dict[str, str] = {}
        self.level, self.message = "", ""
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self.on_diagnostics, 10)
        self.epoch = 0
        self.k = 0

    def on_command(self, msg: JointState) -> None:
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        by_name = dict(zip(msg.name or URDF_ORDER, msg.position, strict=True))
        self.u = np.clip([by_name[n] for n in self.names], -1.0, 1.0)
        self.answers[stamp] = self.u.copy()

    def on_diagnostics(self, msg: DiagnosticArray) -> None:
        for s in msg.status:
            if s.hardware_id == "controller":
                self.status = {kv.key: kv.value for kv in s.values}
                self.level = str(s.level[0] if isinstance(s.level, bytes) else s.level)
                self.message = s.message

    def start(self) -> None:
        """The run: sample 0 on the next whole period of the wall clock (docs: plant/time_reference)."""
        now = time.time_ns() + self.offset
        self.epoch = (now // PERIOD_NS + 20) * PERIOD_NS
        msg = TimeReference(source="arm_driver")
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(self.epoch, 1_000_000_000)
        msg.time_ref.sec, msg.time_ref.nanosec = divmod(now, 1_000_000_000)
        self.run.publish(msg)

    def grid(self, k: int) -> int:
        return self.epoch + k * PERIOD_NS

    def sample(self) -> None:
        """Read the (toy) sensors and publish sample k, stamped 0.1 ms after its grid instant."""
        stamp = self.grid(self.k) + 100_000
        header_stamp = divmod(stamp, 1_000_000_000)
        js = JointState(name=self.names, position=self.q.tolist(), velocity=self.v.tolist(), effort=[0.0] * 3)
        js.header.stamp.sec, js.header.stamp.nanosec = header_stamp
        p1, p2 = np.full(3, 10.0e6), np.full(3, 8.0e6)
        ap = JointState(name=self.names, position=p1.tolist(), velocity=p2.tolist(), effort=[0.0] * 3)
        ap.header.stamp.sec, ap.header.stamp.nanosec = header_stamp
        self.js.publish(js)
        self.ap.publish(ap)
        self.k += 1

    def advance(self) -> None:
        """One period of the toy arm: the velocity follows the valve command (0.2 rad/s at full)."""
        self.v = 0.2 * self.u
        self.q = self.q + self.v / RATE_HZ


def drive(tmp_path: Path, clock_offset_ns: int = 0) -> Driver:
    """Run the driver for SAMPLES periods against the controller and trajectory processes."""
    domain = ros_domain()
    env = ros_env(domain)
    rate = ["-p", f"control_rate_hz:={RATE_HZ}"]
    controller = NodeProcess([PYTHON, "-m", "hydro_controller.controller_node", "--ros-args", "--params-file",
                              str(CONFIG), *rate, "-p", "controller:sources.plant:=arm_driver",
                              "-p", "controller:diagnostics_period:=0.2"], env, tmp_path / "controller.log")
    trajectory = NodeProcess([PYTHON, "-m", "hydro_trajectory.trajectory_node", "--ros-args", "--params-file",
                              str(CONFIG), *rate, "-p", "trajectory:sources.plant:=arm_driver"], env,
                             tmp_path / "trajectory.log")
    with processes(controller, trajectory), ros_context(domain) as ctx:
        from hydro_ros.executor import LeanExecutor

        executor = LeanExecutor(ctx)
        driver = Driver(ctx, clock_offset_ns)
        executor.add_node(driver.node)
        spin_until(executor, lambda: driver.js.get_subscription_count() >= 2 and driver.ap.get_subscription_count()
                   >= 1 and driver.run.get_subscription_count() >= 2, 120.0, "the controller and the trajectory")
        driver.start()
        deadline = time.monotonic() + 60.0
        while driver.k < SAMPLES and time.monotonic() < deadline:
            due = (driver.grid(driver.k) - driver.offset) * 1e-9  # on this host's clock
            wait = due - time.time()
            if wait > 0:
                executor.spin_once(min(wait, 0.05))
                continue
            driver.sample()
            executor.spin_once(0.0)
            driver.advance()
        spin_until(executor, lambda: bool(driver.status) and "clock_refused" in driver.status, 20.0,
                   f"the controller's status ({driver.status})")
        executor.spin_until(lambda: False, timeout_sec=0.5)
        executor.shutdown()
        driver.node.destroy_node()
    return driver


def test_a_plain_rclpy_driver_drives_the_controller(tmp_path: Path) -> None:
    driver = drive(tmp_path)
    stamps = {driver.grid(k) + 100_000 for k in range(SAMPLES)}
    answered = [s for s in driver.answers if s in stamps]
    assert all(s in stamps for s in driver.answers), "a command named a stamp the driver never sent"
    # the controller answers the newest complete sample: with a 5 ms period nearly every one
    assert len(answered) >= 0.8 * SAMPLES, (len(answered), driver.status)
    assert all(np.all(np.isfinite(u)) and np.all(np.abs(u) <= 1.0) for u in driver.answers.values())
    assert driver.status.get("dropped_joint_states", "0") == "0", driver.status
    assert driver.status["foreign_publishers"] == "", driver.status  # its samples are its source's
    assert driver.status["clock_refused"] == "False" and 0.0 < float(driver.status["sample_age_min_us"]) < 5000.0
    print(f"{len(answered)} of {SAMPLES} samples answered; controller: updates {driver.status['updates']}; "
          f"freshest sample age {driver.status['sample_age_min_us']} us")


def test_a_driver_clock_300_ms_ahead_is_refused(tmp_path: Path) -> None:
    """The plant's host clock 300 ms ahead (it broke the loop): no command at all, ERROR naming
    max_clock_offset, the samples counted as dropped for the clock."""
    driver = drive(tmp_path, 300_000_000)
    assert not driver.answers, len(driver.answers)
    assert driver.status["clock_refused"] == "True", driver.status
    assert "clock=" in driver.status["dropped_joint_states_by_reason"], driver.status
    assert driver.level == "2" and "max_clock_offset" in driver.message, (driver.level, driver.message)


def test_a_driver_clock_50_ms_behind_is_refused_within_a_second(tmp_path: Path) -> None:
    """50 ms behind: every sample arrives at least 50 ms old; the commands stop after at most the
    first second's window, with the freshest age reported."""
    driver = drive(tmp_path, -50_000_000)
    assert driver.status["clock_refused"] == "True", driver.status
    assert float(driver.status["sample_age_min_us"]) >= 50_000.0, driver.status
    assert len(driver.answers) <= 1.3 * RATE_HZ, len(driver.answers)  # only within the first window
    assert "max_clock_offset" in driver.message, driver.message
