"""``replay_node`` / ``hydro-replay``: publish a bag's topics again, with their original timing.

Each recorded message is published as its recorded bytes (no decode and re-encode) on its recorded
topic (``-r`` remaps apply), with the QoS its publishers offered (reliability, durability), at
``(t_bag - t_start) / rate`` after the start. ``/clock``: the bag's own if it has one, else
generated from bag time before each message that advances it (``clock`` parameter: ``auto``,
``generate``, ``none``). ``fast:=true`` publishes as fast as the subscribers take it: no pacing,
reliable keep-all publishers, so the middleware holds every message until each subscriber has
acknowledged it (a keep-all subscriber gets everything; one with keep-last N may lose what it
cannot take in time). Before exiting the node waits, up to ``ack_timeout``, until every subscriber
has acknowledged every message.

A topic whose message type is not installed is skipped, with a warning naming it and its type;
the others are replayed. ``wait_for_subscribers`` counts the subscribers of the replayed topics,
not of the ``/clock`` the node generates.

Parameters: ``bag`` (required), ``rate`` (1.0), ``start_offset`` [s] (0), ``topics`` (default all),
``clock``, ``fast``, ``wait_for_subscribers`` (start once every topic has this many subscribers,
default 0: at once), ``wait_timeout`` [s], ``ack_timeout`` [s], ``queue_depth``. Exits 0 after the
last message, 130 on SIGINT/SIGTERM, 2 on bad parameters or an unreadable bag, 3 if subscribers
did not show up.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable
from typing import Any

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.duration import Duration
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.publisher import Publisher
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rosbags.interfaces import QosDurability, QosReliability
from rosgraph_msgs.msg import Clock

from hydro_bag.bagio import Bag, BagTopic, open_bag
from hydro_bag.bagtopics import MAX_MESSAGE_BYTES
from hydro_bag.msgtypes import message_class
from hydro_bag.replay import CLOCK_MODES, CLOCK_TOPIC, Pacer, ReplayOptions, replay_plan, schedule
from hydro_common.errors import BagError, ConfigError, HydroError, UnknownMessageTypeError
from hydro_common.params import REQUIRED, ParamSpec, parse_params
from hydro_ros.runtime import StopSignals, start_process

NODE_NAME = "replay"

REPLAY_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("bag", str, "bag to replay (folder, or .mcap / .db3 file)"),
    ParamSpec("rate", float, "replay speed factor", low=0.0, low_open=True, default=1.0),
    ParamSpec("start_offset", float, "skip this much of the bag's start", "s", low=0.0, default=0.0),
    ParamSpec("clock", str, "/clock: the bag's (auto), generated from bag time, or none", choices=CLOCK_MODES,
              default="auto"),
    ParamSpec("fast", bool, "publish as fast as the subscribers acknowledge, ignoring timing", default=False),
    ParamSpec("wait_for_subscribers", int, "start once every topic has this many subscribers", low=0, default=0),
    ParamSpec("wait_timeout", float, "give up waiting for subscribers after", "s", low=0.0, low_open=True,
              default=30.0),
    ParamSpec("ack_timeout", float, "at the end, wait this long for the subscribers' acknowledgements", "s",
              low=0.0, default=10.0),
    ParamSpec("queue_depth", int, "keep-last depth of every publisher (fast: keep all)", low=1, default=1000),
    ParamSpec("max_message_bytes", int, "a recorded message larger than this is skipped and counted, never "
              "published (a publisher's queue would keep it); 0: no bound. Raise it to replay large messages, "
              "e.g. point clouds", "bytes", low=0, default=MAX_MESSAGE_BYTES),
)

_PARAM_TYPES = {str: Parameter.Type.STRING, float: Parameter.Type.DOUBLE, int: Parameter.Type.INTEGER,
                bool: Parameter.Type.BOOL}


def publisher_qos(topic: BagTopic, depth: int, fast: bool) -> QoSProfile:
    """QoS for republishing ``topic``: its recorded publishers' reliability and durability.

    ``fast``: reliable and keep-all, whatever was recorded (flow control by the middleware).
    """
    offered = topic.qos[0] if topic.qos else None
    best_effort = offered is not None and offered.reliability == QosReliability.BEST_EFFORT and not fast
    latched = offered is not None and offered.durability == QosDurability.TRANSIENT_LOCAL
    return QoSProfile(history=HistoryPolicy.KEEP_ALL if fast else HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


class ReplayNode(Node):
    """Publishers for a bag's topics (and ``/clock``) and the loop that replays the bag on them."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        values: dict[str, Any] = {}
        for spec in REPLAY_SPECS:
            initial = _PARAM_TYPES[spec.kind] if spec.default is REQUIRED else spec.default
            try:
                self.declare_parameter(spec.name, initial, ParameterDescriptor(description=spec.doc()))
            except (InvalidParameterTypeException, InvalidParameterValueException) as exc:
                raise ConfigError(f"{self.get_name()}.{spec.name}", f"{exc} ({spec.doc()})") from exc
            param = self.get_parameter_or(spec.name)
            if param.type_ != Parameter.Type.NOT_SET:
                values[spec.name] = param.value
        self.declare_parameter("topics", Parameter.Type.STRING_ARRAY,
                               ParameterDescriptor(description="topics to replay (default: all)"))
        self.p = parse_params(REPLAY_SPECS, values, section=self.get_name())
        topics = self.get_parameter_or("topics", Parameter("topics", value=[])).value or None
        self.options = ReplayOptions(math.inf if self.p["fast"] else self.p["rate"], self.p["start_offset"],
                                     topics, self.p["clock"])
        self.bag: Bag = open_bag(self.p["bag"], warn=False)
        if self.bag.truncation:
            self.get_logger().warning(f"{self.bag.path}: {self.bag.truncation}")
        try:
            topics, self.generate_clock = replay_plan(self.bag, self.options)
            self.pubs: dict[str, Publisher] = {}
            self.skipped: dict[str, str] = {}
            for topic in topics:
                info = self.bag.topics[topic]
                try:
                    cls = message_class(info.msgtype)
                except UnknownMessageTypeError as exc:
                    self.skipped[topic] = str(exc)
                    self.get_logger().warning(f"skipping {topic}: {exc}; replaying the other topics")
                    continue
                qos = publisher_qos(info, self.p["queue_depth"], self.p["fast"])
                self.pubs[topic] = self.create_publisher(cls, topic, qos)
            self.topics = list(self.pubs)
            if topics and not self.topics:
                raise BagError(str(self.bag.path), "no topic can be replayed: the types of "
                                                   f"{', '.join(sorted(self.skipped))} are not installed")
            self.clock_pub: Publisher | None = None
            if self.generate_clock:
                history = HistoryPolicy.KEEP_ALL if self.p["fast"] else HistoryPolicy.KEEP_LAST
                self.clock_pub = self.create_publisher(Clock, CLOCK_TOPIC,
                                                       QoSProfile(history=history, depth=self.p["queue_depth"]))
        except BaseException:
            self.bag.close()
            raise
        self.published = 0
        self.oversized: dict[str, int] = {}  # messages skipped per topic for their size

    def _all_publishers(self) -> list[Publisher]:
        return list(self.pubs.values()) + ([self.clock_pub] if self.clock_pub is not None else [])

    def wait_for_subscribers(self, stop: Callable[[], bool]) -> list[str]:
        """Block until every replayed topic has ``wait_for_subscribers`` subscribers; return topics still short.

        The ``/clock`` the node generates is not waited on: it is time for whoever wants it.
        """
        need = self.p["wait_for_subscribers"]
        end = time.monotonic() + self.p["wait_timeout"]
        while True:
            short = [pub.topic_name for pub in self.pubs.values() if pub.get_subscription_count() < need]
            if not short or stop() or time.monotonic() >= end:
                return short
            time.sleep(0.01)

    def run(self, stop: Callable[[], bool]) -> bool:
        """Replay the bag; ``False`` if ``stop()`` interrupted it."""
        pacer = Pacer(stop=stop)
        fast = self.p["fast"]
        last_clock = -1
        self.get_logger().info(f"replaying {len(self.topics)} topics of {self.bag.path} "
                               f"({'as fast as subscribers take it' if fast else f'rate {self.options.rate:g}'}"
                               f"{', generating /clock' if self.generate_clock else ''})")
        pacer.start()
        for item in schedule(self.bag, self.topics, self.options):
            if not pacer.wait(item.due):
                return False
            msg = item.message
            if self.clock_pub is not None and msg.timestamp > last_clock:
                sec, nanosec = divmod(msg.timestamp, 1_000_000_000)
                clock = Clock()
                clock.clock.sec, clock.clock.nanosec = sec, nanosec
                self.clock_pub.publish(clock)
                last_clock = msg.timestamp
            bound = self.p["max_message_bytes"]
            if bound and len(msg.data) > bound:
                skipped = self.oversized[msg.topic] = self.oversized.get(msg.topic, 0) + 1
                self.get_logger().warning(f"{msg.topic}: a message of {len(msg.data)} bytes skipped, larger than "
                                          f"max_message_bytes ({bound}); skipped so far: {skipped}",
                                          throttle_duration_sec=2.0)
                continue
            self.pubs[msg.topic].publish(msg.data)
            self.published += 1
            if stop():
                return False
        elapsed = pacer.elapsed()
        self._wait_acked(self.p["ack_timeout"])
        self.get_logger().info(f"replayed {self.published} messages in {elapsed:.3f} s")
        return True

    def _wait_acked(self, timeout: float) -> None:
        """Wait until every subscriber acknowledged every message (reliable publishers), at most ``timeout``."""
        end = time.monotonic() + timeout
        for pub in self._all_publishers():
            left = max(0.0, end - time.monotonic())
            if not pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))):
                self.get_logger().warning(f"{pub.topic_name}: not every subscriber acknowledged within {timeout:g} s")


def main(args: list[str] | None = None) -> int:
    """Run the replay node once through the bag; return the exit status (see the module doc)."""
    if (code := start_process("replay_node", bound_memory=False)) is not None:
        return code
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = StopSignals()
    node: ReplayNode | None = None
    try:
        try:
            node = ReplayNode()
        except HydroError as exc:
            print(f"replay_node: {exc}", file=sys.stderr, flush=True)
            return 2

        def stopped() -> bool:
            return bool(stop)

        short = node.wait_for_subscribers(stopped)
        if short and not stopped():
            print(f"replay_node: no {node.p['wait_for_subscribers']} subscriber(s) on {', '.join(short)} "
                  f"after {node.p['wait_timeout']:g} s", file=sys.stderr, flush=True)
            return 3
        try:
            done = node.run(stopped)
        except HydroError as exc:
            print(f"replay_node: {exc}", file=sys.stderr, flush=True)
            return 2
        skipped = f", {sum(node.oversized.values())} skipped for their size {node.oversized}" if node.oversized else ""
        print(f"replay: {'done' if done else 'stopped'}: {node.published} messages published{skipped}", flush=True)
        return 0 if done else 130
    finally:
        if node is not None:
            node.bag.close()
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
        stop.restore()


def cli_main(argv: list[str] | None = None) -> int:
    """``hydro-replay BAG [--rate R] [--start S] [--topics ...] [--fast] [--clock MODE] [ROS args]``."""
    parser = argparse.ArgumentParser(prog="hydro-replay", description=__doc__.splitlines()[0],
                                     epilog="Anything after --ros-args goes to the node (e.g. -r remaps).")
    parser.add_argument("bag", help="bag folder, or .mcap / .db3 file")
    parser.add_argument("--rate", type=float, default=1.0, help="speed factor (default 1)")
    parser.add_argument("--start", type=float, default=0.0, help="start offset into the bag [s]")
    parser.add_argument("--topics", nargs="+", default=None, help="topics to replay (default: all)")
    parser.add_argument("--fast", action="store_true", help="as fast as the subscribers take it")
    parser.add_argument("--clock", choices=CLOCK_MODES, default="auto", help="/clock source (default auto)")
    parser.add_argument("--wait-for-subscribers", type=int, default=0, metavar="N",
                        help="start once every topic has N subscribers")
    argv = list(sys.argv[1:] if argv is None else argv)
    ros_args: list[str] = []
    if "--ros-args" in argv:
        i = argv.index("--ros-args")
        argv, ros_args = argv[:i], argv[i + 1:]
    a = parser.parse_args(argv)
    params = [f"bag:={a.bag}", f"rate:={float(a.rate)}", f"start_offset:={float(a.start)}", f"clock:={a.clock}",
              f"fast:={'true' if a.fast else 'false'}", f"wait_for_subscribers:={int(a.wait_for_subscribers)}"]
    if a.topics:
        params.append("topics:=[" + ", ".join(a.topics) + "]")
    node_args = ["hydro-replay", "--ros-args"]
    for param in params:
        node_args += ["-p", param]
    return main(node_args + ros_args)


if __name__ == "__main__":
    sys.exit(main(sys.argv))
