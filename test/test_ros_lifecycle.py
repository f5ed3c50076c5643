"""The plant and the controller are managed (lifecycle) nodes, driven here through the standard
lifecycle services from the test's own client, as a lifecycle manager or ``ros2 lifecycle`` would.

One executor runs the three nodes (realtime, 1 kHz) and the test's client: configure, activate,
deactivate (the plant's safe hold), activate again (the loop goes on), cleanup, shutdown.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from hydro_controller.controller_node import ControllerNode
from hydro_plant.plant_node import PlantNode
from hydro_ros.cdr import JointStateCodec, ReferenceCodec
from hydro_ros.executor import LeanExecutor
from hydro_ros.node import qos
from hydro_trajectory.trajectory_node import TrajectoryNode
from ros_helpers import CONFIG, ros_context, ros_domain, spin_until

NAMES = ["joint1", "joint2", "joint3"]


class Client:
    """The test's lifecycle client and observer: services of plant and controller, samples, status."""

    def __init__(self, ctx: Any, executor: LeanExecutor) -> None:
        self.node = Node("lifecycle_tester", context=ctx)
        self.executor = executor
        executor.add_node(self.node)
        self.change = {name: self.node.create_client(ChangeState, f"/{name}/change_state")
                       for name in ("plant", "controller")}
        self.get = {name: self.node.create_client(GetState, f"/{name}/get_state") for name in ("plant", "controller")}
        self.states: dict[int, np.ndarray] = {}
        self.velocities: dict[int, np.ndarray] = {}
        self.refs: dict[int, np.ndarray] = {}
        self.valves: dict[int, tuple[np.ndarray, bool]] = {}  # valve_states: (applied command, locked)
        self.status: dict[str, dict[str, str]] = {}
        js, ref, vs = JointStateCodec(NAMES), ReferenceCodec(NAMES), JointStateCodec(NAMES, "valve_states")

        def on_state(data: bytes) -> None:
            stamp, q, v, _ = js.decode(data)
            self.states[stamp], self.velocities[stamp] = q, v

        def on_ref(data: bytes) -> None:
            points = ref.decode(data)
            for stamp, x in zip(points.stamps_ns, points.position, strict=True):
                self.refs[stamp] = x

        def on_valves(data: bytes) -> None:
            stamp, _, u, locked = vs.decode(data)
            self.valves[stamp] = (u, bool(locked.any()))

        def on_diag(msg: DiagnosticArray) -> None:
            for status in msg.status:
                self.status[status.hardware_id] = {kv.key: kv.value for kv in status.values}

        self.node.create_subscription(JointState, "joint_states", on_state, qos(5000), raw=True)
        self.node.create_subscription(JointTrajectory, "reference", on_ref, qos(5000, transient_local=True), raw=True)
        self.node.create_subscription(JointState, "valve_states", on_valves, qos(5000), raw=True)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 50)

    def first_released(self, after: int) -> tuple[int, np.ndarray]:
        """The first sample after ``after`` with the locks open, and the command applied over its period."""
        stamp = min(s for s, (_, locked) in self.valves.items() if s > after and not locked)
        return stamp, self.valves[stamp][0]

    def _call(self, client: Any, request: Any) -> Any:
        spin_until(self.executor, client.service_is_ready, 10.0, f"service {client.srv_name}")
        future = client.call_async(request)
        spin_until(self.executor, future.done, 10.0, f"the answer of {client.srv_name}")
        return future.result()

    def transition(self, node: str, transition_id: int) -> bool:
        return bool(self._call(self.change[node], ChangeState.Request(transition=Transition(id=transition_id))).success)

    def state(self, node: str) -> str:
        return str(self._call(self.get[node], GetState.Request()).current_state.label)

    def errors(self, since: int = 0) -> np.ndarray:
        """|q - reference| [rad] of every sample stamped at or after ``since`` with both, by stamp."""
        stamps = sorted(s for s in self.states if s >= since and s in self.refs)
        return np.array([np.abs(self.states[s] - self.refs[s]) for s in stamps]).reshape(-1, len(NAMES))

    def wait(self, seconds: float) -> None:
        self.executor.spin_until(lambda: False, timeout_sec=seconds, poll=0.02)


@pytest.fixture()
def stack() -> Iterator[tuple[Client, PlantNode, ControllerNode, TrajectoryNode]]:
    """The three nodes in realtime on one executor; plant and controller wait unconfigured."""
    with ros_context(ros_domain(), ["--params-file", str(CONFIG)]) as ctx:
        executor = LeanExecutor(ctx)
        client = Client(ctx, executor)
        plant = PlantNode(context=ctx, parameter_overrides=[
            Parameter("autostart", value=False), Parameter("mode", value="realtime"),
            Parameter("start.joint_states_subscribers", value=3),  # controller, trajectory, tester
            # lifecycle, not load: a loaded machine must not trip the overload hold here (test_ros_nodes does)
            Parameter("overload.max_late_share", value=1.0)])
        controller = ControllerNode(context=ctx, parameter_overrides=[Parameter("autostart", value=False)])
        trajectory = TrajectoryNode(context=ctx, parameter_overrides=[Parameter("start.reference_subscribers",
                                                                                value=2)])
        nodes = [plant, controller, trajectory]
        for node in nodes:
            executor.add_node(node)
        try:
            yield client, plant, controller, trajectory
        finally:
            executor.shutdown()
            for node in [*nodes, client.node]:
                node.destroy_node()


def test_lifecycle_services_drive_plant_and_controller(stack: tuple[Client, PlantNode, ControllerNode, Any]) -> None:
    client, plant, controller, _ = stack
    T = Transition
    assert client.state("plant") == client.state("controller") == "unconfigured"
    assert client.node.count_publishers("joint_states") == 0 and client.node.count_publishers("valve_command") == 0
    assert not client.transition("plant", T.TRANSITION_ACTIVATE)  # not a transition of unconfigured

    for name in ("plant", "controller"):
        assert client.transition(name, T.TRANSITION_CONFIGURE)
        assert client.state(name) == "inactive"
    spin_until(client.executor, lambda: client.node.count_publishers("joint_states") == 1
               and client.node.count_publishers("valve_command") == 1, 10.0, "the configured publishers")
    client.wait(0.2)
    assert client.states == {} and plant.state == "idle"  # inactive: nothing published yet

    assert client.transition("controller", T.TRANSITION_ACTIVATE)
    assert client.transition("plant", T.TRANSITION_ACTIVATE)
    assert client.state("plant") == client.state("controller") == "active"
    spin_until(client.executor, lambda: plant.commands >= 1000, 60.0, "1000 commands applied")
    assert np.isfinite(client.errors()).all()  # (how well realtime tracks: test_ros_stack and the benchmarks)

    # deactivate the plant: valves null and locked, commands refused, the state still published
    assert client.transition("plant", T.TRANSITION_DEACTIVATE)
    assert plant.safety == "safe_hold" and plant.safety_reason == "inactive" and not plant.u.any()
    commands, published = plant.commands, plant.published
    spin_until(client.executor, lambda: plant.drops.counts.get("inactive", 0) >= 50 and plant.published > published
               + 600, 20.0, "refused commands and 0.6 s of samples")  # rest: docs/safety.md
    assert plant.commands == commands and not plant.u.any() and plant.plant.locked
    at_rest = client.states[max(client.states)]
    client.wait(1.0)
    assert np.abs(client.states[max(client.states)] - at_rest).max() < 5e-3  # locked, it holds
    plant.publish_diagnostics()
    spin_until(client.executor, lambda: client.status.get("plant", {}).get("safety_reason") == "inactive", 5.0,
               "the safe hold in /diagnostics")
    assert client.status["plant"]["safety_state"] == "safe_hold"
    assert client.status["plant"]["lifecycle_state"] == "inactive"

    # activate again: commands are applied again, the safe hold ends, the loop closes, bumpless: the
    # controller sent the null the plant held meanwhile (its law not run), so the first command the
    # plant applies is that null; then the controller rejoins the trajectory from the pose held
    resumed = max(client.states)
    assert controller.follow.hold.commands > 0  # while the plant held, the controller sent its null
    assert client.transition("plant", T.TRANSITION_ACTIVATE)
    spin_until(client.executor, lambda: plant.commands >= commands + 1000, 60.0, "1000 commands after activate")
    # (on a loaded machine a late command may put it back into the hold for a moment: wait for running)
    spin_until(client.executor, lambda: plant.safety == "running", 10.0, "the plant running")
    _, applied = client.first_released(resumed)
    assert not applied.any(), f"the first command after activate is {applied}, not the null held"
    assert controller.follow.rejoins.get("hold", 0) >= 1, controller.follow.rejoins
    assert np.isfinite(client.errors(resumed)).all()

    # deactivate the controller: no commands, so the plant's timeout puts it in the safe hold
    assert client.transition("controller", T.TRANSITION_DEACTIVATE)
    spin_until(client.executor, lambda: plant.safety_reason == "command_timeout", 5.0, "the command timeout")
    updates = controller.updates
    client.wait(0.2)
    assert controller.updates == updates and not plant.u.any()
    held = max(client.states)
    assert client.transition("controller", T.TRANSITION_ACTIVATE)
    spin_until(client.executor, lambda: plant.safety == "running" and controller.updates > updates + 500, 30.0,
               "the loop after the controller's activate")
    # bumpless here too: its first command is the null the plant holds, then it rejoins the trajectory
    _, applied = client.first_released(held)
    assert not applied.any(), f"the first command after the controller's activate is {applied}"
    assert sum(controller.follow.rejoins.values()) >= 2, controller.follow.rejoins

    # deactivate and clean up: the entities are gone; shutdown finalizes and ends the node's run
    for name in ("plant", "controller"):
        assert client.transition(name, T.TRANSITION_DEACTIVATE)
        assert client.transition(name, T.TRANSITION_CLEANUP)
        assert client.state(name) == "unconfigured"
    spin_until(client.executor, lambda: client.node.count_publishers("joint_states") == 0
               and client.node.count_publishers("valve_command") == 0, 10.0, "the publishers to go")
    assert plant.state == "unconfigured" and plant.published == 0 and controller.updates == 0
    for name, node in (("plant", plant), ("controller", controller)):
        assert client.transition(name, T.TRANSITION_UNCONFIGURED_SHUTDOWN)
        assert client.state(name) == "finalized"
        assert node.done.done() and node.done.result() == 0
