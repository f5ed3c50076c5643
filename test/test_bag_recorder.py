"""Recording: the recorder node writes every published message with its bytes as published, finalises
the bag on SIGINT/SIGTERM, leaves a readable bag when killed; the core refuses to overwrite; bags
cut short are read up to their last complete chunk, and broken ones give clear errors."""

from __future__ import annotations

import json
import os
import signal
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from mcap.exceptions import EndOfFile
from mcap.records import Channel as McapChannel
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.rosbag2 import Reader
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from bag_helpers import NodeProcess, ros_domain, ros_node, wait_until
from hydro_bag.bagio import open_bag
from hydro_bag.bagtime import SimTimeline, clock_ns
from hydro_bag.bagtopics import CONTRACT_TOPICS
from hydro_bag.mcapscan import scan_mcap
from hydro_bag.recorder import BagRecorder, default_typestore
from hydro_bag.recorder_node import unmatched_topics
from hydro_common.errors import (
    BagError,
    BagExistsError,
    CorruptBagError,
    TruncatedBagError,
    TruncatedBagWarning,
)
from hydro_ros.msgs import command_msg

RECORDER = "hydro_bag.recorder_node"
JS = "sensor_msgs/msg/JointState"


# -- messages a test publishes ------------------------------------------------------------------

def joint_state(k: int) -> JointState:
    msg = JointState(name=["joint1", "joint2", "joint3"], position=[0.001 * k, -0.5 * k, 1e-9 * k],
                     velocity=[float(k), 0.0, -1.0], effort=[3.0, 2.0, 1.0])
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(k * 1_000_000, 1_000_000_000)
    return msg


def command(k: int) -> JointState:
    return command_msg(["joint1", "joint2", "joint3"], k * 1_000_000, np.array([np.sin(k), np.cos(k), -0.25]))


def clock(k: int) -> Clock:
    msg = Clock()
    msg.clock.sec, msg.clock.nanosec = divmod(k * 1_000_000, 1_000_000_000)
    return msg


def reference(k: int) -> JointTrajectory:
    msg = JointTrajectory(joint_names=["joint1", "joint2", "joint3"])
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(k * 1_000_000, 1_000_000_000)
    msg.points = [JointTrajectoryPoint(positions=[0.1 * k, 0.0, 0.0], velocities=[1.0, 0.0, 0.0],
                                       accelerations=[0.0, 0.0, 0.0], effort=[0.0, 0.0, 0.0])]
    return msg


def reliable(depth: int, transient_local: bool = False) -> QoSProfile:
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if transient_local else DurabilityPolicy.VOLATILE)


def start_recorder(tmp_path: Path, domain: int, bag: Path, *params: str) -> NodeProcess:
    args = [RECORDER, "--ros-args", "-p", f"bag:={bag}", *[x for p in params for x in ("-p", p)]]
    return NodeProcess(args, domain, tmp_path / f"{bag.name}.log")


def raw_bag(path: Path) -> dict[str, list[bytes]]:
    """Every message of a finalised bag, per topic in order, read with rosbags alone."""
    out: dict[str, list[bytes]] = {}
    with Reader(path) as reader:
        for conn in reader.connections:
            out.setdefault(conn.topic, [])
        for conn, _, data in reader.messages():
            out[conn.topic].append(bytes(data))
    return out


# -- live round trip ------------------------------------------------------------------------------

@pytest.mark.parametrize(("storage", "stop_signal"), [("mcap", signal.SIGINT), ("sqlite3", signal.SIGTERM)])
def test_recorded_bag_holds_every_published_message_with_its_bytes(tmp_path: Path, storage: str,
                                                                   stop_signal: int) -> None:
    domain = ros_domain()
    bag = tmp_path / "run"
    rec = start_recorder(tmp_path, domain, bag, f"storage:={storage}")  # default topics: the contract's
    n = 400
    try:
        with ros_node("test_publisher", domain) as node:
            # publishers keep every message of the burst until it is acknowledged (depth >= n)
            pubs = {"/joint_states": (node.create_publisher(JointState, "joint_states", reliable(n)), joint_state),
                    "/valve_command": (node.create_publisher(JointState, "valve_command", reliable(n)),
                                       command),
                    "/clock": (node.create_publisher(Clock, "/clock", reliable(n)), clock),
                    "/reference": (node.create_publisher(JointTrajectory, "reference", reliable(1000, True)),
                                   reference)}
            # what a launcher does: wait until the recorder's ~/status says it is matched with each publisher
            statuses: list[dict[str, Any]] = []
            node.create_subscription(String, "/recorder/status", lambda m: statuses.append(json.loads(m.data)),
                                     reliable(1, transient_local=True))
            executor = SingleThreadedExecutor(context=node.context)
            executor.add_node(node)

            def matched() -> bool:
                executor.spin_once(timeout_sec=0.01)
                return bool(statuses) and not unmatched_topics(statuses[-1], {t: 1 for t in pubs})
            wait_until(matched, 30, "the recorder's status to report every publisher matched", poll=0.0)
            assert statuses[-1]["state"] == "ready" and statuses[-1]["bag"] == str(bag)
            # the reader side is matched; a message is sent to the recorder once the writer side is too
            wait_until(lambda: all(p.get_subscription_count() >= 1 for p, _ in pubs.values()), 30,
                       "every publisher to count the recorder's subscription")
            rec.wait_for_output("recorder: ready", 10)
            sent: dict[str, list[bytes]] = {topic: [] for topic in pubs}
            for k in range(n):
                for topic, (pub, make) in pubs.items():
                    data = serialize_message(make(k))
                    pub.publish(data)  # the serialized bytes themselves: what reaches the wire
                    sent[topic].append(data)
            for pub, _ in pubs.values():
                assert pub.wait_for_all_acked(Duration(seconds=20))
            advertised = {t: str(node.get_publishers_info_by_topic(t)[0].topic_type_hash) for t in pubs}
        assert rec.stop(stop_signal) == 0, rec.output()
    finally:
        rec.stop()

    out = rec.output()
    assert "recorder: ready" in out and f"recorder: closed {bag}: {4 * n} messages" in out, out
    got = raw_bag(bag)
    for topic, data in sent.items():
        assert got[topic] == data, f"{topic}: {len(got[topic])} of {len(data)} messages, bytes differ"
    assert deserialize_message(got["/joint_states"][7], JointState).position.tolist() == \
        joint_state(7).position.tolist()
    # every contract topic is listed, the unpublished ones with no message
    assert set(got) == {"/" + t.lstrip("/") for t in CONTRACT_TOPICS}
    assert got["/actuator_pressures"] == [] and got["/controller/signals"] == []

    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9 and meta["storage_identifier"] == storage and meta["ros_distro"] == "jazzy"
    if storage == "mcap":  # as rosbag2 Jazzy writes it: log-time order in the file, channel metadata
        times: list[int] = []
        channels: dict[str, dict[str, str]] = {}
        with (bag / "run_0.mcap").open("rb") as f:
            for record in StreamReader(f).records:
                if isinstance(record, McapMessage):
                    times.append(record.log_time)
                elif isinstance(record, McapChannel):
                    channels[record.topic] = dict(record.metadata)
        assert len(times) == 4 * n and times == sorted(times), "messages are not in log-time order in the file"
        for topic in pubs:
            assert channels[topic]["topic_type_hash"] == advertised[topic]
            assert yaml.safe_load(channels[topic]["offered_qos_profiles"])[0]["reliability"] == "reliable"
    assert meta["message_count"] == 4 * n
    topics = {t["topic_metadata"]["name"]: t for t in meta["topics_with_message_count"]}
    for topic, data in sent.items():
        info = topics[topic]
        assert info["message_count"] == len(data)
        assert info["topic_metadata"]["type_description_hash"] == advertised[topic]
        assert info["topic_metadata"]["serialization_format"] == "cdr"
        offered = info["topic_metadata"]["offered_qos_profiles"]
        assert offered and offered[0]["reliability"] == "reliable", (topic, rec.output())
    assert topics["/reference"]["topic_metadata"]["offered_qos_profiles"][0]["durability"] == "transient_local"
    assert meta["custom_data"]["recorded_by"].startswith("hydro_bringup")


def test_killed_recorder_leaves_a_bag_readable_up_to_its_last_flush(tmp_path: Path) -> None:
    domain = ros_domain()
    bag = tmp_path / "killed"
    rec = start_recorder(tmp_path, domain, bag, "topics:=[joint_states]", "flush_interval:=0.1")
    n = 300
    try:
        with ros_node("test_publisher", domain) as node:
            pub = node.create_publisher(JointState, "joint_states", reliable(1000))
            wait_until(lambda: pub.get_subscription_count() >= 1, 30, "the recorder to subscribe")
            sent = [serialize_message(joint_state(k)) for k in range(n)]
            for data in sent:
                pub.publish(data)
            assert pub.wait_for_all_acked(Duration(seconds=20))
            mcap = bag / "killed_0.mcap"
            wait_until(lambda: mcap.exists() and scan_mcap(mcap).message_count == n, 20,
                       "the recorder to flush every message")
            rec.kill()  # SIGKILL: no summary, no footer, no metadata.yaml
            assert rec.proc.returncode == -signal.SIGKILL
    finally:
        rec.stop()

    assert not (bag / "metadata.yaml").exists()
    with pytest.warns(TruncatedBagWarning, match="metadata.yaml is missing"), open_bag(bag) as b:
        assert b.cut_short and b.topics["/joint_states"].count == n
        assert [m.data for m in b.messages()] == sent
    # and by the mcap library alone: record by record, to the end of the last flushed chunk
    read: list[bytes] = []
    with mcap.open("rb") as f, pytest.raises(EndOfFile):
        for record in StreamReader(f).records:
            if isinstance(record, McapMessage):
                read.append(record.data)
    assert read == sent


def test_recorder_node_refuses_an_existing_bag(tmp_path: Path) -> None:
    bag = tmp_path / "taken"
    bag.mkdir()
    (bag / "metadata.yaml").write_text("precious: true\n")
    rec = start_recorder(tmp_path, ros_domain(), bag)
    assert rec.wait(30) == 2
    assert "exists already" in rec.output() and "Traceback" not in rec.output()
    assert (bag / "metadata.yaml").read_text() == "precious: true\n"


# -- the core ---------------------------------------------------------------------------------------

def serialized_states(count: int) -> list[bytes]:
    store = default_typestore()
    types = store.types
    out = []
    for k in range(count):
        sec, nsec = divmod(k * 1_000_000, 1_000_000_000)
        msg = types[JS](header=types["std_msgs/msg/Header"](stamp=types["builtin_interfaces/msg/Time"](sec, nsec),
                                                             frame_id=""),
                        name=["a", "b"], position=np.array([k, -k], dtype=float), velocity=np.zeros(2),
                        effort=np.zeros(2))
        out.append(bytes(store.serialize_cdr(msg, JS)))
    return out


def read_all(path: Path) -> list[bytes]:
    with open_bag(path) as bag:
        return [m.data for m in bag.messages()]


def write_bag(path: Path, data: list[bytes], storage: str = "mcap", **kwargs: object) -> dict[str, int]:
    with BagRecorder(path, storage=storage, flush_interval=None, **kwargs) as rec:  # type: ignore[arg-type]
        rec.add_topic("/joint_states", JS)
        for k, d in enumerate(data):
            rec.write("/joint_states", k * 1_000_000, d)
    return rec.counts


def test_recorder_refuses_to_overwrite_unless_told(tmp_path: Path) -> None:
    bag = tmp_path / "bag"
    first = serialized_states(5)
    write_bag(bag, first)
    with pytest.raises(BagExistsError, match="exists already"):
        write_bag(bag, serialized_states(3))
    assert read_all(bag) == first
    assert write_bag(bag, first[:2], overwrite=True) == {"/joint_states": 2}
    assert read_all(bag) == first[:2]
    # a folder that is not a bag is never removed, and an empty folder is reused
    other = tmp_path / "notes"
    other.mkdir()
    (other / "thesis.tex").write_text("x")
    with pytest.raises(BagExistsError, match="does not look like a bag"):
        write_bag(other, first, overwrite=True)
    assert (other / "thesis.tex").exists()
    empty = tmp_path / "empty"
    empty.mkdir()
    assert write_bag(empty, first) == {"/joint_states": 5}


def test_recorder_counts_flushes_and_finalises(tmp_path: Path) -> None:
    data = serialized_states(2000)
    bag = tmp_path / "bag"
    rec = BagRecorder(bag, flush_interval=None, custom_data={"controller_type": "pid"})
    rec.add_topic("/joint_states", JS)
    rec.add_topic("/unused", JS)
    for k, d in enumerate(data[:1500]):
        rec.write("/joint_states", k * 1_000_000, d)
    rec.flush()
    with pytest.warns(TruncatedBagWarning), open_bag(bag) as b:  # not finalised: what was flushed is readable
        assert [m.data for m in b.messages()] == data[:1500]
    for k, d in enumerate(data[1500:], start=1500):
        rec.write("/joint_states", k * 1_000_000, d)
    assert rec.close() == {"/joint_states": 2000, "/unused": 0}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with open_bag(bag) as b:
            assert not b.cut_short and b.custom_data["controller_type"] == "pid"
            assert b.topics["/unused"].count == 0 and b.start_ns == 0 and b.end_ns == 1999 * 1_000_000
            assert [m.data for m in b.messages()] == data
    with pytest.raises(BagError, match="closed"):
        rec.write("/joint_states", 0, data[0])
    with pytest.raises(BagError, match="unknown storage"):
        BagRecorder(tmp_path / "x", storage="rosbag1")


def test_sqlite3_storage_on_request(tmp_path: Path) -> None:
    data = serialized_states(50)
    write_bag(tmp_path / "db", data, storage="sqlite3")
    assert (tmp_path / "db" / "db_0.db3").exists()
    with open_bag(tmp_path / "db") as b:
        assert b.storage == "sqlite3" and [m.data for m in b.messages()] == data


# -- bags cut short, and broken ones --------------------------------------------------------------

def test_mcap_cut_in_half_is_read_up_to_its_last_complete_chunk(tmp_path: Path) -> None:
    data = serialized_states(30000)  # about 5 MB: several 1 MiB chunks
    bag = tmp_path / "bag"
    write_bag(bag, data)
    mcap = bag / "bag_0.mcap"
    os.truncate(mcap, mcap.stat().st_size // 2)
    with pytest.warns(TruncatedBagWarning, match="cut short") as record:
        b = open_bag(bag)
    assert f"of the {len(data)} its metadata lists" in str(record[0].message)
    with b:
        got = [m.data for m in b.messages()]
    assert 0 < len(got) < len(data) and got == data[:len(got)]
    assert b.topics["/joint_states"].count == len(got)
    # the lone .mcap file opens the same way
    with pytest.warns(TruncatedBagWarning, match="no summary and footer"), open_bag(mcap) as lone:
        assert [m.data for m in lone.messages()] == got


def test_killed_sqlite3_recorder_is_read_up_to_its_last_commit(tmp_path: Path) -> None:
    data = serialized_states(600)
    bag = tmp_path / "db"
    rec = BagRecorder(bag, storage="sqlite3", flush_interval=None)
    rec.add_topic("/joint_states", JS)
    for k, d in enumerate(data):
        if k == 400:
            rec.flush()  # commit; the rest stays in an open transaction, as when the process is killed
        rec.write("/joint_states", k * 1_000_000, d)
    # no close(): the bag has no metadata.yaml and its database an unfinished transaction
    with pytest.warns(TruncatedBagWarning, match="metadata.yaml is missing"), open_bag(bag) as b:
        assert [m.data for m in b.messages()] == data[:400]
    rec.close()


def test_broken_bags_give_clear_errors(tmp_path: Path) -> None:
    with pytest.raises(BagError, match="does not exist"):
        open_bag(tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(BagError, match=r"no metadata\.yaml and no \.mcap or \.db3"):
        open_bag(tmp_path / "empty")
    garbage = tmp_path / "garbage"
    garbage.mkdir()
    (garbage / "garbage.mcap").write_bytes(os.urandom(4096))
    with pytest.raises(CorruptBagError, match="not an MCAP file"):
        open_bag(garbage)
    header_only = tmp_path / "header_only"
    write_bag(header_only, serialized_states(10))
    mcap = header_only / "header_only_0.mcap"
    os.truncate(mcap, 40)  # killed before its first chunk
    (header_only / "metadata.yaml").unlink()
    with pytest.raises(TruncatedBagError, match="nothing to read"):
        open_bag(header_only)
    bad_meta = tmp_path / "bad_meta"
    write_bag(bad_meta, serialized_states(10))
    (bad_meta / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed\n")
    with pytest.raises(CorruptBagError, match=r"unreadable metadata\.yaml"):
        open_bag(bad_meta)


def test_sim_time_of_a_message_is_the_clock_current_at_its_reception() -> None:
    store = default_typestore()
    t = store.types
    raw = bytes(store.serialize_cdr(t["rosgraph_msgs/msg/Clock"](clock=t["builtin_interfaces/msg/Time"](3, 250)),
                                    "rosgraph_msgs/msg/Clock"))
    assert clock_ns(raw) == 3_000_000_250
    assert clock_ns(serialize_message(clock(1234))) == 1_234_000_000
    timeline = SimTimeline(keep=4)
    assert timeline.at(100) is None
    for received, sim in [(100, 0), (200, 1_000_000), (300, 2_000_000), (250, 1_500_000)]:  # one late
        timeline.add(received, sim)
    assert timeline.at(99) is None and timeline.at(100) == 0 and timeline.at(199) == 0
    assert timeline.at(260) == 1_500_000 and timeline.at(10_000) == 2_000_000
    for k in range(20):  # only about the last `keep` entries are kept
        timeline.add(400 + k, 3_000_000 + k)
    assert timeline.at(419) == 3_000_019 and timeline.at(100) is None
