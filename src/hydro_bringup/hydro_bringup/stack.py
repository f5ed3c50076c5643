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
import contextlib
import importlib.util
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.context import Context
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory

from hydro_analysis.metrics import format_table, tracking_metrics, write_metrics
from hydro_bringup.spawn import wrap
from hydro_common.errors import ConfigError, HydroError, MessageError, StackError
from hydro_common.params import check_joint_names, check_value
from hydro_common.params_file import node_params, read_params_file
from hydro_controller.params import CONTROLLER_TYPES, controller_specs
from hydro_controller.setup_check import setup_warnings
from hydro_model.common import LOOP_SPECS
from hydro_model.trajectories import REFERENCE_SPECS, trajectory_from_params
from hydro_plant.plant import plant_specs
from hydro_plant.sensors import sensors_ideal
from hydro_ros.cdr import JointStateCodec, ReferenceCodec
from hydro_ros.executor import LeanExecutor
from hydro_ros.lifecycle import LifecycleClient
from hydro_ros.middleware import DeadParticipantIds, bound_received_memory, check_domain_id
from hydro_ros.msgs import (
    ACTUATOR_PRESSURES,
    CLOCK,
    DIAGNOSTICS,
    JOINT_STATES,
    REFERENCE,
    TRUE_JOINT_STATES,
    SampleGrid,
)
from hydro_ros.node import DIAGNOSTICS_QOS, STATE_DEPTH, keep_all, qos
from hydro_ros.source import PublisherCheck, SourceFilter, attach
from hydro_ros.topics import CONTRACT_TOPICS

MODES = ("lockstep", "realtime")
NODE_NAMES = ("plant", "trajectory", "controller")
#: The managed (lifecycle) nodes, in the order they are activated: the controller answers the plant's
#: first sample, so it is active before the plant starts publishing.
MANAGED_NODES = ("controller", "plant")
MONITOR_NAME = "stack_monitor"
#: Every topic of docs/interfaces.md (what ``--bag`` records).
RECORDER_STATUS = "/recorder/status"
RECORDED_TOPICS = tuple(CONTRACT_TOPICS)
RECORDER_MODULE = "hydro_bag.recorder_node"
#: Niceness in realtime, where 2 cores are shared: the plant and the controller (the loop) first, the
#: trajectory (points 0.2 s ahead) as usual, this monitor last.
#: The longest ``--duration`` and timeouts [s]: a week (a float beyond it is a typo, not a run).
MAX_SECONDS = 7 * 24 * 3600.0
#: ``--fifo-priority`` by default: the default scheduler. SCHED_FIFO (controller_manager's 50) waits for the
#: loop's CPU per period to fit the kernel's real-time budget (docs/realtime.md, "Real-time scheduling").
DEFAULT_FIFO_PRIORITY = 0
#: The nodes on the sample-to-command chain: their threads get the real-time set-up (``thread_priority``).
LOOP_NODES = ("plant", "controller")
REALTIME_NICE = {"plant": -5, "controller": -5, "trajectory": 0, "recorder": 0}
MONITOR_NICE = 5
#: Seconds the monitor lets messages queue between takes (it keeps 5000 per topic).
MONITOR_BATCH = 0.01


@dataclass(frozen=True)
class NodeLaunch:
    """One node process: its graph name, the module whose ``main()`` runs it, its ``-p`` parameters."""

    name: str
    module: str
    params: dict[str, Any] = field(default_factory=dict)
    params_file: bool = True
    nice: int | None = None  # absolute niceness of the process (None: inherited); ignored if not allowed
    cpus: tuple[int, ...] = ()  # the CPUs the process may run on (empty: any)

    def command(self, config: Path) -> list[str]:
        """The command line, with the venv's python (the one running ``hydro-stack``).

        Parameters are given as ``-p node:name:=value``: rcl treats a plain ``-p name:=value`` as a
        ``/**`` value, and the node's own section of the params file would win over it.
        """
        cmd = [sys.executable, "-m", self.module, "--ros-args"]
        if self.params_file:
            cmd += ["--params-file", str(config)]
        for key, value in self.params.items():
            # node-qualified: a plain ``-p`` is a ``/**`` value, which the file's node section overrides
            cmd += ["-p", f"{self.name}:{key}:={ros_arg(value)}"]
        return cmd

    def overrides(self) -> list[Parameter]:
        """The ``-p`` parameters as rclpy overrides (for the in-process stack)."""
        return [Parameter(key, value=list(v) if isinstance(v, tuple) else v) for key, v in self.params.items()]


def ros_arg(value: Any) -> str:
    """A ``-p name:=value`` value as rcl reads it (YAML): strings quoted, floats with a decimal point."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (list, tuple, str)):
        return json.dumps(list(value) if isinstance(value, tuple) else value)
    return str(value)


@dataclass
class StackOptions:
    """What ``hydro-stack`` was asked to run."""

    config: Path
    controller: str | None = None
    mode: str = "lockstep"
    duration: float = 40.0
    out: Path | None = None
    bag: Path | None = None
    in_process: bool = False
    #: realtime: the plant's and the controller's ``thread_priority`` (SCHED_FIFO, hydro_ros.realtime); 0: none
    fifo_priority: int = DEFAULT_FIFO_PRIORITY
    startup_timeout: float = 60.0
    stall_timeout: float = 30.0
    progress: bool = True
    #: the nodes this hydro-stack starts (the others run elsewhere: another hydro-stack, another host)
    nodes: tuple[str, ...] = NODE_NAMES
    #: realtime: the loop first (the plant and controller processes, or the in-process stack, at
    #: REALTIME_NICE, this monitor at MONITOR_NICE; where allowed); False keeps the inherited niceness
    loop_nice: bool = True
    #: CPUs by node name (separate processes; benchmarks/bench_ros.py's A/B runs)
    affinity: dict[str, tuple[int, ...]] = field(default_factory=dict)
    #: more parameters by node name, over the plan's (benchmarks/bench_ros.py's A/B runs)
    params: dict[str, dict[str, Any]] = field(default_factory=dict)


def plan(opts: StackOptions) -> list[NodeLaunch]:
    """The node processes of a run, with the start barriers sized to the subscribers that will exist.

    The plant publishes its first sample once ``joint_states`` has the controller, this monitor, the
    trajectory (realtime: it takes its time origin from the first sample) and the recorder matched
    (and ``actuator_pressures``, ``/clock`` theirs); the trajectory publishes its first points once
    ``reference`` has the controller, the monitor and the recorder; the controller sends its first
    command once ``valve_command`` has the plant and the recorder (and ``controller/signals`` the
    recorder). So a recorder misses nothing. Adding a node is adding a :class:`NodeLaunch`.
    """
    lockstep = opts.mode == "lockstep"
    recorder = opts.bag is not None
    sim = {"use_sim_time": lockstep}
    joint_states_subscribers = 2 + (0 if lockstep else 1) + recorder
    # a controller with valve_states.use waits for each sample's valve_states: the plant must too
    valve_reader = bool(node_params(read_params_file(opts.config), "controller").get("valve_states.use", False))
    # the plant is the clock source: it stamps with sample times and needs no /clock subscription
    plant = NodeLaunch("plant", "hydro_plant.plant_node", {
        "autostart": False, "mode": opts.mode, "duration": float(opts.duration),
        "start.joint_states_subscribers": joint_states_subscribers,
        "start.actuator_pressures_subscribers": 1 + recorder, "start.command_publishers": 1,
        # plant/true_joint_states exists with non-ideal sensors only; the plant ignores this count otherwise
        "start.true_joint_states_subscribers": 1 + recorder,
        "start.valve_states_subscribers": int(recorder) + valve_reader,
        "start.clock_subscribers": 2 + recorder if lockstep else 0})  # trajectory, controller, recorder
    # realtime does not wait for the reference subscribers: the plant is already running, and the
    # controller and this monitor read transient-local history (a volatile recorder still needs the wait)
    reference_subscribers = 2 + recorder if lockstep or recorder else 0
    trajectory = NodeLaunch("trajectory", "hydro_trajectory.trajectory_node",
                            {**sim, "start.reference_subscribers": reference_subscribers})
    controller = NodeLaunch("controller", "hydro_controller.controller_node", {
        **sim, "autostart": False, "start.command_subscribers": 1 + recorder,
        "start.signals_subscribers": int(recorder),
        **({"controller_type": opts.controller} if opts.controller else {})})
    launches = [plant, trajectory, controller]
    if not lockstep:  # on 2 cores the loop's two nodes get the CPU first, the monitor (this process) last
        launches = [NodeLaunch(**{**launch.__dict__, "nice": REALTIME_NICE[launch.name] if opts.loop_nice else None,
                                  "params": {**launch.params, **thread_priority(launch.name, opts.fifo_priority)}})
                    for launch in launches]
    launches = [NodeLaunch(**{**launch.__dict__, "params": {**launch.params, **opts.params.get(launch.name, {})},
                              "cpus": opts.affinity.get(launch.name, ())}) for launch in launches]
    # a subset (--nodes): the barriers stay those of the whole stack, whose other nodes run elsewhere
    launches = [launch for launch in launches if launch.name in opts.nodes]
    if opts.bag is not None:
        recorder_node = recorder_launch(opts.bag, lockstep)
        if not lockstep:
            recorder_node = NodeLaunch(**{**recorder_node.__dict__, "nice": REALTIME_NICE["recorder"]})
        launches.append(recorder_node)
    return launches


def thread_priority(node: str, fifo_priority: int) -> dict[str, int]:
    """The ``thread_priority`` parameter of ``node`` for ``--fifo-priority``: the loop's nodes and the
    trajectory at it (a trajectory below a busy SCHED_FIFO loop starves, and its points come late)."""
    return {"thread_priority": fifo_priority} if node in (*LOOP_NODES, "trajectory") else {}


def parse_nodes(text: str) -> tuple[str, ...]:
    """``--nodes plant`` or ``--nodes trajectory,controller``: a non-empty subset of the stack's nodes."""
    names = tuple(dict.fromkeys(n.strip() for n in text.split(",") if n.strip()))
    unknown = [n for n in names if n not in NODE_NAMES]
    if not names or unknown:
        raise ValueError(f"--nodes {text!r}: expected a comma-separated subset of {', '.join(NODE_NAMES)}")
    return names


def recorder_available() -> bool:
    """True if ``hydro_bag.recorder_node`` is installed."""
    return importlib.util.find_spec(RECORDER_MODULE) is not None


def recorder_launch(bag: Path, use_sim_time: bool) -> NodeLaunch:
    """The recorder process of ``--bag`` (raises :class:`StackError` if the module is not installed)."""
    if not recorder_available():
        raise StackError(f"--bag needs the recorder node ({RECORDER_MODULE}), which is not installed")
    return NodeLaunch("recorder", RECORDER_MODULE,
                      {"use_sim_time": use_sim_time, "bag": str(bag), "topics": list(RECORDED_TOPICS),
                       "status_period": 0.2},
                      params_file=False)


def loop_params(config: Path, plant: dict[str, Any]) -> tuple[list[str], float]:
    """``joint_names`` and ``control_rate_hz`` of the plant's section, checked as the nodes check them.

    Raises :class:`ConfigError` naming the file and the key, before any process starts (the nodes
    check every other key themselves and exit with 2 and one line, which :class:`StackRun` passes on).
    """
    specs = (*plant_specs(), *controller_specs(), *REFERENCE_SPECS)
    try:
        check_joint_names(specs, plant)
        rate = check_value(LOOP_SPECS[1], plant["control_rate_hz"], None) if "control_rate_hz" in plant else None
    except ConfigError as exc:
        raise ConfigError(f"{config}: {exc.key}", exc.message) from exc
    if rate is None:
        raise ConfigError(f"{config}: control_rate_hz", f"missing required parameter: {LOOP_SPECS[1].doc()}")
    return [str(n) for n in plant["joint_names"]], float(rate)


def published_samples(monitor: Monitor) -> int:
    """Samples the plant published: its last status's count, or what the monitor received if more."""
    try:
        said = int(monitor.diagnostics.get("plant", {}).get("samples", "0"))
    except ValueError:
        said = 0
    return max(said, int(monitor.have_state.sum()))


class NodeStartError(StackError):
    """A node refused to start (exit code 2: a bad parameter); the message is its one line."""


# -- the monitor -------------------------------------------------------------------------------
class Monitor(Node):
    """Collects the run from the messages: every ``joint_states`` and ``reference`` sample, by stamp.

    With non-ideal sensors (``expect_truth``) the plant publishes its true state on
    ``plant/true_joint_states`` as well: the series ``position``, ``velocity``, ``effort`` are then
    the truth (what the metrics score) and ``measured_*`` what ``joint_states`` carried.
    """

    def __init__(self, names: Sequence[str], rate_hz: float, steps: int, lockstep: bool, measure: bool = True,
                 expect_truth: bool = False, **kwargs: Any) -> None:
        super().__init__(MONITOR_NAME, **kwargs)
        #: False where the plant runs on another host: this monitor then only follows the plant's
        #: status, and the barriers count the one monitor that measures (the plant's host's)
        self.measure = measure
        self.plant_seen = False  # not measuring: the plant node was in the graph (complete())
        self.names = list(names)
        self.rate_hz = rate_hz
        self.steps = steps
        self.lockstep = lockstep
        self.grid: SampleGrid | None = SampleGrid(rate_hz) if lockstep else None
        n = len(names)
        self.series = {key: np.full((steps, n), np.nan) for key in (
            "position", "velocity", "effort", "reference", "reference_velocity", "reference_acceleration")}
        self.have_state = np.zeros(steps, dtype=bool)
        self.expect_truth = expect_truth
        self.truth = {key: np.full((steps, n), np.nan) for key in ("position", "velocity", "effort")}
        self.have_truth = np.zeros(steps, dtype=bool)
        self._early_truth: list[bytes] = []
        self.have_reference = np.zeros(steps, dtype=bool)
        self.arrival = np.full(steps, np.nan)  # perf_counter() at reception of each joint_states sample
        self.duplicates = 0  # a second sample of a stamp, with other values
        self.resent = 0  # a second sample of a stamp, the same (a lockstep plant sent it again)
        self.malformed = 0
        self.last_index = -1
        self._early_refs: list[bytes] = []
        self.diagnostics: dict[str, dict[str, str]] = {}
        self.diagnostic_messages: dict[str, str] = {}
        self.diagnostic_count: dict[str, int] = {}
        self._js_codec = JointStateCodec(self.names)
        self._ref_codec = ReferenceCodec(self.names)
        self.js_sub = self.ref_sub = self.truth_sub = None
        #: per topic, the publisher checks (hydro_ros.source): samples only from the plant, points only from
        #: the trajectory; what others sent is counted in ``foreign`` and never stored
        self.checks: dict[str, PublisherCheck] = {}
        self._filters: list[SourceFilter] = []
        self.sources_checked = True
        if measure:
            # lockstep: keep-all, as the plant's writers, so a monitor that falls behind loses nothing;
            # realtime: the nodes' depth (a reader 5000 deep kept 86 MB of an 8 MiB flood, one 100 deep
            # nothing, and lost no sample of a run)
            state_qos = keep_all(qos(5000)) if lockstep else qos(STATE_DEPTH)
            self.js_sub = self._sourced(JointState, JOINT_STATES, self._on_state, state_qos, "plant")
            self.ref_sub = self._sourced(JointTrajectory, REFERENCE, self._on_reference,
                                         keep_all(qos(5000, transient_local=True)) if lockstep
                                         else qos(STATE_DEPTH, transient_local=True), "trajectory")
            if expect_truth:
                self.truth_sub = self._sourced(JointState, TRUE_JOINT_STATES, self._on_truth, state_qos, "plant")
        self.create_subscription(DiagnosticArray, DIAGNOSTICS, self._on_diagnostics, DIAGNOSTICS_QOS)
        #: messages written per topic, from the recorder's latest ``/recorder/status`` (empty: none seen)
        self.recorded: dict[str, int] = {}
        self.create_subscription(String, RECORDER_STATUS, self._on_recorder_status,
                                 QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                            durability=DurabilityPolicy.TRANSIENT_LOCAL))

    def _sourced(self, msg_type: Any, topic: str, handle: Callable[[bytes], None], profile: QoSProfile,
                 sender: str) -> Any:
        """A raw subscription whose messages are handled only if ``sender`` (a node name) published them."""
        source = SourceFilter(self, topic, (sender,), handle)
        self.checks[topic] = source.check
        self._filters.append(source)
        callback: Any = source  # two parameters: rclpy would pass its MessageInfo, the executor the GID
        sub = self.create_subscription(msg_type, topic, callback, profile, raw=True)
        self.sources_checked = attach(sub) and self.sources_checked
        return sub

    def release_held(self) -> None:
        """Handle or refuse the messages held while their sender was not named yet, as far as it is now."""
        for source in self._filters:
            source.release_held()

    @property
    def foreign(self) -> dict[str, dict[str, int]]:
        """Messages refused per topic and sender (a node other than the topic's publisher)."""
        return {topic: dict(check.strangers) for topic, check in self.checks.items() if check.strangers}

    def _on_recorder_status(self, msg: String) -> None:
        try:
            self.recorded = {str(k): int(v) for k, v in json.loads(msg.data).get("counts", {}).items()}
        except (ValueError, TypeError, AttributeError):
            self.malformed += 1

    def _index(self, stamp: int) -> int | None:
        assert self.grid is not None
        try:
            k = self.grid.index(stamp)
        except MessageError:
            self.malformed += 1
            return None
        return k if k < self.steps else None

    def _on_state(self, msg: bytes) -> None:
        try:
            stamp, q, v, tau = self._js_codec.decode(msg)
        except MessageError:
            self.malformed += 1
            return
        if self.grid is None:  # realtime: the plant's grid starts at its first sample
            self.grid = SampleGrid(self.rate_hz, stamp)
            early, self._early_refs = self._early_refs, []
            for ref in early:
                self._on_reference(ref)
            early, self._early_truth = self._early_truth, []
            for truth in early:
                self._on_truth(truth)
        k = self._index(stamp)
        if k is None:
            return
        if self.have_state[k]:
            pos, vel, eff = self.series["position"][k], self.series["velocity"][k], self.series["effort"][k]
            if all(np.array_equal(a, b, equal_nan=True) for a, b in ((pos, q), (vel, v), (eff, tau))):
                self.resent += 1
            else:
                self.duplicates += 1
            return
        self.arrival[k] = time.perf_counter()
        self.series["position"][k], self.series["velocity"][k], self.series["effort"][k] = q, v, tau
        self.have_state[k] = True
        self.last_index = max(self.last_index, k)

    def _on_truth(self, msg: bytes) -> None:
        if self.grid is None:
            self._early_truth.append(msg)
            return
        try:
            stamp, q, v, tau = self._js_codec.decode(msg)
        except MessageError:
            self.malformed += 1
            return
        k = self._index(stamp)
        if k is None or self.have_truth[k]:
            return
        self.truth["position"][k], self.truth["velocity"][k], self.truth["effort"][k] = q, v, tau
        self.have_truth[k] = True

    def scored_series(self) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """The run's series (the truth in ``position``, ``velocity``, ``effort`` when the plant
        published it, ``measured_*`` the sensors' readings) and the samples that carry the state."""
        if not self.expect_truth:
            return dict(self.series), self.have_state
        series = {key: value for key, value in self.series.items() if key not in self.truth}
        for key, value in self.truth.items():
            series[key] = value
            series[f"measured_{key}"] = self.series[key]
        return series, self.have_state & self.have_truth

    def _on_reference(self, msg: bytes) -> None:
        if self.grid is None:
            self._early_refs.append(msg)
            return
        try:
            stamp, x, xd, xdd, _ = self._ref_codec.decode(msg)
        except MessageError:
            self.malformed += 1
            return
        k = self._index(stamp)
        if k is None or self.have_reference[k]:
            return
        self.series["reference"][k], self.series["reference_velocity"][k] = x, xd
        self.series["reference_acceleration"][k] = xdd
        self.have_reference[k] = True

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            node = status.hardware_id or status.name
            self.diagnostics[node] = {kv.key: kv.value for kv in status.values}
            self.diagnostic_messages[node] = status.message
            self.diagnostic_count[node] = self.diagnostic_count.get(node, 0) + 1

    def connected(self) -> bool:
        """The nodes are in the graph and their publishers matched our subscriptions."""
        names = {name for name, _ in self.get_node_names_and_namespaces()}
        if not all(n in names for n in NODE_NAMES):
            return False
        return self.js_sub is None or self.ref_sub is None or (
            self.js_sub.get_publisher_count() >= 1 and self.ref_sub.get_publisher_count() >= 1
            and (self.truth_sub is None or self.truth_sub.get_publisher_count() >= 1))

    def plant_finished(self) -> bool:
        return self.diagnostics.get("plant", {}).get("state") == "finished"

    def progress(self) -> int:
        """Samples so far: received here, or (not measuring) as the plant's status counts them."""
        if self.measure:
            self.release_held()
            return int(self.have_state.sum())
        try:
            return int(self.diagnostics.get("plant", {}).get("samples", "0"))
        except ValueError:
            return 0

    def complete(self) -> bool:
        """Every sample of the run and its reference arrived (realtime: the last sample arrived).

        Not measuring: the plant said it finished, or it left the graph after it had been in it (its
        final status can be missed: /diagnostics is volatile, and over a network link a subscription
        made here may match the remote plant's writer only after the run is over; the run is measured,
        and a failure reported, by the stack on the plant's host)."""
        if not self.measure:
            if self.plant_finished():
                return True
            plant_in_graph = any(name == "plant" for name, _ in self.get_node_names_and_namespaces())
            self.plant_seen = self.plant_seen or plant_in_graph
            return self.plant_seen and not plant_in_graph
        if self.lockstep:
            return bool(self.have_state.all() and self.have_reference.all()
                        and (not self.expect_truth or self.have_truth.all()))
        return self.last_index >= self.steps - 1 or self.diagnostics.get("plant", {}).get("state") == "finished"


# -- processes ---------------------------------------------------------------------------------
class NodeProcess:
    """A node process with its log file; stopped by PID only."""

    def __init__(self, launch: NodeLaunch, config: Path, log_dir: Path, env: dict[str, str]) -> None:
        self.launch = launch
        self.log_path = log_dir / f"{launch.name}.log"
        self._log: TextIO = self.log_path.open("w")
        # its own session: a Ctrl-C in the terminal reaches hydro-stack only, which stops the nodes
        # in order (the recorder last); the wrapper ties the child to our life and sets its
        # scheduling before exec, where a preexec_fn would run in a fork of our threaded process
        command = wrap(launch.command(config), os.getpid(), launch.nice, cpus=launch.cpus)
        self.proc = subprocess.Popen(command, stdout=self._log, stderr=subprocess.STDOUT, env=env,
                                     stdin=subprocess.DEVNULL, start_new_session=True)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def poll(self) -> int | None:
        return self.proc.poll()

    def interrupt(self) -> None:
        if self.proc.poll() is None:
            if self.launch.params.get("thread_priority", 0) > 0:
                normal_scheduling(self.pid)  # a FIFO thread spinning at shutdown could starve the others
            self.proc.send_signal(signal.SIGINT)

    def wait(self, grace: float) -> int:
        """Wait for the exit after :meth:`interrupt`; SIGKILL after ``grace`` seconds."""
        try:
            code = self.proc.wait(timeout=grace)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(OSError):
                self.proc.send_signal(signal.SIGUSR1)  # the node prints its threads' stacks to its log
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.proc.wait(timeout=1.0)
            self.proc.kill()
            code = self.proc.wait()
        self._log.close()
        return code

    def start_error(self) -> str | None:
        """The node's ``cannot start`` line (what a node that exited with 2 printed), if any."""
        if not self._log.closed:
            self._log.flush()
        try:
            text = self.log_path.read_text(errors="replace")
        except OSError:
            return None
        return next((line.strip() for line in text.splitlines() if ": cannot start: " in line), None)

    def tail(self, lines: int = 15) -> str:
        if not self._log.closed:
            self._log.flush()
        try:
            text = self.log_path.read_text(errors="replace").splitlines()
        except OSError:
            return ""
        return "\n".join("    " + line for line in text[-lines:])


def set_niceness(value: int) -> bool:
    """Set this process's niceness (below 0 needs CAP_SYS_NICE); False if refused. Threads started
    afterwards (the middleware's) inherit it."""
    try:
        os.setpriority(os.PRIO_PROCESS, 0, value)
    except OSError:
        return False
    return True


def autogroup_niceness() -> int | None:
    """The niceness of this process's autogroup (its session's scheduling group); None without one."""
    try:
        with open("/proc/self/autogroup") as group:
            return int(group.read().split()[-1])
    except (OSError, ValueError, IndexError):
        return None


def set_autogroup_niceness(value: int) -> bool:
    """Set the autogroup's niceness: with autogroup scheduling a process's own niceness weighs only
    within its session, the group's against the other sessions. False if refused or absent."""
    try:
        with open("/proc/self/autogroup", "w") as group:
            group.write(str(value))
    except OSError:
        return False
    return True


def normal_scheduling(pid: int) -> None:
    """Put every thread of process ``pid`` back on the normal scheduler (SCHED_OTHER)."""
    try:
        tids = [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    except OSError:
        return
    for tid in tids:
        with contextlib.suppress(OSError):
            os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))


def stop_all(processes: Sequence[NodeProcess], grace: float = 10.0) -> dict[str, int]:
    """SIGINT every process (by PID), then wait; SIGKILL what is still running after ``grace`` s.

    The recorder goes last, once the nodes whose messages it records have stopped publishing.
    """
    codes: dict[str, int] = {}
    for group in ([p for p in processes if p.launch.name != "recorder"],
                  [p for p in processes if p.launch.name == "recorder"]):
        for p in group:
            p.interrupt()
        deadline = time.monotonic() + grace
        codes.update({p.launch.name: p.wait(max(0.1, deadline - time.monotonic())) for p in group})
    return codes


def stack_environment() -> dict[str, str]:
    """The environment of the node processes: ours, unbuffered output, localhost discovery by default."""
    env = dict(os.environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env["PYTHONUNBUFFERED"] = "1"
    env.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
    return env


# -- a run -------------------------------------------------------------------------------------
@dataclass
class StackResult:
    """What a run gave: the monitor's series and the statistics of the loop."""

    controller: str
    mode: str
    joint_names: list[str]
    t: np.ndarray
    series: dict[str, np.ndarray]
    valid: np.ndarray  # samples with both a state and a reference
    exit_codes: dict[str, int]
    run: dict[str, Any]

    def metrics(self) -> dict[str, Any]:
        """``metrics.json`` as ``hydro-sim`` writes it, from the samples the monitor received."""
        v = self.valid
        return tracking_metrics(self.controller, self.t[v], self.series["position"][v],
                                self.series["reference"][v], self.joint_names)

    @property
    def ok(self) -> bool:
        return all(code == 0 for code in self.exit_codes.values()) and not self.run.get("error")

    def save(self, out: Path) -> None:
        out.mkdir(parents=True, exist_ok=True)
        if self.run.get("measured", True):  # the host of the plant measures; another only runs its nodes
            write_metrics(out / "metrics.json", self.metrics())
            arrays: dict[str, Any] = {"t": self.t, "joint_names": np.array(self.joint_names), "valid": self.valid,
                                      **self.series}
            np.savez_compressed(out / "timeseries.npz", **arrays)
        (out / "run.json").write_text(json.dumps(self.run, indent=2, default=str) + "\n")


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
        os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        context = Context()
        args = ["--ros-args", "--params-file", str(self.opts.config)] if self.opts.in_process else []
        dead_ids = DeadParticipantIds()  # not a killed process's id (hydro_ros.middleware)
        try:
            rclpy.init(args=args, context=context, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        except Exception:
            dead_ids.release()
            raise
        executor = LeanExecutor(context=context)
        nodes: list[Node] = []
        processes: list[NodeProcess] = []
        exit_codes: dict[str, int] = {}
        error = None
        start_error: HydroError | None = None
        try:
            monitor = Monitor(self.names, self.rate, self.steps, self.opts.mode == "lockstep",
                              measure="plant" in self.opts.nodes, expect_truth=self.expect_truth, context=context)
        finally:
            dead_ids.release()  # before the nodes start: they choose their own ids
        executor.add_node(monitor)
        wall0 = time.perf_counter()
        try:
            if self.opts.in_process:
                nodes = self._make_nodes(context)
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
        seen = dict(monitor.diagnostic_count)
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and any(
                monitor.diagnostic_count.get(n, 0) <= seen.get(n, 0) for n in ("plant", "controller")):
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
            "foreign_messages": monitor.foreign, "sources_checked": monitor.sources_checked,
            "wall_time_s": wall, "steps_per_wall_second": (arrivals.size - 1) / span if span > 0 else float("nan"),
            "exit_codes": exit_codes, "in_process": self.opts.in_process, "error": error,
            "domain_id": os.environ.get("ROS_DOMAIN_ID", "0"),
            "nodes": list(self.opts.nodes), "measured": monitor.measure,
            "diagnostics": monitor.diagnostics, "diagnostic_messages": monitor.diagnostic_messages,
            "samples_published": published_samples(monitor),
            "reference_off_trajectory_rad": off,
            # the real-time set-up each loop node put in force (hydro_ros.realtime)
            "scheduler": {name: monitor.diagnostics.get(name, {}).get("scheduler") for name in LOOP_NODES},
        }
        return StackResult(self.controller_name, self.opts.mode, self.names, t, series, valid,
                           exit_codes, run)


def monitor_loss_warning(run: dict[str, Any]) -> str | None:
    """The warning for a run whose monitor took fewer samples than the plant published (a monitor that
    fell behind on a loaded machine: its queues overflowed), or None. The metrics are then over the
    samples it took, which ``samples_received`` in ``run.json`` also says."""
    published, received = run.get("samples_published"), run.get("samples_received", 0)
    if not run.get("measured") or not published or received >= published:
        return None
    return (f"the monitor took {received} of the {published} samples the plant published (it fell behind: "
            "this machine could not keep up with it); the metrics are over the samples it took")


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
    for signum in (signal.SIGTERM, signal.SIGHUP):  # stop as after a Ctrl-C: the nodes, then the recorder
        signal.signal(signum, _interrupt)
    # the monitor's readers keep nothing of a taken message (the nodes and the recorder see to theirs);
    # here, before this process's first participant: Fast DDS reads its profiles once per process, and
    # RMW_FASTRTPS_USE_QOS_FROM_XML without them loaded would give its library defaults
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
