"""``recorder_node`` / ``hydro-record``: record topics of the stack into a rosbag2 bag.

Raw subscriptions hand the serialized CDR bytes to :class:`~hydro_bag.recorder.BagRecorder`,
which writes them unchanged, stamped with their reception time (the middleware's
``received_timestamp``, as ``ros2 bag record`` on Jazzy does); with ``use_sim_time:=true`` the
``/clock`` value current at reception (:mod:`hydro_bag.bagtime`).

Parameters: ``bag`` (output folder, required), ``topics`` (default: every topic of
docs/interfaces.md; relative names resolve in the node's namespace; a topic outside the contract
is subscribed once a publisher shows its type), ``storage`` (``mcap`` | ``sqlite3``), ``overwrite``,
``flush_interval`` [s], ``queue_depth``, ``max_message_bytes``, ``custom_data`` (``key=value``
strings for metadata.yaml), ``status_period`` [s], ``nice``. The controller's ``controller_type``
(from ``/diagnostics``) goes into the bag's ``custom_data`` too.

QoS: subscriptions are reliable, volatile and keep-all (``queue_depth`` 0): a reliable publisher's
messages wait in the recorder's queue instead of being dropped when it falls behind, and it empties
its queues in batches (:func:`take_available`). A volatile reader matches volatile and
transient-local publishers; ``reference``, whose publisher is transient-local by the contract, is
subscribed transient-local so that its history (points published ahead) is recorded too. A
subscription that cannot match a discovered publisher is replaced, as rosbag2 adapts its QoS: best
effort for a best-effort publisher, volatile for a volatile one.

Readiness, for a launcher: once every topic is subscribed the node prints ``recorder: ready ...``
on stdout and publishes ``{"state": "ready", ...}`` on ``~/status`` (``/recorder/status``,
``std_msgs/String`` holding JSON, reliable + transient-local depth 1, so a late subscriber gets the
latest). Subscribed is not matched: DDS discovery takes a while, and a message published before
the recorder's subscription is matched with its publisher is not recorded. The status therefore
carries ``matched`` (per topic, the publishers the subscription is matched with, as the middleware
counts them on the recorder's side); it is republished, and ``recorder: matched publishers: {...}``
printed, whenever that changes. :func:`unmatched_topics` of the latest status tells a launcher which
topics are not there yet. The writer side matches on its own schedule (usually within
milliseconds, under load later): the guarantee that the first message is recorded is the
publisher's ``get_subscription_count()`` counting the recorder, which is what a node's start
barrier should wait for, on every recorded topic it publishes.

Order: the queues are emptied topic by topic; the recorder holds what it takes and writes, sorted
by bag time, what was received before the start of the last pass over every queue (less 50 ms), so
the bag's messages are in log-time order in the file, as ``ros2 bag`` readers expect.

Shutdown: SIGINT or SIGTERM stops reception, takes what the middleware still holds, closes the
bag (MCAP summary, ``metadata.yaml`` with per-topic counts), prints
``recorder: closed ... {counts JSON}`` and publishes ``{"state": "closed", "counts": ...}``.
SIGKILL leaves the bag readable up to its last flush (every ``flush_interval`` seconds).
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.event_handler import QoSMessageLostInfo, SubscriptionEventCallbacks
from rclpy.exceptions import (
    InvalidHandle,
    InvalidParameterTypeException,
    InvalidParameterValueException,
)
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rclpy.signals import SignalHandlerOptions
from rclpy.subscription import Subscription
from rclpy.topic_endpoint_info import TopicEndpointInfo
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from std_msgs.msg import String

from hydro_bag.bagtime import SimTimeline, clock_ns
from hydro_bag.bagtopics import CONTRACT_TOPICS, MAX_MESSAGE_BYTES, contract_latched, contract_type
from hydro_bag.msgtypes import message_class
from hydro_bag.recorder import STORAGES, BagRecorder
from hydro_common.errors import ConfigError, HydroError
from hydro_common.params import REQUIRED, ParamSpec, parse_params
from hydro_ros.middleware import DeadParticipantIds, bound_received_memory, check_domain_id
from hydro_ros.runtime import StopSignals

NODE_NAME = "recorder"

RECORDER_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("bag", str, "output bag folder (created; must not exist unless overwrite)"),
    ParamSpec("storage", str, "rosbag2 storage plugin", choices=tuple(STORAGES), default="mcap"),
    ParamSpec("overwrite", bool, "replace an existing bag at the output folder", default=False),
    ParamSpec("flush_interval", float, "hand written messages to the OS at least this often", "s", low=0.0,
              default=0.5),
    ParamSpec("queue_depth", int, "keep-last depth of every subscription; 0 keeps all (nothing dropped while "
              "the recorder catches up)", low=0, default=0),
    ParamSpec("status_period", float, "period of the ~/status messages", "s", low=0.0, low_open=True,
              default=1.0),
    ParamSpec("max_message_bytes", int, "a message larger than this is dropped, counted (~/status ``oversized``) "
              "and never written (a flood kept nothing); 0: no bound. Raise it to record large messages, "
              "e.g. point clouds", "bytes", low=0, default=MAX_MESSAGE_BYTES),
    ParamSpec("nice", int, "raise the process's niceness by this much (the stack gets the CPU first; but a "
              "starved recorder loses what shallow publisher queues drop)", low=0, high=19, default=0),
)

#: Period of the graph poll (new publishers, their QoS, matching) [s]: fast until every topic has a
#: matched publisher, then slow (it still follows publishers that come and go).
GRAPH_POLL_S = 0.1
GRAPH_POLL_MATCHED_S = 0.5
#: How long before the start of a pass over the queues a message must have been received for the
#: recorder to write it (bag-time order, see :meth:`RecorderNode.release_received_before`) [ns].
REORDER_MARGIN_NS = 50_000_000
_PARAM_TYPES = {str: Parameter.Type.STRING, float: Parameter.Type.DOUBLE, int: Parameter.Type.INTEGER,
                bool: Parameter.Type.BOOL}


def to_rosbags_qos(info: TopicEndpointInfo) -> Qos:
    """The offered QoS of a discovered publisher as rosbags stores it in a bag."""
    p = info.qos_profile

    def qtime(duration: Any) -> QosTime:
        sec, nsec = divmod(int(duration.nanoseconds), 1_000_000_000)
        return QosTime(sec, nsec)

    return Qos(QosHistory(int(p.history)), int(p.depth), QosReliability(int(p.reliability)),
               QosDurability(int(p.durability)), qtime(p.deadline), qtime(p.lifespan),
               QosLiveliness(int(p.liveliness)), qtime(p.liveliness_lease_duration),
               bool(p.avoid_ros_namespace_conventions))


def unmatched_topics(status: dict[str, Any], expected: dict[str, int]) -> dict[str, int]:
    """Topics of ``expected`` (resolved name -> publishers) the recorder is not matched with yet.

    ``status`` is a decoded ``~/status`` message (``json.loads(msg.data)``). Empty once each
    topic's subscription is matched with at least the expected number of publishers: from then on
    the recorder gets every message they publish.
    """
    matched = status.get("matched", {})
    return {t: n for t, n in expected.items() if matched.get(t, 0) < n}


class RecorderNode(Node):
    """Subscribes raw to the requested topics and writes every message into a :class:`BagRecorder`."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        values = {}
        for spec in RECORDER_SPECS:
            descriptor = ParameterDescriptor(description=spec.doc())
            initial = _PARAM_TYPES[spec.kind] if spec.default is REQUIRED else spec.default
            try:
                self.declare_parameter(spec.name, initial, descriptor)
            except (InvalidParameterTypeException, InvalidParameterValueException) as exc:
                raise ConfigError(f"{self.get_name()}.{spec.name}", f"{exc} ({spec.doc()})") from exc
            param = self.get_parameter_or(spec.name)
            if param.type_ != Parameter.Type.NOT_SET:
                values[spec.name] = param.value
        self.declare_parameter("topics", list(CONTRACT_TOPICS),
                               ParameterDescriptor(description="topics to record (relative names resolve "
                                                               "in the node's namespace)"))
        self.declare_parameter("custom_data", Parameter.Type.STRING_ARRAY,
                               ParameterDescriptor(description="key=value entries for metadata.yaml custom_data"))
        p = parse_params(RECORDER_SPECS, values, section=self.get_name())
        topics = [str(t) for t in self.get_parameter("topics").value]
        if not topics or any(not t for t in topics):
            raise ConfigError(f"{self.get_name()}.topics", f"expected a list of topic names, got {topics!r}")
        custom = {"recorded_by": "hydro_bringup recorder_node"}
        for entry in self.get_parameter_or("custom_data", Parameter("custom_data", value=[])).value:
            key, sep, value = str(entry).partition("=")
            if not sep or not key:
                raise ConfigError(f"{self.get_name()}.custom_data", f"expected key=value, got {entry!r}")
            custom[key] = value

        self.queue_depth: int = p["queue_depth"]
        self.max_message_bytes: int = p["max_message_bytes"]
        self.oversized: dict[str, int] = {}  # messages dropped per topic for their size
        if p["nice"]:
            os.nice(p["nice"])
        self.recorder = BagRecorder(p["bag"], storage=p["storage"], overwrite=p["overwrite"],
                                    flush_interval=p["flush_interval"], custom_data=custom, reorder=True)
        self.bag_path = str(self.recorder.path)
        self.wanted: dict[str, str | None] = {}  # resolved topic -> type (None: not known yet)
        for topic in topics:
            self.wanted[self.resolve_topic_name(topic)] = contract_type(topic)
        self.subs: dict[str, Subscription] = {}
        self.take_list: list[tuple[Subscription, bool]] = take_order(self)
        self.best_effort: set[str] = set()
        self.transient_local: set[str] = set()
        self.offered: dict[str, list[Qos]] = {}  # the publishers' QoS, as last seen in the graph
        self.lost: dict[str, int] = {t: 0 for t in self.wanted}
        self.received = 0
        self._matched: dict[str, int] = {}
        self.ready = False
        self.closed = False
        self._diagnostics = self.resolve_topic_name("/diagnostics")
        self._clock_topic = self.resolve_topic_name("/clock")
        self.sim_time = bool(self.get_parameter("use_sim_time").value)
        self.timeline = SimTimeline()

        status_qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.status_pub = self.create_publisher(String, "~/status", status_qos)
        self.status_period: float = p["status_period"]
        self._next_poll = self._next_status = time.monotonic()
        self._cpu0 = time.process_time()
        self.housekeeping()

    # -- subscriptions ----------------------------------------------------------------------------

    def _qos(self, best_effort: bool, transient_local: bool) -> QoSProfile:
        history = HistoryPolicy.KEEP_LAST if self.queue_depth else HistoryPolicy.KEEP_ALL
        return QoSProfile(history=history, depth=self.queue_depth or 1,
                          reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL if transient_local else DurabilityPolicy.VOLATILE)

    def _subscribe(self, topic: str, msgtype: str, best_effort: bool, transient_local: bool) -> None:
        old = self.subs.pop(topic, None)
        if old is not None:
            self.destroy_subscription(old)
        events = SubscriptionEventCallbacks(message_lost=functools.partial(self._on_lost, topic))
        self.subs[topic] = self.create_subscription(
            message_class(msgtype), topic, functools.partial(self._on_message, topic),
            self._qos(best_effort, transient_local), event_callbacks=events, raw=True)
        self.take_list = take_order(self)
        self.best_effort.discard(topic)
        self.transient_local.discard(topic)
        if best_effort:
            self.best_effort.add(topic)
        if transient_local:
            self.transient_local.add(topic)

    def _poll_graph(self) -> None:
        """Subscribe to topics whose type became known; follow the publishers' QoS.

        A subscription is replaced only when it cannot match a publisher (so nothing it received
        is lost): best effort if a publisher offers best effort only, volatile if a publisher of a
        topic subscribed transient-local is volatile.
        """
        if self.closed:
            return
        types: dict[str, list[str]] | None = None
        for topic, msgtype in self.wanted.items():
            pubs = self.get_publishers_info_by_topic(topic)
            if pubs:
                self.offered[topic] = [to_rosbags_qos(info) for info in pubs]
            if msgtype is None:
                if types is None:
                    types = dict(self.get_topic_names_and_types())
                if topic not in types or not types[topic]:
                    continue
                msgtype = types[topic][0]
                self.wanted[topic] = msgtype
                self.get_logger().info(f"{topic}: discovered type {msgtype}")
            best_effort = any(p.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for p in pubs)
            volatile = any(p.qos_profile.durability == DurabilityPolicy.VOLATILE for p in pubs)
            if topic not in self.subs:
                latched = bool(pubs) and not volatile if pubs else contract_latched(topic)
                self._subscribe(topic, msgtype, best_effort, latched and not best_effort)
            elif (best_effort and topic not in self.best_effort) or (volatile and topic in self.transient_local):
                what = "offers best effort only" if best_effort and topic not in self.best_effort else "is volatile"
                self.get_logger().warning(f"{topic}: a publisher {what}; resubscribing to match it")
                self._subscribe(topic, msgtype, best_effort, topic in self.transient_local and not volatile)
        if not self.ready and len(self.subs) == len(self.wanted):
            self.ready = True
            names = ",".join(self.wanted)
            print(f"recorder: ready: subscribed to {len(self.subs)} topics ({names}), writing {self.bag_path} "
                  f"({self.recorder.storage})", flush=True)
            self._publish_status()
        matched = self.matched()
        if matched != self._matched:
            changed = {t: n for t, n in matched.items() if self._matched.get(t) != n}
            self._matched = matched
            print(f"recorder: matched publishers: {json.dumps(changed)}", flush=True)
            self._publish_status()

    def matched(self) -> dict[str, int]:
        """Publishers each subscription is matched with (by the middleware, not just seen in the graph)."""
        out = {}
        for topic, sub in self.subs.items():
            try:
                with sub.handle:
                    out[topic] = int(sub.handle.get_publisher_count())
            except InvalidHandle:
                out[topic] = 0
        return out

    # -- messages ---------------------------------------------------------------------------------

    def _on_message(self, topic: str, data: bytes, info: dict[str, Any]) -> None:
        if self.closed:
            return
        if self.max_message_bytes and len(data) > self.max_message_bytes:
            dropped = self.oversized[topic] = self.oversized.get(topic, 0) + 1
            self.get_logger().warning(f"{topic}: a message of {len(data)} bytes dropped, larger than "
                                      f"max_message_bytes ({self.max_message_bytes}); dropped so far: {dropped}",
                                      throttle_duration_sec=2.0)
            return
        received = int(info.get("received_timestamp", 0))
        if topic == self._clock_topic and self.sim_time and received:
            sim = clock_ns(data)
            if sim is not None:
                self.timeline.add(received, sim)
        stamp = self._bag_time(received)
        if not self.recorder.has_topic(topic):
            self._add_topic(topic)
        self.recorder.write(topic, stamp, data)
        self.received += 1
        if topic == self._diagnostics:
            self._note_diagnostics(data)

    def _bag_time(self, received: int) -> int:
        """When the message was received: sim time then (``/clock`` recorded), else system time.

        Falls back to the node clock if the middleware gave no reception time, or (sim time)
        before the first ``/clock`` or when ``/clock`` is not recorded.
        """
        if received:
            if not self.sim_time:
                return received
            if self._clock_topic in self.wanted:
                sim = self.timeline.at(received)
                if sim is not None:
                    return sim
        return self.get_clock().now().nanoseconds

    def release_received_before(self, received_ns: int) -> None:
        """Write, in bag-time order, the held messages received before ``received_ns`` (system time)
        less :data:`REORDER_MARGIN_NS`: a pass over every queue that started at ``received_ns`` has
        taken all of them (the margin covers a sample the middleware has stamped but not yet queued).
        """
        cutoff = received_ns - REORDER_MARGIN_NS
        if self.sim_time:
            if self._clock_topic not in self.wanted:
                self.recorder.release()  # stamped with the node clock as handled: in order already
                return
            sim = self.timeline.at(cutoff)
            if sim is None:
                return  # before the first /clock: held until it comes (or until the bag is closed)
            cutoff = sim
        self.recorder.release(cutoff)

    def _add_topic(self, topic: str, wait: float = 0.2) -> None:
        """Register ``topic`` in the bag with its publishers' offered QoS.

        The graph may not list a publisher at its first message yet (it is updated apart from the
        data), or no longer (the recorder is behind and the publisher has gone): wait up to
        ``wait`` seconds for it, else use the publishers last seen by the graph poll. The keep-all
        queue holds what arrives meanwhile.
        """
        msgtype = self.wanted[topic]
        assert msgtype is not None
        end = time.monotonic() + wait
        infos = self.get_publishers_info_by_topic(topic)
        while not infos and not self.offered.get(topic) and time.monotonic() < end:
            time.sleep(0.005)
            infos = self.get_publishers_info_by_topic(topic)
        qos = [to_rosbags_qos(info) for info in infos] if infos else self.offered.get(topic, [])
        self.recorder.add_topic(topic, msgtype, qos=qos)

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

    def _on_lost(self, topic: str, info: QoSMessageLostInfo) -> None:
        self.lost[topic] = int(info.total_count)

    def housekeeping(self) -> None:
        """What runs beside the messages: graph poll (10 Hz), status (``status_period``), due flushes."""
        if self.closed:
            return
        now = time.monotonic()
        if now >= self._next_poll:
            self._poll_graph()
            all_matched = len(self._matched) == len(self.wanted) and all(self._matched.values())
            self._next_poll = now + (GRAPH_POLL_MATCHED_S if all_matched else GRAPH_POLL_S)
        if now >= self._next_status:
            self._next_status = now + self.status_period
            self._publish_status()
        self.recorder.flush_if_due()

    # -- status -----------------------------------------------------------------------------------

    def status(self, state: str) -> dict[str, Any]:
        """The ``~/status`` document: state, bag, topics, messages written and lost per topic, and
        ``matched``: the publishers each subscription is matched with (see :func:`unmatched_topics`).
        """
        return {"state": state, "bag": self.bag_path, "storage": self.recorder.storage,
                "topics": list(self.wanted), "counts": self.counts(),
                "lost": {t: n for t, n in self.lost.items() if n}, "oversized": dict(self.oversized),
                "matched": dict(self._matched)}

    def counts(self) -> dict[str, int]:
        """Messages taken per requested topic (written, or held to be written in bag-time order)."""
        have = self.recorder.counts
        return {t: have.get(t, 0) for t in self.wanted}

    def _publish_status(self, state: str | None = None) -> None:
        state = state or ("closed" if self.closed else "ready" if self.ready else "starting")
        self.status_pub.publish(String(data=json.dumps(self.status(state))))

    def finish(self) -> dict[str, int]:
        """Close the bag (topics without messages are listed with a count of 0); return the counts."""
        if self.closed:
            return self.counts()
        for topic, msgtype in self.wanted.items():
            if msgtype is not None and not self.recorder.has_topic(topic):
                self._add_topic(topic, wait=0.0)
        self.closed = True
        self.recorder.close()
        counts = self.counts()
        lost = {t: n for t, n in self.lost.items() if n}
        if lost:
            self.get_logger().warning(f"messages lost before reaching the recorder: {lost}")
        if self.oversized:
            self.get_logger().warning(f"messages dropped for their size (max_message_bytes "
                                      f"{self.max_message_bytes}): {self.oversized}")
        if self.recorder.late:
            self.get_logger().warning(f"{self.recorder.late} messages came after later ones were written "
                                      "(written out of bag-time order)")
        cpu = time.process_time() - self._cpu0
        print(f"recorder: closed {self.bag_path}: {sum(counts.values())} messages {json.dumps(counts)} "
              f"(cpu {cpu:.2f} s)", flush=True)
        self._publish_status("closed")
        return counts


def take_order(node: Node) -> list[tuple[Subscription, bool]]:
    """``node``'s subscriptions in the order :func:`take_available` empties them, each with whether its
    callback takes the message info: ``/clock`` first, since the bag time of the other messages is
    looked up in the ``/clock`` timeline."""
    subs = sorted(node.subscriptions, key=lambda s: s.topic_name != "/clock")
    return [(sub, sub._callback_type is Subscription.CallbackType.WithMessageInfo) for sub in subs]


def take_available(order: Sequence[tuple[Subscription, bool]]) -> int:
    """Take every message waiting on the subscriptions of ``order`` (:func:`take_order`) and run
    their callbacks; return how many.

    rclpy's executors take one message per subscription per wait (hundreds of microseconds each);
    a recorder has to keep up with the whole stack, so it empties each queue in one go.
    """
    taken = 0
    for sub, with_info in order:
        handle, msg_type, raw, callback = sub.handle, sub.msg_type, sub.raw, sub.callback
        while True:
            try:
                with handle:
                    got = handle.take_message(msg_type, raw)
            except InvalidHandle:  # destroyed meanwhile (resubscribed to match a publisher)
                break
            if got is None:
                break
            if with_info:
                callback(got[0], got[1])
            else:
                callback(got[0])
            taken += 1
    return taken


def spin_recorder(executor: SingleThreadedExecutor, node: RecorderNode, stop: Callable[[], bool],
                  poll: float = 0.005) -> None:
    """Record until ``stop()``: empty the queues every ``poll`` seconds (at once while busy), run
    the housekeeping every 0.1 s and the executor (message-lost events, parameter services) every 0.25 s.

    Polling batches the messages of a lockstep step into one wake-up; an executor wait per message
    costs more CPU than the stack can spare on a small machine.
    """
    next_house = next_events = time.monotonic()
    while not stop():
        pass_start = time.time_ns()  # the middleware's reception stamps are system time
        taken = take_available(node.take_list)
        node.release_received_before(pass_start)
        now = time.monotonic()
        if now >= next_house:
            next_house = now + 0.1
            node.housekeeping()
        if now >= next_events:  # an rclpy executor pass costs about a millisecond: rarely
            next_events = now + 0.25
            executor.spin_once(timeout_sec=0.0)
        if not taken:
            time.sleep(poll)


def drain(executor: SingleThreadedExecutor, node: RecorderNode, quiet_s: float = 0.1, limit_s: float = 60.0) -> None:
    """Take what the middleware still holds: until nothing has arrived for ``quiet_s`` (at most ``limit_s``)."""
    end = time.monotonic() + limit_s
    quiet_since = time.monotonic()
    while time.monotonic() < end:
        pass_start = time.time_ns()
        taken = take_available(node.take_list)
        node.release_received_before(pass_start)
        if taken:
            quiet_since = time.monotonic()
        elif time.monotonic() - quiet_since >= quiet_s:
            return
        else:
            executor.spin_once(timeout_sec=0.002)


def main(args: list[str] | None = None) -> int:
    """Run the recorder node until SIGINT/SIGTERM; return the exit status (2 on a bad parameter)."""
    try:
        check_domain_id()
    except HydroError as exc:
        print(f"recorder_node: {exc}", file=sys.stderr, flush=True)
        return 2
    bound_received_memory()  # its readers keep nothing of a taken message (hydro_ros.middleware)
    dead_ids = DeadParticipantIds()  # not a killed process's id (hydro_ros.middleware)
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = StopSignals()
    node: RecorderNode | None = None
    try:
        try:
            node = RecorderNode()
        except HydroError as exc:
            print(f"recorder_node: {exc}", file=sys.stderr, flush=True)
            return 2
        finally:
            dead_ids.release()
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
