"""What ``hydro-stack`` starts: its options, the node processes' command lines and start barriers."""

from __future__ import annotations

import importlib.util
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rclpy.parameter import Parameter

from hydro_common.errors import ConfigError, StackError
from hydro_common.params import check_joint_names, check_value
from hydro_common.params_file import node_params, read_params_file
from hydro_controller.params import controller_specs
from hydro_model.common import LOOP_SPECS
from hydro_model.trajectories import REFERENCE_SPECS
from hydro_plant.plant import plant_specs
from hydro_ros.topics import (
    ACTUATOR_PRESSURES,
    CLOCK,
    CONTRACT_TOPICS,
    CONTROLLER_SIGNALS,
    JOINT_STATES,
    REFERENCE,
    TRUE_JOINT_STATES,
    VALVE_COMMAND,
    VALVE_STATES,
    stack_readers,
)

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
    # a controller with valve_states.use waits for each sample's valve_states: the plant must too
    valve_reader = bool(node_params(read_params_file(opts.config), "controller").get("valve_states.use", False))

    def readers(topic: str) -> int:  # the start barrier of topic: its subscriptions in this run (hydro_ros.topics)
        return stack_readers(topic, lockstep, recorder, valve_reader)

    # the plant is the clock source: it stamps with sample times and needs no /clock subscription
    plant = NodeLaunch("plant", "hydro_plant.plant_node", {
        "autostart": False, "mode": opts.mode, "duration": float(opts.duration),
        "start.joint_states_subscribers": readers(JOINT_STATES),
        "start.actuator_pressures_subscribers": readers(ACTUATOR_PRESSURES), "start.command_publishers": 1,
        # plant/true_joint_states exists with non-ideal sensors only; the plant ignores this count otherwise
        "start.true_joint_states_subscribers": readers(TRUE_JOINT_STATES),
        "start.valve_states_subscribers": readers(VALVE_STATES),
        "start.clock_subscribers": readers(CLOCK)})
    trajectory = NodeLaunch("trajectory", "hydro_trajectory.trajectory_node",
                            {**sim, "start.reference_subscribers": readers(REFERENCE)})
    controller = NodeLaunch("controller", "hydro_controller.controller_node", {
        **sim, "autostart": False, "start.command_subscribers": readers(VALVE_COMMAND),
        "start.signals_subscribers": readers(CONTROLLER_SIGNALS),
        **({"controller_type": opts.controller} if opts.controller else {})})
    launches = [plant, trajectory, controller]
    if not lockstep:  # on 2 cores the loop's two nodes get the CPU first, the monitor (this process) last
        launches = [NodeLaunch(**{**launch.__dict__, "nice": REALTIME_NICE[launch.name] if opts.loop_nice else None,
                                  "params": {**launch.params, **thread_priority(launch.name, opts.fifo_priority)}})
                    for launch in launches]
    if not lockstep and opts.in_process:  # the sample and the command go from node to node (hydro_ros.handoff)
        launches = [NodeLaunch(**{**launch.__dict__, "params": {**launch.params, "loop_handoff": True}})
                    if launch.name in LOOP_NODES else launch for launch in launches]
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
