"""``controller_node``: the controller chosen by ``controller_type`` as a ROS 2 node.

It pairs ``joint_states``, ``actuator_pressures`` and ``reference`` by exact stamp, never mixing
samples, and for each complete set calls the core controller's ``update`` once and publishes
exactly one ``valve_command`` (stamped with the sample it answers), then the update's internal
signals on ``controller/signals``. Until
a complete, valid set exists it publishes nothing. A message with wrong joint names or lengths, NaN
or inf, or (with sim time) a stamp off the sample grid is dropped, counted and warned about
(throttled); a stamp older than the last set answered is dropped as stale. The first command goes
out once ``valve_command`` (and ``controller/signals``) have the ``start.*`` subscribers matched.

Managed node (lifecycle): ``configure`` creates the subscriptions and publishers, ``activate``
starts answering (with wall time from a fresh law and empty buffers; with sim time the pending
samples are answered, so lockstep goes on), ``deactivate`` stops answering (the plant's command
timeout then puts it in its safe hold), ``cleanup`` releases the entities, ``shutdown`` ends the
process. ``autostart`` (default true) configures and activates the node once built, as ``ros2 run``
starts it; ``hydro-stack`` sets it false and drives the transitions through the standard services.

Time: with ``use_sim_time`` (lockstep) the core sees ``t_k = k * dt`` with ``k`` recovered exactly
from the stamp (``k * dt_ns``); with wall time (realtime) ``k`` counts periods from the plant's
sample 0 (``plant/time_reference``: nothing is answered before it came while its publisher is
matched), or from the first set answered for a plant that does not publish its run; only the newest
sample is answered (an older one waiting for its partner is dropped).
``gains.*`` (backstepping laws) and ``pid.*`` can be changed at run time with
``set_parameters``: the controller's ``set_gains`` validates them, and a refused change returns its
reason. Every other parameter is read-only.

With ``valve_states.use`` the plant's ``valve_states`` (spool position, applied command, locked)
is a third part of the sample: a set is complete with it, and the core controller gets it (the
valve compensation reads the spool, the integrals stop on held joints).

Recovery (docs/safety.md, "Recovery"): the node follows the plant's run on
``plant/time_reference`` (its sample grid's origin; a new message is a restarted plant, whose new
grid it takes, with the messages of that run that came before it). The first sample answered by a
fresh law in the middle of a run (a restarted controller), the first after a wall-time re-activate,
after a new plant run, or after a gap longer than ``recovery.gap`` (a restarted trajectory) starts a
*rejoin*: the law's integrals are set so that its first command equals the one the plant applies
(``BumplessStart``: the ``valve_states`` command in lockstep or with ``valve_states.use``; the null
of the plant's safe hold otherwise), and the reference is a minimum-jerk join from the measured
state back onto the trajectory (:class:`~hydro_controller.recovery.MinJerkJoin`).
"""

from __future__ import annotations

import struct
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.parameter import Parameter
from rclpy.timer import Timer
from sensor_msgs.msg import JointState, TimeReference
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory

from hydro_common.errors import ConfigError, MessageError
from hydro_common.params import ParamSpec, parse_params
from hydro_common.signals import Measurement, ValveState
from hydro_controller.base import RejectedUpdateError
from hydro_controller.compensation import CompensatedController
from hydro_controller.factory import make_controller
from hydro_controller.input_bounds import LIMIT_SPECS, InputBounds
from hydro_controller.params import controller_specs
from hydro_controller.recovery import RECOVERY_SPECS, BumplessStart, MinJerkJoin
from hydro_controller.setup_check import setup_warnings
from hydro_model.rigid_body import RigidBodyModel, resolve_urdf
from hydro_model.trajectories import ReferenceSample
from hydro_ros.cdr import CDR_LE, CommandCodec, JointStateCodec, ReferenceCodec, SignalsCodec
from hydro_ros.executor import make_passive
from hydro_ros.handoff import LocalReader, LoopPublisher, local_topics
from hydro_ros.looptime import GcPauses, PeriodProfile, set_timer_slack
from hydro_ros.msgs import (
    ACTUATOR_PRESSURES,
    COMPUTE_TIME,
    CONTROLLER_SIGNALS,
    DIAGNOSTICS,
    JOINT_STATES,
    REFERENCE,
    TIME_REFERENCE,
    VALVE_COMMAND,
    VALVE_STATES,
    SampleGrid,
    decode_run,
    is_new_run,
    read_run_reference,
)
from hydro_ros.node import (
    COMMAND_QOS,
    DIAGNOSTICS_QOS,
    ERROR,
    LOCKSTEP_SPECS,
    LOOP_NODE_SPECS,
    MANAGED_NODE_SPECS,
    OK,
    REFERENCE_DEPTH,
    REFERENCE_QOS,
    SIGNALS_QOS,
    TIME_REFERENCE_QOS,
    WARN,
    DropCounter,
    Histogram,
    ManagedHydroNode,
    diagnostics,
    freeze_heap,
    keep_all,
    qos,
    run_node,
    steady_clock,
)
from hydro_ros.params import declare_and_read, parameters_to_dict, set_result
from hydro_ros.source import PLANT_SOURCE, TRAJECTORY_SOURCE, SourcedSubscriptions, describe_intruders

NODE_NAME = "controller"
_STAMP = struct.Struct("<iI")  # builtin_interfaces/Time in little-endian CDR
RUNTIME_PREFIXES = ("gains.", "pid.")
#: Unanswered state samples kept while their partner message or reference is missing.
MAX_PENDING = 50
#: Messages kept that belong to no run known yet (off the grid, or older than the last answered
#: sample): a restarted plant's first samples and their reference points can come before its
#: ``plant/time_reference``; they are taken once it has come.
MAX_HELD_BACK = 2 * REFERENCE_DEPTH

CONTROLLER_NODE_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("publish_signals", bool, "publish the update's internal signals on controller/signals",
              default=True),
    ParamSpec("diagnostics_period", float, "period of the /diagnostics status (wall clock)", "s",
              low=0.0, low_open=True, default=1.0),
    ParamSpec("start.command_subscribers", int, "matched valve_command subscriptions awaited before the first "
              "command (the plant; a recorder)", low=0, default=1),
    ParamSpec("start.signals_subscribers", int, "matched controller/signals subscriptions awaited before the "
              "first command", low=0, default=0),
    ParamSpec("stamp_tolerance", float, "wall time: a sample or reference stamp this close to the plant's sample "
              "grid is taken as that grid point (a driver's sensor stamp near its sample instant); further off it is "
              "dropped (reason stamp); sim time: exact", "s", low=0.0, default=0.00025),
    ParamSpec("max_stamp_lead", float, "a message stamped further ahead of this node's clock is dropped (it would "
              "silence the controller until its time); 0: no limit", "s", low=0.0, default=1.0),
    ParamSpec("max_clock_offset", float, "wall time: the plant's clock may be this far from this node's. A sample "
              "stamped further ahead of its arrival, or a second in which even the freshest sample arrived older, "
              "stops the commands (samples dropped, reason clock; ERROR) until the clocks agree again; 0: not "
              "checked", "s", low=0.0, default=0.005),
    PLANT_SOURCE,
    TRAJECTORY_SOURCE,
    *LIMIT_SPECS,
    *RECOVERY_SPECS,
    *MANAGED_NODE_SPECS,
    *LOOP_NODE_SPECS,
    *LOCKSTEP_SPECS,
)


def is_runtime_parameter(name: str) -> bool:
    """Gains that ``set_parameters`` may change while the controller runs."""
    return name.startswith(RUNTIME_PREFIXES)


class ControllerNode(ManagedHydroNode):
    """The controller in a managed node; see the module docstring."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        specs = controller_specs() + CONTROLLER_NODE_SPECS
        values = declare_and_read(self, specs, NODE_NAME, runtime=is_runtime_parameter)
        core_names = {s.name for s in controller_specs()}
        self.sim_time: bool = self.get_parameter("use_sim_time").value
        self.controller = make_controller({k: v for k, v in values.items() if k in core_names}, section=NODE_NAME,
                                          wall_time=not self.sim_time)
        self.names: list[str] = list(values["joint_names"])
        self.n = len(self.names)
        self._warm_up(values)
        own = parse_params(CONTROLLER_NODE_SPECS, {k: v for k, v in values.items() if k not in core_names},
                           self.n, NODE_NAME)
        self.publish_signals: bool = own["publish_signals"]
        self.keep_all = self.sim_time and bool(own["lockstep_keep_all"])  # lockstep: see hydro_ros.node.keep_all
        self._rate = values["control_rate_hz"]
        self._max_lead_ns = int(own["max_stamp_lead"] * 1e9)
        self._clock_check = ClockCheck(int(own["max_clock_offset"] * 1e9))
        self._stamp_tolerance_ns = int(own["stamp_tolerance"] * 1e9)
        self._plant_source: str = own["sources.plant"]
        self._handoff: bool = own["loop_handoff"]
        if self._handoff and self.sim_time:
            raise ConfigError(f"{NODE_NAME}.loop_handoff", "true needs the wall clock (use_sim_time false): "
                              "lockstep's pairing and restarts go through the middleware")
        self._local_readers: list[LocalReader] = []
        self._trajectory_source: str = own["sources.trajectory"]
        self._sources = SourcedSubscriptions(self, f"{NODE_NAME}.sources.plant")  # remade by configure
        urdf = RigidBodyModel(resolve_urdf(values["robot_description_file"]), self.names).model
        self.bounds = InputBounds.from_limits(urdf.lowerPositionLimit, urdf.upperPositionLimit, urdf.velocityLimit,
                                              values["hydraulics.supply_pressure"], own)
        self._diagnostics_period = own["diagnostics_period"]
        self._start_counts = (own["start.command_subscribers"], own["start.signals_subscribers"])
        self._gap_ns = int(own["recovery.gap"] * 1e9)
        self._join_params = (own["recovery.join_time"], own["recovery.max_velocity"], own["recovery.max_acceleration"])
        self.use_valves = bool(values["valve_states.use"])
        # timing.delay_source measured (the law built for the wall clock): each command's delay is its
        # sample's age when it goes out
        law = self.controller
        self._set_age: Callable[[float], None] | None = (
            law.set_sample_age if isinstance(law, CompensatedController) and law.measures_delay else None)
        self._answer_s = 0.0  # the law's update and the publish [s], smoothed: the rest of the sample's age
        self._max_age = float(values["timing.max_step"])  # an age beyond it is a clock off, not a delay
        # the loop's topics go as CDR bytes (hydro_ros.cdr): the same messages, without the object cost
        self._js_codec = JointStateCodec(self.names, JOINT_STATES)
        self._ap_codec = JointStateCodec(self.names, ACTUATOR_PRESSURES)
        self._vs_codec = JointStateCodec(self.names, VALVE_STATES)
        zero = np.zeros(self.n)
        self._vs_size = len(self._vs_codec.encode(0, zero, zero, zero))  # the canonical valve_states
        self._vs_tail = 8 * self.n
        self._vs_unlocked = bytes(self._vs_tail)  # effort all 0.0: no valve locked
        self._ref_codec = ReferenceCodec(self.names)
        self._cmd_codec = CommandCodec(self.names)
        self._sig_codec: SignalsCodec | None = None
        warn = self.get_logger().warning
        self.drops = {topic: DropCounter(warn, topic) for topic in (JOINT_STATES, ACTUATOR_PRESSURES, REFERENCE)}
        if self.use_valves:
            self.drops[VALVE_STATES] = DropCounter(warn, VALVE_STATES)
        self.gain_changes = 0
        self.refused_gain_changes = 0
        self.gc_pauses = GcPauses.install()
        self._system = Clock(clock_type=ClockType.SYSTEM_TIME)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._entities: list[Any] = []
        # created by configure, released by cleanup (Any: the hot paths do not test them for None)
        self.js_sub: Any = None
        self.ap_sub: Any = None
        self.vs_sub: Any = None
        self.applied_sub: Any = None
        self.run_sub: Any = None
        self.ref_sub: Any = None
        self.cmd_pub: Any = None
        self.sig_pub: Any = None
        self.diag_pub: Any = None
        self._start_timer: Timer | None = None
        self._reset_run()
        self.get_logger().info(f"{self.controller.name} controller, {self.n} joints, "
                               + ("sim time" if self.sim_time else "wall time"))
        for line in setup_warnings(values):
            self.get_logger().warning(line)
        freeze_heap()  # before the subscriptions match: no collection pause when the first samples come
        set_timer_slack(own["timer_slack_ns"])
        self._thread_priority: int = 0 if self.sim_time else own["thread_priority"]
        if own["autostart"]:
            self.start_by_itself()

    def _reset_run(self) -> None:
        """Buffers and counters as at construction (and after ``cleanup``)."""
        self.grid: SampleGrid | None = SampleGrid(self._rate) if self.sim_time else None
        self._states: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self._sent_stamps: dict[int, int] = {}  # grid stamp -> the joint_states stamp as sent, where they differ
        self._cpu_start: int | None = None  # process CPU time at the first update
        self._pressures: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._valves: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self._refs: dict[int, ReferenceSample] = {}
        self.last_stamp: int | None = None  # stamp of the last set answered
        self.updates = 0
        self.unpaired = 0
        self.bad_commands = 0
        self.rejected_updates = 0  # updates whose new state was non-finite or absurd (the state kept)
        self.compute = Histogram(resolution_us=1.0)
        self.latency = Histogram()  # wall mode: sample stamp -> command published [us]
        self.input_age = Histogram()  # wall mode: sample stamp -> its set complete here [us]
        # wall mode: sample stamp -> its message's callback here (publish, middleware, wake-up) [us]
        self.arrival = {topic: Histogram() for topic in (JOINT_STATES, ACTUATOR_PRESSURES)
                        + ((VALVE_STATES,) if self.use_valves else ())}
        # a completed sample's callback: decode and pairing ("take"), update, command publish, signals [us]
        self.profile = PeriodProfile("answer", ("take", "update", "publish", "signals"))
        self.started = False
        # recovery (see the module docstring)
        self.run: tuple[int, int] | None = None  # (origin_ns, started_ns) of the plant's run
        self.runs = 0  # plant runs followed (1 + the restarts seen)
        self._resume: str | None = "start"  # why the next answer starts a rejoin (None: it does not)
        self.join: MinJerkJoin | None = None
        self.rejoins: dict[str, int] = {}
        self._held_back: list[tuple[Callable[[bytes], None], bytes]] = []
        # sim time: messages ahead of a clock that has not started (0: a node started mid-run) are held
        # back until it has (the first /clock), then taken again
        self._clock_awaited = False
        self._replay_due = False
        self._applied_raw: bytes | None = None  # the newest valve_states (without valve_states.use)
        self._locked_since: int | None = None  # stamp of the first valve_states locked, in a row
        self.hold_commands = 0  # null commands sent while the plant held (the law not run)
        self._last_command: bytes | None = None  # the last valve_command sent (lockstep: sent again on a re-send)
        self.repeated_commands = 0  # lockstep: commands sent again for a sample the plant sent again

    # -- lifecycle ---------------------------------------------------------------------------
    def configure(self) -> None:
        """Create the subscriptions, the publishers and the diagnostics timer."""
        depth = 10 if self.sim_time else 1  # realtime: only the newest sample matters
        # lockstep keep-all: nothing a stray publisher floods in can push one of the loop's samples out
        state_qos = keep_all(qos(depth)) if self.keep_all else qos(depth)
        ref_qos = keep_all(REFERENCE_QOS) if self.keep_all else REFERENCE_QOS
        self._sources = SourcedSubscriptions(self, f"{NODE_NAME}.sources.plant")
        plant, trajectory = self._plant_source, self._trajectory_source
        if self._handoff:  # the in-process plant's sample, without the middleware (valve_states first: a hold
            # is known before the sample it applies to is answered)
            self._local_readers = [
                self._read_local(VALVE_STATES, self._on_valve_states if self.use_valves else self._on_applied, depth),
                self._read_local(JOINT_STATES, self._on_joint_states, depth),
                self._read_local(ACTUATOR_PRESSURES, self._on_pressures, depth)]
        else:
            self.js_sub = self._subscribe(JointState, JOINT_STATES, self._on_joint_states, state_qos, plant)
            self.ap_sub = self._subscribe(JointState, ACTUATOR_PRESSURES, self._on_pressures, state_qos, plant)
            self.vs_sub = (self._subscribe(JointState, VALVE_STATES, self._on_valve_states, state_qos, plant)
                           if self.use_valves else None)
            # the plant's safe hold and the command it applies (a bumpless start needs it), from valve_states
            self.applied_sub = (None if self.use_valves else
                                self._subscribe(JointState, VALVE_STATES, self._on_applied, qos(1), plant))
        if self.applied_sub is not None and not self.sim_time:
            # realtime: taken when a sample wakes the node, a wake per period saved (latency p50 x0.91 in
            # interleaved rounds, docs/journal/2026-12-realtime-rounds.md)
            make_passive(self.applied_sub)
        self.run_sub = self._subscribe(TimeReference, TIME_REFERENCE, self._on_run_bytes, TIME_REFERENCE_QOS, plant)
        self.ref_sub = self._subscribe(JointTrajectory, REFERENCE, self._on_reference, ref_qos, trajectory)
        self.cmd_pub = self.create_publisher(JointState, VALVE_COMMAND,
                                             keep_all(COMMAND_QOS) if self.keep_all else COMMAND_QOS)
        self.sig_pub = self.create_publisher(Float64MultiArray, CONTROLLER_SIGNALS,
                                             keep_all(SIGNALS_QOS) if self.keep_all else SIGNALS_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS, DIAGNOSTICS_QOS)
        self._entities = [e for e in (self.js_sub, self.ap_sub, self.vs_sub, self.applied_sub, self.run_sub,
                                      self.ref_sub, self.cmd_pub, self.sig_pub, self.diag_pub) if e is not None]
        if self._handoff:
            self.cmd_pub = LoopPublisher(self, self.cmd_pub)
        self._entities.append(self.create_timer(self._diagnostics_period, self.publish_diagnostics,
                                                clock=steady_clock()))
        if self._sources.filters:  # the messages of a publisher the graph named late
            self._entities.append(self.create_timer(0.05, self._sources.release_held, clock=steady_clock()))

    def activate(self) -> None:
        """Answer samples once the command's subscribers (``start.*``) have matched.

        With wall time the buffers are emptied first (what came in while inactive is stale) and the
        next sample answered starts a rejoin (bumpless, the reference joined from the measured
        state: the plant held meanwhile while the trajectory went on); with sim time the pending
        samples are answered, so a lockstep loop goes on where it stopped (nothing moved meanwhile).
        """
        if not self.sim_time:
            self.enter_realtime(self._thread_priority)  # the loop's threads, before the first answer
            for pending in (self._states, self._pressures, self._valves):
                pending.clear()
            if self.run is None:
                self.grid = None  # no plant run known: the grid starts again at the next set answered
            if self.updates:
                self._resume = "activate"
        self._start_timer = self.create_timer(0.005, self._try_start, clock=steady_clock())

    def deactivate(self) -> None:
        """Stop answering: no command goes out, so the plant's timeout puts it in its safe hold."""
        self.started = False
        self._stop_start_timer()

    def cleanup(self) -> None:
        """Release every entity; the law and the buffers start afresh at the next configure."""
        self._stop_start_timer()
        self.release_entities(self._entities)
        self._entities = []
        if isinstance(self.cmd_pub, LoopPublisher):
            self.cmd_pub.close()
        for reader in self._local_readers:
            local_topics(self).unread(reader)
        self._local_readers = []
        self.js_sub = self.ap_sub = self.vs_sub = self.applied_sub = self.run_sub = self.ref_sub = None
        self.cmd_pub = self.sig_pub = self.diag_pub = None
        self.controller.reset()
        self._reset_run()

    def _stop_start_timer(self) -> None:
        if self._start_timer is not None:
            self._start_timer.cancel()
            self.destroy_timer(self._start_timer)
            self._start_timer = None

    def _warm_up(self, values: dict[str, Any]) -> None:
        """Updates on a resting state, a bumpless start and the delay prediction among them, then
        ``reset()``: compiles and caches what the first samples and the first rejoin run. A cold
        bumpless start took 4.1 ms (0.2 ms warm), more than the plant's 3-period command timeout, so a
        restarted controller's first answers let the plant hold again right after it had resumed."""
        n = self.n
        zero = np.zeros(n)
        mid = np.full(n, 0.5 * (values["hydraulics.supply_pressure"] + values["hydraulics.return_pressure"]))
        state, rest = Measurement(zero, zero, zero, mid, mid), ReferenceSample(zero, zero, zero, zero)
        law = self.controller
        set_age = getattr(law, "set_sample_age", None)
        compensated = law if isinstance(law, CompensatedController) else None
        compiled = compensated is not None and compensated.compiled_updates
        with np.errstate(all="ignore"):
            try:
                if compensated is not None:  # the reference path first: a stall or a gain change takes it mid-run
                    compensated.compiled_updates = False
                law.update(0.0, state, rest)
                if compensated is not None:
                    compensated.compiled_updates = compiled
                if isinstance(law, BumplessStart):
                    law.start_bumpless(0.001, state, rest, None, zero)
                for k in (1, 2):
                    if set_age is not None:
                        set_age(0.001)
                    law.update(0.001 * k, state, rest)
            except Exception as exc:
                self.get_logger().debug(f"warm-up update failed: {exc}")
            finally:
                if compensated is not None:
                    compensated.compiled_updates = compiled
        law.reset()

    # -- inputs ------------------------------------------------------------------------------
    def _stale(self, stamp: int) -> bool:
        return self.last_stamp is not None and stamp <= self.last_stamp

    def _check_stamp(self, stamp: int) -> int:
        """The stamp to file the message under (wall time: the grid point within ``stamp_tolerance``);
        raises :class:`MessageError` off the grid or too far ahead."""
        if self.grid is not None:
            if self.sim_time:
                self.grid.index(stamp)  # raises MessageError off the grid
            else:
                stamp = self.grid.nearest(stamp, self._stamp_tolerance_ns)
        now = self.get_clock().now().nanoseconds
        if now and self._clock_awaited:
            self._clock_awaited, self._replay_due = False, True
        if self._max_lead_ns and stamp - now > self._max_lead_ns:
            raise MessageError("future", f"stamp {stamp * 1e-9:.3f} s is more than {self._max_lead_ns * 1e-9:g} s "
                               f"ahead of this node's clock")
        return stamp

    def _subscribe(self, msg_type: Any, topic: str, handle: Callable[[bytes], None], profile: Any,
                   source: str) -> Any:
        """A raw subscription whose messages go to ``handle`` if the node ``source`` published them
        (hydro_ros.source; empty ``source``: any publisher's)."""
        return self._sources.create(msg_type, topic, handle, profile, source,
                                    lambda name: self._drop(topic, "foreign_publisher",
                                                            f"from {name}; only /{source}'s are read"))

    def _read_local(self, topic: str, handle: Callable[[bytes], None], depth: int) -> LocalReader:
        """``topic`` by hand-off from the in-process plant (``loop_handoff``): another node's is dropped."""
        source = self._plant_source
        wanted = ("/" + source.lstrip("/")) if source else ""

        def on_local(msg: bytes, sender: str) -> None:
            if wanted and sender != wanted:
                self._drop(topic, "foreign_publisher", f"from {sender}; only {wanted}'s are read")
                return
            handle(msg)

        return local_topics(self).read(self, topic, on_local, depth)

    def _drop(self, topic: str, reason: str, message: str) -> None:
        """Count a dropped message of ``topic`` (its counter made on the first)."""
        counter = self.drops.get(topic)
        if counter is None:
            counter = self.drops[topic] = DropCounter(self.get_logger().warning, topic)
        counter.drop(reason, message)

    def _on_run_bytes(self, msg: bytes) -> None:
        try:
            run = decode_run(msg)
        except MessageError as exc:
            self._drop(TIME_REFERENCE, exc.reason, exc.message)
            return
        self._on_run(run)

    def _on_joint_states(self, msg: bytes) -> None:
        self._accept_sample(JOINT_STATES, self._js_codec, self._states, msg, lambda q, v, tau: (q, v, tau),
                            self._on_joint_states)

    def _on_pressures(self, msg: bytes) -> None:
        self._accept_sample(ACTUATOR_PRESSURES, self._ap_codec, self._pressures, msg, lambda p1, p2, _x3: (p1, p2),
                            self._on_pressures)

    def _on_valve_states(self, msg: bytes) -> None:
        self._accept_sample(VALVE_STATES, self._vs_codec, self._valves, msg, lambda xv, u, lock: (xv, u, lock),
                            self._on_valve_states)

    def _on_applied(self, msg: bytes) -> None:
        """The newest ``valve_states`` (kept for a rejoin's command) and whether the plant holds.

        Once per sample, so read in place where the message has the canonical layout (the stamp at
        bytes 4-12, the ``effort`` doubles last: 0.0 unless locked); decoded otherwise."""
        self._applied_raw = msg
        if len(msg) == self._vs_size and msg[:4] == CDR_LE:
            sec, nanosec = _STAMP.unpack_from(msg, 4)
            self._track_hold(sec * 1_000_000_000 + nanosec, msg[-self._vs_tail:] != self._vs_unlocked)
            return
        try:
            stamp, _, _, locked = self._vs_codec.decode(msg)
        except MessageError:
            return  # (the sample's own topics are the checked ones; this one only informs a rejoin)
        self._track_hold(stamp, bool(locked.any()))

    def _track_hold(self, stamp: int, locked: bool) -> None:
        if not locked:
            self._locked_since = None
        elif self._locked_since is None or stamp < self._locked_since:
            self._locked_since = stamp

    def _on_run(self, msg: TimeReference) -> None:
        """The plant's run (``plant/time_reference``): the first one seen is taken as the current run; a
        different one is a restarted plant, followed onto its new grid."""
        run = read_run_reference(msg)
        if not is_new_run(self.run, run, self.sim_time):
            return
        first = self.run is None
        self.run = run
        self.runs += 1
        counted_from = self.grid.origin_ns if self.grid is not None else None
        self.grid = SampleGrid(self._rate, run[0])
        if first:  # the run this node started in
            if not self.sim_time and self.updates and counted_from != run[0]:
                # answers went out on a grid counted from the first set answered (the run came late): the
                # law's time jumps to the run's, so it starts again bumpless, not with one huge step
                self._resume = "plant_run"
            self._take_held_back()
            return
        self.get_logger().warning(f"the plant started a new run (sample 0 at {run[0] * 1e-9:.6f} s): following "
                                  "it onto its grid, rejoining the trajectory")
        for pending in (self._states, self._pressures, self._valves, self._refs):
            pending.clear()
        self.last_stamp = None
        self._locked_since = None
        self._resume = "plant_restart"
        self._take_held_back()

    def _hold_back(self, callback: Callable[[bytes], None], msg: bytes) -> None:
        self._held_back.append((callback, msg))
        if len(self._held_back) > MAX_HELD_BACK:
            del self._held_back[0]

    def _hold_back_if(self, reason: str, callback: Callable[[bytes], None], msg: bytes) -> None:
        """Keep a message refused for its stamp that may belong to a run not known yet: off the grid (a
        restarted plant's, before its time reference), or ahead of a sim clock that has not started."""
        if reason == "stamp":
            self._hold_back(callback, msg)
        elif reason == "future" and self.sim_time and not self.get_clock().now().nanoseconds:
            self._hold_back(callback, msg)
            self._clock_awaited = True

    def _replay_if_due(self) -> None:
        if self._replay_due:
            self._replay_due = False
            self._take_held_back()

    def _take_held_back(self) -> None:
        held, self._held_back = self._held_back, []
        for callback, msg in held:
            callback(msg)

    def _accept_sample(self, topic: str, codec: JointStateCodec, store: dict, msg: bytes,
                       keep: Callable[[np.ndarray, np.ndarray, np.ndarray], tuple],
                       callback: Callable[[bytes], None]) -> None:
        """Decode one half of a sample (state or pressures), drop it with a reason if malformed
        or stale, else store it by stamp and answer the sample if it is now complete."""
        self.profile.begin()
        received = time.time_ns()  # the stamps' clock (system time), without an rclpy Time object
        try:
            stamp, a, b, c = codec.decode(msg)
            sent, stamp = stamp, self._check_stamp(stamp)
            if topic == JOINT_STATES:  # nothing absurd may reach the law's state (integrals, weights, filters)
                self.bounds.check_state(a, b)
            else:
                self.bounds.check_pressures(a, b)
        except MessageError as exc:
            self._hold_back_if(exc.reason, callback, msg)
            self.drops[topic].drop(exc.reason, exc.message)
            self._replay_if_due()
            return
        if not self.sim_time:
            self.arrival[topic].add((received - stamp) * 1e-3)
            if topic == JOINT_STATES and (refusal := self._clock_check.check(received, received - sent)) is not None:
                self.drops[topic].drop("clock", refusal)
                return
        if self._stale(stamp):
            if (self.sim_time and topic == JOINT_STATES and stamp == self.last_stamp
                    and self._last_command is not None):
                # lockstep: the plant sends the sample it waits for again when a node joined; the answer went
                # out and was lost (e.g. refused while the plant's graph did not name a restarted controller
                # yet): the same command again, not a second update of the law
                if self.publish_or_fail(self.cmd_pub, self._last_command, f"the command for sample {stamp} (again)"):
                    self.repeated_commands += 1
                return
            if self.last_stamp is not None and stamp < self.last_stamp:
                self._hold_back(callback, msg)  # older: perhaps a restarted lockstep plant's (its grid starts at 0)
            self.drops[topic].drop("stale", f"stamp {stamp} ns is not after the last answered one")
            return
        store[stamp] = keep(a, b, c)
        if topic == JOINT_STATES and sent != stamp:  # near the grid: the answer names the stamp as sent
            self._sent_stamps[stamp] = sent
            if len(self._sent_stamps) > MAX_PENDING:
                del self._sent_stamps[next(iter(self._sent_stamps))]
        self._trim(store, stamp)
        self._try(stamp)
        self._replay_if_due()

    def _on_reference(self, msg: bytes) -> None:
        self.profile.begin()
        try:
            stamp, x, xd, xdd, xddd = self._ref_codec.decode(msg)
            stamp = self._check_stamp(stamp)
            self.bounds.check_reference(x, xd, xdd, xddd)
        except MessageError as exc:
            self._hold_back_if(exc.reason, self._on_reference, msg)
            self.drops[REFERENCE].drop(exc.reason, exc.message)
            self._replay_if_due()
            return
        if self._stale(stamp):
            if self.sim_time and self.last_stamp is not None and stamp < self.last_stamp - self._gap_ns:
                self._hold_back(self._on_reference, msg)  # perhaps for a restarted lockstep plant's run
            return  # a point for a sample already answered (e.g. transient-local history): not needed
        self._refs[stamp] = ReferenceSample(x, xd, xdd, xddd)
        if len(self._refs) > 2 * REFERENCE_DEPTH:
            self._refs.pop(next(iter(self._refs)))
            if self.last_stamp is not None:  # before any answer: a late join's history, its oldest trimmed
                self.drops[REFERENCE].drop("overflow", f"more than {2 * REFERENCE_DEPTH} points ahead buffered")
        self._try(stamp)
        self._replay_if_due()

    def _trim(self, pending: dict[int, Any], newest: int) -> None:
        """Bound the unanswered samples; with wall time keep only the newest (never answer stale data)."""
        if not self.sim_time:
            for old in [s for s in pending if s < newest]:
                del pending[old]
                self.unpaired += 1
        while len(pending) > MAX_PENDING:
            pending.pop(min(pending))
            self.unpaired += 1

    # -- the update --------------------------------------------------------------------------
    def _try(self, stamp: int) -> None:
        if (self.started and stamp in self._states and stamp in self._pressures and stamp in self._refs
                and (not self.use_valves or stamp in self._valves)):
            self._answer(stamp)

    def _try_start(self) -> None:
        """Answer nothing before the command's subscribers (``start.*``) have matched: none misses one."""
        commands, signals = self._start_counts
        if self.cmd_pub.get_subscription_count() < commands or self.sig_pub.get_subscription_count() < signals:
            return
        if not self.sim_time and self.run is None and self.run_sub.get_publisher_count() > 0:
            return  # the plant publishes its run (transient-local, it comes once matched): its grid gives t
        self.started = True
        self._stop_start_timer()
        for stamp in sorted(self._states):
            self._try(stamp)

    def _answer(self, stamp: int) -> None:
        q, v, tau = self._states.pop(stamp)
        p1, p2 = self._pressures.pop(stamp)
        ref = self._refs.pop(stamp)
        valves = ValveState(*self._valves.pop(stamp)) if self.use_valves else None
        self.profile.lap("take")
        if self.grid is None:  # wall time: count periods from the first set answered
            self.grid = SampleGrid(self._rate, stamp)
        try:
            t = self.grid.time(self.grid.index(stamp))
        except MessageError:
            t = (stamp - self.grid.origin_ns) * 1e-9
        if not self.sim_time:
            self.input_age.add((time.time_ns() - stamp) * 1e-3)
        state = Measurement(q, v, tau, p1, p2)
        if valves is not None:
            self._track_hold(stamp, bool(valves.locked.any()))
        if self._locked_since is not None and stamp - self._locked_since >= self._gap_ns:
            self._hold(stamp)
            return
        if self.last_stamp is not None and stamp - self.last_stamp > self._gap_ns:
            self._resume = "gap"
        if self._resume is not None:
            self._rejoin(t, state, ref, valves)
        if self.join is not None:
            if self.join.done(t):
                self.join = None
            else:
                ref = self.join.apply(t, ref)
        if self._set_age is not None:
            self._set_age(min(max((time.time_ns() - stamp) * 1e-9 + self._answer_s, 0.0), self._max_age))
        t0 = time.perf_counter()
        try:
            u = self.controller.update(t, state, ref, valves)
        except RejectedUpdateError as exc:  # its state is as before the update; no command comes of it
            self.rejected_updates += 1
            self.get_logger().warning(f"{exc} (rejected so far: {self.rejected_updates})", throttle_duration_sec=2.0)
            self._forget(stamp)
            return
        except Exception as exc:
            self.fail(f"{self.controller.name}.update failed at t = {t:.4f} s: {type(exc).__name__}: {exc}")
            return
        compute = time.perf_counter() - t0
        self.profile.lap("update")
        self._forget(stamp)
        if not np.all(np.isfinite(u)):
            self.bad_commands += 1
            self.get_logger().warning(f"non-finite valve command at t = {t:.4f} s not published: {u.tolist()}",
                                      throttle_duration_sec=2.0)
            return
        command = self._cmd_codec.encode(self._sent_stamps.pop(stamp, stamp), u)  # it names the sample it answers
        if not self.publish_or_fail(self.cmd_pub, command, f"the command for sample {stamp}"):
            return
        self._last_command = command
        if not self.sim_time:
            self.latency.add((time.time_ns() - stamp) * 1e-3)
            self._answer_s += 0.1 * (time.perf_counter() - t0 - self._answer_s)
        self.profile.lap("publish")
        self.updates += 1
        if self._cpu_start is None:
            self._cpu_start = time.process_time_ns()
        self.compute.add(compute * 1e6)
        if self.publish_signals and self.sig_pub.get_subscription_count() > 0:  # nobody reads: nothing to build
            self._publish_signals(compute)
        self.profile.lap("signals")
        self.profile.end()

    def _hold(self, stamp: int) -> None:
        """The plant has held (valves null, locked) for ``recovery.gap`` or more: send the null it holds,
        without running the law (nothing winds up against locked valves), and rejoin once it runs
        again. The plant takes the null as the end of a command timeout, or (re-activated) as its
        first command: either way its valves do not step."""
        self._forget(stamp)
        self._last_command = self._cmd_codec.encode(self._sent_stamps.pop(stamp, stamp), np.zeros(self.n))
        if not self.publish_or_fail(self.cmd_pub, self._last_command, f"the held null for sample {stamp}"):
            return
        self.hold_commands += 1
        if self._resume is None:
            self._resume = "hold"

    def _rejoin(self, t: float, state: Measurement, ref: ReferenceSample, valves: ValveState | None) -> None:
        """Start the law bumpless and join the reference from the measured state (module docstring);
        not at the start of a run (a fresh law there starts as ``hydro-sim``'s does)."""
        reason, self._resume = self._resume, None
        if reason == "start" and t * 1e9 < self._gap_ns:
            return
        self.join = MinJerkJoin(t, state.position, state.velocity, ref, *self._join_params)
        if isinstance(self.controller, BumplessStart):
            self.controller.start_bumpless(t, state, self.join.apply(t, ref), valves, self._applied_command(valves))
        self.rejoins[reason or "start"] = self.rejoins.get(reason or "start", 0) + 1
        self.get_logger().info(f"rejoining the trajectory at t = {t:.3f} s ({reason}): minimum-jerk join over "
                               f"{self.join.duration:.2f} s from {np.round(state.position, 4).tolist()} rad")

    def _applied_command(self, valves: ValveState | None) -> np.ndarray:
        """The command the plant applies now (``valve_states``), or the null of its safe hold."""
        if valves is not None:
            return np.asarray(valves.applied, dtype=float)
        if self._applied_raw is not None:
            try:
                return self._vs_codec.decode(self._applied_raw)[2]
            except MessageError:
                pass
        return np.zeros(self.n)

    def _publish_signals(self, compute: float) -> None:
        signals = self.controller.signals
        if self._sig_codec is None or self._sig_codec.names[:-1] != list(signals):
            self._sig_codec = SignalsCodec([*signals, COMPUTE_TIME], self.n)
        rows = np.empty((len(signals) + 1, self.n))
        for i, values in enumerate(signals.values()):
            rows[i] = values
        rows[-1] = compute
        self.publish_or_fail(self.sig_pub, self._sig_codec.encode(rows), "controller/signals")

    def _forget(self, stamp: int) -> None:
        """Mark ``stamp`` answered and drop everything buffered for it or earlier."""
        self.last_stamp = stamp
        for pending in (self._states, self._pressures, self._valves):
            for old in [s for s in pending if s <= stamp]:
                del pending[old]
                self.unpaired += 1
        refs = self._refs
        while refs:
            first = next(iter(refs))
            if first > stamp:
                break
            del refs[first]

    # -- parameters --------------------------------------------------------------------------
    def _on_set_parameters(self, params: list[Parameter]) -> Any:
        gains = {name: value for name, value in parameters_to_dict(params).items() if is_runtime_parameter(name)}
        if not gains:
            return set_result(True)
        try:
            self.controller.set_gains(gains)
        except ConfigError as exc:
            self.refused_gain_changes += 1
            self.get_logger().warning(f"gain change refused: {exc}")
            return set_result(False, str(exc))
        self.gain_changes += 1
        self.get_logger().info(f"gains changed: {', '.join(sorted(gains))}")
        return set_result(True)

    # -- health ------------------------------------------------------------------------------
    def stats(self) -> dict[str, Any]:
        """Counters and timing (the values of the ``/diagnostics`` status)."""
        values: dict[str, Any] = {
            "controller_type": self.controller.name, "lifecycle_state": self.lifecycle_state,
            "scheduler": self.realtime_setup.scheduler, "loop_thread_cpu_share": self.loop_share,
            "updates": self.updates,
            "unpaired_samples": self.unpaired, "non_finite_commands": self.bad_commands,
            "rejected_updates": self.rejected_updates,
            "gain_changes": self.gain_changes, "refused_gain_changes": self.refused_gain_changes,
            "plant_runs": self.runs, "rejoins": self.rejoins, "joining": self.join is not None,
            "hold_commands": self.hold_commands, "repeated_commands": self.repeated_commands,
            **self.compute.summary("compute"),
            # every thread of the process (in-process: the other nodes' as well), per update after the first
            "cpu_per_update_us": ((time.process_time_ns() - self._cpu_start) * 1e-3 / (self.updates - 1)
                                  if self._cpu_start is not None and self.updates > 1 else float("nan")),
        }
        if not self.sim_time:
            values.update(self.latency.summary("latency"))
            values.update(self.input_age.summary("input_age"))
            for topic, hist in self.arrival.items():
                values.update(hist.summary(f"arrival_{topic}"))
        values.update(self.profile.summary())
        values.update(self.gc_pauses.summary())
        values["foreign_publishers"] = describe_intruders(self._sources.intruders())
        values["sample_age_min_us"] = self._clock_check.min_age_us  # a second's freshest sample: delay + clock offset
        values["clock_refused"] = self._clock_check.refusal is not None
        values["loop_handoff"] = self._handoff
        values["handoff_overflows"] = sum(reader.overflows for reader in self._local_readers)
        for topic, counter in self.drops.items():
            values[f"dropped_{topic}"] = counter.total
            if counter.counts:
                values[f"dropped_{topic}_by_reason"] = counter.counts
        return values

    def publish_diagnostics(self) -> None:
        if self.diag_pub is None:  # not configured
            return
        self.look_at_loop_load()
        level, message = self.status()
        self.diag_pub.publish(diagnostics(self, level, message, self.stats()))

    def status(self) -> tuple[bytes, str]:
        """The diagnostic level and message: ERROR for a failure or while another node's messages on a
        loop topic are refused (naming it), WARN for drops, else OK."""
        dropped = sum(c.total for c in self.drops.values())
        intruders = self._sources.intruders()
        if self.failure is not None:
            level, message = ERROR, self.failure
        elif intruders:
            level, message = ERROR, f"refused messages of other nodes: {describe_intruders(intruders)}"
        elif self._clock_check.refusal is not None:
            level, message = ERROR, self._clock_check.refusal
        elif not self.started:
            level, message = OK, f"{self.lifecycle_state}: not commanding"
        elif self.updates == 0:
            level, message = OK, "waiting for a complete state and reference"
        elif dropped or self.bad_commands or self.rejected_updates:
            level, message = WARN, (f"{dropped} messages dropped, {self.bad_commands} non-finite commands, "
                                    f"{self.rejected_updates} updates rejected (state kept)")
        else:
            level, message = OK, "running"
        return level, message


class ClockCheck:
    """Whether the plant's clock agrees with this node's, from each sample's age at arrival [ns].

    A negative age is a clock offset (no transport makes a sample arrive before its stamp); the
    freshest sample of a second, its age at least the offset plus the transport's delay, bounds it
    from the other side. Beyond ``bound_ns`` (0: not checked) :attr:`refusal` says why, until a
    second's ages are back within it.
    """

    WINDOW_NS = 1_000_000_000

    def __init__(self, bound_ns: int) -> None:
        self.bound_ns = bound_ns
        self.refusal: str | None = None
        self.min_age_us = float("nan")  # the freshest sample of the last whole second
        self._freshest: int | None = None
        self._window_end = 0

    def check(self, now_ns: int, age_ns: int) -> str | None:
        """Note one sample's age; the refusal in force (None: the clocks agree)."""
        if not self.bound_ns:
            return None
        if not self._window_end:  # the first window is a whole second (a start-up backlog is old)
            self._window_end = now_ns + self.WINDOW_NS
        self._freshest = age_ns if self._freshest is None else min(self._freshest, age_ns)
        if age_ns < -self.bound_ns:
            self._refuse(f"the plant's clock is {-age_ns * 1e-6:.1f} ms ahead of this node's")
        if now_ns >= self._window_end:
            freshest, self._freshest = self._freshest, None
            self._window_end = now_ns + self.WINDOW_NS
            self.min_age_us = freshest * 1e-3
            if freshest > self.bound_ns:
                self._refuse(f"even the freshest sample of a second arrived {freshest * 1e-6:.1f} ms old (the "
                             "plant's clock behind this node's, or a slow link)")
            elif freshest >= -self.bound_ns:
                self.refusal = None
        return self.refusal

    def _refuse(self, why: str) -> None:
        self.refusal = (f"no commands: {why}, beyond max_clock_offset ({self.bound_ns * 1e-6:g} ms); synchronise the "
                        "hosts' clocks (PTP, chrony) or raise max_clock_offset")


def main(args: list[str] | None = None) -> int:
    """``ros2 run hydro_controller controller_node --ros-args --params-file config/wrist_3dof.yaml``."""
    return run_node(ControllerNode, args, NODE_NAME)


if __name__ == "__main__":
    sys.exit(main())
