"""Bags from the ROS 2 world: every layout rosbag2 writes (made by ``rosbag2_layouts.py``), the two
bags of ``../shared/bags/`` read in place, what our recorder writes, broken bags, replay of a bag
with a type that is not installed, and a round trip replay -> recorder compared byte for byte."""

from __future__ import annotations

import json
import os
import shutil
import signal
import time
from pathlib import Path
from typing import Any

import pytest
import yaml
import zstandard
from mcap.reader import make_reader
from mcap.records import Chunk as McapChunk
from mcap.stream_reader import StreamReader
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosbag2_layouts import NOT_INSTALLED, TOPICS, layouts, make_all
from rosbags.rosbag2 import Reader
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory

from bag_helpers import NodeProcess, ros_domain, ros_node, wait_until
from hydro_analysis.report import main as report_main
from hydro_bag.baginfo import main as info_main
from hydro_bag.bagio import open_bag
from hydro_bag.recorder import BagRecorder, default_typestore
from hydro_bag.replay import ReplayOptions, replay_plan, schedule
from hydro_common.errors import BagError, CorruptBagError

#: ``../shared/bags`` beside the repository (HYDRO_SHARED_BAGS overrides it, e.g. from a git worktree).
SHARED = Path(os.environ.get("HYDRO_SHARED_BAGS", Path(__file__).resolve().parents[2] / "shared" / "bags"))
TALKER = SHARED / "rosbag2_talker_mcap"
HUMBLE = SHARED / "rosbag2_humble_joint_state_mcap"
STEPS = 50


@pytest.fixture(scope="module")
def rosbag2_bags(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Path], list[tuple[int, str, bytes]]]:
    return make_all(tmp_path_factory.mktemp("rosbag2"), STEPS)


# -- every layout rosbag2 writes --------------------------------------------------------------------

@pytest.mark.parametrize("name", [layout.name for layout in layouts()])
def test_every_rosbag2_layout_is_read_whole(rosbag2_bags: tuple[dict[str, Path], list[Any]], name: str) -> None:
    bags, msgs = rosbag2_bags
    layout = next(x for x in layouts() if x.name == name)
    with open_bag(bags[name]) as bag:
        assert bag.truncation is None
        assert bag.storage == layout.storage and bag.info.version == layout.version
        assert {t: (info.msgtype, info.count) for t, info in bag.topics.items()} == \
            {t: (msgtype, STEPS) for t, msgtype in TOPICS.items()}
        got = [(m.timestamp, m.topic, m.data) for m in bag.messages()]
        assert got == msgs  # every message, its bytes, in log-time order (across split files too)
        assert bag.topics["/reference"].qos[0].durability.name == "TRANSIENT_LOCAL"
        assert [m.topic for m in bag.messages(["/chatter"], start_ns=msgs[40][0])] == ["/chatter"] * (STEPS - 10)


def test_the_layouts_reproduce_the_qos_mismatch_that_rosbags_reader_drops(
        rosbag2_bags: tuple[dict[str, Path], list[Any]]) -> None:
    """The mismatch layouts are the ones the bag-level rosbags Reader reads nothing from."""
    bags, _ = rosbag2_bags
    for layout in layouts():
        if layout.compression:
            continue
        with Reader(bags[layout.name]) as reader:
            read = sum(1 for _ in reader.messages())
        assert read == (0 if layout.qos_mismatch else 4 * STEPS), layout.name


@pytest.mark.parametrize("name", ["v4_mcap", "v6_sqlite3", "v5_mcap_split", "v9_sqlite3_zstd_message",
                                  "v9_mcap_zstd_file"])
def test_report_reads_rosbag2_layouts(rosbag2_bags: tuple[dict[str, Path], list[Any]], name: str,
                                      tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bags, _ = rosbag2_bags
    assert report_main([str(bags[name]), "--out", str(tmp_path / "out"), "--no-figures"]) == 0
    out = capsys.readouterr().out
    assert "and the figures" not in out
    entry = json.loads((tmp_path / "out" / "metrics.json").read_text())[0]
    assert entry["samples"] == STEPS and [j["name"] for j in entry["joints"]] == ["j1", "j2", "j3"]


def test_hydro_bag_info_of_every_layout(rosbag2_bags: tuple[dict[str, Path], list[Any]],
                                        capsys: pytest.CaptureFixture[str]) -> None:
    bags, msgs = rosbag2_bags
    for layout in layouts():
        assert info_main(["info", str(bags[layout.name]), "--json"]) == 0
        info = json.loads(capsys.readouterr().out)
        assert (info["storage"], info["version"], info["compression_mode"]) == \
            (layout.storage, layout.version, layout.compression), layout.name
        assert info["start_ns"] == msgs[0][0] and info["end_ns"] == msgs[-1][0]
        assert info["message_count"] == 4 * STEPS and len(info["files"]) == (2 if layout.split else 1)
        assert {t["name"]: (t["type"], t["count"]) for t in info["topics"]} == \
            {t: (msgtype, STEPS) for t, msgtype in TOPICS.items()}
        assert all(t["qos"] and t["qos"][0]["reliability"] == "reliable" for t in info["topics"])
    assert info_main(["info", str(bags["v9_mcap"])]) == 0
    text = capsys.readouterr().out
    assert "Storage id:" in text and "Metadata version: 9" in text and "ROS distro:" in text
    assert "Topic: /chatter | Type: std_msgs/msg/String | Count: 50 | Serialization Format: cdr | " \
           "QoS: reliable, volatile, keep_last(10)" in text


# -- the bags of ../shared/bags, in place ---------------------------------------------------------------

@pytest.mark.skipif(not TALKER.is_dir(), reason=f"{TALKER} is absent (the shared bags are not on this machine)")
def test_rosbag2s_own_talker_bag_is_read_replayable_and_reported_as_lacking_the_stacks_topics(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    store = default_typestore()
    with open_bag(TALKER) as bag:
        assert bag.info.version == 4 and bag.message_count == 20
        assert {t: i.count for t, i in bag.topics.items()} == {"/topic": 10, "/rosout": 10, "/parameter_events": 0}
        texts = [store.deserialize_cdr(m.data, m.msgtype).data for m in bag.messages(["/topic"])]
        assert texts == [f"Hello, world! {k}" for k in range(10)]
        stamps = [m.timestamp for m in bag.messages()]
        assert stamps == sorted(stamps) and len(stamps) == 20
        topics, generate_clock = replay_plan(bag, ReplayOptions())
        planned = list(schedule(bag, topics, ReplayOptions()))
        assert generate_clock and len(planned) == 20 and planned[-1].due == pytest.approx(4.531096768)
    assert report_main([str(TALKER), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "missing topic(s) joint_states, reference" in err and "Traceback" not in err
    assert info_main(["info", str(TALKER), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["message_count"] == 20


@pytest.mark.skipif(not HUMBLE.is_dir(), reason=f"{HUMBLE} is absent (the shared bags are not on this machine)")
def test_humble_joint_state_bag_is_read_in_place() -> None:
    store = default_typestore()
    with open_bag(HUMBLE) as bag:
        assert bag.info.version == 5 and bag.storage == "mcap"
        msgs = {m.topic: store.deserialize_cdr(m.data, m.msgtype) for m in bag.messages()}
    assert set(msgs) == {"/one_shot/joint_state", "/one_shot/imu"}
    assert len(msgs["/one_shot/joint_state"].name) == len(msgs["/one_shot/joint_state"].position)


# -- what our recorder writes ----------------------------------------------------------------------------

def test_our_bags_read_like_rosbag2_jazzys(tmp_path: Path) -> None:
    store = default_typestore()
    data = [bytes(store.serialize_cdr(store.types["std_msgs/msg/String"](data=f"m{k}"), "std_msgs/msg/String"))
            for k in range(30)]
    with BagRecorder(tmp_path / "ours", reorder=True, flush_interval=None) as rec:
        rec.add_topic("/a", "std_msgs/msg/String")
        rec.add_topic("/b", "std_msgs/msg/String")
        for k in range(0, 30, 2):  # topic by topic, as the node takes its queues: out of time order
            rec.write("/a", 1000 + k, data[k])
        for k in range(1, 30, 2):
            rec.write("/b", 1000 + k, data[k])
        assert rec.release(1000 + 20) == 20 and rec.held == 10
    meta = yaml.safe_load((tmp_path / "ours" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert (meta["version"], meta["ros_distro"], meta["relative_file_paths"]) == (9, "jazzy", ["ours_0.mcap"])
    with (tmp_path / "ours" / "ours_0.mcap").open("rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        assert summary is not None and summary.chunk_indexes
        channel = next(c for c in summary.channels.values() if c.topic == "/a")
        assert channel.metadata["topic_type_hash"] == store.hash_rihs01("std_msgs/msg/String")
        assert "offered_qos_profiles" in channel.metadata
        in_file = [(m.log_time, m.data) for _, _, m in reader.iter_messages(log_time_order=False)]
    assert in_file == [(1000 + k, data[k]) for k in range(30)]
    with Reader(tmp_path / "ours") as reader:  # and the rosbags Reader agrees
        assert [bytes(d) for _, _, d in reader.messages()] == data


# -- broken bags: one line, exit 2 -----------------------------------------------------------------------

def test_broken_bags_give_one_line_and_exit_2(rosbag2_bags: tuple[dict[str, Path], list[Any]], tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    bags, _ = rosbag2_bags

    def broken(name: str, source: str) -> Path:
        folder = tmp_path / name
        shutil.copytree(bags[source], folder)
        return folder

    cases: dict[str, Path] = {}
    b = broken("not_yaml", "v9_mcap")
    (b / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed\n")
    cases["unreadable metadata.yaml"] = b
    b = broken("binary_yaml", "v9_mcap")
    (b / "metadata.yaml").write_bytes(bytes(range(256)) * 4)
    cases["metadata.yaml is not text"] = b
    b = broken("no_version", "v9_mcap")
    doc = yaml.safe_load((b / "metadata.yaml").read_text())
    del doc["rosbag2_bagfile_information"]["version"]
    (b / "metadata.yaml").write_text(yaml.safe_dump(doc))
    cases["version must be a positive integer"] = b
    b = broken("bad_compression", "v9_sqlite3")
    doc = yaml.safe_load((b / "metadata.yaml").read_text())
    doc["rosbag2_bagfile_information"].update(compression_mode="file", compression_format="lz4")
    (b / "metadata.yaml").write_text(yaml.safe_dump(doc))
    cases["compression format 'lz4' is not supported"] = b
    b = broken("missing_file", "v5_mcap_split")
    (b / "v5_mcap_split_1.mcap").unlink()
    cases["missing: v5_mcap_split_1.mcap"] = b
    b = broken("bad_zstd", "v9_mcap_zstd_file")
    (b / "v9_mcap_zstd_file_0.mcap.zstd").write_bytes(zstandard.ZstdCompressor().compress(os.urandom(5000))[:2000])
    cases["does not decompress as zstd"] = b
    b = broken("garbage_db3", "v9_sqlite3")
    (b / "v9_sqlite3_0.db3").write_bytes(b"SQLite format 3\x00" + b"\x07" * 5000)
    cases["not a readable rosbag2 sqlite3 file"] = b
    for what, path in cases.items():
        with pytest.raises(BagError, match=what):
            open_bag(path).close()
        assert info_main(["info", str(path)]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith(f"hydro-bag: {path}: ") and what in err, (what, err)
        assert report_main([str(path), "--out", str(tmp_path / f"out_{path.name}")]) == 2
        err = capsys.readouterr().err.splitlines()
        assert len(err) == 2 and err[1].startswith(f"hydro-report: {path}: ") and what in err[1], (what, err)
    plain = broken("compressed_but_says_not", "v9_sqlite3_zstd_message")  # message data that is zstd, undeclared
    doc = yaml.safe_load((plain / "metadata.yaml").read_text())
    doc["rosbag2_bagfile_information"]["compression_mode"] = ""
    (plain / "metadata.yaml").write_text(yaml.safe_dump(doc))
    assert report_main([str(plain), "--out", str(tmp_path / "out_plain")]) == 2
    assert "does not decode" in capsys.readouterr().err
    raw = broken("raw_declared_compressed", "v9_sqlite3")  # declared message-compressed, data is not
    doc = yaml.safe_load((raw / "metadata.yaml").read_text())
    doc["rosbag2_bagfile_information"].update(compression_mode="message", compression_format="zstd")
    (raw / "metadata.yaml").write_text(yaml.safe_dump(doc))
    with open_bag(raw) as bag, pytest.raises(CorruptBagError, match="does not decompress"):
        list(bag.messages())


# -- replay of a rosbag2 bag: a type not installed, the generated /clock, round trip ----------------------

def keep_all() -> QoSProfile:
    return QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def test_replay_skips_a_type_that_is_not_installed_and_does_not_wait_on_its_own_clock(
        rosbag2_bags: tuple[dict[str, Path], list[Any]], tmp_path: Path) -> None:
    bags, msgs = rosbag2_bags
    domain = ros_domain()
    classes = {"/joint_states": JointState, "/reference": JointTrajectory, "/chatter": String}
    got: dict[str, list[bytes]] = {t: [] for t in classes}
    with ros_node("test_subscriber", domain) as node:
        for topic, cls in classes.items():
            qos = keep_all()
            if topic == "/reference":
                qos.durability = DurabilityPolicy.TRANSIENT_LOCAL
            node.create_subscription(cls, topic, lambda d, t=topic: got[t].append(d), qos, raw=True)
        proc = NodeProcess(["hydro_bag.replay_node", "--ros-args", "-p", f"bag:={bags['v4_mcap']}", "-p", "fast:=true",
                            "-p", "wait_for_subscribers:=1", "-p", "wait_timeout:=20.0"], domain,
                           tmp_path / "replay.log")
        try:
            executor = SingleThreadedExecutor(context=node.context)
            executor.add_node(node)
            t0 = time.monotonic()

            def received() -> bool:
                executor.spin_once(timeout_sec=0.01)
                return sum(map(len, got.values())) >= 3 * STEPS and proc.proc.poll() is not None

            wait_until(received, 60, "every installed topic replayed and the replay to end", poll=0.0)
            elapsed = time.monotonic() - t0
            executor.shutdown()
        finally:
            status = proc.stop()
    out = proc.output()
    assert status == 0, out
    assert elapsed < 20.0, f"the replay waited on /clock ({elapsed:.1f} s)"
    assert f"skipping {NOT_INSTALLED}" in out and "tf2_msgs" in out
    assert f"done: {3 * STEPS} messages published" in out
    for topic in classes:
        assert got[topic] == [d for _, t, d in msgs if t == topic], topic


def test_round_trip_replay_into_the_recorder_keeps_every_byte(
        rosbag2_bags: tuple[dict[str, Path], list[Any]], tmp_path: Path) -> None:
    bags, msgs = rosbag2_bags
    domain = ros_domain()
    recorded = tmp_path / "recorded"
    topics = ["/joint_states", "/reference", "/chatter"]
    rec = NodeProcess(["hydro_bag.recorder_node", "--ros-args", "-p", f"bag:={recorded}",
                       "-p", f"topics:=[{', '.join(topics)}]"], domain, tmp_path / "recorder.log")
    try:  # the recorder learns /chatter's type from the replay's publisher; the replay waits for it
        replay = NodeProcess(["hydro_bag.replay_node", "--ros-args", "-p", f"bag:={bags['v9_sqlite3_zstd_message']}",
                              "-p", "fast:=true", "-p", "wait_for_subscribers:=1", "-p", "clock:=none",
                              "-p", "topics:=[" + ", ".join(topics) + "]"], domain, tmp_path / "replay.log")
        assert replay.wait(60) == 0, replay.output()
        counts = {t: sum(1 for _, x, _ in msgs if x == t) for t in topics}
        assert rec.stop(signal.SIGINT) == 0, rec.output()
    finally:
        rec.stop()
    assert f"{sum(counts.values())} messages" in rec.output(), rec.output()
    with open_bag(recorded) as bag:
        for topic in topics:
            assert [m.data for m in bag.messages([topic])] == [d for _, t, d in msgs if t == topic], topic
        stamps = [m.timestamp for m in bag.messages()]
    assert stamps == sorted(stamps)


def test_info_verifies_checksums(rosbag2_bags: tuple[dict[str, Path], list[Any]], tmp_path: Path,
                                 capsys: pytest.CaptureFixture[str]) -> None:
    """``hydro-bag info`` reads every storage file through: MCAP chunk CRCs, sqlite3's quick_check. A
    flipped byte in a chunk gives FAILED with where, a line on stderr and exit 1; ``--no-verify``
    says it did not look."""
    bags, _ = rosbag2_bags
    for name in ("v9_mcap", "v9_sqlite3"):
        assert info_main(["info", str(bags[name])]) == 0
        out = capsys.readouterr().out
        assert "Checksums:" in out and ": ok: " in out, out
    damaged = tmp_path / "damaged"
    shutil.copytree(bags["v9_mcap"], damaged)
    mcap_file = next(damaged.glob("*.mcap"))
    with Reader(damaged) as reader:
        assert reader.message_count > 0
    raw = bytearray(mcap_file.read_bytes())
    with mcap_file.open("rb") as f:
        chunk = next(r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, McapChunk))
    at = raw.find(chunk.data)
    assert at > 0
    raw[at + len(chunk.data) // 2] ^= 0xFF
    mcap_file.write_bytes(bytes(raw))
    assert info_main(["info", str(damaged)]) == 1
    captured = capsys.readouterr()
    assert "FAILED" in captured.out and "crc validation failed in Chunk" in captured.out, captured.out
    assert captured.err.count("\n") == 1 and "the file is damaged" in captured.err, captured.err
    assert info_main(["info", "--no-verify", str(damaged)]) == 0
    assert "Checksums:        not verified (--no-verify)" in capsys.readouterr().out
