"""Bags in the layouts rosbag2 itself writes (rosbag2 cannot be installed here), for the reader tests.

Run ``python test/rosbag2_layouts.py OUT_DIR`` to write them all; the tests call :func:`make_all`.

Each bag holds the same messages (``/joint_states`` and ``/reference`` paired by stamp, as the stack
publishes them, ``/chatter`` std_msgs/String, and ``/tf`` tf2_msgs/TFMessage, a type that is not
installed here), 10 ms apart, written the way rosbag2 of that metadata version writes them:

* ``metadata.yaml`` with the fields of its version (rosbag2_storage's ``yaml.hpp``): QoS profiles
  as a YAML string with integer policies up to version 8, as a list with policy names in 9;
  ``type_description_hash`` from 7, ``files`` from 5, ``custom_data`` from 6, ``ros_distro`` from 8.
* MCAP: profile ``ros2``, ``ros2msg`` schemas, channel metadata ``offered_qos_profiles`` (and
  ``topic_type_hash`` from version 7), a ``rosbag2`` metadata record with ``ROS_DISTRO``.
* sqlite3: the database schema of the release (2: topics with QoS; 3: plus ``schema`` and
  ``metadata`` tables; 4: plus ``message_definitions`` and type hashes).
* The QoS mismatch of real bags before version 9: the durations written ``{sec: 0, nsec: 0}`` in
  ``metadata.yaml`` and as Fast DDS's old infinity ``{2147483647, 4294967295}`` in the storage file
  (as in rosbag2's own test bag ``talker``).
* zstd compression as rosbag2's compressor writes it: ``file`` (each storage file compressed
  whole, ``.zstd`` appended) or ``message`` (each message's data a zstd frame; sqlite3 only, as
  Jazzy's MCAP plugin refuses message compression).
* A bag split into two storage files (``split``).
"""

from __future__ import annotations

import sqlite3
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
import zstandard
from mcap.writer import CompressionType, Writer

from hydro_bag.recorder import default_typestore

START_NS = 1_700_000_000_000_000_000
STEP_NS = 10_000_000
DISTROS = {4: "foxy", 5: "galactic", 6: "humble", 7: "iron", 8: "iron", 9: "jazzy"}
SQLITE_SCHEMA = {4: 2, 5: 2, 6: 3, 7: 3, 8: 4, 9: 4}  # rosbag2 metadata version -> db schema version
FOXY_INFINITE = {"sec": 2147483647, "nsec": 4294967295}
UNSET = {"sec": 0, "nsec": 0}
RMW_INFINITE = {"sec": 9223372036, "nsec": 854775807}
TOPICS = {"/joint_states": "sensor_msgs/msg/JointState", "/reference": "trajectory_msgs/msg/JointTrajectory",
          "/chatter": "std_msgs/msg/String", "/tf": "tf2_msgs/msg/TFMessage"}
NOT_INSTALLED = "/tf"
JOINTS = ["j1", "j2", "j3"]


@dataclass(frozen=True)
class Layout:
    """How one bag is written."""

    name: str
    version: int
    storage: str
    compression: str = ""  # "", "file" or "message"
    qos_mismatch: bool = False
    split: bool = False


def layouts() -> list[Layout]:
    """Every layout the tests read: versions 4-9 in both storages, compressed, split."""
    out = [Layout(f"v{v}_{s}", v, s, qos_mismatch=v < 9) for v in range(4, 10) for s in ("mcap", "sqlite3")]
    out += [Layout("v9_mcap_zstd_file", 9, "mcap", "file"), Layout("v6_mcap_zstd_file", 6, "mcap", "file", True),
            Layout("v9_sqlite3_zstd_file", 9, "sqlite3", "file"),
            Layout("v9_sqlite3_zstd_message", 9, "sqlite3", "message"),
            Layout("v5_sqlite3_zstd_message", 5, "sqlite3", "message", True),
            Layout("v5_mcap_split", 5, "mcap", qos_mismatch=True, split=True),
            Layout("v9_sqlite3_split", 9, "sqlite3", split=True)]
    return out


def messages(steps: int = 50) -> list[tuple[int, str, bytes]]:
    """``(bag time [ns], topic, CDR bytes)`` in time order: per step a joint_states, reference, chatter, tf."""
    store = default_typestore()
    t = store.types
    out = []
    for k in range(steps):
        ns = START_NS + k * STEP_NS
        sec, nanosec = divmod(ns, 1_000_000_000)
        header = t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec),
                                          frame_id="base")
        q = np.array([0.1 * np.sin(0.1 * k), 0.2, -0.1 * k / steps])
        js = t["sensor_msgs/msg/JointState"](header=header, name=JOINTS, position=q, velocity=np.zeros(3),
                                            effort=np.zeros(3))
        point = t["trajectory_msgs/msg/JointTrajectoryPoint"](
            positions=q + 0.01, velocities=np.zeros(3), accelerations=np.zeros(3), effort=np.zeros(0),
            time_from_start=t["builtin_interfaces/msg/Duration"](sec=0, nanosec=0))
        ref = t["trajectory_msgs/msg/JointTrajectory"](header=header, joint_names=JOINTS, points=[point])
        chat = t["std_msgs/msg/String"](data=f"hello {k}")
        tf = t["tf2_msgs/msg/TFMessage"](transforms=[t["geometry_msgs/msg/TransformStamped"](
            header=header, child_frame_id="tool", transform=t["geometry_msgs/msg/Transform"](
                translation=t["geometry_msgs/msg/Vector3"](x=0.1 * k, y=0.0, z=0.0),
                rotation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)))])
        for topic, msg in (("/joint_states", js), ("/reference", ref), ("/chatter", chat), ("/tf", tf)):
            data = bytes(store.serialize_cdr(msg, TOPICS[topic]))
            data += b"\0" * (-len(data) % 4)  # rosbag2 records what the middleware delivers: padded to 4 bytes
            out.append((ns + (1000 if topic == "/reference" else 0), topic, data))
    out.sort(key=lambda m: m[0])
    return out


def _qos(topic: str, version: int, where: str, mismatch: bool) -> list[dict[str, Any]]:
    """The offered profile of ``topic`` as version ``version`` writes it in ``where`` (metadata / storage)."""
    latched = topic == "/reference"
    if version >= 9:
        dur: dict[str, int] = RMW_INFINITE
        return [{"history": "keep_last", "depth": 10, "reliability": "reliable",
                 "durability": "transient_local" if latched else "volatile", "deadline": dur, "lifespan": dur,
                 "liveliness": "automatic", "liveliness_lease_duration": dur,
                 "avoid_ros_namespace_conventions": False}]
    dur = FOXY_INFINITE if (mismatch and where == "storage") else UNSET
    return [{"history": 3, "depth": 0, "reliability": 1, "durability": 1 if latched else 2, "deadline": dur,
             "lifespan": dur, "liveliness": 1, "liveliness_lease_duration": dur,
             "avoid_ros_namespace_conventions": False}]


def _qos_text(profiles: list[dict[str, Any]]) -> str:
    return yaml.safe_dump(profiles, sort_keys=False, default_flow_style=False).rstrip("\n")


def _write_mcap(path: Path, layout: Layout, msgs: list[tuple[int, str, bytes]]) -> None:
    store = default_typestore()
    with path.open("wb") as f:
        w = Writer(f, compression=CompressionType.NONE)
        w.start(profile="ros2", library="libmcap 1.4.0")
        channels = {}
        for topic, msgtype in TOPICS.items():
            msgdef, _ = store.generate_msgdef(msgtype, ros_version=2)
            sid = w.register_schema(msgtype, "ros2msg", msgdef.encode())
            meta = {"offered_qos_profiles": _qos_text(_qos(topic, layout.version, "storage", layout.qos_mismatch))}
            if layout.version >= 7:
                meta["topic_type_hash"] = store.hash_rihs01(msgtype)
            channels[topic] = w.register_channel(topic, "cdr", sid, meta)
        for ns, topic, data in msgs:
            w.add_message(channels[topic], ns, data, ns)
        if layout.version >= 5:
            w.add_metadata("rosbag2", {"ROS_DISTRO": DISTROS[layout.version]})
        w.finish()


def _write_sqlite(path: Path, layout: Layout, msgs: list[tuple[int, str, bytes]]) -> None:
    store = default_typestore()
    schema = SQLITE_SCHEMA[layout.version]
    conn = sqlite3.connect(path)
    hash_col = ", type_description_hash TEXT NOT NULL" if schema >= 4 else ""
    conn.execute("CREATE TABLE topics(id INTEGER PRIMARY KEY, name TEXT NOT NULL, type TEXT NOT NULL, "
                 f"serialization_format TEXT NOT NULL, offered_qos_profiles TEXT NOT NULL{hash_col})")
    conn.execute("CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER NOT NULL, "
                 "timestamp INTEGER NOT NULL, data BLOB NOT NULL)")
    conn.execute("CREATE INDEX timestamp_idx ON messages (timestamp ASC)")
    if schema >= 3:
        conn.execute("CREATE TABLE schema(schema_version INTEGER PRIMARY KEY, ros_distro TEXT NOT NULL)")
        conn.execute("INSERT INTO schema VALUES (?, ?)", (schema, DISTROS[layout.version]))
        conn.execute("CREATE TABLE metadata(id INTEGER PRIMARY KEY, metadata_version INTEGER NOT NULL, "
                     "metadata TEXT NOT NULL)")
    if schema >= 4:
        conn.execute("CREATE TABLE message_definitions(id INTEGER PRIMARY KEY, topic_type TEXT NOT NULL, "
                     "encoding TEXT NOT NULL, encoded_message_definition TEXT NOT NULL, "
                     "type_description_hash TEXT NOT NULL)")
    ids = {}
    for i, (topic, msgtype) in enumerate(TOPICS.items(), start=1):
        qos = _qos_text(_qos(topic, layout.version, "storage", layout.qos_mismatch))
        row: tuple[Any, ...] = (i, topic, msgtype, "cdr", qos)
        if schema >= 4:
            row += (store.hash_rihs01(msgtype),)
            msgdef, _ = store.generate_msgdef(msgtype, ros_version=2)
            conn.execute("INSERT INTO message_definitions (topic_type, encoding, encoded_message_definition, "
                         "type_description_hash) VALUES (?, 'ros2msg', ?, ?)", (msgtype, msgdef, row[-1]))
        conn.execute(f"INSERT INTO topics VALUES ({', '.join('?' * len(row))})", row)
        ids[topic] = i
    cctx = zstandard.ZstdCompressor()
    for ns, topic, data in msgs:
        blob = cctx.compress(data) if layout.compression == "message" else data
        conn.execute("INSERT INTO messages (topic_id, timestamp, data) VALUES (?, ?, ?)", (ids[topic], ns, blob))
    conn.commit()
    conn.close()


def _metadata(layout: Layout, files: list[tuple[str, list[tuple[int, str, bytes]]]]) -> dict[str, Any]:
    store = default_typestore()
    v = layout.version
    allmsgs = [m for _, ms in files for m in ms]
    start, end = min(m[0] for m in allmsgs), max(m[0] for m in allmsgs)
    topics = []
    for topic, msgtype in TOPICS.items():
        qos = _qos(topic, v, "metadata", layout.qos_mismatch)
        meta: dict[str, Any] = {"name": topic, "type": msgtype, "serialization_format": "cdr",
                                "offered_qos_profiles": qos if v >= 9 else _qos_text(qos)}
        if v >= 7:
            meta["type_description_hash"] = store.hash_rihs01(msgtype)
        topics.append({"topic_metadata": meta, "message_count": sum(1 for m in allmsgs if m[1] == topic)})
    info: dict[str, Any] = {
        "version": v, "storage_identifier": layout.storage, "duration": {"nanoseconds": end - start},
        "starting_time": {"nanoseconds_since_epoch": start}, "message_count": len(allmsgs),
        "topics_with_message_count": topics,
        "compression_format": "zstd" if layout.compression else "", "compression_mode": layout.compression.upper()
        if layout.compression else "",
        "relative_file_paths": [name for name, _ in files]}
    if v >= 5:
        info["files"] = [{"path": name, "starting_time": {"nanoseconds_since_epoch": ms[0][0]},
                          "duration": {"nanoseconds": ms[-1][0] - ms[0][0]}, "message_count": len(ms)}
                         for name, ms in files]
    if v >= 6:
        info["custom_data"] = {"written_by": "test/rosbag2_layouts.py"} if v >= 7 else None
    if v >= 8:
        info["ros_distro"] = DISTROS[v]
    return {"rosbag2_bagfile_information": info}


def make_bag(root: Path, layout: Layout, msgs: list[tuple[int, str, bytes]]) -> Path:
    """Write the bag of ``layout`` under ``root``; return its folder."""
    folder = root / layout.name
    folder.mkdir(parents=True)
    suffix = ".mcap" if layout.storage == "mcap" else ".db3"
    parts = [msgs[: len(msgs) // 2], msgs[len(msgs) // 2:]] if layout.split else [msgs]
    files = []
    for i, part in enumerate(parts):
        path = folder / f"{layout.name}_{i}{suffix}"
        (_write_mcap if layout.storage == "mcap" else _write_sqlite)(path, layout, part)
        if layout.compression == "file":
            packed = path.with_name(path.name + ".zstd")
            with path.open("rb") as src, packed.open("wb") as dst:
                zstandard.ZstdCompressor().copy_stream(src, dst)
            path.unlink()
            path = packed
        files.append((path.name, part))
    (folder / "metadata.yaml").write_text(yaml.safe_dump(_metadata(layout, files), sort_keys=False))
    return folder


def make_all(root: Path, steps: int = 50) -> tuple[dict[str, Path], list[tuple[int, str, bytes]]]:
    """Every :func:`layouts` bag under ``root``; return them by name, and the messages each holds."""
    msgs = messages(steps)
    return {layout.name: make_bag(root, layout, msgs) for layout in layouts()}, msgs


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: python test/rosbag2_layouts.py OUT_DIR")
    made, _ = make_all(Path(sys.argv[1]))
    print("\n".join(str(p) for p in made.values()))
