"""Benchmarks of the ROS node stack (printed, not asserted).

- realtime at ``control_rate_hz`` (1 kHz in the paper config) for ``--realtime-duration`` seconds,
  the three nodes as processes and again ``--in-process`` (``hydro-stack --mode realtime``): the
  share of control periods whose command arrived before the next tick, the command timeouts, the
  latency from a ``joint_states`` sample (its stamp, the nominal tick time) to the valve command
  computed from it (measured in the controller, same clock), the tracking error, and where a
  period's time went (the nodes' ``hydro_ros.looptime`` histograms from their last
  ``/diagnostics``; docs/realtime.md). Targets: >= 99.9 % on time, p99 <= 1 ms, no timeout.
- loaded: the same with two CPU-bound processes running (started and stopped by PID here).
- ``--ab NAME``: a candidate change against the current code, interleaved rounds (A, B, B, A...)
  so the load falls on both alike, with the B/A ratios.
- lockstep: control steps per wall second of ``hydro-stack --mode lockstep``, next to a bare
  ping-pong (``JointState`` out, ``Float64MultiArray`` back) between two processes with rclpy's
  ``SingleThreadedExecutor``, measured in the same run. Target: >= 70 % of the ping-pong rate.
  For scale: the core loop alone (``hydro-sim``'s work per step, no ROS) and the same ping-pong
  with the nodes' :class:`~hydro_ros.executor.LeanExecutor`.

Usage: ``python benchmarks/bench_ros.py [--realtime-duration 60] [--loaded-duration S]
[--lockstep-duration 10] [--fifo-priority N] [--ab NAME [--ab-in-process] [--ab-rounds 4]
[--ab-duration 15]] [--json FILE]``. ``ROS_DOMAIN_ID`` is taken from the environment (default 42).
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

import numpy as np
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
from hydro_ros.looptime import PeriodProfile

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
    state = {"sent": 0.0, "seq": 0.0}

    def send() -> None:
        msg = JointState()
        msg.name = ["joint1", "joint2", "joint3"]
        state["seq"] += 1.0  # echoed back: a late answer to a ping sent again is not taken for the new one
        msg.position = [state["seq"], 0.2, 0.3]
        msg.velocity = [0.0, 0.0, 0.0]
        msg.effort = [0.0, 0.0, 0.0]
        state["sent"] = time.perf_counter()
        pub.publish(msg)

    def on_pong(msg: Float64MultiArray) -> None:
        if not msg.data or msg.data[0] != state["seq"]:
            return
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
        # the first exchanges (discovery of the reply path) are not timed; the echo's reply writer may
        # not have matched this reader yet when the first ping goes out (volatile: that pong is gone),
        # so an unanswered ping is sent again
        send()
        while len(times) < 100:
            before = len(times)
            executor.spin_once(timeout_sec=0.5)
            if len(times) == before and time.perf_counter() - state["sent"] > 0.5:
                if time.monotonic() > deadline:
                    raise RuntimeError("the echo process did not answer")
                send()
        start = time.perf_counter()
        while len(times) < count + 100:
            executor.spin_once(timeout_sec=1.0)
            if time.perf_counter() - state["sent"] > 10.0:
                raise RuntimeError(f"round trip {len(times) - 100} of {count} was not answered in 10 s")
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
def stack_run(mode: str, duration: float, out: Path, fifo: int = 0, in_process: bool = False,
              params: dict[str, dict[str, Any]] | None = None, loop_nice: bool = True,
              affinity: dict[str, tuple[int, ...]] | None = None, record: bool = False) -> tuple[dict, dict]:
    """One ``hydro-stack`` run: its ``run.json`` and ``metrics.json`` contents (``record``: with the recorder)."""
    result = run_stack(StackOptions(config=CONFIG, controller="mrbfnn_rise", mode=mode, duration=duration, out=out,
                                    fifo_priority=fifo, in_process=in_process, progress=False, params=params or {},
                                    loop_nice=loop_nice, affinity=affinity or {},
                                    bag=out / "bag" if record else None))
    info = result.run
    if not result.ok:
        print(f"  warning: the {mode} run reported {info.get('error') or result.exit_codes}", file=sys.stderr)
    return info, result.metrics()


def _f(values: dict[str, Any], key: str) -> float:
    return float(values.get(key, "nan"))


def realtime_summary(info: dict[str, Any], metrics: dict[str, Any] | None = None) -> dict[str, Any]:
    """The realtime figures of one run, from the plant's and the controller's last ``/diagnostics``."""
    plant, ctrl = info["diagnostics"].get("plant", {}), info["diagnostics"].get("controller", {})
    on_time, late, missed = (int(plant.get(k, 0)) for k in ("on_time", "late", "missed_ticks"))
    periods = int(plant.get("periods", 0))  # the ticks' periods and those they missed
    out: dict[str, Any] = {
        "periods": periods, "on_time": on_time, "late": late, "missed_ticks": missed,
        "on_time_share": on_time / periods if periods else float("nan"),
        "timeouts": int(plant.get("timeouts", 0)),
        "overload_trips": int(plant.get("overload_trips", 0)),
        "safe_holds": plant.get("safe_holds", ""), "safety_state": plant.get("safety_state", "?"),
        "scheduler": plant.get("scheduler", "?"),
        "exit_codes": info["exit_codes"], "in_process": info.get("in_process", False),
    }
    for key in ("latency", "input_age", "compute", "arrival_joint_states", "arrival_actuator_pressures",
                "answer_take", "answer_update", "answer_publish", "answer_signals", "answer_total"):
        for q in ("p50", "p99", "max"):
            out[f"controller_{key}_{q}_us"] = _f(ctrl, f"{key}_{q}_us")
    for key in ("tick_lateness", "tick_step", "tick_publish", "tick_total", "command_round_trip",
                "command_arrival", "command_handling"):
        for q in ("p50", "p99", "max"):
            out[f"plant_{key}_{q}_us"] = _f(plant, f"{key}_{q}_us")
    for side, values in (("plant", plant), ("controller", ctrl)):
        out[f"{side}_gc_collections"] = sum(int(values.get(f"gc_collections_gen{g}", 0)) for g in range(3))
        out[f"{side}_gc_pause_max_us"] = _f(values, "gc_pause_max_us")
        out[f"{side}_gc_pause_total_ms"] = _f(values, "gc_pause_total_ms")
    out["plant_cpu_per_period_us"] = _f(plant, "cpu_per_period_us")
    out["controller_cpu_per_update_us"] = _f(ctrl, "cpu_per_update_us")
    out["plant_ticks_with_gc"] = int(plant.get("tick_with_gc", 0))
    out["controller_answers_with_gc"] = int(ctrl.get("answer_with_gc", 0))
    out["plant_kept_objects"] = int(plant.get("tick_kept_objects", 0))
    out["controller_kept_objects"] = int(ctrl.get("answer_kept_objects", 0))
    if metrics:
        out["rms_after_startup_mrad"] = [1e3 * j["rms_after_startup"] for j in metrics["joints"]]
        out["max_abs_mrad"] = [1e3 * j["max_abs"] for j in metrics["joints"]]
    return out


def print_realtime(rt: dict[str, Any]) -> None:
    """The on-time share, the sample-to-command latency and where a period's time went."""
    ms = 1e-3
    print(f"  periods on time       {100 * rt['on_time_share']:8.3f} %   (target >= 99.9 %: the answer to a "
          f"period's own sample within it; {rt['late']} with no command at all, {rt['missed_ticks']} ticks missed, "
          f"{rt['timeouts']} timeouts, of {rt['periods']})")
    print(f"  scheduler             {rt['scheduler']}; safe holds: {rt['safe_holds'] or 'none'}, "
          f"{rt['overload_trips']} overload trips; the arm ended {rt['safety_state']}")
    print(f"  sample -> command p50 {rt['controller_latency_p50_us'] * ms:8.3f} ms  "
          f"p99 {rt['controller_latency_p99_us'] * ms:.3f} ms  max {rt['controller_latency_max_us'] * ms:.3f} ms"
          "   (target p99 <= 1 ms)")
    if "rms_after_startup_mrad" in rt:
        print("  tracking RMS after start-up " + ", ".join(f"{v:.2f}" for v in rt["rms_after_startup_mrad"])
              + " mrad; max |e| " + ", ".join(f"{v:.1f}" for v in rt["max_abs_mrad"]) + " mrad")
    print(f"  CPU time per period (every thread of the process): plant {rt['plant_cpu_per_period_us']:.0f} us, "
          f"controller {rt['controller_cpu_per_update_us']:.0f} us per update")
    print("  where the time goes, us (p50 / p99 / max):")
    rows = [
        ("plant: tick wake-up late by", "plant_tick_lateness"),
        ("plant: integrate the ended period", "plant_tick_step"),
        ("plant: measure, encode, publish the sample", "plant_tick_publish"),
        ("controller: joint_states in, after its stamp", "controller_arrival_joint_states"),
        ("controller: actuator_pressures in, after stamp", "controller_arrival_actuator_pressures"),
        ("controller: set complete, after its stamp", "controller_input_age"),
        ("controller: decode and pair (take)", "controller_answer_take"),
        ("controller: law update", "controller_answer_update"),
        ("controller: encode and publish the command", "controller_answer_publish"),
        ("controller: controller/signals", "controller_answer_signals"),
        ("plant: command in, after the tick woke", "plant_command_round_trip"),
        ("plant: decode and schedule a command", "plant_command_handling"),
    ]
    for label, key in rows:
        print(f"    {label:48s} {rt[key + '_p50_us']:7.0f} {rt[key + '_p99_us']:7.0f} {rt[key + '_max_us']:8.0f}")
    print(f"  garbage collections: plant {rt['plant_gc_collections']} "
          f"({rt['plant_gc_pause_total_ms']:.2f} ms in all, max {rt['plant_gc_pause_max_us']:.0f} us), controller "
          f"{rt['controller_gc_collections']} ({rt['controller_gc_pause_total_ms']:.2f} ms, max "
          f"{rt['controller_gc_pause_max_us']:.0f} us); inside a tick {rt['plant_ticks_with_gc']}, inside an answer "
          f"{rt['controller_answers_with_gc']}; tracked objects left by the hot path: "
          f"plant {rt['plant_kept_objects']}, controller {rt['controller_kept_objects']} in {rt['periods']} periods")
    print(f"  exit codes {rt['exit_codes']}; {load()}")


def instrumentation_cost(periods: int = 20000) -> float:
    """Cost of the controller's per-period profile (four phases) [us per period], in this process."""
    profile = PeriodProfile("answer", ("take", "update", "publish", "signals"))
    start = time.perf_counter()
    for _ in range(periods):
        profile.begin()
        profile.lap("take")
        profile.lap("update")
        profile.lap("publish")
        profile.lap("signals")
        profile.end()
    return (time.perf_counter() - start) / periods * 1e6


#: A/B candidates: name -> (what B changes, A's and B's stack options: in_process, params by node)
CANDIDATES: dict[str, tuple[str, dict[str, Any], dict[str, Any]]] = {
    "timer_slack": ("the loop threads' kernel timer slack at 1 ns (B, the nodes' default timer_slack_ns) "
                    "against the system's 50 us (A)",
                    {"params": {"plant": {"timer_slack_ns": 0}, "controller": {"timer_slack_ns": 0}}},
                    {"params": {"plant": {"timer_slack_ns": 1}, "controller": {"timer_slack_ns": 1}}}),
    "loop_nice": ("the plant and the controller at niceness -5 (B, hydro-stack's default) against the "
                  "niceness they inherit, as `ros2 run` starts them (A)", {"loop_nice": False}, {"loop_nice": True}),
    "in_process": ("the three nodes in one process (B) against three processes (A)",
                   {"in_process": False}, {"in_process": True}),
    "handoff": ("in one process, the sample and the command handed over directly (B, hydro_ros.handoff) "
                "against through the middleware (A)",
                {"in_process": True,
                 "params": {"plant": {"loop_handoff": False}, "controller": {"loop_handoff": False}}},
                {"in_process": True}),
}


def ab_runs(name: str, rounds: int, duration: float, out: Path, in_process: bool | None) -> dict[str, Any]:
    """Interleaved A, B, A, B... runs of one candidate (the load falls on both alike); totals and ratios."""
    what, a_opts, b_opts = CANDIDATES[name]
    print(f"\n## A/B {name}: {what}; {rounds} rounds of {duration:g} s each, interleaved", flush=True)
    runs: dict[str, list[dict[str, Any]]] = {"A": [], "B": []}
    for r in range(rounds):
        for side, opts in (("A", a_opts), ("B", b_opts)) if r % 2 == 0 else (("B", b_opts), ("A", a_opts)):
            proc = opts.get("in_process", bool(in_process))
            info, metrics = stack_run("realtime", duration, out / f"ab_{name}_{side}{r}", 0, proc, opts.get("params"),
                                      opts.get("loop_nice", True), opts.get("affinity"))
            rt = realtime_summary(info, metrics)
            runs[side].append(rt)
            print(f"  round {r + 1} {side}: {100 * rt['on_time_share']:7.3f} % on time, {rt['timeouts']} timeouts, "
                  f"latency p50 {rt['controller_latency_p50_us']:.0f} us p99 {rt['controller_latency_p99_us']:.0f} us "
                  f"max {rt['controller_latency_max_us']:.0f} us; CPU per period plant "
                  f"{rt['plant_cpu_per_period_us']:.0f} us, controller {rt['controller_cpu_per_update_us']:.0f} us; "
                  f"answer max {rt['controller_answer_total_max_us']:.0f}"
                  f" us; collections plant+controller {rt['plant_gc_collections']}+{rt['controller_gc_collections']}, "
                  f"inside a tick or an answer {rt['plant_ticks_with_gc']}+{rt['controller_answers_with_gc']}; "
                  f"{load()}",
                  flush=True)
    summary: dict[str, Any] = {}
    for side in ("A", "B"):
        rs = runs[side]
        periods = sum(r["periods"] for r in rs)
        summary[side] = {
            "on_time_share": sum(r["on_time"] for r in rs) / periods if periods else float("nan"),
            "timeouts": sum(r["timeouts"] for r in rs),
            "latency_p50_us": float(np.median([r["controller_latency_p50_us"] for r in rs])),
            "latency_p99_us": float(np.median([r["controller_latency_p99_us"] for r in rs])),
            "runs": rs}
    a, b = summary["A"], summary["B"]
    missed_a, missed_b = 1.0 - a["on_time_share"], 1.0 - b["on_time_share"]
    summary["ratios_b_over_a"] = {"periods_not_on_time": missed_b / missed_a if missed_a else float("nan"),
                                  "latency_p50": b["latency_p50_us"] / a["latency_p50_us"],
                                  "latency_p99": b["latency_p99_us"] / a["latency_p99_us"]}
    ratios = summary["ratios_b_over_a"]
    print(f"  A: {100 * a['on_time_share']:.3f} % on time, {a['timeouts']} timeouts, latency p50/p99 (rounds' median) "
          f"{a['latency_p50_us']:.0f}/{a['latency_p99_us']:.0f} us")
    print(f"  B: {100 * b['on_time_share']:.3f} % on time, {b['timeouts']} timeouts, latency p50/p99 (rounds' median) "
          f"{b['latency_p50_us']:.0f}/{b['latency_p99_us']:.0f} us")
    print(f"  B/A: periods not on time x{ratios['periods_not_on_time']:.2f}, latency p50 x{ratios['latency_p50']:.2f}, "
          f"p99 x{ratios['latency_p99']:.2f}")
    return summary


class CpuHogs:
    """``count`` CPU-bound processes (busy loops) for the loaded-machine figures, stopped by PID."""

    def __init__(self, count: int) -> None:
        self.count = count
        self.processes: list[subprocess.Popen] = []

    def __enter__(self) -> CpuHogs:
        for _ in range(self.count):
            # each in its own session, as another user's work would be (autogroup scheduling)
            self.processes.append(subprocess.Popen([sys.executable, "-c", "while True: pass"],
                                                   start_new_session=True))
        return self

    def __exit__(self, *_exc: object) -> None:
        for p in self.processes:
            p.kill()
        for p in self.processes:
            p.wait()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--realtime-duration", type=float, default=60.0, help="seconds of realtime (default 60)")
    parser.add_argument("--loaded-duration", type=float, default=None,
                        help="seconds of realtime with two CPU-bound processes (default: --realtime-duration; "
                             "0 skips)")
    parser.add_argument("--lockstep-duration", type=float, default=10.0, help="simulated seconds of lockstep "
                        "(0 skips)")
    parser.add_argument("--pingpong", type=int, default=5000, help="timed round trips of the ping-pong")
    parser.add_argument("--fifo-priority", type=int, default=50,
                        help="the nodes' thread_priority in the SCHED_FIFO run (SCHED_FIFO, mlockall, "
                             "cpu_dma_latency; default 50; 0 skips that run)")
    parser.add_argument("--ab", choices=sorted(CANDIDATES), action="append", default=[],
                        help="an A/B comparison of a candidate change, interleaved runs (repeatable)")
    parser.add_argument("--ab-rounds", type=int, default=4, help="rounds of each A/B (A and B once each)")
    parser.add_argument("--ab-duration", type=float, default=15.0, help="seconds of each A/B run")
    parser.add_argument("--ab-in-process", action="store_true", help="A/B runs with the nodes in one process")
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
    loaded = args.realtime_duration if args.loaded_duration is None else args.loaded_duration

    print(f"# ROS stack benchmarks ({os.cpu_count()} CPUs, {load()})")
    cost = instrumentation_cost()
    results["instrumentation_us_per_period"] = cost
    print(f"  per-period instrumentation (hydro_ros.looptime, four phases): {cost:.1f} us per period")
    # name, duration, thread priority, in-process, CPU hogs: the three node processes with the monitor and
    # the recorder, with the defaults (the loop at niceness -5), in one process, and with SCHED_FIFO
    runs: list[tuple[str, float, int, bool, int]] = []
    if args.realtime_duration > 0:
        runs += [("realtime", args.realtime_duration, 0, False, 0),
                 ("realtime_in_process", args.realtime_duration, 0, True, 0)]
        if args.fifo_priority > 0:
            runs.append(("realtime_fifo", args.realtime_duration, args.fifo_priority, False, 0))
    if loaded > 0:
        runs.append(("realtime_loaded", loaded, 0, False, 2))
    for name, duration, fifo, in_process, hogs in runs:
        print(f"\n## {name}: {duration:g} s at 1 kHz, "
              + ("the three nodes in one process (--in-process)" if in_process
                 else "three node processes, the monitor and the recorder")
              + (f", thread_priority {fifo}" if fifo else ", default scheduler (thread_priority 0)")
              + (f", with {hogs} CPU-bound processes running" if hogs else ""), flush=True)
        with CpuHogs(hogs):
            info, metrics = stack_run("realtime", duration, out / name, fifo, in_process, record=not in_process)
        rt = realtime_summary(info, metrics)
        results[name] = rt
        print_realtime(rt)

    if "realtime" in results and "realtime_loaded" in results and "max_abs_mrad" in results["realtime"]:
        quiet, hogged = results["realtime"], results["realtime_loaded"]
        ratios = [b / a if a > 0 else float("nan") for a, b in zip(quiet["max_abs_mrad"], hogged["max_abs_mrad"],
                                                                    strict=True)]
        results["loaded_over_quiet_max_error"] = ratios
        print("\n## loaded against quiet (issue 8, item 6: the max error within 3x of a quiet run's)")
        print("  max |e| with two CPU-bound processes / without, per joint: " + ", ".join(f"{r:.2f}" for r in ratios)
              + f"; overload trips loaded {hogged['overload_trips']}, quiet {quiet['overload_trips']}")

    for name in args.ab:
        results[f"ab_{name}"] = ab_runs(name, args.ab_rounds, args.ab_duration, out, args.ab_in_process)

    if args.lockstep_duration <= 0:
        results["machine"]["after"] = load()
        if args.json:
            args.json.write_text(json.dumps(results, indent=2) + "\n")
        return 0
    print(f"\n## lockstep: {args.lockstep_duration:g} simulated s, three node processes", flush=True)
    info, _ = stack_run("lockstep", args.lockstep_duration, out / "lockstep")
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
    print(f"  lockstep / ping-pong        {100 * steps_per_s / stock['round_trips_per_s']:8.1f} %   (target >= 70 %)")
    print(f"  lockstep / (ping-pong + core work in series, {serial:.0f}/s) "
          f"{100 * steps_per_s / serial:6.1f} %")
    print(f"  {load()}")
    results["machine"]["after"] = load()
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except RuntimeError as exc:  # the ping-pong's echo lost: one line, not a traceback
        sys.exit(f"bench_ros: {exc}")
