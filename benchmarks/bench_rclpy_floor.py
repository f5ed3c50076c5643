"""The CPU floor of one loop message at 1 kHz under rclpy and Fast DDS on this machine (printed, not asserted).

Run: ``.venv/bin/python benchmarks/bench_rclpy_floor.py [--seconds 5]``. A publisher process sends a
3-joint ``JointState`` as CDR bytes (what the plant does) every millisecond for ``--seconds``, to 1
or 3 subscriber processes that each take it raw on a :class:`~hydro_ros.executor.LeanExecutor` (what
the controller does) and do nothing with it; the variants are reliable or best effort, one topic or
three. Printed per 1 ms period: the publisher's time inside ``publish`` and the CPU time of each
process, all threads, from ``/proc`` (the publisher's includes its own pacing loop). With the hydro
nodes' Fast DDS profile (``hydro_ros.middleware``). This is what the node processes cannot go below
whatever their own work: docs/realtime.md sets the per-period budget against it.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from typing import Any

NAMES = ["joint1", "joint2", "joint3"]


def cpu_ns(pid: int) -> float:
    """User plus system CPU time of process ``pid``, all threads [ns]."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) * 1e9 / os.sysconf("SC_CLK_TCK")


def profile(best_effort: bool) -> Any:
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(depth=100, history=HistoryPolicy.KEEP_LAST, durability=DurabilityPolicy.VOLATILE,
                      reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE)


def subscriber(best_effort: bool, topics: list[str]) -> None:
    """Take every message of ``topics`` raw and drop it, until SIGTERM."""
    from hydro_ros.middleware import bound_received_memory

    bound_received_memory()
    import rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from hydro_ros.executor import LeanExecutor

    rclpy.init()
    node = Node(f"floor_sub_{os.getpid()}")
    for topic in topics:
        node.create_subscription(JointState, topic, lambda data: None, profile(best_effort), raw=True)
    executor = LeanExecutor()
    executor.add_node(node)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    while True:
        executor.spin_once(0.1)


def run(subscribers: int, best_effort: bool, topics: list[str], seconds: float) -> str:
    """One variant: the line to print."""
    import numpy as np
    import rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from hydro_ros.cdr import JointStateCodec

    cmd = [sys.executable, __file__, "--subscriber", ",".join(topics)] + (["--best-effort"] if best_effort else [])
    procs = [subprocess.Popen(cmd) for _ in range(subscribers)]
    context = rclpy.Context()
    rclpy.init(context=context)
    node = Node("floor_pub", context=context)
    try:
        pubs = [node.create_publisher(JointState, t, profile(best_effort)) for t in topics]
        deadline = time.monotonic() + 60.0
        while any(p.get_subscription_count() < subscribers for p in pubs):
            if time.monotonic() > deadline:
                return "the subscribers did not match within 60 s"
            time.sleep(0.05)
        time.sleep(1.0)  # past their start-up
        codec, zero = JointStateCodec(NAMES), np.zeros(len(NAMES))
        before = [cpu_ns(os.getpid())] + [cpu_ns(p.pid) for p in procs]
        start, k, inside = time.monotonic(), 0, 0
        while time.monotonic() - start < seconds:
            k += 1
            for pub in pubs:
                data = codec.encode(k * 1_000_000, zero, zero, zero)
                t0 = time.perf_counter_ns()
                pub.publish(data)
                inside += time.perf_counter_ns() - t0
            pause = start + k * 1e-3 - time.monotonic()
            if pause > 0:
                time.sleep(pause)
        after = [cpu_ns(os.getpid())] + [cpu_ns(p.pid) for p in procs]
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            p.wait()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    per = [(b - a) / k / 1e3 for a, b in zip(before, after, strict=True)]
    return (f"  {subscribers} subscriber(s), {len(topics)} topic(s), {'best effort' if best_effort else 'reliable'}: "
            f"in publish {inside / k / 1e3:5.1f} us; CPU publisher {per[0]:4.0f} us, subscribers "
            f"{', '.join(f'{x:.0f}' for x in per[1:])} us per 1 ms period ({k} periods)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--subscriber", help=argparse.SUPPRESS)
    parser.add_argument("--best-effort", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    from hydro_ros.middleware import use_hydro_profiles

    use_hydro_profiles(os.environ)  # before rclpy loads (its children inherit it)
    if args.subscriber:
        subscriber(args.best_effort, args.subscriber.split(","))
        return
    print(f"== the rclpy floor of a 1 kHz loop message (load average {os.getloadavg()[0]:.2f} at start)")
    for subscribers, best_effort, topics in ((1, False, ["floor_a"]), (1, True, ["floor_a"]),
                                             (3, False, ["floor_a"]), (1, False, ["floor_a", "floor_b", "floor_c"])):
        print(run(subscribers, best_effort, topics, args.seconds), flush=True)
    print(f"   load average {os.getloadavg()[0]:.2f} at the end")


if __name__ == "__main__":
    main()
