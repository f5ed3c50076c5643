"""Benchmarks of the ROS node stack (printed, not asserted).

- realtime at ``control_rate_hz`` (1 kHz in the paper config) for ``--realtime-duration`` seconds,
  the three nodes as processes (``hydro-stack --mode realtime``): the share of control periods
  whose command arrived before the next tick, and the latency from a ``joint_states`` sample (its
  stamp, the nominal tick time) to the valve command computed from it (published by the controller;
  measured in the controller, same clock). Targets: >= 99.9 % on time, p99 <= 1 ms.
- lockstep: control steps per wall second of ``hydro-stack --mode lockstep``, next to a bare
  ping-pong (``JointState`` out, ``Float64MultiArray`` back) between two processes with rclpy's
  ``SingleThreadedExecutor``, measured in the same run. Target: >= 60 % of the ping-pong rate.
  For scale: the core loop alone (``hydro-sim``'s work per step, no ROS) and the same ping-pong
  with the nodes' :class:`~hydro_ros.executor.LeanExecutor`.

Usage: ``python benchmarks/bench_ros.py [--realtime-duration 60] [--lockstep-duration 10]
[--fifo-priority N] [--json FILE]``. ``ROS_DOMAIN_ID`` is taken from the environment (default 42).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from hydro_bringup.stack import StackOptions, run_stack
from hydro_common.params_file import node_params, read_params_file
from hydro_controller.factory import make_controller
from hydro_model.trajectories import trajectory_from_params
from hydro_plant.plant import HydraulicManipulatorPlant, measure
from hydro_ros.executor import LeanExecutor

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "config" / "wrist_3dof.yaml"
QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


def load() -> str:
    one, five, _ = os.getloadavg()
    return f"load average {one:.2f} (1 min), {five:.2f} (5 min)"


# -- ping-pong ---------------------------------------------------------------------------------------
def echo(lean: bool) -> None:
    """The far side: answer each JointState with a Float64MultiArray of its positions."""
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = Node("bench_echo")
    pub = node.create_publisher(Float64MultiArray, "bench_pong", QOS)

    def on_ping(msg: JointState) -> None:
        out = Float64MultiArray()
        out.data = msg.position
        pub.publish(out)

    node.create_subscription(JointState, "bench_ping", on_ping, QOS)
    stop: list[int] = []
    signal.signal(signal.SIGINT, lambda *_: stop.append(1))
    executor: Any = LeanExecutor() if lean else SingleThreadedExecutor()
    executor.add_node(node)
    while not stop:
        executor.spin_once(timeout_sec=0.1)
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown()


def ping_pong(count: int, lean: bool) -> dict[str, float]:
    """Round trips per second between this process and an echo process (same executor kind on both)."""
    far = subprocess.Popen([sys.executable, __file__, "--echo", "lean" if lean else "stock"],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = Node("bench_ping", context=context)
    pub = node.create_publisher(JointState, "bench_ping", QOS)
    times: list[float] = []
    state = {"sent": 0.0}

    def send() -> None:
        msg = JointState()
        msg.name = ["joint1", "joint2", "joint3"]
        msg.position = [0.1, 0.2, 0.3]
        msg.velocity = [0.0, 0.0, 0.0]
        msg.effort = [0.0, 0.0, 0.0]
        state["sent"] = time.perf_counter()
        pub.publish(msg)

    def on_pong(_msg: Float64MultiArray) -> None:
        times.append(time.perf_counter() - state["sent"])
        if len(times) < count + 100:
            send()

    node.create_subscription(Float64MultiArray, "bench_pong", on_pong, QOS)
    executor: Any = LeanExecutor(context) if lean else SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        deadline = time.monotonic() + 60.0
        while pub.get_subscription_count() < 1 or node.count_publishers("bench_pong") < 1:
            executor.spin_once(timeout_sec=0.05)
            if time.monotonic() > deadline:
                raise RuntimeError("the echo process did not connect")
        # the first exchanges (discovery of the reply path) are not timed
        send()
        while len(times) < 100:
            executor.spin_once(timeout_sec=1.0)
        start = time.perf_counter()
        while len(times) < count + 100:
            executor.spin_once(timeout_sec=1.0)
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
    rtt = sorted(times[100:])
    return {"round_trips_per_s": count / wall, "rtt_p50_us": rtt[len(rtt) // 2] * 1e6,
            "rtt_p99_us": rtt[int(0.99 * len(rtt))] * 1e6}


# -- the core alone ------------------------------------------------------------------------------------
def core_loop(steps: int) -> float:
    """Steps per second of hydro-sim's loop (measure, reference, update, step), no ROS."""
    sections = read_params_file(CONFIG)
    plant = HydraulicManipulatorPlant(node_params(sections, "plant"))
    controller = make_controller(node_params(sections, "controller"), "mrbfnn_rise")
    trajectory = trajectory_from_params(node_params(sections, "trajectory"), plant.n)
    dt = plant.control_period
    for k in range(200):  # compile
        plant.step(controller.update(k * dt, measure(plant), trajectory.sample(k * dt)))
    start = time.perf_counter()
    for k in range(200, 200 + steps):
        plant.step(controller.update(k * dt, measure(plant), trajectory.sample(k * dt)))
    return steps / (time.perf_counter() - start)


# -- the stack -----------------------------------------------------------------------------------------
def stack_run(mode: str, duration: float, out: Path, fifo: int = 0) -> dict[str, Any]:
    result = run_stack(StackOptions(config=CONFIG, controller="mrbfnn_rise", mode=mode, duration=duration, out=out,
                                    fifo_priority=fifo, progress=False))
    info = result.run
    if not result.ok:
        print(f"  warning: the {mode} run reported {info.get('error') or result.exit_codes}", file=sys.stderr)
    return info


def realtime_summary(info: dict[str, Any]) -> dict[str, Any]:
    plant, ctrl = info["diagnostics"].get("plant", {}), info["diagnostics"].get("controller", {})
    on_time, late, missed = (int(plant.get(k, 0)) for k in ("on_time", "late", "missed_ticks"))
    periods = on_time + late + missed
    return {
        "periods": periods, "on_time": on_time, "late": late, "missed_ticks": missed,
        "on_time_share": on_time / periods if periods else float("nan"),
        "timeouts": int(plant.get("timeouts", 0)),
        "latency_p50_us": float(ctrl.get("latency_p50_us", "nan")),
        "latency_p99_us": float(ctrl.get("latency_p99_us", "nan")),
        "latency_max_us": float(ctrl.get("latency_max_us", "nan")),
        "input_age_p50_us": float(ctrl.get("input_age_p50_us", "nan")),
        "compute_p50_us": float(ctrl.get("compute_p50_us", "nan")),
        "tick_lateness_p99_us": float(plant.get("tick_lateness_p99_us", "nan")),
        "plant_round_trip_p50_us": float(plant.get("command_round_trip_p50_us", "nan")),
        "plant_round_trip_p99_us": float(plant.get("command_round_trip_p99_us", "nan")),
        **{f"arrival_{q}_us": float(plant.get(f"command_arrival_{q}_us", "nan")) for q in ("p50", "p90", "p99", "max")},
        "late_applied": int(plant.get("late_applied_commands", 0)),
        "exit_codes": info["exit_codes"],
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--realtime-duration", type=float, default=60.0, help="seconds of realtime (default 60)")
    parser.add_argument("--lockstep-duration", type=float, default=10.0, help="simulated seconds of lockstep")
    parser.add_argument("--pingpong", type=int, default=5000, help="timed round trips of the ping-pong")
    parser.add_argument("--fifo-priority", type=int, default=0,
                        help="also run realtime with the plant and controller SCHED_FIFO at this priority")
    parser.add_argument("--json", type=Path, default=None, help="write the numbers here too")
    parser.add_argument("--echo", choices=("stock", "lean"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.echo:
        echo(args.echo == "lean")
        return 0
    os.environ.setdefault("ROS_DOMAIN_ID", "42")
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    out = Path(tempfile.mkdtemp(prefix="bench-ros-"))
    results: dict[str, Any] = {"machine": {"cpus": os.cpu_count(), "before": load()}}

    print(f"# ROS stack benchmarks ({os.cpu_count()} CPUs, {load()})")
    runs = [("realtime", 0)] + ([("realtime_fifo", args.fifo_priority)] if args.fifo_priority > 0 else [])
    for name, fifo in runs:
        print(f"\n## {name}: {args.realtime_duration:g} s at 1 kHz, three node processes"
              + (f", plant and controller SCHED_FIFO {fifo}" if fifo else ""), flush=True)
        info = stack_run("realtime", args.realtime_duration, out / name, fifo)
        rt = realtime_summary(info)
        results[name] = rt
        print(f"  periods on time       {100 * rt['on_time_share']:8.3f} %   (target >= 99.9 %; "
              f"{rt['late']} late, {rt['missed_ticks']} ticks missed, {rt['timeouts']} timeouts, of {rt['periods']})")
        print(f"  sample -> command p50 {rt['latency_p50_us'] / 1e3:8.3f} ms  p99 {rt['latency_p99_us'] / 1e3:.3f} ms"
              f"  max {rt['latency_max_us'] / 1e3:.3f} ms   (target p99 <= 1 ms)")
        print(f"  of which: input age p50 {rt['input_age_p50_us']:.0f} us, update p50 {rt['compute_p50_us']:.0f} us; "
              f"tick lateness p99 {rt['tick_lateness_p99_us']:.0f} us; at the plant, publish -> command received "
              f"p50 {rt['plant_round_trip_p50_us']:.0f} us p99 {rt['plant_round_trip_p99_us']:.0f} us")
        print(f"  command acts (reception after its sample's period start): p50 {rt['arrival_p50_us']:.0f} us, "
              f"p90 {rt['arrival_p90_us']:.0f} us, p99 {rt['arrival_p99_us']:.0f} us, "
              f"max {rt['arrival_max_us']:.0f} us; taken after its period was integrated: {rt['late_applied']}")
        print(f"  exit codes {rt['exit_codes']}; {load()}")

    print(f"\n## lockstep: {args.lockstep_duration:g} simulated s, three node processes", flush=True)
    info = stack_run("lockstep", args.lockstep_duration, out / "lockstep")
    steps_per_s = float(info["steps_per_wall_second"])
    stock = ping_pong(args.pingpong, lean=False)
    lean = ping_pong(args.pingpong, lean=True)
    core = core_loop(3000)
    serial = 1.0 / (1.0 / stock["round_trips_per_s"] + 1.0 / core)
    results["lockstep"] = {"steps_per_s": steps_per_s, "pingpong_stock": stock, "pingpong_lean": lean,
                           "core_steps_per_s": core, "ratio_to_pingpong": steps_per_s / stock["round_trips_per_s"],
                           "ratio_to_pingpong_plus_core": steps_per_s * (1 / stock["round_trips_per_s"] + 1 / core)}
    print(f"  lockstep stack              {steps_per_s:8.0f} steps/s   exit codes {info['exit_codes']}")
    print(f"  ping-pong, rclpy executor   {stock['round_trips_per_s']:8.0f} round trips/s "
          f"(p50 {stock['rtt_p50_us']:.0f} us, p99 {stock['rtt_p99_us']:.0f} us)")
    print(f"  ping-pong, LeanExecutor     {lean['round_trips_per_s']:8.0f} round trips/s "
          f"(p50 {lean['rtt_p50_us']:.0f} us, p99 {lean['rtt_p99_us']:.0f} us)")
    print(f"  core loop alone (no ROS)    {core:8.0f} steps/s")
    print(f"  lockstep / ping-pong        {100 * steps_per_s / stock['round_trips_per_s']:8.1f} %   (target >= 60 %)")
    print(f"  lockstep / (ping-pong + core work in series, {serial:.0f}/s) "
          f"{100 * steps_per_s / serial:6.1f} %")
    print(f"  {load()}")
    results["machine"]["after"] = load()
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
