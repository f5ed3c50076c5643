"""``hydro-stack``: the plant, trajectory and controller nodes as processes, run and measured.

Starts each node as its own process, as ``ros2 launch`` would (``python -m <node module>
--ros-args --params-file F -p ...``), waits for the ROS graph to connect (no fixed sleeps), runs
``--duration`` simulated seconds, stops every process by PID (SIGINT, then SIGKILL after a grace
period) and exits non-zero if any node failed. A monitor node inside ``hydro-stack`` subscribes to
``joint_states``, ``reference`` and ``/diagnostics``; ``DIR/metrics.json`` (the schema of
``hydro-sim``) and ``DIR/timeseries.npz`` are computed from those messages, ``DIR/run.json`` holds
the loop statistics and the nodes' last diagnostics, ``DIR/logs/`` each node's output.

``--mode lockstep`` gives the same result as ``hydro-sim`` to the last bit; ``--mode realtime``
runs on the wall clock. ``--in-process`` runs the three nodes in this process, on one executor.
``--bag DIR`` adds ``hydro_bag.recorder_node`` as one more process (see :func:`plan`).
ROS_DOMAIN_ID is taken from the environment; ROS_AUTOMATIC_DISCOVERY_RANGE defaults to LOCALHOST.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.node import Node

from hydro_analysis.metrics import format_table
from hydro_bringup.monitor import Monitor, monitor_loss_warning, published_samples
from hydro_bringup.plan import (
    DEFAULT_FIFO_PRIORITY,
    LOOP_NODES,
    MANAGED_NODES,
    MAX_SECONDS,
    MODES,
    MONITOR_BATCH,
    MONITOR_NICE,
    NODE_NAMES,
    REALTIME_NICE,
    RECORDER_MODULE,
    NodeLaunch,
    StackOptions,
    loop_params,
    parse_nodes,
    plan,
    recorder_available,
)
from hydro_bringup.processes import (
    NodeProcess,
    NodeStartError,
    autogroup_niceness,
    normal_scheduling,
    set_autogroup_niceness,
    set_niceness,
    stack_environment,
    stop_all,
)
from hydro_bringup.result import StackResult
from hydro_common.errors import ConfigError, HydroError, StackError
from hydro_common.params_file import node_params, read_params_file
from hydro_controller.params import CONTROLLER_TYPES
from hydro_controller.setup_check import setup_warnings
from hydro_model.trajectories import trajectory_from_params
from hydro_plant.sensors import sensors_ideal
from hydro_ros.executor import LeanExecutor
from hydro_ros.lifecycle import LifecycleClient
from hydro_ros.middleware import bound_received_memory, check_domain_id
from hydro_ros.msgs import (
    ACTUATOR_PRESSURES,
    CLOCK,
    JOINT_STATES,
)
from hydro_ros.runtime import prepare_loop

__all__ = [
    "DEFAULT_FIFO_PRIORITY", "LOOP_NODES", "MANAGED_NODES", "MAX_SECONDS", "MODES", "MONITOR_NICE",
    "NODE_NAMES", "REALTIME_NICE", "Monitor", "NodeLaunch", "NodeProcess", "NodeStartError", "StackOptions",
    "StackResult", "StackRun", "autogroup_niceness", "loop_params", "main", "monitor_loss_warning",
    "normal_scheduling", "parse_nodes", "plan", "published_samples", "recorder_available", "run_stack",
    "set_autogroup_niceness", "set_niceness", "stack_environment", "stop_all", "subprocess",
]


#: Largest difference [rad] between a reference point received and the trajectory at the plant's time
#: that is not a shifted reference (the two are the same function of the same time).
REFERENCE_TOLERANCE_RAD = 1e-9


class StackRun:
    """One run of the stack; :meth:`run` returns a :class:`StackResult` (exit codes included)."""

    def __init__(self, opts: StackOptions) -> None:
        if opts.mode not in MODES:
            raise StackError(f"unknown mode {opts.mode!r}; expected one of {', '.join(MODES)}")
        if not opts.duration > 0.0:
            raise StackError("--duration must be positive")
        self.opts = opts
        sections = read_params_file(opts.config)
        plant = node_params(sections, "plant")
        self.names, self.rate = loop_params(opts.config, plant)
        try:
            self.expect_truth = not sensors_ideal(plant, len(self.names), "plant")
        except ConfigError:
            self.expect_truth = False  # the plant node refuses the value itself, with its one line
        self.controller_name = opts.controller or str(
            node_params(sections, "controller").get("controller_type", CONTROLLER_TYPES[0]))
        #: the reference of the plant's run: the params file's trajectory at each sample's time
        self.trajectory = trajectory_from_params(node_params(sections, "trajectory"), len(self.names))
        self.steps = round(opts.duration * self.rate)
        if self.steps < 1:
            raise StackError(f"--duration {opts.duration} s is shorter than one control period "
                             f"({1.0 / self.rate:g} s at control_rate_hz {self.rate:g})")
        self.launches = plan(opts)
        for line in setup_warnings(node_params(sections, "controller"), plant):
            print(f"hydro-stack: warning: {line}", file=sys.stderr, flush=True)

    def log(self, text: str) -> None:
        if self.opts.progress:
            print(f"hydro-stack: {text}", file=sys.stderr, flush=True)

    def run(self) -> StackResult:
        niceness = os.getpriority(os.PRIO_PROCESS, 0)
        group = autogroup_niceness()
        realtime = self.opts.mode == "realtime" and self.opts.loop_nice
        if realtime and not self.opts.in_process:
            set_niceness(MONITOR_NICE)  # before rclpy.init: the middleware's threads inherit it
        elif realtime:  # the loop runs in this process: it gets the loop's niceness, session group included
            set_niceness(REALTIME_NICE["plant"])
            set_autogroup_niceness(REALTIME_NICE["plant"])
        try:
            return self._run()
        finally:
            set_niceness(niceness)
            if realtime and self.opts.in_process and group is not None:
                set_autogroup_niceness(group)

    def _run(self) -> StackResult:
        os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")  # called in-process too (tests)
        context = Context()
        args = ["--ros-args", "--params-file", str(self.opts.config)] if self.opts.in_process else []
        rclpy.init(args=args, context=context, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        executor = LeanExecutor(context=context)
        nodes: list[Node] = []
        processes: list[NodeProcess] = []
        exit_codes: dict[str, int] = {}
        error = None
        start_error: HydroError | None = None
        monitor = Monitor(self.names, self.rate, self.steps, self.opts.mode == "lockstep",
                          measure="plant" in self.opts.nodes, expect_truth=self.expect_truth,
                          handoff=self.opts.in_process and self._handoff(), context=context)
        executor.add_node(monitor)
        wall0 = time.perf_counter()
        try:
            if self.opts.in_process:
                nodes = self._make_nodes(context)
                prepare_loop(nodes)
                for node in nodes:
                    executor.add_node(node)
            else:
                processes = self._start(self.opts.out / "logs" if self.opts.out else None)
            self._loop(executor, monitor, processes, nodes)
            wall = time.perf_counter() - wall0
        except (NodeStartError, ConfigError) as exc:  # bad input: reported as such, after the clean-up
            start_error = exc
            error = str(exc)
            wall = time.perf_counter() - wall0
        except (HydroError, KeyboardInterrupt) as exc:
            error = "interrupted" if isinstance(exc, KeyboardInterrupt) else str(exc)
            wall = time.perf_counter() - wall0
        finally:
            if processes:
                exit_codes = stop_all(processes)
                for p in processes:
                    if exit_codes[p.launch.name] != 0 and start_error is None:
                        self.log(f"{p.launch.name} exited with {exit_codes[p.launch.name]}:\n{p.tail()}")
            for node in nodes:
                executor.remove_node(node)
                node.destroy_node()
            executor.remove_node(monitor)
            result = self._result(monitor, exit_codes, error, wall)
            monitor.destroy_node()
            executor.shutdown()
            rclpy.try_shutdown(context=context)
        if start_error is not None:
            raise start_error
        return result

    def _handoff(self) -> bool:
        """Whether the plant hands its samples over (``loop_handoff``, set by the plan in realtime)."""
        return any(launch.name == "plant" and bool(launch.params.get("loop_handoff")) for launch in self.launches)

    def _make_nodes(self, context: Context) -> list[Node]:
        """The three nodes in this process (the in-process stack and its test)."""
        from hydro_controller.controller_node import ControllerNode
        from hydro_plant.plant_node import PlantNode
        from hydro_trajectory.trajectory_node import TrajectoryNode

        classes = {"plant": PlantNode, "trajectory": TrajectoryNode, "controller": ControllerNode}
        nodes: list[Node] = []
        for launch in self.launches:
            if launch.name not in classes:
                raise StackError(f"{launch.name} cannot run in-process")
            nodes.append(classes[launch.name](context=context, parameter_overrides=launch.overrides()))
        return nodes

    def _start(self, log_dir: Path | None) -> list[NodeProcess]:
        if log_dir is None:
            log_dir = Path(tempfile.mkdtemp(prefix="hydro-stack-logs-"))
        log_dir.mkdir(parents=True, exist_ok=True)
        env = stack_environment()
        processes = []
        for launch in self.launches:
            processes.append(NodeProcess(launch, self.opts.config, log_dir, env))
            self.log(f"started {launch.name} (pid {processes[-1].pid})")
        return processes

    def _check(self, processes: Sequence[NodeProcess], nodes: Sequence[Node]) -> None:
        for p in processes:
            code = p.poll()
            if code == 2 and (line := p.start_error()):
                raise NodeStartError(line)
            if code is not None:
                raise StackError(f"{p.launch.name} (pid {p.pid}) exited with {code} during the run:\n{p.tail()}")
        for node in nodes:
            failure = getattr(node, "failure", None)
            if failure:
                raise StackError(f"{node.get_name()} failed: {failure}")

    def _loop(self, executor: LeanExecutor, monitor: Monitor, processes: Sequence[NodeProcess],
              nodes: Sequence[Node]) -> None:
        opts = self.opts

        def spin(timeout: float) -> None:
            executor.spin_once(timeout_sec=timeout)

        deadline = time.monotonic() + opts.startup_timeout
        self._bring_up(spin, monitor, processes, nodes, deadline)
        while not monitor.connected():
            self._check(processes, nodes)
            if time.monotonic() > deadline:
                raise StackError(f"the nodes did not connect within {opts.startup_timeout} s")
            spin(0.05)
        self.log(f"graph connected: {', '.join(NODE_NAMES)}; running {opts.duration} s "
                 f"({self.steps} steps, {opts.mode}, {self.controller_name})")
        started = time.perf_counter()
        last_progress, last_count, last_change = -1, -1, time.monotonic()
        while not monitor.complete():
            spin(0.05)
            if processes:  # not in the loop: take the messages in batches (fewer wake-ups, less CPU)
                time.sleep(MONITOR_BATCH)
            self._check(processes, nodes)
            count = monitor.progress()
            if count != last_count:
                last_count, last_change = count, time.monotonic()
            elif time.monotonic() - last_change > opts.stall_timeout:
                raise StackError(f"no new joint_states sample for {opts.stall_timeout} s at sample {count}")
            tenth = 10 * count // self.steps
            if tenth > last_progress and count:
                last_progress = tenth
                wall = time.perf_counter() - started
                sim = count / self.rate
                self.log(f"{100 * count // self.steps:3d} %  t = {sim:6.2f} s  ({sim / wall:5.2f}x real time)")
        if opts.bag is not None:
            self._wait_for_recorder(spin, monitor, processes, nodes)
        # the plant's and controller's last status (published when the plant finishes / every second)
        seen = dict(monitor.statuses.counts)
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and any(
                monitor.statuses.counts.get(n, 0) <= seen.get(n, 0) for n in ("plant", "controller")):
            spin(0.05)
            self._check(processes, nodes)

    def _bring_up(self, spin: Callable[[float], None], monitor: Monitor, processes: Sequence[NodeProcess],
                  nodes: Sequence[Node], deadline: float) -> None:
        """Configure every managed node, then activate them in :data:`MANAGED_NODES` order, through
        their standard lifecycle services (the same calls a lifecycle manager makes)."""
        names = [name for name in MANAGED_NODES if any(launch.name == name for launch in self.launches)]
        clients = [LifecycleClient(monitor, name) for name in names]

        def spin_checked(timeout: float) -> None:
            spin(timeout)
            # a node that exited (a bad parameter) ends the wait with its own reason; its services may
            # linger in the graph, or be another process's of the same name
            self._check(processes, nodes)

        try:
            while not all(c.ready() for c in clients):
                self._check(processes, nodes)
                if time.monotonic() > deadline:
                    missing = [c.target for c in clients if not c.ready()]
                    raise StackError(f"the lifecycle services of {', '.join(missing)} did not appear within "
                                     f"{self.opts.startup_timeout} s")
                spin(0.05)
            for transition, order in (("configure", clients), ("activate", clients)):
                for client in order:
                    client.change_state(transition, spin_checked, timeout=max(1.0, deadline - time.monotonic()))
                    self._check(processes, nodes)
            self.log(f"configured and activated {', '.join(names)}")
        finally:
            for client in clients:
                client.destroy(monitor)

    def _wait_for_recorder(self, spin: Callable[[float], None], monitor: Monitor,
                           processes: Sequence[NodeProcess], nodes: Sequence[Node]) -> None:
        """Hold the nodes up until the recorder has written every sample the plant published.

        Stopping a publisher drops what its writer still holds for a slower subscriber, so the
        run ends only when the recorder has caught up on every per-sample topic. If it stops
        progressing for ``stall_timeout`` s, the run fails with :class:`StackError` naming what the
        bag lacks: a bag that silently misses samples is worse than none.
        """
        want = published_samples(monitor)
        topics = (JOINT_STATES, ACTUATOR_PRESSURES, *((CLOCK,) if monitor.lockstep else ()))

        def got(topic: str) -> int:
            name = topic.lstrip("/")
            return max(monitor.recorded.get(name, 0), monitor.recorded.get("/" + name, 0))

        last: tuple[int, ...] = ()
        last_change = time.monotonic()
        while (counts := tuple(got(t) for t in topics)) and min(counts) < want:
            if counts != last:
                last, last_change = counts, time.monotonic()
            elif time.monotonic() - last_change > self.opts.stall_timeout:
                lost = ", ".join(f"{want - n} of {want} {t}" for t, n in zip(topics, counts, strict=True) if n < want)
                raise StackError(f"the recorder lost messages: {lost} are not in the bag {self.opts.bag}")
            spin(0.05)
            self._check(processes, nodes)

    def _score_on_the_trajectory(self, t: np.ndarray, series: dict[str, np.ndarray], have: np.ndarray) -> float:
        """The largest difference [rad] between the reference received and the params file's trajectory at
        each sample's time. Beyond :data:`REFERENCE_TOLERANCE_RAD` (a reference shifted in time or
        space, e.g. a trajectory on another run's origin) the series are replaced by the trajectory, so
        the metrics score the arm against the reference the plant's run defines, with a warning."""
        if not have.any():
            return 0.0
        expected = self.trajectory.samples(t)
        off = float(np.abs(series["reference"][have] - expected[0][have]).max())
        if off > REFERENCE_TOLERANCE_RAD:
            print(f"hydro-stack: warning: the reference received is up to {off:.3g} rad off the trajectory at the "
                  "plant's time (a trajectory node on another params file or run?); the metrics score the arm "
                  "against the trajectory at the plant's time", file=sys.stderr, flush=True)
            series["received_reference"] = series["reference"]  # what the controller followed, for the record
            for row, key in enumerate(("reference", "reference_velocity", "reference_acceleration")):
                series[key] = expected[row]
        return off

    def _result(self, monitor: Monitor, exit_codes: dict[str, int], error: str | None, wall: float) -> StackResult:
        t = np.arange(self.steps) * (1.0 / self.rate)
        series, have_state = monitor.scored_series()
        valid = have_state & monitor.have_reference
        off = self._score_on_the_trajectory(t, series, monitor.have_reference)
        arrivals = monitor.arrival[monitor.have_state]
        span = float(arrivals.max() - arrivals.min()) if arrivals.size > 1 else float("nan")
        run = {
            "mode": self.opts.mode, "controller": self.controller_name, "duration_s": self.opts.duration,
            "steps": self.steps, "samples_received": int(monitor.have_state.sum()),
            "references_received": int(monitor.have_reference.sum()), "samples_valid": int(valid.sum()),
            "duplicate_samples": monitor.duplicates, "resent_samples": monitor.resent,
            "malformed_messages": monitor.malformed,
            "foreign_messages": monitor.foreign, "sources_checked": monitor.sources.checked,
            "wall_time_s": wall, "steps_per_wall_second": (arrivals.size - 1) / span if span > 0 else float("nan"),
            "exit_codes": exit_codes, "in_process": self.opts.in_process, "error": error,
            "domain_id": os.environ.get("ROS_DOMAIN_ID", "0"),
            "nodes": list(self.opts.nodes), "measured": monitor.measure,
            "diagnostics": monitor.statuses.values, "diagnostic_messages": monitor.statuses.messages,
            "samples_published": published_samples(monitor),
            "reference_off_trajectory_rad": off,
            # the real-time set-up each loop node put in force (hydro_ros.realtime)
            "scheduler": {name: monitor.statuses.of(name).get("scheduler") for name in LOOP_NODES},
        }
        return StackResult(self.controller_name, self.opts.mode, self.names, t, series, valid,
                           exit_codes, run)


def run_stack(opts: StackOptions) -> StackResult:
    """Run the stack as ``opts`` says, write ``opts.out`` if given, and return the result."""
    result = StackRun(opts).run()
    if opts.out is not None:
        result.save(opts.out)
    return result


def _interrupt(_signum: int, _frame: object) -> None:
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="hydro-stack", description=__doc__.splitlines()[0])
    parser.add_argument("--config", required=True, type=Path, help="ROS 2 params file (e.g. config/wrist_3dof.yaml)")
    parser.add_argument("--controller", choices=CONTROLLER_TYPES, default=None,
                        help="overrides the params file's controller_type")
    parser.add_argument("--mode", choices=MODES, default="lockstep", help="lockstep (default) or realtime")
    parser.add_argument("--duration", type=float, default=40.0, help="simulated seconds (default 40)")
    parser.add_argument("--out", required=True, type=Path, help="output folder: metrics.json, timeseries.npz, "
                        "run.json, logs/")
    parser.add_argument("--bag", type=Path, default=None, help="also record every topic into this bag folder "
                        f"(needs {RECORDER_MODULE})")
    parser.add_argument("--in-process", action="store_true", help="the three nodes in this process, one executor")
    parser.add_argument("--fifo-priority", type=int, default=DEFAULT_FIFO_PRIORITY, metavar="N",
                        help="realtime: the nodes' thread_priority: SCHED_FIFO at N with mlockall and "
                        "cpu_dma_latency 0 (1-99; where not permitted they warn and run on the default scheduler); "
                        "0 (the default, docs/realtime.md): the default scheduler, the loop at niceness -5")
    parser.add_argument("--startup-timeout", type=float, default=60.0, help="seconds for the graph to connect")
    parser.add_argument("--stall-timeout", type=float, default=30.0, help="seconds without a new sample = failure")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")
    parser.add_argument("--nodes", default=",".join(NODE_NAMES), metavar="LIST",
                        help="start only these nodes (comma-separated, e.g. plant, or trajectory,controller; the "
                        "others run elsewhere, e.g. on another machine); the one with the plant measures the run")
    args = parser.parse_args(argv)
    try:
        nodes = parse_nodes(args.nodes)
    except ValueError as exc:
        parser.error(str(exc))
    if not 0 <= args.fifo_priority <= 99:
        parser.error(f"--fifo-priority {args.fifo_priority}: expected 0-99")
    for flag, value in (("--duration", args.duration), ("--startup-timeout", args.startup_timeout),
                        ("--stall-timeout", args.stall_timeout)):
        if not (math.isfinite(value) and 0.0 < value <= MAX_SECONDS):
            parser.error(f"{flag} {value}: expected seconds in (0, {MAX_SECONDS:g}]")
    if args.out.exists() and not args.out.is_dir():
        parser.error(f"--out {args.out}: is a file, not a folder")
    if args.bag is not None and args.in_process:
        parser.error("--bag runs the recorder as a process; it does not combine with --in-process")
    opts = StackOptions(config=args.config, controller=args.controller, mode=args.mode, duration=args.duration,
                        out=args.out, bag=args.bag, in_process=args.in_process, fifo_priority=args.fifo_priority,
                        startup_timeout=args.startup_timeout, stall_timeout=args.stall_timeout,
                        progress=not args.quiet, nodes=nodes)
    # stop as after a Ctrl-C: the nodes, then the recorder. SIGINT too: started in the background by a
    # shell without job control (`hydro-stack ... &`), it inherits SIGINT ignored, and `kill -INT` would not stop it
    for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(signum, _interrupt)
    # the monitor's readers keep nothing of a taken message (the nodes and the recorder see to theirs);
    # here, before this process's first participant: Fast DDS reads its profiles once per process, and
    # RMW_FASTRTPS_USE_QOS_FROM_XML without them loaded would give its library defaults. Localhost
    # discovery by default, set first: the profiles' transports follow it (hydro_ros.middleware)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    bound_received_memory()
    try:
        check_domain_id()
        result = run_stack(opts)
    except HydroError as exc:
        print(f"hydro-stack: {exc}", file=sys.stderr)
        return 2
    if result.run["samples_valid"]:
        print(format_table([result.metrics()]))
    if result.run["measured"]:
        print(f"wrote {args.out / 'metrics.json'}, timeseries.npz and run.json")
    else:
        print(f"wrote {args.out / 'run.json'} (the hydro-stack running the plant measures the run)")
    if (lost := monitor_loss_warning(result.run)) is not None:
        print(f"hydro-stack: warning: {lost}", file=sys.stderr)
    for topic, senders in (result.run.get("foreign_messages") or {}).items():
        print(f"hydro-stack: warning: ignored {sum(senders.values())} {topic} messages not from its publisher "
              f"node: {senders}", file=sys.stderr)
    if not result.ok:
        failed = {name: code for name, code in result.exit_codes.items() if code != 0}
        print(f"hydro-stack: run failed: {result.run.get('error') or ''} {failed or ''}".rstrip(), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
