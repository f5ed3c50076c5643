"""The hand-written pieces of hydro_ros against the libraries they replace (printed, not asserted).

Run: ``.venv/bin/python benchmarks/bench_handwritten.py [--round-trips 3000] [--repeats 3]
[--codec-loops 20000]``. ``ROS_DOMAIN_ID`` (and ``ROS_AUTOMATIC_DISCOVERY_RANGE``) come from the
environment; the load average is printed, as every figure depends on it.

1. Executors. A ping-pong between this process and an echo process, both spinning the executor
   under test: a 3-joint ``JointState`` out, a stamped command (``JointState``) back, both as CDR bytes on raw
   subscriptions (what the hydro nodes do, so the executor is what differs). Round trips per second
   for :class:`~hydro_ros.executor.LeanExecutor`, rclpy's ``SingleThreadedExecutor`` and
   ``rclpy.experimental.EventsExecutor``, in rounds (each executor once per round, the order
   rotating), median over the rounds.
2. Codecs. Encode from numpy arrays to CDR bytes and decode back to numpy arrays, per message, for
   a 3-joint ``sensor_msgs/JointState``, a one-point ``trajectory_msgs/JointTrajectory`` (the
   ``reference``) and a 3-joint ``valve_command`` (``JointState``, position only):
   :mod:`hydro_ros.cdr` (which also checks names, lengths and finiteness on decode) against
   ``rosbags.serde`` (``Typestore.serialize_cdr``/``deserialize_cdr`` with rosbags' message
   classes) and ``rclpy.serialization`` (``serialize_message``/``deserialize_message`` with rclpy's
   message classes, the builders of :mod:`hydro_ros.msgs`). Best of five loops [us].
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from rclpy.signals import SignalHandlerOptions
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from hydro_ros.cdr import CommandCodec, JointStateCodec, ReferenceCodec
from hydro_ros.executor import LeanExecutor
from hydro_ros.msgs import command_msg, from_array, joint_state, reference_msg

try:
    from rclpy.experimental import EventsExecutor
except ImportError:  # not in every rclpy
    EventsExecutor = None

QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
NAMES = ["joint1", "joint2", "joint3"]
N = len(NAMES)


def load() -> str:
    one, five, _ = os.getloadavg()
    return f"load average {one:.2f} (1 min), {five:.2f} (5 min)"


def make_executor(kind: str, context: Context) -> Any:
    if kind == "lean":
        return LeanExecutor(context)
    if kind == "single":
        return SingleThreadedExecutor(context=context)
    return EventsExecutor(context=context)


# -- 1. executors ---------------------------------------------------------------------------------------
def echo(kind: str) -> None:
    """The far side: answer each ping (JointState bytes) with a stamped command (JointState bytes)."""
    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = Node("bench_hw_echo", context=context)
    pub = node.create_publisher(JointState, "bench_hw_pong", QOS)
    states, command = JointStateCodec(NAMES), CommandCodec(NAMES)

    def on_ping(data: bytes) -> None:
        stamp, q, _, _ = states.decode(data)
        pub.publish(command.encode(stamp, np.clip(q, -1.0, 1.0)))

    node.create_subscription(JointState, "bench_hw_ping", on_ping, QOS, raw=True)
    stop: list[int] = []
    signal.signal(signal.SIGINT, lambda *_: stop.append(1))
    executor = make_executor(kind, context)
    executor.add_node(node)
    while not stop:
        executor.spin_once(timeout_sec=0.1)
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown(context=context)


def ping_pong(kind: str, count: int) -> float:
    """Round trips per second with executor ``kind`` on both sides."""
    far = subprocess.Popen([sys.executable, __file__, "--echo", kind], stdout=subprocess.DEVNULL,
                           stderr=subprocess.DEVNULL)
    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = Node("bench_hw_ping", context=context)
    pub = node.create_publisher(JointState, "bench_hw_ping", QOS)
    states, command = JointStateCodec(NAMES), CommandCodec(NAMES)
    q, zero = np.array([0.1, 0.2, 0.3]), np.zeros(N)
    received = [0]

    def send() -> None:
        pub.publish(states.encode(received[0], q, zero, zero))

    def on_pong(data: bytes) -> None:
        command.decode(data)
        received[0] += 1
        if 100 <= received[0] < count + 100:  # warm-up sends are paced by ping_pong itself
            send()

    node.create_subscription(JointState, "bench_hw_pong", on_pong, QOS, raw=True)
    executor = make_executor(kind, context)
    executor.add_node(node)
    try:
        deadline = time.monotonic() + 60.0
        while pub.get_subscription_count() < 1 or node.count_publishers("bench_hw_pong") < 1:
            executor.spin_once(timeout_sec=0.05)
            if time.monotonic() > deadline:
                raise RuntimeError("the echo process did not connect")
        # the first exchanges are not timed; until the reply path is matched a reply can be lost: resend
        while received[0] < 100:
            before = received[0]
            send()
            until = time.monotonic() + 0.2
            while received[0] == before and time.monotonic() < until:
                executor.spin_once(timeout_sec=0.05)
            if time.monotonic() > deadline:
                raise RuntimeError("the echo process does not answer")
        start = time.perf_counter()
        while received[0] < count + 100:
            before = received[0]
            executor.spin_once(timeout_sec=5.0)
            if received[0] == before and time.perf_counter() - start > 5.0 * (received[0] + 1):
                raise RuntimeError(f"{kind}: a round trip was lost")
        wall = time.perf_counter() - start
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        far.send_signal(signal.SIGINT)
        try:
            far.wait(timeout=10)
        except subprocess.TimeoutExpired:
            far.kill()
            far.wait()
    return count / wall


def bench_executors(count: int, repeats: int) -> None:
    kinds = ["lean", "single"] + (["events"] if EventsExecutor is not None else [])
    rates: dict[str, list[float]] = {k: [] for k in kinds}
    for r in range(repeats):
        order = kinds[r % len(kinds):] + kinds[:r % len(kinds)]
        for kind in order:
            rates[kind].append(ping_pong(kind, count))
    labels = {"lean": "LeanExecutor (hydro_ros.executor)", "single": "rclpy SingleThreadedExecutor",
              "events": "rclpy.experimental.EventsExecutor"}
    print(f"== executors: ping-pong round trips/s (two processes, raw CDR), median of {repeats} rounds "
          f"of {count}")
    lean = statistics.median(rates["lean"])
    for kind in kinds:
        rate = statistics.median(rates[kind])
        print(f"  {labels[kind]:38s} {rate:8.0f} /s  ({1e6 / rate:6.1f} us per round trip)   "
              f"LeanExecutor / this {lean / rate:5.2f}")
    if EventsExecutor is None:
        print("  rclpy.experimental.EventsExecutor: not in this rclpy")


# -- 2. codecs -------------------------------------------------------------------------------------------
def best_us(fn: Callable[[], object], loops: int) -> float:
    best = float("inf")
    for _ in range(5):
        t0 = time.perf_counter_ns()
        for _ in range(loops):
            fn()
        best = min(best, (time.perf_counter_ns() - t0) / loops)
    return best / 1e3


def codec_cases() -> dict[str, dict[str, tuple[Callable[[], object], Callable[[], object]]]]:
    """message -> implementation -> (encode, decode), each a no-argument call doing one message."""
    store = get_typestore(Stores.ROS2_JAZZY)
    t = store.types
    q, v, e, j = (np.array([0.1, -0.2, 0.3]), np.array([1.0, 2.0, 3.0]), np.array([10.0, 20.0, 30.0]),
                  np.array([0.01, 0.02, 0.03]))
    stamp = 1_234_567_890_123

    def rb_header() -> Any:
        sec, nsec = divmod(stamp, 1_000_000_000)
        return t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id="")

    # sensor_msgs/JointState
    js = JointStateCodec(NAMES)
    js_bytes = js.encode(stamp, q, v, e)
    JS = t["sensor_msgs/msg/JointState"]

    def rb_js_encode() -> bytes:
        return bytes(store.serialize_cdr(JS(header=rb_header(), name=list(NAMES), position=q.copy(),
                                            velocity=v.copy(), effort=e.copy()), JS.__msgtype__))

    def rb_js_decode() -> tuple[np.ndarray, ...]:
        m = store.deserialize_cdr(js_bytes, JS.__msgtype__)
        return np.array(m.position), np.array(m.velocity), np.array(m.effort)

    def rc_js_encode() -> bytes:
        return serialize_message(joint_state(NAMES, stamp, q, v, e))

    def rc_js_decode() -> tuple[np.ndarray, ...]:
        m = deserialize_message(js_bytes, JointState)
        return from_array(m.position), from_array(m.velocity), from_array(m.effort)

    # trajectory_msgs/JointTrajectory, one point
    ref = ReferenceCodec(NAMES)
    ref_bytes = ref.encode(stamp, q, v, e, j)
    JT, JTP = t["trajectory_msgs/msg/JointTrajectory"], t["trajectory_msgs/msg/JointTrajectoryPoint"]
    Dur = t["builtin_interfaces/msg/Duration"]

    def rb_ref_encode() -> bytes:
        point = JTP(positions=q.copy(), velocities=v.copy(), accelerations=e.copy(), effort=j.copy(),
                    time_from_start=Dur(sec=0, nanosec=0))
        return bytes(store.serialize_cdr(JT(header=rb_header(), joint_names=list(NAMES), points=[point]),
                                         JT.__msgtype__))

    def rb_ref_decode() -> tuple[np.ndarray, ...]:
        p = store.deserialize_cdr(ref_bytes, JT.__msgtype__).points[0]
        return np.array(p.positions), np.array(p.velocities), np.array(p.accelerations), np.array(p.effort)

    def rc_ref_encode() -> bytes:
        return serialize_message(reference_msg(NAMES, stamp, q, v, e, j))

    def rc_ref_decode() -> tuple[np.ndarray, ...]:
        p = deserialize_message(ref_bytes, JointTrajectory).points[0]
        return from_array(p.positions), from_array(p.velocities), from_array(p.accelerations), from_array(p.effort)

    # sensor_msgs/JointState, position only (valve_command)
    cmd = CommandCodec(NAMES)
    u = np.clip(q, -1.0, 1.0)
    cmd_bytes = cmd.encode(stamp, u)

    def rb_cmd_encode() -> bytes:
        msg = JS(header=rb_header(), name=list(NAMES), position=u.copy(), velocity=np.zeros(0), effort=np.zeros(0))
        return bytes(store.serialize_cdr(msg, JS.__msgtype__))

    def rb_cmd_decode() -> np.ndarray:
        return np.array(store.deserialize_cdr(cmd_bytes, JS.__msgtype__).position)

    def rc_cmd_encode() -> bytes:
        return serialize_message(command_msg(NAMES, stamp, u))

    def rc_cmd_decode() -> np.ndarray:
        return from_array(deserialize_message(cmd_bytes, JointState).position)

    # the three must agree before their speed means anything: rosbags writes our bytes exactly; rclpy
    # leaves its padding bytes uninitialised, so its bytes are compared through our decoder
    for name, ours, rosbags_bytes, rclpy_bytes, decode in (
            ("JointState", js_bytes, rb_js_encode(), rc_js_encode(), js.decode),
            ("JointTrajectory", ref_bytes, rb_ref_encode(), rc_ref_encode(), ref.decode),
            ("valve_command", cmd_bytes, rb_cmd_encode(), rc_cmd_encode(), cmd.decode)):
        if rosbags_bytes != ours or repr(decode(rclpy_bytes)) != repr(decode(ours)):
            raise RuntimeError(f"{name}: the implementations encode different messages")
    return {
        "JointState (3 joints)": {"hydro_ros.cdr": (lambda: js.encode(stamp, q, v, e), lambda: js.decode(js_bytes)),
                                  "rosbags.serde": (rb_js_encode, rb_js_decode),
                                  "rclpy.serialization": (rc_js_encode, rc_js_decode)},
        "JointTrajectory (1 point)": {"hydro_ros.cdr": (lambda: ref.encode(stamp, q, v, e, j),
                                                        lambda: ref.decode(ref_bytes)),
                                      "rosbags.serde": (rb_ref_encode, rb_ref_decode),
                                      "rclpy.serialization": (rc_ref_encode, rc_ref_decode)},
        "valve_command (JointState, 3 positions)": {"hydro_ros.cdr": (lambda: cmd.encode(stamp, u),
                                                                      lambda: cmd.decode(cmd_bytes)),
                                         "rosbags.serde": (rb_cmd_encode, rb_cmd_decode),
                                         "rclpy.serialization": (rc_cmd_encode, rc_cmd_decode)},
    }


def bench_codecs(loops: int) -> None:
    print("== codecs: numpy arrays -> CDR bytes (encode) and back (decode), us per message, best of 5 "
          f"loops of {loops} (the three encode the same messages)")
    for message, impls in codec_cases().items():
        print(f"  {message}")
        ours = [best_us(fn, loops) for fn in impls["hydro_ros.cdr"]]
        for impl, (enc, dec) in impls.items():
            e_us, d_us = (ours if impl == "hydro_ros.cdr" else (best_us(enc, loops), best_us(dec, loops)))
            print(f"    {impl:20s} encode {e_us:6.2f}  decode {d_us:6.2f}   "
                  f"(hydro_ros.cdr is {e_us / ours[0]:4.1f}x / {d_us / ours[1]:4.1f}x faster)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--round-trips", type=int, default=3000, help="timed round trips per ping-pong")
    parser.add_argument("--repeats", type=int, default=3, help="rounds over the executors (default 3)")
    parser.add_argument("--codec-loops", type=int, default=20000, help="messages per timing loop")
    parser.add_argument("--echo", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.echo:
        echo(args.echo)
        return
    print(f"({load()})")
    bench_codecs(args.codec_loops)
    bench_executors(args.round_trips, args.repeats)
    print(f"({load()})")


if __name__ == "__main__":
    main()
