"""The arm node over a second arm: a scripted one, no simulator. The node runs over it unchanged.

The scripted arm integrates ``q_dot = GAIN * u`` per joint and records every call the node makes,
so each test checks the hardware boundary from the arm's side: what was written (the command and
its arrival within the period), when the period advanced, when the safe hold was taken and left.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from hydro_common.arm import ArmInterface
from hydro_common.signals import Measurement, ValveState
from hydro_ros.arm_node import ArmNode
from hydro_ros.cdr import JointStateCodec
from hydro_ros.executor import LeanExecutor
from hydro_ros.msgs import command_msg
from hydro_ros.node import COMMAND_QOS, qos
from hydro_ros.runtime import prepare_loop
from ros_helpers import ros_tester, spin_until

NAMES = ["swing", "boom"]
RATE_HZ = 500.0  # not the plant's 1 kHz: the node takes its period from the arm
GAIN = 2.0  # rad/s per unit of command


class ScriptedArm:
    """A two-joint arm whose angle integrates ``GAIN * u``; every call the node makes is recorded."""

    joint_names = NAMES
    control_rate_hz = RATE_HZ
    areas = (np.array([1e-3, 2e-3]), np.array([5e-4, 1e-3]))

    def __init__(self) -> None:
        self.q = np.array([0.1, -0.2])
        self.u = np.zeros(2)
        self.held = False  # at rest with the valves null until the first write
        self.calls: list[tuple[str, Any]] = []

    def read(self) -> Measurement:
        return Measurement(self.q.copy(), GAIN * self.u, np.zeros(2), np.full(2, 10e6), np.full(2, 5e6))

    def valves(self) -> ValveState:
        return ValveState(self.u.copy(), self.u.copy(), np.full(2, 1.0 if self.held else 0.0))

    def truth(self) -> Measurement | None:
        return None

    def write(self, u: np.ndarray, after: float) -> None:
        self.calls.append(("write", (u.copy(), after)))
        self.u = u.copy()

    def advance(self) -> None:
        self.calls.append(("advance", None))
        if not self.held:
            self.q = self.q + GAIN * self.u / RATE_HZ

    def hold(self) -> None:
        self.calls.append(("hold", None))
        self.u, self.held = np.zeros(2), True

    def release(self) -> None:
        self.calls.append(("release", None))
        self.held = False

    def reset(self) -> None:
        self.calls.append(("reset", None))
        self.q = np.array([0.1, -0.2])

    def fault(self) -> str | None:
        return None

    def stats(self) -> dict[str, Any]:
        return {"arm": "scripted", "writes": sum(1 for c, _ in self.calls if c == "write")}

    def count(self, call: str) -> int:
        return sum(1 for c, _ in self.calls if c == call)


@pytest.fixture
def ros() -> Iterator[tuple[Any, LeanExecutor, Node]]:
    """A context on a private domain (no params file: the arm node's defaults), an executor, a test node."""
    with ros_tester() as triple:
        yield triple


def arm_node(ros: tuple[Any, LeanExecutor, Node], arm: ScriptedArm, **values: Any) -> tuple[ArmNode, list[Any]]:
    """The arm node over ``arm`` (the test node its command owner), and the samples it publishes."""
    ctx, executor, tester = ros
    overrides = [Parameter(k, value=v) for k, v in {"command_owner": "tester", "diagnostics_period": 0.1,
                                                    "start.actuator_pressures_subscribers": 0, **values}.items()]
    node = ArmNode("arm", (), lambda arm_values, own: arm, context=ctx, parameter_overrides=overrides)
    prepare_loop([node])  # as run_node does: no collection of the start-up heap lands on a tick
    executor.add_node(node)
    codec = JointStateCodec(NAMES)
    samples: list[Any] = []
    tester.create_subscription(JointState, "joint_states", lambda d: samples.append(codec.decode(d)), qos(5000),
                               raw=True)
    return node, samples


def test_the_scripted_arm_is_an_arm() -> None:
    assert isinstance(ScriptedArm(), ArmInterface)


def test_lockstep_over_the_scripted_arm(ros: tuple[Any, LeanExecutor, Node]) -> None:
    """Each stamped answer is written once, at the period's start, then the period advances and the
    next sample carries the arm's reading; the grid is the arm's 500 Hz; deactivate is the arm's hold."""
    _, executor, tester = ros
    arm = ScriptedArm()
    node, samples = arm_node(ros, arm, mode="lockstep", duration=0.02)
    commands = tester.create_publisher(JointState, "valve_command", COMMAND_QOS)
    spin_until(executor, lambda: len(samples) == 1, 20.0, "sample 0")
    u = np.array([0.5, -0.25])
    for k in range(10):
        assert samples[-1][0] == k * 2_000_000  # the arm's period, 2 ms
        commands.publish(command_msg(NAMES[::-1], k * 2_000_000, u[::-1]))  # by name, in any order
        spin_until(executor, lambda k=k: len(samples) == k + 2 or node.state == "finished", 20.0, f"sample {k + 1}")
    assert node.state == "finished" and arm.count("write") == 10 and arm.count("advance") == 10
    writes = [args for call, args in arm.calls if call == "write"]
    assert all(np.array_equal(w, u) and after == 0.0 for w, after in writes)
    assert arm.count("hold") == 0 and arm.count("release") == 0  # never held, so nothing to release
    np.testing.assert_allclose(samples[-1][1], [0.1 + 9 * 0.5 * GAIN / RATE_HZ, -0.2 - 9 * 0.25 * GAIN / RATE_HZ])
    stats = node.stats()
    assert stats["arm"] == "scripted" and stats["writes"] == 10 and stats["dropped_commands"] == 0
    node.deactivate()
    assert arm.calls[-1] == ("hold", None) and node.safety_reason == "inactive"


def test_realtime_over_the_scripted_arm_holds_on_a_timeout(ros: tuple[Any, LeanExecutor, Node]) -> None:
    """Realtime at the arm's rate: a command is written with its arrival within the period; with no
    more, the arm is held after command_timeout_periods (here 10, 20 ms), and a new answer releases it."""
    _, executor, tester = ros
    arm = ScriptedArm()
    node, samples = arm_node(ros, arm, mode="realtime", command_timeout_periods=10)
    commands = tester.create_publisher(JointState, "valve_command", COMMAND_QOS)
    diags: list[Any] = []
    tester.create_subscription(DiagnosticArray, "/diagnostics", diags.append, 10)
    spin_until(executor, lambda: len(samples) >= 3, 20.0, "samples")
    gaps = np.diff([s[0] for s in samples])
    assert np.all(gaps % 2_000_000 == 0) and 2_000_000 in gaps, gaps  # the arm's grid (a late tick skips a sample)
    commands.publish(command_msg(NAMES, samples[-1][0], np.array([0.3, 0.3])))
    spin_until(executor, lambda: arm.count("write") == 1, 10.0, "the command written")
    (u, after), = (args for call, args in arm.calls if call == "write")
    assert np.array_equal(u, [0.3, 0.3]) and -0.002 < after < 0.5, after  # its arrival (late on a loaded host)
    spin_until(executor, lambda: node.timeouts == 1, 10.0, "the command timeout")
    assert arm.held and node.safety_reason == "command_timeout"
    spin_until(executor, lambda: any(d.status[0].hardware_id == "arm" and "timeout" in d.status[0].message
                                     for d in diags), 10.0, "a status naming the timeout")
    commands.publish(command_msg(NAMES, samples[-1][0], np.array([0.1, 0.1])))
    spin_until(executor, lambda: arm.count("write") == 2, 10.0, "the next command")
    assert not arm.held and node.safety == "running"
    time.sleep(0.01)
    executor.spin_once(0.0)
    assert node.arm is arm and node.n == 2 and node.grid.dt_ns == 2_000_000
