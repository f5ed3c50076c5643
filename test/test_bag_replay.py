"""Replay: a subscriber sees the bag's messages again, in order, with their timing (or as fast as it
takes them), the recorded bytes unchanged, and /clock from bag time; offset, rate and topic filter."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from bag_helpers import NodeProcess, ros_domain, ros_node, wait_until
from hydro_bag.bagio import open_bag
from hydro_bag.recorder import BagRecorder, default_typestore
from hydro_bag.replay import Pacer, ReplayOptions, replay_plan, schedule
from hydro_common.errors import BagError, MissingTopicsError

REPLAY = "hydro_bag.replay_node"
JS = "sensor_msgs/msg/JointState"
CMD = "std_msgs/msg/Float64MultiArray"
STEP_NS = 10_000_000  # one message per topic every 10 ms of bag time


def make_bag(path: Path, count: int, start_ns: int = 5_000_000_000, with_clock: bool = False) -> dict[str, list[bytes]]:
    """A bag of ``count`` joint_states and valve_command messages, 10 ms apart, from ``start_ns``."""
    store = default_typestore()
    t = store.types
    written: dict[str, list[bytes]] = {"/joint_states": [], "/valve_command": []}
    with BagRecorder(path, flush_interval=None) as rec:
        rec.add_topic("/joint_states", JS)
        rec.add_topic("/valve_command", CMD)
        if with_clock:
            rec.add_topic("/clock", "rosgraph_msgs/msg/Clock")
            written["/clock"] = []
        for k in range(count):
            ns = start_ns + k * STEP_NS
            sec, nsec = divmod(ns, 1_000_000_000)
            stamp = t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec)
            js = t[JS](header=t["std_msgs/msg/Header"](stamp=stamp, frame_id=""), name=["j1", "j2"],
                       position=np.array([k, -k], dtype=float), velocity=np.zeros(2), effort=np.zeros(2))
            cmd = t[CMD](layout=t["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0),
                         data=np.array([np.sin(k), np.cos(k)]))
            items = [("/joint_states", JS, js), ("/valve_command", CMD, cmd)]
            if with_clock:
                items.insert(0, ("/clock", "rosgraph_msgs/msg/Clock", t["rosgraph_msgs/msg/Clock"](clock=stamp)))
            for topic, msgtype, msg in items:
                data = bytes(store.serialize_cdr(msg, msgtype))
                rec.write(topic, ns, data)
                written[topic].append(data)
    return written


# -- the schedule, without ROS ---------------------------------------------------------------------

def test_schedule_keeps_bag_order_and_timing_with_rate_offset_and_filter(tmp_path: Path) -> None:
    written = make_bag(tmp_path / "bag", 50, with_clock=True)
    with open_bag(tmp_path / "bag") as bag:
        topics, generate = replay_plan(bag, ReplayOptions())
        assert set(topics) == {"/clock", "/joint_states", "/valve_command"} and not generate  # the bag's /clock
        items = list(schedule(bag, topics, ReplayOptions(rate=2.0)))
        assert len(items) == 150
        assert [i.message.timestamp for i in items] == sorted(i.message.timestamp for i in items)
        assert [i.message.data for i in items if i.message.topic == "/joint_states"] == written["/joint_states"]
        assert items[-1].due == pytest.approx(49 * STEP_NS * 1e-9 / 2.0)
        # offset 0.2 s, only valve_command, as fast as possible
        options = ReplayOptions(rate=math.inf, start_offset=0.2, topics=["valve_command"], clock="generate")
        topics, generate = replay_plan(bag, options)
        assert topics == ["/valve_command"] and generate
        items = list(schedule(bag, topics, options))
        assert [i.message.data for i in items] == written["/valve_command"][20:]
        assert all(i.due is None for i in items)
        with pytest.raises(MissingTopicsError, match="odometry"):
            replay_plan(bag, ReplayOptions(topics=["odometry"]))
        with pytest.raises(BagError, match="rate must be > 0"):
            replay_plan(bag, ReplayOptions(rate=0.0))
        _, generate = replay_plan(bag, ReplayOptions(topics=["joint_states"]))
        assert generate  # no recorded /clock among the topics: generate it


def test_pacer_waits_for_due_times_and_can_be_stopped() -> None:
    now = [0.0]
    sleeps: list[float] = []

    def sleep(dt: float) -> None:
        sleeps.append(dt)
        now[0] += dt

    pacer = Pacer(clock=lambda: now[0], sleep=sleep, poll=0.05)
    pacer.start()
    assert pacer.wait(0.12) and now[0] == pytest.approx(0.12)
    assert pacer.wait(0.05) and now[0] == pytest.approx(0.12)  # already due: no sleep
    assert max(sleeps) <= 0.05
    stopped = Pacer(clock=lambda: now[0], sleep=sleep, stop=lambda: now[0] > 0.3)
    stopped.start()
    assert not stopped.wait(10.0) and now[0] < 0.5


# -- into a subscriber -------------------------------------------------------------------------------

def keep_all() -> QoSProfile:
    return QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def replay_into_subscriber(tmp_path: Path, bag: Path, topics: dict[str, type], expected: int,
                           *params: str) -> tuple[dict[str, list[tuple[float, bytes]]], NodeProcess]:
    """Start the replay node with ``params``; collect what a keep-all subscriber receives, each with the
    time the replay wrote it [s] (the writer's source timestamp: the replay's pacing, whatever this
    process's own stalls on a loaded machine)."""
    domain = ros_domain()
    got: dict[str, list[tuple[float, bytes]]] = {t: [] for t in topics}
    with ros_node("test_subscriber", domain) as node:
        for topic, cls in topics.items():
            node.create_subscription(cls, topic,
                                     lambda d, info, t=topic: got[t].append((info["source_timestamp"] * 1e-9, d)),
                                     keep_all(), raw=True)
        args = [REPLAY, "--ros-args", "-p", f"bag:={bag}", "-p", "wait_for_subscribers:=1",
                *[x for p in params for x in ("-p", p)]]
        proc = NodeProcess(args, domain, tmp_path / "replay.log")
        try:
            from rclpy.executors import SingleThreadedExecutor

            executor = SingleThreadedExecutor(context=node.context)
            executor.add_node(node)

            def received() -> bool:
                executor.spin_once(timeout_sec=0.01)
                return sum(len(v) for v in got.values()) >= expected and proc.proc.poll() is not None

            wait_until(received, 60, f"{expected} replayed messages and the replay to end", poll=0.0)
            executor.shutdown()
        finally:
            status = proc.stop()
    assert status == 0, proc.output()
    return got, proc


def test_replay_reproduces_the_bag_in_order_with_its_timing_and_clock(tmp_path: Path) -> None:
    written = make_bag(tmp_path / "bag", 40)  # 0.39 s of bag time
    got, proc = replay_into_subscriber(tmp_path, tmp_path / "bag",
                                       {"/joint_states": JointState, "/valve_command": Float64MultiArray,
                                        "/clock": Clock}, 3 * 40, "rate:=1.5")
    assert "replay: done: 80 messages published" in proc.output()
    for topic in ("/joint_states", "/valve_command"):
        assert [d for _, d in got[topic]] == written[topic], topic
    # /clock was generated from bag time: one per bag time stamp, in order
    store = default_typestore()
    clocks = [store.deserialize_cdr(d, "rosgraph_msgs/msg/Clock").clock for _, d in got["/clock"]]
    assert [c.sec * 1_000_000_000 + c.nanosec for c in clocks] == [5_000_000_000 + k * STEP_NS for k in range(40)]
    # original timing at rate 1.5: first to last message 0.39 s / 1.5 = 0.26 s (never faster)
    sent = [t for t, _ in got["/joint_states"]]
    span = sent[-1] - sent[0]
    assert 0.26 * 0.9 <= span <= 0.26 + 0.5, span


def test_fast_replay_with_offset_and_topic_filter_delivers_everything(tmp_path: Path) -> None:
    n = 1500
    written = make_bag(tmp_path / "bag", n, with_clock=True)  # 15 s of bag time
    got, proc = replay_into_subscriber(tmp_path, tmp_path / "bag",
                                       {"/joint_states": JointState, "/clock": Clock}, 2 * (n - 100),
                                       "fast:=true", "start_offset:=1.0", "topics:=[joint_states, /clock]")
    assert [d for _, d in got["/joint_states"]] == written["/joint_states"][100:]
    assert [d for _, d in got["/clock"]] == written["/clock"][100:]  # the recorded /clock, not a generated one
    sent = [t for t, _ in got["/joint_states"]]
    assert sent[-1] - sent[0] < 10.0  # 14 s of bag time, not paced
    assert f"replay: done: {2 * (n - 100)} messages published" in proc.output()


def test_replay_of_a_missing_bag_fails_clearly(tmp_path: Path) -> None:
    proc = NodeProcess([REPLAY, "--ros-args", "-p", f"bag:={tmp_path / 'nothing'}"], ros_domain(),
                       tmp_path / "replay.log")
    assert proc.wait(30) == 2
    assert "does not exist" in proc.output() and "Traceback" not in proc.output()


def test_replay_skips_an_oversized_message(tmp_path: Path) -> None:
    """A bag with 8 MiB messages between valid ones (a flood recorded without the recorder's bound):
    replay publishes the valid ones and skips, counts and names the rest (max_message_bytes)."""
    written = make_bag(tmp_path / "bag", 10)
    store = default_typestore()
    t = store.types
    huge = bytes(store.serialize_cdr(t[CMD](layout=t["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0),
                                            data=np.zeros(1 << 20)), CMD))
    with BagRecorder(tmp_path / "flooded", flush_interval=None) as rec:
        rec.add_topic("/joint_states", JS)
        rec.add_topic("/valve_command", CMD)
        for k in range(10):
            ns = 5_000_000_000 + k * STEP_NS
            rec.write("/joint_states", ns, written["/joint_states"][k])
            rec.write("/valve_command", ns, written["/valve_command"][k])
            rec.write("/valve_command", ns + 1, huge)
    got, proc = replay_into_subscriber(tmp_path, tmp_path / "flooded",
                                       {"/joint_states": JointState, "/valve_command": Float64MultiArray}, 20,
                                       "fast:=true")
    assert [d for _, d in got["/valve_command"]] == written["/valve_command"]
    assert ("replay: done: 20 messages published, 10 skipped for their size {'/valve_command': 10}"
            in proc.output()), proc.output()
    assert "max_message_bytes" in proc.output()
