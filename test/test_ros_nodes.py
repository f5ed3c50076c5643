"""The ROS node layer in one process: lockstep integration, message codecs, bad input, parameters.

Every test runs its nodes on a private ROS domain with one :class:`LeanExecutor`; the only
processes started here are those of the bad-parameter test (a node must exit with a message).
"""

from __future__ import annotations

import subprocess
import threading
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import FloatingPointRange, ParameterType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory

from hydro_analysis.sim import simulate
from hydro_bag.recorder import default_typestore
from hydro_common.errors import ConfigError, MessageError
from hydro_common.params_file import node_params, read_params_file
from hydro_common.signals import Measurement
from hydro_controller.controller_node import ControllerNode
from hydro_controller.factory import make_controller
from hydro_model.trajectories import trajectory_from_params
from hydro_plant.plant import HydraulicManipulatorPlant, measure
from hydro_plant.plant_node import PlantNode
from hydro_ros.cdr import CommandCodec, JointStateCodec, ReferenceCodec, SignalsCodec, encode_clock
from hydro_ros.executor import LeanExecutor, make_passive
from hydro_ros.msgs import (
    SampleGrid,
    command_msg,
    from_array,
    joint_state,
    ns_to_stamp,
    read_signals,
    reference_msg,
    reference_points_msg,
    signals_msg,
    stamp_to_ns,
)
from hydro_ros.node import COMMAND_QOS, REFERENCE_QOS, STATE_QOS, DropCounter, Histogram, qos
from hydro_ros.topics import REFERENCE_MAX_POINTS
from hydro_trajectory.trajectory_node import TrajectoryNode
from ros_helpers import CONFIG, PYTHON, live_nodes, ros_context, ros_domain, ros_env, ros_tester, spin_until

NAMES = ["joint1", "joint2", "joint3"]
DT_NS = 1_000_000
#: the test node speaks for the plant and the trajectory (the controller reads only their publishers)
TESTER_SOURCES = {"sources.plant": "tester", "sources.trajectory": "tester"}


def params(**values: Any) -> list[Parameter]:
    return [Parameter(k, value=v) for k, v in values.items()]


class Probe:
    """A test node: records joint_states and reference by stamp, valve commands in order."""

    def __init__(self, context: Any, executor: LeanExecutor) -> None:
        self.node = Node("probe", context=context)
        executor.add_node(self.node)
        self.states: dict[int, tuple[np.ndarray, ...]] = {}
        self.refs: dict[int, tuple[np.ndarray, ...]] = {}
        self.commands: list[np.ndarray] = []
        self.pressures: dict[int, tuple[np.ndarray, ...]] = {}
        self.valves: dict[int, tuple[np.ndarray, ...]] = {}
        js, ref = JointStateCodec(NAMES), ReferenceCodec(NAMES)
        ap = JointStateCodec(NAMES, "actuator_pressures")
        cmd = CommandCodec(NAMES)

        def on_state(data: bytes) -> None:
            stamp, *arrays = js.decode(data)
            self.states[stamp] = tuple(arrays)

        def on_pressures(data: bytes) -> None:
            stamp, *arrays = ap.decode(data)
            self.pressures[stamp] = tuple(arrays)

        valves = JointStateCodec(NAMES, "valve_states")

        def on_valves(data: bytes) -> None:
            stamp, *arrays = valves.decode(data)
            self.valves[stamp] = tuple(arrays)

        def on_ref(data: bytes) -> None:
            points = ref.decode(data)
            for i in range(len(points)):
                stamp, *arrays = points.point(i)
                self.refs[stamp] = tuple(arrays)

        self.node.create_subscription(JointState, "joint_states", on_state, qos(5000), raw=True)
        self.node.create_subscription(JointState, "actuator_pressures", on_pressures, qos(5000), raw=True)
        self.node.create_subscription(JointState, "valve_states", on_valves, qos(5000), raw=True)
        self.node.create_subscription(JointTrajectory, "reference", on_ref, qos(5000, transient_local=True), raw=True)
        def on_command(data: bytes) -> None:
            stamp, u = cmd.decode(data)
            assert stamp in self.states, "a command names the sample it answers"
            self.commands.append(u)

        self.node.create_subscription(JointState, "valve_command", on_command, qos(5000), raw=True)


# -- the three nodes in one executor, lockstep -------------------------------------------------------
DURATION = 2.5


@pytest.fixture(scope="module")
def lockstep_in_process() -> Iterator[dict[str, Any]]:
    """Plant, trajectory and controller (C1) in one executor, lockstep, DURATION simulated seconds."""
    steps = round(DURATION * 1000)
    with ros_context(ros_domain(), ["--params-file", str(CONFIG)]) as ctx:
        executor = LeanExecutor(ctx)
        probe = Probe(ctx, executor)
        nodes = [
            PlantNode(context=ctx, parameter_overrides=params(
                mode="lockstep", duration=DURATION, **{"start.joint_states_subscribers": 2,
                                                       "start.actuator_pressures_subscribers": 2,
                                                       "start.valve_states_subscribers": 1})),
            TrajectoryNode(context=ctx, parameter_overrides=params(
                use_sim_time=True, **{"start.reference_subscribers": 2})),
            ControllerNode(context=ctx, parameter_overrides=params(use_sim_time=True, controller_type="mrbfnn_rise")),
        ]
        for node in nodes:
            executor.add_node(node)
        try:
            spin_until(executor, lambda: len(probe.states) >= steps and all(
                k * DT_NS in probe.refs for k in range(steps)), 120.0, f"{steps} lockstep samples")
            plant = nodes[0]
            spin_until(executor, lambda: plant.state == "finished", 10.0, "the plant to finish")
            yield {"probe": probe, "plant": plant, "controller": nodes[2], "steps": steps}
        finally:
            executor.shutdown()
            for node in [*nodes, probe.node]:
                node.destroy_node()


def test_in_process_lockstep_equals_hydro_sim_and_tracks(lockstep_in_process: dict[str, Any]) -> None:
    probe, steps = lockstep_in_process["probe"], lockstep_in_process["steps"]
    stamps = [k * DT_NS for k in range(steps)]
    assert sorted(probe.states) == stamps  # one sample per period, none twice, none missing
    assert len(probe.commands) == steps  # exactly one command per sample
    position = np.array([probe.states[s][0] for s in stamps])
    reference = np.array([probe.refs[s][0] for s in stamps])
    sim = simulate(CONFIG, "mrbfnn_rise", DURATION)
    assert np.array_equal(position, sim.series["position"])
    assert np.array_equal(np.array([probe.states[s][1] for s in stamps]), sim.series["velocity"])
    assert np.array_equal(np.array([probe.states[s][2] for s in stamps]), sim.series["effort"])
    assert np.array_equal(np.array([probe.pressures[s][0] for s in stamps]), sim.series["pressure_1"])
    assert np.array_equal(reference, sim.series["reference"])
    assert np.array_equal(np.array(probe.commands), sim.series["command"])
    # valve_states: one per sample, same stamps; the spool, and the command applied over the period before
    assert sorted(probe.valves) == stamps
    assert np.array_equal(np.array([probe.valves[s][0] for s in stamps]), sim.series["spool"])
    applied = np.array([probe.valves[s][1] for s in stamps])
    assert np.array_equal(applied[0], np.zeros(3))
    assert np.array_equal(applied[1:], np.clip(sim.series["command"][:-1], -1.0, 1.0))
    assert not np.any(np.array([probe.valves[s][2] for s in stamps]))  # no load-holding valve locked
    err = np.abs(position - reference)
    assert np.all(err.max(axis=0) < 2e-3), err.max(axis=0)  # C1 start-up: measured 0.03-0.3 mrad
    assert np.all(np.sqrt(np.mean(err**2, axis=0)) < 1e-3)


def test_in_process_diagnostics(lockstep_in_process: dict[str, Any]) -> None:
    plant, controller = lockstep_in_process["plant"], lockstep_in_process["controller"]
    stats = plant.stats()
    assert stats["state"] == "finished" and stats["samples"] == lockstep_in_process["steps"]
    assert stats["dropped_commands"] == 0 and stats["stalls"] == 0
    c = controller.stats()
    assert c["updates"] == lockstep_in_process["steps"] and c["controller_type"] == "mrbfnn_rise"
    assert all(c[f"dropped_{t}"] == 0 for t in ("joint_states", "actuator_pressures", "reference"))


# -- codecs against rclpy's serialization -----------------------------------------------------------
def _same_but_padding(ours: bytes, theirs: bytes, msgtype: str) -> bool:
    """``ours`` byte for byte rclpy's ``theirs`` but for the alignment padding, which rclpy leaves
    uninitialised: ``theirs`` with its padding zeroed (read and written again by rosbags) equals ``ours``."""
    store = default_typestore()
    return len(ours) == len(theirs) and ours == bytes(store.serialize_cdr(store.deserialize_cdr(theirs, msgtype),
                                                                          msgtype))


@pytest.mark.parametrize("names", [NAMES, ["a"], ["abcd", "e", "fgh", "ijklm", "x"]])
def test_codecs_write_and_read_the_standard_messages(names: list[str]) -> None:
    rng = np.random.default_rng(len(names))
    n = len(names)
    x, y, z, w = (rng.normal(size=n) * 10.0 ** rng.integers(-300, 300, size=n) for _ in range(4))
    js = JointStateCodec(names)
    m = deserialize_message(js.encode(12_345_678_901, x, y, z), JointState)
    assert list(m.name) == names and (m.header.stamp.sec, m.header.stamp.nanosec) == (12, 345_678_901)
    assert np.array_equal(m.position, x) and np.array_equal(m.velocity, y) and np.array_equal(m.effort, z)
    for frame in ("", "base_link"):  # bytes from rclpy (padding not zeroed) take the generic reader
        msg = joint_state(names, 987_654_321, x, y, z)
        msg.header.frame_id = frame
        stamp, *arrays = js.decode(serialize_message(msg))
        assert stamp == 987_654_321 and all(np.array_equal(a, b) for a, b in zip(arrays, (x, y, z), strict=True))
    ref = ReferenceCodec(names)
    m = deserialize_message(ref.encode(42, x, y, z, w), JointTrajectory)
    p = m.points[0]
    assert list(m.joint_names) == names and len(m.points) == 1 and p.time_from_start.sec == 0
    assert all(np.array_equal(a, b) for a, b in zip((p.positions, p.velocities, p.accelerations, p.effort),
                                                    (x, y, z, w), strict=True))
    points = ref.decode(serialize_message(reference_msg(names, 42, x, y, z, w)))
    stamp, *arrays = points.point(0)
    assert len(points) == 1 and stamp == 42
    assert all(np.array_equal(a, b) for a, b in zip(arrays, (x, y, z, w), strict=True))
    # several points: header.stamp the first's, time_from_start i * dt (the trajectory node's messages)
    m = 7
    rows = [rng.normal(size=(m, n)) * 10.0 ** rng.integers(-300, 300, size=(m, n)) for _ in range(4)]
    offsets = [i * DT_NS for i in range(m)]
    stamp0 = 12_345_000_000
    msg = deserialize_message(ref.encode_points(stamp0, offsets, *rows), JointTrajectory)
    assert msg == reference_points_msg(names, stamp0, offsets, *rows)  # rclpy reads our bytes as the message
    for back in (ref.decode(ref.encode_points(stamp0, offsets, *rows)), ref.decode(serialize_message(msg))):
        assert back.stamps_ns == tuple(stamp0 + o for o in offsets)  # and we read rclpy's bytes
        assert all(np.array_equal(a, b) for a, b in zip((back.position, back.velocity, back.acceleration,
                                                         back.jerk), rows, strict=True))
    framed = reference_points_msg(names, stamp0, [0, 3 * DT_NS], *(r[:2] for r in rows))
    framed.header.frame_id = "world"  # another writer's layout: the generic reader, the same points
    back = ref.decode(serialize_message(framed))
    assert back.stamps_ns == (stamp0, stamp0 + 3 * DT_NS) and np.array_equal(back.jerk, rows[3][:2])
    # byte for byte the same as rclpy's serialisation, but for the padding (rclpy leaves it uninitialised)
    assert _same_but_padding(ref.encode_points(stamp0, offsets, *rows), serialize_message(msg),
                             "trajectory_msgs/msg/JointTrajectory")
    cmd = CommandCodec(names)
    u = rng.uniform(-1.0, 1.0, size=n)  # a spool command is in [-1, 1]; anything else is dropped
    m = deserialize_message(cmd.encode(42, u), JointState)
    assert np.array_equal(m.position, u) and list(m.name) == names and stamp_to_ns(m.header.stamp) == 42
    assert len(m.velocity) == 0 and len(m.effort) == 0
    assert m == command_msg(names, 42, u)
    stamp, back = cmd.decode(serialize_message(command_msg(names, 42, u)))
    assert stamp == 42 and np.array_equal(back, u)
    stamp, back = cmd.decode(serialize_message(command_msg(names[::-1], 7, u[::-1])))  # by name, any order
    assert stamp == 7 and np.array_equal(back, u)
    stamp, back = cmd.decode(serialize_message(command_msg([], 7, u)))  # no names: joint_names order
    assert np.array_equal(back, u)
    sig = SignalsCodec(["z1", "z2", "compute_time"], n)
    rows = np.vstack([x, y, np.full(n, 1e-4)])
    decoded = read_signals(deserialize_message(sig.encode(rows), Float64MultiArray))
    assert list(decoded) == ["z1", "z2", "compute_time"] and np.array_equal(decoded["z2"], y)
    expected = signals_msg({"z1": x, "z2": y}, n, 1e-4)
    assert deserialize_message(sig.encode(rows), Float64MultiArray) == expected
    clock = deserialize_message(encode_clock(5_000_000_007), Clock)
    assert (clock.clock.sec, clock.clock.nanosec) == (5, 7)


def _bad_multi_point_references(ref: ReferenceCodec, x: np.ndarray) -> list[tuple[bytes, str]]:
    """Multi-point ``reference`` messages each broken one way, with the reason they are refused for."""
    def rows(m: int) -> list[np.ndarray]:
        return [np.tile(x, (m, 1)) for _ in range(4)]

    def msg(offsets: list[int], *arrays: Any) -> bytes:
        return serialize_message(reference_points_msg(NAMES, 5 * DT_NS, offsets, *(arrays or rows(len(offsets)))))

    short = rows(4)
    short[1] = [x, x, x[:2], x]  # point 2's velocities: 2 entries
    nan = rows(6)
    nan[2] = nan[2].copy()
    nan[2][5, 1] = np.nan  # point 5's acceleration
    return [
        (msg([-DT_NS, 0, DT_NS]), "points"),  # time_from_start negative
        (msg([0, 2 * DT_NS, DT_NS]), "points"),  # not increasing
        (msg([0, DT_NS, DT_NS]), "points"),  # the same twice
        (msg([i * DT_NS for i in range(51)]), "points"),  # more than REFERENCE_MAX_POINTS (50)
        (msg([i * DT_NS for i in range(80)]), "size"),  # longer than the topic's bound
        (msg([i * DT_NS for i in range(4)], *short), "length"),
        (ref.encode_points(0, [i * DT_NS for i in range(6)], *nan), "non_finite"),
        (msg([i * DT_NS for i in range(6)], *nan), "non_finite"),
    ]


def test_codecs_reject_what_breaks_the_contract() -> None:
    js, ref, cmd = JointStateCodec(NAMES), ReferenceCodec(NAMES), CommandCodec(NAMES)
    x = np.array([0.1, 0.2, 0.3])
    cases = [
        (js, serialize_message(joint_state(["joint1", "joint2", "jointX"], 0, x, x, x)), "names"),
        (js, serialize_message(joint_state(NAMES, 0, x[:2], x, x)), "length"),
        (js, js.encode(0, x, np.array([0.0, np.nan, 0.0]), x), "non_finite"),
        (js, js.encode(0, x, x, np.array([0.0, 0.0, np.inf])), "non_finite"),
        (js, b"\x00\x01\x00\x00\x01", "encoding"),
        (js, b"garbage!", "encoding"),
        (ref, serialize_message(JointTrajectory(joint_names=NAMES)), "points"),
        (ref, ref.encode(0, x, x, x, np.array([np.nan, 0.0, 0.0])), "non_finite"),
        *((ref, data, reason) for data, reason in _bad_multi_point_references(ref, x)),
        (cmd, cmd.encode(0, np.array([0.1, -np.inf, 0.0])), "non_finite"),
        (cmd, cmd.encode(0, np.array([0.1, 3.0, 0.0])), "range"),
        (cmd, serialize_message(command_msg([], 0, x[:2])), "length"),
        (cmd, serialize_message(command_msg(NAMES[:2], 0, x[:2])), "names"),
        (cmd, serialize_message(command_msg(["joint1", "joint2", "jointX"], 0, x)), "names"),
    ]
    for codec, data, reason in cases:
        with pytest.raises(MessageError) as info:
            codec.decode(data)
        assert info.value.reason == reason, (reason, info.value)


def test_sample_grid_is_exact_and_rejects_off_grid_stamps() -> None:
    grid = SampleGrid(1000.0)
    assert grid.dt_ns == DT_NS and grid.stamp_ns(123_456) == 123_456_000_000
    assert grid.index(123_456_000_000) == 123_456 and grid.time(123_456) == 123_456 * (1.0 / 1000.0)
    with pytest.raises(MessageError, match="not on the sample grid"):
        grid.index(1_500_000)
    assert SampleGrid(1000.0, origin_ns=77).index(77 + 5 * DT_NS) == 5


def test_drop_counter_throttles_and_counts() -> None:
    warnings: list[str] = []
    now = [0.0]
    counter = DropCounter(warnings.append, "joint_states", period=2.0, clock=lambda: now[0])
    for _ in range(5):
        counter.drop("names", "wrong")
    now[0] = 2.5
    counter.drop("non_finite", "nan")
    assert counter.counts == {"names": 5, "non_finite": 1} and counter.total == 6
    assert len(warnings) == 2 and "+4 more" in warnings[1]


def test_histogram_percentiles() -> None:
    h = Histogram(resolution_us=10.0, bins=100)
    for v in range(1, 1001):
        h.add(float(v))  # 1 .. 1000 us
    assert h.count == 1000 and h.max == 1000.0
    assert 490.0 <= h.percentile(50.0) <= 510.0 and 980.0 <= h.percentile(99.0) <= 1000.0
    assert h.share_below(500.0) == pytest.approx(0.499, abs=0.002)


# -- one node at a time, fed by the test ---------------------------------------------------------------
@pytest.fixture
def ros() -> Iterator[tuple[Any, LeanExecutor, Any]]:
    """A context on a private domain (the params file loaded), an executor, and a test node."""
    with ros_tester(["--params-file", str(CONFIG)]) as triple:
        yield triple


def test_a_passive_subscription_is_taken_at_every_wake_but_never_wakes(ros: tuple[Any, LeanExecutor, Any]) -> None:
    """make_passive: the messages of a passive subscription are taken (all of them, in order) when
    anything else wakes the executor; the subscription itself is never waited on."""
    _, executor, tester = ros
    got: list[float] = []
    woke: list[float] = []
    passive = make_passive(tester.create_subscription(Float64MultiArray, "passive", lambda m: got.append(m.data[0]),
                                                      qos(100)))
    tester.create_subscription(Float64MultiArray, "active", lambda m: woke.append(m.data[0]), qos(10))
    assert passive.hydro_passive
    pub = tester.create_publisher(Float64MultiArray, "passive", qos(100))
    poke = tester.create_publisher(Float64MultiArray, "active", qos(10))
    spin_until(executor, lambda: pub.get_subscription_count() == 1 and poke.get_subscription_count() == 1, 30.0,
               "the subscriptions matched")
    for i in range(20):
        pub.publish(Float64MultiArray(data=[float(i)]))
    # the path works: once the active topic wakes the executor, every passive message is taken, in order
    # (published before the poke, so in this process's DDS history by then)
    poke.publish(Float64MultiArray(data=[1.0]))
    spin_until(executor, lambda: bool(woke), 30.0, "the active subscription's message")
    executor.spin_once(0.0)  # (the passive drain runs at the start of each wake's handling)
    assert got == [float(i) for i in range(20)], got
    # never waited on (the wait set holds the others), yet taken by a wake that is not its own: a
    # timed-out wait (the executor's look at services and clients ends every wait within 50 ms)
    assert passive in executor._passive and passive not in executor._subs  # private, the point tested
    pub.publish(Float64MultiArray(data=[99.0]))
    spin_until(executor, lambda: got[-1] == 99.0, 30.0, "the passive message taken by a timed-out wait")


def _sample(k: int = 0) -> tuple[Any, Any, Any]:
    """Messages for sample k of the paper scenario: joint_states, actuator_pressures, reference."""
    sections = read_params_file(CONFIG)
    plant = HydraulicManipulatorPlant(node_params(sections, "plant"))
    m = measure(plant)
    x3 = plant.hydraulics.A1 * m.pressure_1 - plant.hydraulics.A2 * m.pressure_2
    r = trajectory_from_params(node_params(sections, "trajectory"), 3).sample(k * 1e-3)
    stamp = k * DT_NS
    return (joint_state(NAMES, stamp, m.position, m.velocity, m.effort),
            joint_state(NAMES, stamp, m.pressure_1, m.pressure_2, x3),
            reference_msg(NAMES, stamp, r.position, r.velocity, r.acceleration, r.jerk))


def test_controller_drops_bad_input_and_answers_each_complete_set_once(ros: tuple[Any, LeanExecutor, Any]) -> None:
    ctx, executor, tester = ros
    controller = ControllerNode(context=ctx, parameter_overrides=params(use_sim_time=True, **TESTER_SOURCES))
    executor.add_node(controller)
    js_pub = tester.create_publisher(JointState, "joint_states", STATE_QOS)
    ap_pub = tester.create_publisher(JointState, "actuator_pressures", STATE_QOS)
    ref_pub = tester.create_publisher(JointTrajectory, "reference", REFERENCE_QOS)
    commands: list[np.ndarray] = []
    tester.create_subscription(JointState, "valve_command", lambda m: commands.append(np.array(m.position)),
                               COMMAND_QOS)
    spin_until(executor, lambda: all(controller.subs[t].get_publisher_count() for t in ("joint_states",
               "actuator_pressures", "reference")) and controller.cmd_pub.get_subscription_count(), 10.0, "matching")
    js, ap, ref = _sample(0)

    def bad_state(**change: Any) -> JointState:
        msg = deserialize_message(serialize_message(js), JointState)
        for key, value in change.items():
            setattr(msg, key, value)
        return msg

    nan = [0.0, float("nan"), 0.0]
    js_pub.publish(bad_state(name=["joint1", "joint2", "jointX"]))
    js_pub.publish(bad_state(position=[0.0, 0.0]))
    js_pub.publish(bad_state(velocity=nan))
    off_grid = bad_state()
    off_grid.header.stamp.nanosec = 500_000  # half a period
    js_pub.publish(off_grid)
    ap_bad = deserialize_message(serialize_message(ap), JointState)
    ap_bad.effort = [float("inf"), 0.0, 0.0]
    ap_pub.publish(ap_bad)
    ref_bad = deserialize_message(serialize_message(ref), JointTrajectory)
    ref_bad.points = [ref_bad.points[0], ref_bad.points[0]]
    ref_pub.publish(ref_bad)
    ref_names = deserialize_message(serialize_message(ref), JointTrajectory)
    ref_names.joint_names = ["a", "b", "c"]
    ref_pub.publish(ref_names)
    drops = controller.drops
    spin_until(executor, lambda: drops["joint_states"].total == 4 and drops["actuator_pressures"].total == 1
               and drops["reference"].total == 2, 10.0, "the malformed messages to be dropped")
    assert drops["joint_states"].counts == {"names": 1, "length": 1, "non_finite": 1, "stamp": 1}
    assert drops["actuator_pressures"].counts == {"non_finite": 1}
    assert drops["reference"].counts == {"points": 1, "names": 1}
    js_pub.publish(js)
    ref_pub.publish(ref)  # state and reference, but no pressures yet: an incomplete set
    executor.spin_until(lambda: False, timeout_sec=0.3)
    assert commands == [] and controller.updates == 0

    ap_pub.publish(ap)
    spin_until(executor, lambda: len(commands) == 1, 10.0, "the command for the complete set")
    sections = read_params_file(CONFIG)
    expected = make_controller(node_params(sections, "controller"))
    meas_ref = trajectory_from_params(node_params(sections, "trajectory"), 3).sample(0.0)
    u = expected.update(0.0, Measurement(from_array(js.position), from_array(js.velocity), from_array(js.effort),
                                         from_array(ap.position), from_array(ap.velocity)), meas_ref)
    assert np.array_equal(commands[0], u)  # the values crossed ROS unchanged, both ways
    # the same sample again (a lockstep plant re-sends the one it waits for when a node joined): the same
    # command again, not a second update of the law
    js_pub.publish(js)
    spin_until(executor, lambda: len(commands) == 2, 10.0, "the command sent again")
    executor.spin_until(lambda: False, timeout_sec=0.2)
    assert len(commands) == 2 and np.array_equal(commands[1], commands[0])
    assert controller.updates == 1 and controller.counts.repeated_commands == 1


def test_controller_measures_each_commands_delay_in_wall_time(ros: tuple[Any, LeanExecutor, Any]) -> None:
    """``timing.delay_source`` measured: the command of a sample already 5 ms old when it came is
    computed for at least 5 ms after the sample (its age when it goes out, plus the nominal part)."""
    ctx, executor, tester = ros
    controller = ControllerNode(context=ctx, parameter_overrides=params(
        **{"timing.delay_source": "measured", "timing.actuation_delay": 0.0001}, **TESTER_SOURCES))
    executor.add_node(controller)
    js_pub = tester.create_publisher(JointState, "joint_states", STATE_QOS)
    ap_pub = tester.create_publisher(JointState, "actuator_pressures", STATE_QOS)
    ref_pub = tester.create_publisher(JointTrajectory, "reference", REFERENCE_QOS)
    tester.create_subscription(JointState, "valve_command", lambda m: None, COMMAND_QOS)
    spin_until(executor, lambda: controller.started and js_pub.get_subscription_count()
               and ap_pub.get_subscription_count() and ref_pub.get_subscription_count(), 10.0, "matching")
    js, ap, ref = _sample(0)
    stamp = time.time_ns() - 5_000_000
    for msg in (js, ap):
        msg.header.stamp = ns_to_stamp(stamp)
    ref.header.stamp = ns_to_stamp(stamp)
    for pub, msg in ((js_pub, js), (ap_pub, ap), (ref_pub, ref)):
        pub.publish(msg)
    spin_until(executor, lambda: controller.updates == 1, 10.0, "the command")
    predictor = controller.controller.predictor
    assert 0.0051 <= predictor.delay <= 0.0101, predictor.delay  # capped at timing.max_step (0.01 s)
    t_act, _ = predictor.commands[-1]
    assert t_act == pytest.approx(predictor.delay)  # the first sample is t = 0 of the controller's grid


def lockstep_plant(ros: tuple[Any, LeanExecutor, Any]) -> tuple[PlantNode, list[JointState], Any]:
    """A lockstep plant fed by the test node: the plant, the samples it sends, a ``valve_command`` publisher."""
    ctx, executor, tester = ros
    plant = PlantNode(context=ctx, parameter_overrides=params(command_owner="tester",
        mode="lockstep", **{"start.actuator_pressures_subscribers": 0}))
    executor.add_node(plant)
    states: list[JointState] = []
    tester.create_subscription(JointState, "joint_states", states.append, STATE_QOS)
    return plant, states, tester.create_publisher(JointState, "valve_command", COMMAND_QOS)


def command(stamp_ns: int, u: Any) -> JointState:
    """The valve command ``u`` answering the sample stamped ``stamp_ns``."""
    return command_msg(NAMES, stamp_ns, np.asarray(u, dtype=float))


def answer(plant: PlantNode, u: Any) -> JointState:
    """The valve command ``u`` answering the plant's last sample (read as it is built: a timer's)."""
    return command(plant.grid.stamp_ns(plant.k), u)


def test_plant_drops_bad_commands_and_steps_on_a_good_one(ros: tuple[Any, LeanExecutor, Any]) -> None:
    executor = ros[1]
    plant, states, cmd_pub = lockstep_plant(ros)
    spin_until(executor, lambda: len(states) == 1, 10.0, "sample 0")
    wrong = command(0, np.zeros(3))
    wrong.name = ["joint1", "joint2", "valveX"]
    for msg in (command_msg([], 0, np.array([0.1, 0.2])), command(0, [0.1, float("nan"), 0.0]), wrong,
                command(0, [0.0, float("inf"), 0.0]), command(DT_NS, np.zeros(3)), command(DT_NS // 2, np.zeros(3))):
        cmd_pub.publish(msg)
    spin_until(executor, lambda: plant.drops.total == 6, 10.0, "the bad commands to be dropped")
    assert plant.drops.counts == {"length": 1, "non_finite": 2, "names": 1, "future": 1, "stamp": 1}
    assert plant.k == 0 and len(states) == 1  # nothing applied, no step
    u = np.array([0.2, -0.1, 0.05])
    cmd_pub.publish(command(0, u))
    spin_until(executor, lambda: len(states) == 2, 10.0, "sample 1")
    reference = HydraulicManipulatorPlant(node_params(read_params_file(CONFIG), "plant"))
    reference.step(u)
    m = measure(reference)
    assert (states[1].header.stamp.sec, states[1].header.stamp.nanosec) == (0, DT_NS)
    assert np.array_equal(states[1].position, m.position) and np.array_equal(states[1].effort, m.effort)


def test_lockstep_plant_sends_a_waiting_sample_again_and_its_second_answer_is_stale(
        ros: tuple[Any, LeanExecutor, Any]) -> None:
    """A sample with no command for a second goes out again; its answer, should it come twice (one
    from before the resend, one for it), is applied once: the second names sample 0 by its stamp
    when the plant waits for sample 1's. Identical answers to consecutive samples are each applied."""
    executor = ros[1]
    plant, states, cmd_pub = lockstep_plant(ros)
    spin_until(executor, lambda: len(states) == 1, 10.0, "sample 0")
    spin_until(executor, lambda: len(states) == 2, 10.0, "sample 0 sent again")
    assert [s.header.stamp.nanosec for s in states] == [0, 0] and plant.clock.resent >= 1 and plant.k == 0
    u0, u1 = np.array([0.2, -0.1, 0.05]), np.array([-0.3, 0.1, 0.0])
    cmd_pub.publish(command(0, u0))
    spin_until(executor, lambda: plant.k == 1, 10.0, "sample 0's command applied")
    cmd_pub.publish(command(0, u0))  # its second answer
    spin_until(executor, lambda: plant.drops.counts.get("stale") == 1, 10.0, "the second answer to be dropped")
    assert plant.k == 1  # not applied to sample 1
    resent = plant.clock.resent
    for k in range(1, 5):
        cmd_pub.publish(command(k * DT_NS, u1))
        spin_until(executor, lambda k=k: plant.k == k + 1, 0.9, f"sample {k}'s command applied at once")
    assert plant.clock.resent == resent
    reference = HydraulicManipulatorPlant(node_params(read_params_file(CONFIG), "plant"))
    reference.step(u0)
    for _ in range(4):
        reference.step(u1)
    assert np.array_equal(measure(plant.plant).position, measure(reference).position), "each command to its sample"


def test_plant_realtime_puts_valves_to_null_on_timeout(ros: tuple[Any, LeanExecutor, Any]) -> None:
    ctx, executor, tester = ros
    plant = PlantNode(context=ctx, parameter_overrides=params(command_owner="tester",
        mode="realtime", command_timeout_periods=5, **{"start.actuator_pressures_subscribers": 0}))
    executor.add_node(plant)
    diags: list[Any] = []
    tester.create_subscription(DiagnosticArray, "/diagnostics", diags.append, 10)
    tester.create_subscription(JointState, "joint_states", lambda m: None, STATE_QOS)
    cmd_pub = tester.create_publisher(JointState, "valve_command", COMMAND_QOS)
    spin_until(executor, lambda: plant.state == "running", 10.0, "the realtime plant to start")
    cmd_pub.publish(answer(plant, np.array([0.3, 0.3, 0.3])))
    spin_until(executor, lambda: plant.commands == 1, 5.0, "the command")
    assert np.array_equal(plant.u, [0.3, 0.3, 0.3])
    spin_until(executor, lambda: plant.timeouts == 1, 5.0, "the command timeout")
    assert np.array_equal(plant.u, np.zeros(3)) and plant.null_periods >= 1
    plant.publish_diagnostics()
    spin_until(executor, lambda: any("timeout" in d.status[0].message for d in diags), 5.0, "a WARN status")
    warn = next(d.status[0] for d in diags if "timeout" in d.status[0].message)
    assert warn.level == warn.WARN and dict((kv.key, kv.value) for kv in warn.values)["timeouts"] == "1"
    cmd_pub.publish(answer(plant, np.array([0.1, 0.1, 0.1])))
    spin_until(executor, lambda: plant.commands == 2, 5.0, "the command after the timeout")
    assert not plant.supervisor.timed_out and np.array_equal(plant.u, [0.1, 0.1, 0.1])


def realtime_plant(ros: tuple[Any, LeanExecutor, Any], timeout_periods: int) -> tuple[PlantNode, Any]:
    """A running realtime plant whose samples the test node takes: the plant, a ``valve_command`` publisher."""
    ctx, executor, tester = ros
    plant = PlantNode(context=ctx, parameter_overrides=params(command_owner="tester",
        mode="realtime", command_timeout_periods=timeout_periods, **{"start.actuator_pressures_subscribers": 0}))
    executor.add_node(plant)
    tester.create_subscription(JointState, "joint_states", lambda m: None, STATE_QOS)
    cmd_pub = tester.create_publisher(JointState, "valve_command", COMMAND_QOS)
    spin_until(executor, lambda: plant.state == "running", 10.0, "the realtime plant to start")
    return plant, cmd_pub


@pytest.mark.parametrize("second_after", [None, 0.1])
def test_realtime_plant_times_out_inside_a_stall_of_its_own_loop(ros: tuple[Any, LeanExecutor, Any],
                                                                 second_after: float | None) -> None:
    """The plant's loop thread stalls 200 ms (descheduled, as a loaded machine does) with one command
    received as it begins (and, second case, another 100 ms into it): the machine it simulates times
    out 3 periods after the first command's arrival. It used to count the timeout from when the loop
    got round to the commands, so the arm ran on the first through the whole stall (113 ms, 0.1 rad
    on two joints, in a realtime run, then a bad rejoin); then from the latest arrival, so it ran on
    it until the second came."""
    executor = ros[1]
    plant, cmd_pub = realtime_plant(ros, 3)
    cmd_pub.publish(answer(plant, np.array([0.3, 0.3, 0.3])))
    spin_until(executor, lambda: plant.commands == 1, 5.0, "the command")  # the path works
    spin_until(executor, lambda: plant.k > plant._last_answered + 2, 5.0, "two more samples")
    k0, nulls = plant.k, plant.null_periods
    # the first answers the sample before the last (late), the second the last: both are taken
    cmd_pub.publish(command(plant.grid.stamp_ns(k0 - 1), [0.3, 0.3, 0.3]))
    second = None
    if second_after is not None:  # from another thread: the test's executor is the stalled one
        second = threading.Timer(second_after, lambda: cmd_pub.publish(command(plant.grid.stamp_ns(k0),
                                                                               [0.3, 0.3, 0.3])))
        second.start()
    time.sleep(0.2)  # the loop stalls; the middleware's own thread receives the commands meanwhile
    if second is not None:
        second.join()
    commands = 2 if second_after is None else 3
    spin_until(executor, lambda: plant.commands == commands and plant.k >= k0 + 150, 5.0, "the plant to catch up")
    assert plant.timeouts >= 1 and plant.null_periods - nulls >= 150, (plant.timeouts, plant.null_periods - nulls)
    assert plant.safety_reason == "command_timeout" and plant.plant.locked


def test_a_command_that_ends_a_timeout_during_a_late_tick_is_obeyed(ros: tuple[Any, LeanExecutor, Any]) -> None:
    """In a timeout hold (10 ms timeout), the plant's loop stalls 30 ms and a command arrives 25 ms
    into it: the tick that catches up passes periods that ended before that arrival. They were in the
    hold already; they are not a second timeout that throws the command away (seen once in CI on a
    loaded machine, with a tick late by more than a period)."""
    executor = ros[1]
    plant, cmd_pub = realtime_plant(ros, 10)
    cmd_pub.publish(answer(plant, np.array([0.3, 0.3, 0.3])))
    spin_until(executor, lambda: plant.commands == 1, 5.0, "the command")
    spin_until(executor, lambda: plant.timeouts == 1, 5.0, "the command timeout")  # the path works
    u = np.array([0.1, 0.1, 0.1])
    late = threading.Timer(0.025, lambda: cmd_pub.publish(answer(plant, u)))
    late.start()
    time.sleep(0.03)  # the loop stalls; the middleware's thread receives the command meanwhile
    late.join()
    k0 = plant.k
    spin_until(executor, lambda: plant.commands == 2 and plant.k > k0, 5.0, "the command and a tick")
    assert plant.timeouts == 1 and plant.safety == "running", (plant.timeouts, plant.safety_reason)
    assert np.array_equal(plant.u, u) and not plant.plant.locked


def test_realtime_plant_applies_a_command_from_its_arrival(ros: tuple[Any, LeanExecutor, Any]) -> None:
    """The command acts within the period it arrived in: the valve_states sample that closes that
    period shows it applied, the one before does not (it used to wait for the next tick)."""
    ctx, executor, tester = ros
    plant = PlantNode(context=ctx, parameter_overrides=params(command_owner="tester",
        mode="realtime", command_timeout_periods=1000, **{"start.actuator_pressures_subscribers": 0,
                                                          "start.valve_states_subscribers": 1}))
    executor.add_node(plant)
    valves: dict[int, np.ndarray] = {}
    codec = JointStateCodec(NAMES, "valve_states")

    def on_valves(data: bytes) -> None:
        stamp, _, applied, _ = codec.decode(data)
        valves[stamp] = applied

    tester.create_subscription(JointState, "valve_states", on_valves, qos(5000), raw=True)
    tester.create_subscription(JointState, "joint_states", lambda m: None, STATE_QOS)
    cmd_pub = tester.create_publisher(JointState, "valve_command", COMMAND_QOS)
    spin_until(executor, lambda: plant.state == "running" and len(valves) > 5, 10.0, "the realtime plant to run")
    u = np.array([0.3, -0.2, 0.1])
    cmd_pub.publish(answer(plant, u))
    spin_until(executor, lambda: plant.commands == 1, 5.0, "the command")
    received = plant.clock.last_received_ns
    spin_until(executor, lambda: any(s > received + 2 * DT_NS for s in valves), 5.0, "the samples after it")
    before = [s for s in valves if s < received]
    assert before and all(np.array_equal(valves[s], np.zeros(3)) for s in before)  # not before its arrival
    assert plant.clock.arrival.count == 1
    assert plant.arm.early_steps == 1  # integrated as it came in: the tick that ended the period only published
    # the first sample after the arrival closes the period the command arrived in (samples of missed
    # ticks are not published: then a later one); unless a loaded machine made the plant take the
    # message after it had integrated that period, the command shows there already
    after = min(s for s in valves if s >= received)
    if not plant.clock.late_applied:
        assert np.array_equal(valves[after], u), (received, after)
    assert np.array_equal(valves[max(valves)], u)


def test_realtime_sample_grid_starts_at_the_tick_timers_phase(ros: tuple[Any, LeanExecutor, Any]) -> None:
    """Sample k is stamped (system clock) at the instant its tick is due (steady clock): the grid's
    origin and the tick epoch are one instant, whatever happens around the start. A slow publish of
    the run's time reference (30 ms here) once came between the two clock reads, and every sample then
    went out that much after its stamp: a delay of the plant's own making in every period (0.6 ms
    measured in-process, on top of the command's own)."""
    ctx, executor, _ = ros
    plant = PlantNode(context=ctx, parameter_overrides=params(command_owner="tester",
        mode="realtime", **{"start.joint_states_subscribers": 0, "start.actuator_pressures_subscribers": 0,
                            "start.command_publishers": 0}))
    executor.add_node(plant)
    publish = plant.topics.run.publish

    def slow_publish(msg: Any) -> None:
        time.sleep(0.03)
        publish(msg)

    plant.topics.run.publish = slow_publish
    spin_until(executor, lambda: plant.state == "running", 10.0, "the realtime plant to start")
    # the two clocks' offset, from the tightest of a few back-to-back reads
    offsets = []
    for _ in range(20):
        s0 = time.monotonic_ns()
        system = time.time_ns()
        s1 = time.monotonic_ns()
        offsets.append((s1 - s0, system - (s0 + s1) // 2))
    offset = min(offsets)[1]
    gap_ns = plant.grid.origin_ns - (plant.clock.epoch_steady + offset)
    assert abs(gap_ns) < 10_000_000, f"the sample grid starts {gap_ns * 1e-6:.2f} ms off the tick epoch"


def test_realtime_plant_trips_to_its_safe_hold_when_the_loop_cannot_keep_up(ros: tuple[Any, LeanExecutor, Any]
                                                                              ) -> None:
    """A controller that answers only every other sample (half the periods late, never three in a
    row: no command timeout) trips the overload: valves null, locked, an ERROR status; answering
    every sample again clears it and the commands act again."""
    ctx, executor, tester = ros
    plant = PlantNode(context=ctx, parameter_overrides=params(command_owner="tester",
        mode="realtime", command_timeout_periods=3, **{"start.actuator_pressures_subscribers": 0,
                                                       "overload.window": 0.2, "overload.max_late_share": 0.3,
                                                       "overload.resume_late_share": 0.3}))
    executor.add_node(plant)
    codec = JointStateCodec(NAMES, "joint_states")
    u = np.array([0.05, 0.05, 0.05])
    every = [2]

    def on_sample(data: bytes) -> None:
        stamp = codec.decode(data)[0]
        if (stamp // DT_NS) % every[0] == 0:
            cmd_pub.publish(answer(plant, u))

    diags: list[Any] = []
    tester.create_subscription(DiagnosticArray, "/diagnostics", diags.append, 10)
    tester.create_subscription(JointState, "joint_states", on_sample, STATE_QOS, raw=True)
    cmd_pub = tester.create_publisher(JointState, "valve_command", COMMAND_QOS)
    spin_until(executor, lambda: plant.commands > 5, 10.0, "the plant to take commands")  # the path works
    spin_until(executor, lambda: plant.overload.trips == 1, 20.0, "the overload trip")
    assert plant.safety == "safe_hold" and plant.safety_reason == "overload" and plant.plant.locked
    assert np.array_equal(plant.plant.applied_command, np.zeros(3))
    spin_until(executor, lambda: any(d.status[0].level == d.status[0].ERROR and "overload" in d.status[0].message
                                     for d in diags), 5.0, "an ERROR status naming the overload")
    spin_until(executor, lambda: plant.drops.counts.get("overload", 0) > 3, 5.0, "commands refused in the hold")
    assert np.array_equal(plant.plant.applied_command, np.zeros(3))  # refused, not applied
    every[0] = 1
    spin_until(executor, lambda: not plant.overload.tripped and plant.safety == "running", 30.0,
               "the overload to clear once every sample is answered")
    spin_until(executor, lambda: np.array_equal(plant.plant.applied_command, u), 5.0, "the commands to act again")
    assert not plant.plant.locked


def test_trajectory_publishes_ahead_by_sim_time(ros: tuple[Any, LeanExecutor, Any]) -> None:
    """Every point up to the clock plus the horizon, a top-up's points in one message (at most
    REFERENCE_MAX_POINTS): header.stamp the first point's, time_from_start i * dt; the values the
    trajectory's."""
    ctx, executor, tester = ros
    node = TrajectoryNode(context=ctx, parameter_overrides=params(use_sim_time=True, horizon=0.1))
    executor.add_node(node)
    messages: list[JointTrajectory] = []
    tester.create_subscription(JointTrajectory, "reference", messages.append, REFERENCE_QOS)
    points: dict[int, Any] = {}
    seen = [0]  # messages taken into points

    def count() -> int:
        while len(messages) > seen[0]:
            msg = messages[seen[0]]
            seen[0] += 1
            start = stamp_to_ns(msg.header.stamp)
            assert 1 <= len(msg.points) <= REFERENCE_MAX_POINTS
            for i, p in enumerate(msg.points):
                assert (p.time_from_start.sec, p.time_from_start.nanosec) == divmod(i * DT_NS, 1_000_000_000)
                assert start + i * DT_NS not in points  # each point once
                points[start + i * DT_NS] = p
        return len(points)

    spin_until(executor, lambda: count() == 101, 10.0, "the first 0.1 s of points")
    executor.spin_until(lambda: False, timeout_sec=0.1)
    assert count() == 101 and sorted(points) == [k * DT_NS for k in range(101)]  # nothing beyond the horizon
    first = len(messages)
    assert first == 3  # the start-up's 101 points: 50 + 50 + 1
    clock = tester.create_publisher(Clock, "/clock", 10)
    spin_until(executor, lambda: clock.get_subscription_count() >= 1, 10.0, "the time source to subscribe")
    clock.publish(Clock(clock=ns_to_stamp(50 * DT_NS)))
    spin_until(executor, lambda: count() == 151, 10.0, "points up to /clock + horizon")
    assert len(messages) == first + 1  # one top-up: its 50 new points in one message
    traj = trajectory_from_params(node_params(read_params_file(CONFIG), "trajectory"), 3)
    for k in (0, 1, 49, 50, 77, 100, 101, 150):
        p, s = points[k * DT_NS], traj.sample(k * (1.0 / 1000.0))
        assert np.array_equal(p.positions, s.position) and np.array_equal(p.velocities, s.velocity)
        assert np.array_equal(p.accelerations, s.acceleration) and np.array_equal(p.effort, s.jerk)


# -- parameters ------------------------------------------------------------------------------------------
def test_parameters_are_declared_with_descriptors(ros: tuple[Any, LeanExecutor, Any]) -> None:
    ctx = ros[0]
    plant = PlantNode(context=ctx)
    controller = ControllerNode(context=ctx)
    bulk = plant.describe_parameter("hydraulics.bulk_modulus")
    assert bulk.type == ParameterType.PARAMETER_DOUBLE and bulk.read_only
    assert "[Pa]" in bulk.description and bulk.floating_point_range == [
        FloatingPointRange(from_value=0.0, to_value=float("inf"), step=0.0)]
    sub = plant.describe_parameter("integration.substeps")
    assert sub.type == ParameterType.PARAMETER_INTEGER and (sub.integer_range[0].from_value,
                                                            sub.integer_range[0].to_value) == (1, 1000)
    assert plant.describe_parameter("actuator.kind").type == ParameterType.PARAMETER_STRING_ARRAY
    assert plant.get_parameter("hydraulics.bulk_modulus").value == 600.0e6  # the plant section of the file
    assert controller.get_parameter("hydraulics.bulk_modulus").value == 700.0e6  # the controller's
    k1 = controller.describe_parameter("gains.k1")
    assert k1.type == ParameterType.PARAMETER_DOUBLE_ARRAY and not k1.read_only
    kind = controller.describe_parameter("controller_type")
    assert kind.read_only and "feedback_linearization" in kind.additional_constraints
    controller.destroy_node()
    plant.destroy_node()


@pytest.mark.parametrize(("overrides", "named"), [
    ({"hydraulics.bulk_modulus": -5.0}, "plant.hydraulics.bulk_modulus"),  # ROS range
    ({"hydraulics.bulk_modulus": 0.0}, "plant.hydraulics.bulk_modulus"),  # open bound: the core's check
    ({"friction.viscous": [1.0, -2.0, 3.0]}, "plant.friction.viscous[1]"),
    ({"payload.mass": 10}, "plant.payload.mass"),  # an integer where a double is declared
    ({"frction.viscous": [1.0, 1.0, 1.0]}, "plant.frction.viscous"),  # misspelt
    ({"mode": "fast"}, "plant.mode"),
])
def test_a_bad_plant_parameter_stops_construction_naming_it(ros: tuple[Any, LeanExecutor, Any],
                                                           overrides: dict[str, Any], named: str) -> None:
    ctx, _, _ = ros
    with pytest.raises(ConfigError) as info:
        PlantNode(context=ctx, parameter_overrides=params(**overrides))
    assert info.value.key == named, info.value


@pytest.mark.parametrize(("node", "overrides", "named"), [
    (ControllerNode, {"gains.k1": [1.0, -1.0, 1.0]}, "controller.gains.k1"),
    (TrajectoryNode, {"horizon": -1.0}, "trajectory.horizon"),
])
def test_a_node_that_cannot_be_built_leaves_nothing_behind(ros: tuple[Any, LeanExecutor, Any], node: Any,
                                                           overrides: dict[str, Any], named: str) -> None:
    ctx, _, _ = ros
    with pytest.raises(ConfigError) as info:
        node(context=ctx, parameter_overrides=params(**overrides))
    assert named in str(info.value), info.value
    assert [n.get_name() for n in live_nodes(ctx)] == ["tester"]  # the half-built node destroyed


def test_bad_parameters_stop_the_node_processes_with_a_message() -> None:
    env = ros_env(ros_domain())
    # node-qualified -p (a plain -p is a /** value: the file's node section would win over it)
    cases = [
        ("hydro_plant.plant_node", ["-p", "plant:hydraulics.bulk_modulus:=-5.0"], "plant.hydraulics.bulk_modulus"),
        ("hydro_plant.plant_node", ["-p", "plant:payload.mass:=10"], "a double"),
        ("hydro_controller.controller_node", ["-p", "controller:gains.k1:=[1.0, -2.0, 3.0]"],
         "controller.gains.k1[1]"),
        ("hydro_controller.controller_node", ["-p", "controller:controller_type:=mpc"], "controller.controller_type"),
        ("hydro_trajectory.trajectory_node", ["-p", "trajectory:reference.frequency:=-1.0"],
         "trajectory.reference.frequency"),
        # the hand-off is realtime only: refused before the node starts in lockstep
        ("hydro_plant.plant_node", ["-p", "plant:mode:=lockstep", "-p", "plant:loop_handoff:=true"],
         "plant.loop_handoff"),
        ("hydro_controller.controller_node", ["-p", "controller:use_sim_time:=true", "-p",
                                              "controller:loop_handoff:=true"], "controller.loop_handoff"),
    ]
    procs = [subprocess.Popen([PYTHON, "-m", module, "--ros-args", "--params-file", str(CONFIG), *extra],
                              env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
             for module, extra, _ in cases]
    try:
        outputs = [p.communicate(timeout=180)[0] for p in procs]  # start-up may compile
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    for (module, _, named), p, out in zip(cases, procs, outputs, strict=True):
        assert p.returncode == 2, (module, out)
        assert "cannot start" in out and named in out, (module, out)


def test_runtime_gain_changes_are_validated(ros: tuple[Any, LeanExecutor, Any]) -> None:
    ctx, executor, tester = ros
    controller = ControllerNode(context=ctx)
    executor.add_node(controller)
    client = AsyncParameterClient(tester, "controller")
    spin_until(executor, client.services_are_ready, 10.0, "the parameter services")

    def set_params(**values: Any) -> Any:
        future = client.set_parameters(params(**values))
        spin_until(executor, future.done, 10.0, "set_parameters")
        return future.result().results[0]

    ok = set_params(**{"gains.k1": [50.0, 25.0, 20.0]})
    assert ok.successful and np.array_equal(controller.controller.gain("k1"), [50.0, 25.0, 20.0])
    assert list(controller.get_parameter("gains.k1").value) == [50.0, 25.0, 20.0]
    for values, why in [({"gains.k1": [50.0, -1.0, 20.0]}, "gains.k1[1]: must be >= 0.0"),
                        ({"gains.k2": [1.0, 2.0]}, "gains.k2: expected 3 entries"),
                        ({"pid.kp": [1.0, 1.0, 1.0]}, "pid.kp: not a run-time gain"),
                        ({"hydraulics.bulk_modulus": 1.0e9}, "read-only")]:
        result = set_params(**values)
        assert not result.successful and why in result.reason, (values, result.reason)
    assert np.array_equal(controller.controller.gain("k1"), [50.0, 25.0, 20.0])  # nothing applied
    assert controller.gain_changes.refused == 3 and controller.gain_changes.applied == 1
    assert list(controller.get_parameter("gains.k2").value) == node_params(read_params_file(CONFIG),
                                                                           "controller")["gains.k2"]


@pytest.mark.parametrize("delay", [0.0003, 0.001, 0.0025])
def test_in_process_lockstep_equals_hydro_sim_for_every_delay(delay: float) -> None:
    """Delays inside a substep, of exactly one period, and queued past two periods, with servo valves
    and noisy sensors: the lockstep plant node equals hydro-sim to the last bit, measurement and truth."""
    duration, steps = 0.3, 300
    plant_overrides = {"actuation.delay": delay, "valve.natural_frequency": [500.0, 400.0, 400.0],
                       "valve.damping": [0.6, 0.8, 0.7], "sensors.position_noise": [1e-5] * 3,
                       "sensors.pressure_noise": [3e4] * 3, "sensors.seed": 5}
    with ros_context(ros_domain(), ["--params-file", str(CONFIG)]) as ctx:
        executor = LeanExecutor(ctx)
        probe = Probe(ctx, executor)
        truth: dict[int, np.ndarray] = {}
        codec = JointStateCodec(NAMES, "plant/true_joint_states")
        probe.node.create_subscription(JointState, "plant/true_joint_states",
                                       lambda d: truth.setdefault(codec.decode(d)[0], codec.decode(d)[1]),
                                       qos(5000), raw=True)
        nodes = [
            PlantNode(context=ctx, parameter_overrides=params(
                mode="lockstep", duration=duration, **plant_overrides,
                **{"start.joint_states_subscribers": 2, "start.actuator_pressures_subscribers": 2,
                   "start.true_joint_states_subscribers": 1, "start.valve_states_subscribers": 1})),
            TrajectoryNode(context=ctx, parameter_overrides=params(
                use_sim_time=True, **{"start.reference_subscribers": 2})),
            ControllerNode(context=ctx, parameter_overrides=params(use_sim_time=True, controller_type="mrbfnn_rise")),
        ]
        for node in nodes:
            executor.add_node(node)
        try:
            spin_until(executor, lambda: len(probe.states) >= steps and len(truth) >= steps, 120.0,
                       f"{steps} lockstep samples")
        finally:
            executor.shutdown()
            for node in [*nodes, probe.node]:
                node.destroy_node()
    stamps = [k * DT_NS for k in range(steps)]
    sim = simulate(CONFIG, "mrbfnn_rise", duration, overrides={"plant": plant_overrides})
    assert np.array_equal(np.array([probe.states[s][0] for s in stamps]), sim.series["measured_position"])
    assert np.array_equal(np.array([truth[s] for s in stamps]), sim.series["position"])
    assert np.array_equal(np.array([probe.valves[s][0] for s in stamps]), sim.series["spool"])
