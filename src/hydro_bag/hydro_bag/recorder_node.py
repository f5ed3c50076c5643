"""``recorder_node`` / ``hydro-record``: record topics of the stack into a rosbag2 bag."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from rclpy.signals import SignalHandlerOptions
from rclpy.subscription import Subscription
from std_msgs.msg import String

from hydro_bag.bagtime import REORDER_MARGIN_NS, BagClock
from hydro_bag.recorder import STORAGES, BagRecorder
from hydro_bag.recorder_params import RECORDER_SPECS, RecorderConfig, declare_recorder_params
from hydro_bag.recorder_qos import STATUS_QOS, to_rosbags_qos
from hydro_bag.recorder_spin import drain, spin_recorder, take_available, take_order
from hydro_bag.recorder_status import unmatched_topics
from hydro_bag.recorder_subscriptions import GRAPH_POLL_MATCHED_S, GRAPH_POLL_S, TopicSubscriptions
from hydro_common.errors import HydroError
from hydro_ros.runtime import StopSignals, start_process

__all__ = ["GRAPH_POLL_MATCHED_S", "GRAPH_POLL_S", "NODE_NAME", "RECORDER_SPECS", "REORDER_MARGIN_NS",
           "RecorderConfig", "RecorderNode", "cli_main", "drain", "main", "spin_recorder", "take_available",
           "take_order", "to_rosbags_qos", "unmatched_topics"]

NODE_NAME = "recorder"


class RecorderNode(Node):
    """Subscribes raw to the requested topics and writes every message into a :class:`BagRecorder`.

    The raw subscriptions (:class:`~hydro_bag.recorder_subscriptions.TopicSubscriptions`) hand
    the serialized CDR bytes to the recorder, which writes them unchanged, stamped with their
    reception time (the middleware's ``received_timestamp``, as ``ros2 bag record`` on Jazzy does);
    with ``use_sim_time:=true`` the ``/clock`` value current at reception
    (:class:`~hydro_bag.bagtime.BagClock`). Parameters: :func:`~hydro_bag.recorder_params.declare_recorder_params`.
    The controller's ``controller_type`` (from ``/diagnostics``) goes into the bag's ``custom_data`` too.

    Readiness, for a launcher: once every topic is subscribed the node prints ``recorder: ready ...``
    on stdout and publishes ``{"state": "ready", ...}`` on ``~/status`` (``/recorder/status``,
    ``std_msgs/String`` holding JSON, reliable + transient-local depth 1, so a late subscriber gets
    the latest). Subscribed is not matched: DDS discovery takes a while, and a message published
    before the recorder's subscription is matched with its publisher is not recorded. The status
    therefore carries ``matched`` (per topic, the publishers the subscription is matched with, as
    the middleware counts them on the recorder's side); it is republished, and ``recorder: matched
    publishers: {...}`` printed, whenever that changes. :func:`unmatched_topics` of the latest
    status tells a launcher which topics are not there yet. The writer side matches on its own
    schedule (usually within milliseconds, under load later): the guarantee that the first message
    is recorded is the publisher's ``get_subscription_count()`` counting the recorder, which is
    what a node's start barrier should wait for, on every recorded topic it publishes.

    Raises:
        ConfigError: A parameter is missing, of the wrong type or out of range.
        BagExistsError: The bag exists and ``overwrite`` is false.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self.config = declare_recorder_params(self)
        self.oversized: dict[str, int] = {}  # messages dropped per topic for their size
        if self.config.nice:
            os.nice(self.config.nice)
        self.recorder = BagRecorder(self.config.bag, storage=self.config.storage, overwrite=self.config.overwrite,
                                    flush_interval=self.config.flush_interval, custom_data=self.config.custom_data,
                                    reorder=True)
        self.bag_path = str(self.recorder.path)
        self.topic_subs = TopicSubscriptions(self, self.config.topics, self.config.queue_depth, self._on_message)
        self.received = 0
        self.ready = False
        self.closed = False
        self._diagnostics = self.resolve_topic_name("/diagnostics")
        clock_topic = self.resolve_topic_name("/clock")
        self.bag_clock = BagClock(bool(self.get_parameter("use_sim_time").value), clock_topic,
                                  clock_topic in self.topic_subs.wanted)
        self.status_pub = self.create_publisher(String, "~/status", STATUS_QOS)
        self._next_poll = self._next_status = time.monotonic()
        self._cpu0 = time.process_time()
        self.housekeeping()

    @property
    def take_list(self) -> list[tuple[Subscription, bool]]:
        """The subscriptions in the order :func:`take_available` empties them."""
        return self.topic_subs.take_list

    def _poll_graph(self) -> None:
        """Follow the graph (:meth:`TopicSubscriptions.follow_graph`); say when ready and what matched."""
        if self.closed:
            return
        subs = self.topic_subs
        subs.follow_graph()
        if not self.ready and subs.complete:
            self.ready = True
            names = ",".join(subs.wanted)
            print(f"recorder: ready: subscribed to {len(subs.subs)} topics ({names}), writing {self.bag_path} "
                  f"({self.recorder.storage})", flush=True)
            self._publish_status()
        changed = subs.refresh_matched()
        if changed is not None:
            print(f"recorder: matched publishers: {json.dumps(changed)}", flush=True)
            self._publish_status()

    # -- messages ---------------------------------------------------------------------------------

    def _on_message(self, topic: str, data: bytes, info: dict[str, Any]) -> None:
        if self.closed:
            return
        limit = self.config.max_message_bytes
        if limit and len(data) > limit:
            dropped = self.oversized[topic] = self.oversized.get(topic, 0) + 1
            self.get_logger().warning(f"{topic}: a message of {len(data)} bytes dropped, larger than "
                                      f"max_message_bytes ({limit}); dropped so far: {dropped}",
                                      throttle_duration_sec=2.0)
            return
        received = int(info.get("received_timestamp", 0))
        self.bag_clock.note(topic, received, data)
        stamp = self.bag_clock.stamp(received)
        if stamp is None:
            stamp = self.get_clock().now().nanoseconds
        if not self.recorder.has_topic(topic):
            self._add_topic(topic)
        self.recorder.write(topic, stamp, data)
        self.received += 1
        if topic == self._diagnostics:
            self._note_diagnostics(data)

    def release_received_before(self, received_ns: int) -> None:
        """Write, in bag-time order, the held messages received before ``received_ns`` (system time)
        less :data:`REORDER_MARGIN_NS`: a pass over every queue that started at ``received_ns`` has
        taken all of them (:meth:`BagClock.release_cutoff`).
        """
        due, before = self.bag_clock.release_cutoff(received_ns)
        if due:
            self.recorder.release(before)

    def _add_topic(self, topic: str, wait: float = 0.2) -> None:
        """Register ``topic`` in the bag with its publishers' offered QoS
        (:meth:`TopicSubscriptions.publishers_qos`; the keep-all queue holds what arrives meanwhile)."""
        msgtype = self.topic_subs.wanted[topic]
        assert msgtype is not None
        self.recorder.add_topic(topic, msgtype, qos=self.topic_subs.publishers_qos(topic, wait))

    def _note_diagnostics(self, data: bytes) -> None:
        """Keep the stack's ``controller_type`` (from /diagnostics) in the bag's custom_data."""
        try:
            msg = deserialize_message(data, DiagnosticArray)
        except Exception:
            return
        for status in msg.status:
            for kv in status.values:
                if kv.key == "controller_type" and kv.value:
                    self.recorder.set_custom_data("controller_type", kv.value)

    def housekeeping(self) -> None:
        """What runs beside the messages: graph poll (10 Hz), status (``status_period``), due flushes."""
        if self.closed:
            return
        now = time.monotonic()
        if now >= self._next_poll:
            self._poll_graph()
            self._next_poll = now + (GRAPH_POLL_MATCHED_S if self.topic_subs.all_matched else GRAPH_POLL_S)
        if now >= self._next_status:
            self._next_status = now + self.config.status_period
            self._publish_status()
        self.recorder.flush_if_due()

    # -- status -----------------------------------------------------------------------------------

    def status(self, state: str) -> dict[str, Any]:
        """The ``~/status`` document: state, bag, topics, messages written and lost per topic, and
        ``matched``: the publishers each subscription is matched with (see :func:`unmatched_topics`).
        """
        subs = self.topic_subs
        return {"state": state, "bag": self.bag_path, "storage": self.recorder.storage,
                "topics": list(subs.wanted), "counts": self.counts(),
                "lost": {t: n for t, n in subs.lost.items() if n}, "oversized": dict(self.oversized),
                "matched": dict(subs.last_matched)}

    def counts(self) -> dict[str, int]:
        """Messages taken per requested topic (written, or held to be written in bag-time order)."""
        have = self.recorder.counts
        return {t: have.get(t, 0) for t in self.topic_subs.wanted}

    def _publish_status(self, state: str | None = None) -> None:
        state = state or ("closed" if self.closed else "ready" if self.ready else "starting")
        self.status_pub.publish(String(data=json.dumps(self.status(state))))

    def finish(self) -> dict[str, int]:
        """Close the bag (topics without messages are listed with a count of 0); return the counts.

        Prints ``recorder: closed ... {counts JSON}`` and publishes ``{"state": "closed", "counts": ...}``.
        """
        if self.closed:
            return self.counts()
        for topic, msgtype in self.topic_subs.wanted.items():
            if msgtype is not None and not self.recorder.has_topic(topic):
                self._add_topic(topic, wait=0.0)
        self.closed = True
        self.recorder.close()
        counts = self.counts()
        lost = {t: n for t, n in self.topic_subs.lost.items() if n}
        if lost:
            self.get_logger().warning(f"messages lost before reaching the recorder: {lost}")
        if self.oversized:
            self.get_logger().warning(f"messages dropped for their size (max_message_bytes "
                                      f"{self.config.max_message_bytes}): {self.oversized}")
        if self.recorder.late:
            self.get_logger().warning(f"{self.recorder.late} messages came after later ones were written "
                                      "(written out of bag-time order)")
        cpu = time.process_time() - self._cpu0
        print(f"recorder: closed {self.bag_path}: {sum(counts.values())} messages {json.dumps(counts)} "
              f"(cpu {cpu:.2f} s)", flush=True)
        self._publish_status("closed")
        return counts


def main(args: list[str] | None = None) -> int:
    """Run the recorder node until SIGINT/SIGTERM; return the exit status (2 on a bad parameter).

    SIGINT or SIGTERM stops reception, takes what the middleware still holds, closes the bag (MCAP
    summary, ``metadata.yaml`` with per-topic counts) and says so (:meth:`RecorderNode.finish`).
    SIGKILL leaves the bag readable up to its last flush (every ``flush_interval`` seconds).
    """
    if (code := start_process("recorder_node", bound_memory=True)) is not None:  # its readers keep nothing taken
        return code
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = StopSignals()
    node: RecorderNode | None = None
    try:
        try:
            node = RecorderNode()
        except HydroError as exc:
            print(f"recorder_node: {exc}", file=sys.stderr, flush=True)
            return 2
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        spin_recorder(executor, node, lambda: bool(stop))
        drain(executor, node)
        node.finish()
        executor.spin_once(timeout_sec=0.01)  # let the final status go out
        return 0
    except HydroError as exc:
        print(f"recorder_node: {exc}", file=sys.stderr, flush=True)
        return 1
    finally:
        if node is not None:
            if not node.closed:
                try:
                    node.finish()
                except HydroError as exc:  # e.g. the disk that filled up cannot take the summary either
                    print(f"recorder_node: {exc}", file=sys.stderr, flush=True)
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
        stop.restore()


def cli_main(argv: list[str] | None = None) -> int:
    """``hydro-record BAG [--topics ...] [--storage ...] [--overwrite] [ROS args]``: the recorder node, with options."""
    parser = argparse.ArgumentParser(prog="hydro-record", description=__doc__.splitlines()[0],
                                     epilog="Stops on Ctrl-C (SIGINT) or SIGTERM and finalises the bag. "
                                            "Anything after --ros-args goes to the node.")
    parser.add_argument("bag", help="output bag folder")
    parser.add_argument("--topics", nargs="+", default=None, help="topics to record (default: the contract's)")
    parser.add_argument("--storage", choices=tuple(STORAGES), default="mcap")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing bag")
    parser.add_argument("--flush-interval", type=float, default=None, help="seconds between flushes (0.5)")
    parser.add_argument("--use-sim-time", action="store_true", help="stamp messages with /clock time")
    argv = list(sys.argv[1:] if argv is None else argv)
    ros_args: list[str] = []
    if "--ros-args" in argv:
        i = argv.index("--ros-args")
        argv, ros_args = argv[:i], argv[i + 1:]
    a = parser.parse_args(argv)
    params = [f"bag:={a.bag}", f"storage:={a.storage}", f"overwrite:={'true' if a.overwrite else 'false'}"]
    if a.topics:
        params.append("topics:=[" + ", ".join(a.topics) + "]")
    if a.flush_interval is not None:
        params.append(f"flush_interval:={float(a.flush_interval)}")
    if a.use_sim_time:
        params.append("use_sim_time:=true")
    node_args = ["hydro-record", "--ros-args"]
    for param in params:
        node_args += ["-p", param]
    return main(node_args + ros_args)


if __name__ == "__main__":
    sys.exit(main(sys.argv))
