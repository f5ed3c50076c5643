"""8 MiB flood (issue 8, item 4): an oversized message is dropped before decoding and nothing of it is kept.

The plant and the controller run as processes, as ``ros2 run`` starts them (the controller's loop
topics remapped under ``fl/``, so only this test feeds it). The path is proven first: the plant
applies one valid command and the controller answers one valid set. Then our client publishes 20
messages of 8 MiB (a ``JointState`` / ``JointTrajectory`` of a million
doubles) on each topic the two nodes subscribe to. Each node must count them as dropped for their
size, stay up, still take a valid message, and its resident memory (``/proc/PID/status`` VmRSS)
may grow by at most 20 MB (before hydro_ros.middleware: +88 MB plant, +375 MB controller).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from hydro_ros.cdr import CommandCodec, JointStateCodec, ReferenceCodec
from hydro_ros.executor import LeanExecutor
from hydro_ros.node import COMMAND_QOS, REFERENCE_QOS, STATE_QOS
from ros_helpers import CONFIG, PYTHON, NodeProcess, processes, ros_context, ros_domain, ros_env, spin_until

NAMES = ["joint1", "joint2", "joint3"]
N = len(NAMES)
COUNT = 20
DOUBLES = 1 << 20  # 8 MiB of doubles
MAX_GROWTH_MB = 20.0
DT_NS = 1_000_000


def rss_mb(pid: int) -> float:
    """Resident set size of a process [MB], from /proc."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise AssertionError(f"no VmRSS for process {pid}")


def big_messages() -> dict[str, bytes]:
    """One 8 MiB message of each loop type, as any rclpy client would serialize it."""
    values = [0.0] * DOUBLES
    js = JointState(name=NAMES, position=values)
    ref = JointTrajectory(joint_names=NAMES, points=[JointTrajectoryPoint(positions=values)])
    cmd = JointState(name=NAMES, position=values)
    return {"js": serialize_message(js), "ref": serialize_message(ref), "cmd": serialize_message(cmd)}


class Client:
    """Publishers on every topic the plant and the controller subscribe to, and their /diagnostics."""

    def __init__(self, context: Any, executor: LeanExecutor) -> None:
        self.node = Node("flooder", context=context)
        executor.add_node(self.node)
        self.executor = executor
        self.cmd = self.node.create_publisher(JointState, "valve_command", COMMAND_QOS)
        self.js = self.node.create_publisher(JointState, "fl/joint_states", STATE_QOS)
        self.ap = self.node.create_publisher(JointState, "fl/actuator_pressures", STATE_QOS)
        self.ref = self.node.create_publisher(JointTrajectory, "fl/reference", REFERENCE_QOS)
        self.commands: list[bytes] = []
        self.node.create_subscription(JointState, "fl/valve_command", self.commands.append, COMMAND_QOS,
                                      raw=True)
        self.status: dict[str, dict[str, str]] = {}
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 100)

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for s in msg.status:
            self.status[s.hardware_id] = {kv.key: kv.value for kv in s.values}

    def value(self, node: str, key: str) -> int:
        return int(self.status.get(node, {}).get(key, "-1"))

    def size_drops(self, node: str, key: str) -> int:
        """The ``size=N`` entry of a ``dropped..._by_reason`` value (0 if absent)."""
        for part in self.status.get(node, {}).get(key, "").split(","):
            reason, _, count = part.partition("=")
            if reason == "size":
                return int(count)
        return 0

    def settle(self, read: Any, at_least: int, what: str, timeout: float = 120.0) -> None:
        """Wait until ``read()`` is at least ``at_least`` and has stopped growing for 2 s."""
        spin_until(self.executor, lambda: read() >= at_least, timeout, f"{what} >= {at_least} ({self.status})")
        last, since = read(), time.monotonic()
        while time.monotonic() - since < 2.0:
            self.executor.spin_once(0.05)
            if read() != last:
                last, since = read(), time.monotonic()


def test_8_mib_flood_is_dropped_and_not_kept(tmp_path: Path) -> None:
    domain = ros_domain()
    env = ros_env(domain)
    plant_cmd = [PYTHON, "-m", "hydro_plant.plant_node", "--ros-args", "--params-file", str(CONFIG),
                 "-p", "plant:mode:=lockstep", "-p", "plant:start.joint_states_subscribers:=0",
                 "-p", "plant:start.actuator_pressures_subscribers:=0", "-p", "plant:diagnostics_period:=0.1",
                 "-p", "plant:command_owner:=flooder"]  # this test's client plays the controller for the plant
    ctrl_cmd = [PYTHON, "-m", "hydro_controller.controller_node", "--ros-args", "--params-file", str(CONFIG),
                *(x for t in ("joint_states", "actuator_pressures", "reference", "valve_command")
                  for x in ("-r", f"{t}:=fl/{t}")),
                "-p", "controller:use_sim_time:=true", "-p", "controller:diagnostics_period:=0.1",
                "-p", "controller:sources.plant:=flooder", "-p", "controller:sources.trajectory:=flooder"]
    plant = NodeProcess(plant_cmd, env, tmp_path / "plant.log")
    controller = NodeProcess(ctrl_cmd, env, tmp_path / "controller.log")
    js, ap, ref, cmd = (JointStateCodec(NAMES), JointStateCodec(NAMES, "actuator_pressures"), ReferenceCodec(NAMES),
                        CommandCodec(NAMES))
    zero, mid = np.zeros(N), np.full(N, 10.0e6)
    big = big_messages()
    assert all(len(b) > 8 << 20 for b in big.values())
    with processes(plant, controller), ros_context(domain) as ctx:
        executor = LeanExecutor(context=ctx)
        c = Client(ctx, executor)
        pubs = (c.cmd, c.js, c.ap, c.ref)
        spin_until(executor, lambda: all(p.get_subscription_count() >= 1 for p in pubs), 120.0,
                   "the nodes' subscriptions")

        def valid_set(k: int) -> None:
            c.ref.publish(ref.encode(k * DT_NS, zero, zero, zero, zero))
            c.js.publish(js.encode(k * DT_NS, zero, zero, zero))
            c.ap.publish(ap.encode(k * DT_NS, mid, mid, zero))

        # the path works: a command applied, a set answered
        c.settle(lambda: c.value("plant", "samples"), 1, "plant samples")
        c.cmd.publish(cmd.encode(0, np.full(N, 0.01)))  # the answer to sample 0
        c.settle(lambda: c.value("plant", "commands"), 1, "plant commands")
        valid_set(1)
        spin_until(executor, lambda: len(c.commands) == 1, 60.0, "the controller's answer to a valid set")
        c.settle(lambda: c.value("controller", "updates"), 1, "controller updates")
        before = {"plant": rss_mb(plant.proc.pid), "controller": rss_mb(controller.proc.pid)}

        for _ in range(COUNT):
            c.cmd.publish(big["cmd"])
            c.js.publish(big["js"])
            c.ap.publish(big["js"])
            c.ref.publish(big["ref"])
            executor.spin_once(0.0)
        for pub in pubs:  # every message delivered (a reliable reader acknowledges what it holds)
            assert pub.wait_for_all_acked(Duration(seconds=180)), f"{pub.topic_name}: not acknowledged in 180 s"
        c.settle(lambda: c.size_drops("plant", "dropped_by_reason"), 1, "plant size drops")
        for topic in ("joint_states", "actuator_pressures", "reference"):
            c.settle(lambda t=topic: c.size_drops("controller", f"dropped_{t}_by_reason"), 1,  # type: ignore[misc]
                     f"controller {topic} size drops")
        after = {"plant": rss_mb(plant.proc.pid), "controller": rss_mb(controller.proc.pid)}
        growth = {k: after[k] - before[k] for k in after}
        print(f"RSS growth after {COUNT} x 8 MiB per topic: plant {growth['plant']:+.1f} MB, "
              f"controller {growth['controller']:+.1f} MB; size drops: plant "
              f"{c.size_drops('plant', 'dropped_by_reason')}, controller "
              + ", ".join(str(c.size_drops("controller", f"dropped_{t}_by_reason"))
                          for t in ("joint_states", "actuator_pressures", "reference")))
        assert plant.proc.poll() is None and controller.proc.poll() is None, "a node died"
        assert growth["plant"] <= MAX_GROWTH_MB and growth["controller"] <= MAX_GROWTH_MB, (before, after)
        assert c.value("plant", "commands") == 1 and c.value("controller", "updates") == 1, c.status

        # still in service: one more valid message of each
        c.cmd.publish(cmd.encode(DT_NS, np.zeros(N)))  # sample 1's
        c.settle(lambda: c.value("plant", "commands"), 2, "plant commands after the flood")
        valid_set(2)
        spin_until(executor, lambda: len(c.commands) == 2, 60.0, f"an answer after the flood ({c.status})")
        executor.shutdown()
        c.node.destroy_node()
    assert plant.proc.returncode == 0, plant.output()[-2000:]
    assert controller.proc.returncode == 0, controller.output()[-2000:]


def test_the_recorder_drops_an_oversized_message_and_keeps_nothing_of_it(tmp_path: Path) -> None:
    """The recorder (keep-all readers) gets the 8 MiB flood on two contract topics between valid
    messages: it writes every valid one and none of the flood, counts the flood per topic on its
    ``~/status`` (``oversized``), and its resident memory grows by at most 20 MB (before the bound,
    hydro-stack's 60 s realtime run under the flood wrote a 260 MB bag)."""
    import json

    from rosbags.rosbag2 import Reader
    from std_msgs.msg import String

    from hydro_ros.node import qos as node_qos

    domain = ros_domain()
    bag = tmp_path / "bag"
    recorder = NodeProcess([PYTHON, "-m", "hydro_bag.recorder_node", "--ros-args", "-p", f"bag:={bag}",
                            "-p", "status_period:=0.1"], ros_env(domain), tmp_path / "recorder.log")
    big = big_messages()
    with processes(recorder), ros_context(domain) as ctx:
        executor = LeanExecutor(context=ctx)
        node = Node("flooder", context=ctx)
        executor.add_node(node)
        js = node.create_publisher(JointState, "joint_states", node_qos(100))
        ref = node.create_publisher(JointTrajectory, "reference", REFERENCE_QOS)
        statuses: list[dict[str, Any]] = []
        node.create_subscription(String, "/recorder/status", lambda m: statuses.append(json.loads(m.data)),
                                 STATE_QOS)
        spin_until(executor, lambda: js.get_subscription_count() >= 1 and ref.get_subscription_count() >= 1
                   and bool(statuses), 120.0, "the recorder's subscriptions")
        codec, points = JointStateCodec(NAMES), ReferenceCodec(NAMES)
        zero = np.zeros(N)
        before = rss_mb(recorder.proc.pid)
        for k in range(COUNT):
            js.publish(codec.encode(k * DT_NS, zero, zero, zero))
            ref.publish(points.encode(k * DT_NS, zero, zero, zero, zero))
            js.publish(big["js"])
            ref.publish(big["ref"])
            executor.spin_once(0.0)
        for pub in (js, ref):
            assert pub.wait_for_all_acked(Duration(seconds=180)), f"{pub.topic_name}: not acknowledged in 180 s"
        spin_until(executor, lambda: statuses[-1].get("oversized") == {"/joint_states": COUNT, "/reference": COUNT},
                   60.0, "the flood counted as oversized")
        growth = rss_mb(recorder.proc.pid) - before
        print(f"recorder RSS growth after {COUNT} x 8 MiB on two topics: {growth:+.1f} MB")
        assert growth <= MAX_GROWTH_MB, growth
        executor.shutdown()
        node.destroy_node()
        assert recorder.stop() == 0, recorder.output()[-2000:]
    with Reader(bag) as reader:
        sizes = {c.topic: [len(d) for _, _, d in reader.messages(connections=[c])] for c in reader.connections}
    assert len(sizes["/joint_states"]) == COUNT and len(sizes["/reference"]) == COUNT, sizes
    assert max(max(s) for s in sizes.values() if s) < 1 << 20, "an oversized message was written"
