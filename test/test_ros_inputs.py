"""Sane inputs, no poisoned state (issue 8, item 4): what the controller and the plant refuse, changing nothing.

The controller drops reference points outside the URDF joint limits or the configured velocity,
acceleration and jerk bounds, measurements no sensor of the arm gives (1e308), and sets stamped far
ahead of its clock; after them, its commands are bit for bit those of a controller that never saw
them (its integrals, weights and filters were not touched). The plant drops a command outside
[-1, 1] instead of clipping it.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from hydro_common.errors import MessageError
from hydro_common.params_file import node_params, read_params_file
from hydro_common.signals import Measurement
from hydro_controller.controller_node import ControllerNode
from hydro_controller.factory import make_controller
from hydro_model.trajectories import ReferenceSample
from hydro_ros.cdr import CommandCodec, JointStateCodec, ReferenceCodec
from hydro_ros.executor import LeanExecutor
from hydro_ros.node import COMMAND_QOS, REFERENCE_QOS, STATE_QOS, TIME_REFERENCE_QOS, diagnostics
from hydro_ros.owner import LOOK_PERIOD
from ros_helpers import CONFIG, ros_context, ros_domain, spin_until

NAMES = ["joint1", "joint2", "joint3"]
DT_NS = 1_000_000
P1, P2 = np.array([8.0e6, 9.0e6, 9.5e6]), np.array([5.0e6, 5.0e6, 5.0e6])


@pytest.fixture
def loop() -> Iterator[dict[str, Any]]:
    """A controller node (sim time) on a private domain and our client's publishers."""
    with ros_context(ros_domain(), ["--params-file", str(CONFIG)]) as ctx:
        executor = LeanExecutor(ctx)
        client = Node("client", context=ctx)
        executor.add_node(client)
        controller = ControllerNode(context=ctx, parameter_overrides=[
            Parameter("use_sim_time", value=True), Parameter("sources.plant", value="client"),
            Parameter("sources.trajectory", value="client")])
        executor.add_node(controller)
        commands: list[np.ndarray] = []
        codec = CommandCodec(NAMES)
        client.create_subscription(JointState, "valve_command", lambda b: commands.append(codec.decode(b)[1]),
                                   COMMAND_QOS, raw=True)
        pubs = {"js": client.create_publisher(JointState, "joint_states", STATE_QOS),
                "ap": client.create_publisher(JointState, "actuator_pressures", STATE_QOS),
                "ref": client.create_publisher(JointTrajectory, "reference", REFERENCE_QOS)}
        spin_until(executor, lambda: all(controller.subs[t].get_publisher_count() for t in ("joint_states",
                   "actuator_pressures", "reference")) and controller.cmd_pub.get_subscription_count()
                   and controller.started, 20.0, "matching")
        try:
            yield {"executor": executor, "controller": controller, "commands": commands, **pubs}
        finally:
            executor.shutdown()
            for node in (controller, client):
                node.destroy_node()


def _state(k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = k * 1e-3
    return np.array([0.01 * t, -0.02 * t, 0.005]), np.array([0.01, -0.02, 0.0]), np.zeros(3)


def _ref(k: int) -> ReferenceSample:
    t = k * 1e-3
    return ReferenceSample(np.array([0.1 * t, 0.05, -0.05]), np.array([0.1, 0.0, 0.0]), np.zeros(3), np.zeros(3))


def _send(loop: dict[str, Any], k: int, state: tuple[np.ndarray, ...] | None = None,
          ref: ReferenceSample | None = None, pressures: tuple[np.ndarray, np.ndarray] | None = None,
          stamp_ns: int | None = None) -> None:
    stamp = k * DT_NS if stamp_ns is None else stamp_ns
    q, v, tau = state if state is not None else _state(k)
    r = ref if ref is not None else _ref(k)
    p1, p2 = pressures if pressures is not None else (P1, P2)
    loop["ref"].publish(ReferenceCodec(NAMES).encode(stamp, r.position, r.velocity, r.acceleration, r.jerk))
    loop["js"].publish(JointStateCodec(NAMES).encode(stamp, q, v, tau))
    loop["ap"].publish(JointStateCodec(NAMES, "actuator_pressures").encode(stamp, p1, p2, np.zeros(3)))


def _drops(loop: dict[str, Any]) -> dict[str, dict[str, int]]:
    return {topic: dict(counter.counts) for topic, counter in loop["controller"].drops.items()}


def test_bad_inputs_are_dropped_and_leave_the_state_untouched(loop: dict[str, Any]) -> None:
    ex, commands = loop["executor"], loop["commands"]
    _send(loop, 1)
    spin_until(ex, lambda: len(commands) == 1, 20.0, "the answer to a valid set")  # the path works
    huge = np.array([1e308, 0.0, 0.0])
    bad_sets = [
        {"ref": ReferenceSample(np.array([0.0, 1.5, 0.0]), np.zeros(3), np.zeros(3), np.zeros(3))},  # past the URDF
        {"ref": ReferenceSample(np.zeros(3), np.array([0.0, 0.0, 5.0]), np.zeros(3), np.zeros(3))},  # too fast
        {"ref": ReferenceSample(np.zeros(3), np.zeros(3), np.array([100.0, 0.0, 0.0]), np.zeros(3))},
        {"ref": ReferenceSample(huge, huge, huge, huge)},
        {"state": (huge, np.zeros(3), np.zeros(3))},
        {"state": (np.zeros(3), np.array([0.0, 1e6, 0.0]), np.zeros(3))},
        {"pressures": (np.array([1e308, 1e6, 1e6]), P2)},
    ]
    for i, change in enumerate(bad_sets):
        _send(loop, 2 + i, **change)
    _send(loop, 20, stamp_ns=5_000_000_000 + 20 * DT_NS)  # a whole set stamped 5 s ahead
    expected_drops = {"joint_states": 2 + 1, "actuator_pressures": 1 + 1, "reference": 4 + 1}
    spin_until(ex, lambda: all(loop["controller"].drops[t].total >= n for t, n in expected_drops.items()), 20.0,
               "the bad halves to be dropped")
    drops = _drops(loop)
    assert drops["reference"] == {"bounds": 4, "future": 1}, drops
    assert drops["joint_states"] == {"bounds": 2, "future": 1}, drops
    assert drops["actuator_pressures"] == {"bounds": 1, "future": 1}, drops
    assert len(commands) == 1 and loop["controller"].updates == 1
    # not silenced by the stamp from the future, and the state as if nothing had come
    for k in (30, 31):
        _send(loop, k)
    spin_until(ex, lambda: len(commands) == 3, 20.0, "answers after the bad input")
    sections = read_params_file(CONFIG)
    clean = make_controller(node_params(sections, "controller"))
    for k, u in zip((1, 30, 31), commands, strict=True):
        q, v, tau = _state(k)
        expected = clean.update(k * 1e-3, Measurement(q, v, tau, P1, P2), _ref(k))
        assert np.array_equal(u, expected), k
        assert np.all(np.isfinite(u))


def test_the_controller_reads_only_its_plant_and_trajectory(loop: dict[str, Any]) -> None:
    """A stray node's well-formed samples on the grid (ahead of the plant's), its reference points and
    one plant/time_reference are dropped and counted (reason foreign_publisher); the controller goes
    on answering its own sources, on the grid it had, with the law's state as if nothing had come."""
    from sensor_msgs.msg import TimeReference

    from hydro_ros.msgs import run_reference

    ex, commands, controller = loop["executor"], loop["commands"], loop["controller"]
    _send(loop, 1)
    spin_until(ex, lambda: len(commands) == 1, 20.0, "the answer to a valid set")  # the path works
    stray = Node("stray", context=controller.context)
    ex.add_node(stray)
    try:
        pubs = {"js": stray.create_publisher(JointState, "joint_states", STATE_QOS),
                "ap": stray.create_publisher(JointState, "actuator_pressures", STATE_QOS),
                "ref": stray.create_publisher(JointTrajectory, "reference", REFERENCE_QOS)}
        run = stray.create_publisher(TimeReference, "plant/time_reference", TIME_REFERENCE_QOS)
        spin_until(ex, lambda: all(p.get_subscription_count() for p in pubs.values())
                   and run.get_subscription_count(), 20.0, "the stray publishers to match")
        run.publish(run_reference(5_000_000_000, 1))
        off = _state(2)[0] + 0.05
        _send(pubs, 2, state=(off, np.zeros(3), np.zeros(3)))  # 50 mrad off, the sample the plant sends next
        spin_until(ex, lambda: all(controller.drops[t].counts.get("foreign_publisher", 0) >= 1 for t in
                                   ("joint_states", "actuator_pressures", "reference", "plant/time_reference")),
                   20.0, "the stray messages to be dropped")
        assert len(commands) == 1 and controller.updates == 1 and controller.follow.runs == 0
        _send(loop, 2)
        spin_until(ex, lambda: len(commands) == 2, 20.0, "the answer to the plant's own sample")
        clean = make_controller(node_params(read_params_file(CONFIG), "controller"))
        for k, u in zip((1, 2), commands, strict=True):
            q, v, tau = _state(k)
            assert np.array_equal(u, clean.update(k * 1e-3, Measurement(q, v, tau, P1, P2), _ref(k))), k
        stats = controller.stats()
        assert stats["dropped_joint_states_by_reason"] == {"foreign_publisher": 1}, stats
        level, message = controller.status()  # the intruder is named, at ERROR
        assert level == DiagnosticStatus.ERROR and "joint_states from /stray (1 refused)" in message, message
        assert "reference from /stray" in stats["foreign_publishers"], stats
    finally:
        ex.remove_node(stray)
        stray.destroy_node()


def test_plant_refuses_commands_outside_the_valve_range() -> None:
    codec = CommandCodec(NAMES)
    for u in ([1.0 + 1e-12, 0.0, 0.0], [0.0, -3.0, 0.0], [0.0, 0.0, 1e308]):
        with pytest.raises(MessageError) as info:
            codec.decode(codec.encode(0, np.array(u)))
        assert info.value.reason == "range"
    assert np.array_equal(codec.decode(codec.encode(0, np.array([1.0, -1.0, 0.5])))[1], [1.0, -1.0, 0.5])


def test_the_plant_obeys_one_publisher(tmp_path: Any) -> None:
    """The controller's publisher owns valve_command: a stranger's commands are refused one by one (the
    owner's go on being obeyed) and the plant's status is ERROR naming it; a second publisher of the
    owner node is refused while the first is in the graph, and succeeds it once it is gone."""
    from diagnostic_msgs.msg import DiagnosticStatus

    from hydro_plant.plant_node import PlantNode

    codec = CommandCodec(NAMES)
    with ros_context(ros_domain(), ["--params-file", str(CONFIG)]) as ctx:
        executor = LeanExecutor(ctx)
        plant = PlantNode(context=ctx, parameter_overrides=[
            Parameter("mode", value="lockstep"), Parameter("start.joint_states_subscribers", value=0),
            Parameter("start.actuator_pressures_subscribers", value=0)])
        owner_node, stray_node = Node("controller", context=ctx), Node("stray", context=ctx)
        for node in (plant, owner_node, stray_node):
            executor.add_node(node)
        try:
            owner = owner_node.create_publisher(JointState, "valve_command", COMMAND_QOS)
            spin_until(executor, lambda: plant.state == "running", 20.0, "the plant to start")

            def command(pub: Any, expect: int) -> None:
                pub.publish(codec.encode(plant.grid.stamp_ns(plant.k), np.full(3, 0.01)))  # the awaited sample
                spin_until(executor, lambda: plant.commands + plant.drops.total >= expect, 20.0, "the command")

            command(owner, 1)
            assert plant.commands == 1 and plant.topics.owner.owner == "/controller"
            stray = stray_node.create_publisher(JointState, "valve_command", COMMAND_QOS)
            spin_until(executor, lambda: plant.topics.command.get_publisher_count() == 2
                       and len(plant.get_publishers_info_by_topic("/valve_command")) == 2, 20.0, "the second publisher")
            command(stray, 2)
            command(owner, 3)  # the owner drives on: a stranger can neither drive nor stop the arm
            assert plant.commands == 2 and plant.drops.counts == {"foreign_publisher": 1}, plant.drops.counts
            statuses: list[Any] = []
            plant.topics.diagnostics.publish = lambda msg: statuses.append(msg.status[0])  # type: ignore[method-assign]
            plant.publish_diagnostics()
            assert statuses[-1].level == DiagnosticStatus.ERROR and "/stray" in statuses[-1].message
            assert plant.stats()["foreign_publishers"] == "/stray"
            # a namesake of the owner (a second publisher of /controller) while the first is in the graph
            second = owner_node.create_publisher(JointState, "valve_command", COMMAND_QOS)
            spin_until(executor, lambda: len(plant.get_publishers_info_by_topic("/valve_command")) == 3, 20.0,
                       "the owner's second publisher")
            command(second, 4)
            assert plant.commands == 2 and plant.drops.counts == {"foreign_publisher": 2}, plant.drops.counts
            owner_node.destroy_publisher(owner)  # the first leaves: the second succeeds it
            spin_until(executor, lambda: len(plant.get_publishers_info_by_topic("/valve_command")) == 2, 20.0,
                       "the first publisher to leave")
            time.sleep(LOOK_PERIOD)  # the plant asks the graph again at most this often
            command(second, 5)
            assert plant.commands == 3 and plant.topics.owner.successions == 1, (plant.commands, plant.drops.counts)
        finally:
            executor.shutdown()
            for node in (plant, owner_node, stray_node):
                node.destroy_node()


def test_a_named_owner_refuses_anyone_else() -> None:
    from hydro_plant.plant_node import PlantNode

    codec = CommandCodec(NAMES)
    with ros_context(ros_domain(), ["--params-file", str(CONFIG)]) as ctx:
        executor = LeanExecutor(ctx)
        plant = PlantNode(context=ctx, parameter_overrides=[
            Parameter("mode", value="lockstep"), Parameter("start.joint_states_subscribers", value=0),
            Parameter("start.actuator_pressures_subscribers", value=0), Parameter("command_owner", value="controller")])
        impostor = Node("impostor", context=ctx)
        for node in (plant, impostor):
            executor.add_node(node)
        try:
            pub = impostor.create_publisher(JointState, "valve_command", COMMAND_QOS)
            spin_until(executor, lambda: plant.state == "running", 20.0, "the plant to start")
            pub.publish(codec.encode(0, np.zeros(3)))
            spin_until(executor, lambda: plant.drops.total == 1, 20.0, "the command to be refused")
            assert plant.commands == 0 and plant.drops.counts == {"foreign_publisher": 1}
        finally:
            executor.shutdown()
            for node in (plant, impostor):
                node.destroy_node()


def test_use_sim_time_is_read_only_once_a_node_runs() -> None:
    """Set at run time, use_sim_time switched a node's clock under its loop (the controller dropped every
    sample as future, the trajectory stopped its points); each node refuses it with a reason."""
    from hydro_controller.controller_node import ControllerNode
    from hydro_plant.plant_node import PlantNode
    from hydro_trajectory.trajectory_node import TrajectoryNode

    with ros_context(ros_domain(), ["--params-file", str(CONFIG)]) as ctx:
        nodes = [cls(context=ctx, parameter_overrides=[Parameter("autostart", value=False)])
                 for cls in (PlantNode, ControllerNode)] + [TrajectoryNode(context=ctx)]
        try:
            for node in nodes:
                result = node.set_parameters([Parameter("use_sim_time", value=True)])[0]
                assert not result.successful and "read-only" in result.reason, (node.get_name(), result.reason)
                assert node.get_parameter("use_sim_time").value is False
        finally:
            for node in nodes:
                node.destroy_node()


def test_run_time_gains_are_bounded_by_their_spec() -> None:
    """A finite but huge gain (k1 = 1e308 froze lockstep, k3 = 1e6 and beta2 = 1e9 drove joints past their
    velocity limits) is refused with its range in the reason; one inside the range is taken."""
    from hydro_controller.controller_node import ControllerNode

    with ros_context(ros_domain(), ["--params-file", str(CONFIG)]) as ctx:
        node = ControllerNode(context=ctx, parameter_overrides=[Parameter("autostart", value=False)])
        try:
            huge = (("gains.k1", [1e308, 20.0, 20.0], "6000"), ("gains.k3", [1e6, 80.0, 80.0], "8000"),
                    ("gains.beta2", [1e9, 100.0, 150.0], "100000"))
            for name, value, bound in huge:
                result = node.set_parameters([Parameter(name, value=value)])[0]
                assert not result.successful and name in result.reason and bound in result.reason, result.reason
            ok = node.set_parameters([Parameter("gains.k3", value=[120.0, 80.0, 80.0])])[0]
            assert ok.successful, ok.reason
        finally:
            node.destroy_node()


def test_the_trajectory_takes_its_time_only_from_the_plant() -> None:
    """One plant/time_reference from a stray node (origin 5 s back) would have moved every point 5 s
    ahead; it is dropped and counted, and the plant's own is taken."""
    from sensor_msgs.msg import TimeReference

    from hydro_ros.msgs import run_reference
    from hydro_trajectory.trajectory_node import TrajectoryNode

    with ros_context(ros_domain(), ["--params-file", str(CONFIG)]) as ctx:
        executor = LeanExecutor(ctx)
        trajectory = TrajectoryNode(context=ctx)
        stray, plant = Node("stray", context=ctx), Node("plant", context=ctx)
        for node in (trajectory, stray, plant):
            executor.add_node(node)
        try:
            pubs = [n.create_publisher(TimeReference, "plant/time_reference", TIME_REFERENCE_QOS)
                    for n in (stray, plant)]
            spin_until(executor, lambda: all(p.get_subscription_count() for p in pubs), 20.0, "matching")
            now = time.time_ns()
            pubs[0].publish(run_reference(now - 5_000_000_000, now))
            spin_until(executor, lambda: trajectory.drops.counts.get("foreign_publisher", 0) == 1, 20.0,
                       "the stray time reference to be dropped")
            assert trajectory.runs == 0 and not trajectory.origin_known
            level, message = trajectory.status()
            assert level == DiagnosticStatus.ERROR and "plant/time_reference from /stray" in message, message
            pubs[1].publish(run_reference(now, now))
            spin_until(executor, lambda: trajectory.runs == 1, 20.0, "the plant's own")
            assert trajectory.grid.origin_ns == now
        finally:
            executor.shutdown()
            for node in (trajectory, stray, plant):
                node.destroy_node()


def test_a_burst_of_lifecycle_requests_is_answered_whole() -> None:
    """40 get_state requests at once, then 40 change_state requests at once: every one is answered
    (the node's lifecycle services queue LIFECYCLE_QUEUE_DEPTH requests; rcl_lifecycle's own kept 10
    and lost the rest unanswered), the transitions refused with ``success = False``, each state change
    announced on ``~/transition_event``. A burst beyond the queue is reported on /diagnostics. (The client's
    own request writer keeps its QoS depth of requests unacknowledged: rclpy's default of 10 loses the
    rest of a larger burst before it reaches any node.)"""
    from lifecycle_msgs.msg import Transition, TransitionEvent
    from lifecycle_msgs.srv import ChangeState, GetState
    from rclpy.qos import QoSProfile

    from hydro_plant.plant_node import PlantNode
    from hydro_ros.node import LIFECYCLE_QUEUE_DEPTH

    with ros_context(ros_domain(), ["--params-file", str(CONFIG)]) as ctx:
        executor = LeanExecutor(ctx)
        plant = PlantNode(context=ctx, parameter_overrides=[Parameter("autostart", value=False)])
        client = Node("burster", context=ctx)
        for node in (plant, client):
            executor.add_node(node)
        events: list[TransitionEvent] = []
        client.create_subscription(TransitionEvent, "/plant/transition_event", events.append, 100)
        try:
            deep = QoSProfile(depth=LIFECYCLE_QUEUE_DEPTH * 2)
            get = client.create_client(GetState, "/plant/get_state", qos_profile=deep)
            change = client.create_client(ChangeState, "/plant/change_state", qos_profile=deep)
            spin_until(executor, lambda: get.service_is_ready() and change.service_is_ready(), 20.0, "the services")
            def status() -> dict[str, str]:
                msg = diagnostics(plant, 0, "test", {})
                return {kv.key: kv.value for kv in msg.status[0].values}

            burst = [get.call_async(GetState.Request()) for _ in range(40)]
            spin_until(executor, lambda: all(f.done() for f in burst), 20.0, "40 answers")
            assert {f.result().current_state.label for f in burst} == {"unconfigured"}
            configure = ChangeState.Request(transition=Transition(id=Transition.TRANSITION_CONFIGURE))
            changes = [change.call_async(configure) for _ in range(40)]
            spin_until(executor, lambda: all(f.done() for f in changes), 60.0, "40 transition answers")
            assert [f.result().success for f in changes] == [True] + [False] * 39
            spin_until(executor, lambda: len(events) >= 2, 20.0, "the transition events")
            assert [(e.start_state.label, e.goal_state.label) for e in events] == [
                ("unconfigured", "configuring"), ("configuring", "inactive")]
            assert "service_queues_overflowed" not in status()
            flood = [get.call_async(GetState.Request()) for _ in range(LIFECYCLE_QUEUE_DEPTH + 50)]
            spin_until(executor, lambda: sum(f.done() for f in flood) >= LIFECYCLE_QUEUE_DEPTH, 30.0,
                       "the queue's answers")
            executor.spin_until(lambda: False, timeout_sec=0.3)
            assert status()["service_queues_overflowed"] == "/plant/get_state=1"
        finally:
            executor.shutdown()
            for node in (plant, client):
                node.destroy_node()
