"""``plant_node``: the simulated hydraulic arm as a ROS 2 node (wraps :class:`HydraulicManipulatorPlant`).

Publishes ``joint_states`` and ``actuator_pressures`` (one sample, one stamp: what the sensors
read, :mod:`hydro_plant.sensors`), ``valve_states`` (spool positions and the commands applied) and,
with non-ideal sensors, the true state on ``plant/true_joint_states``; applies ``valve_command``
(after the plant's ``actuation.delay``), publishes ``/clock`` in lockstep and its health on
``/diagnostics``. Two modes (parameter ``mode``):

- ``lockstep``: the plant owns simulated time. Sample ``k`` is stamped ``k * dt`` (integer ns), then
  the plant waits for the valve command computed from it: the ``valve_command`` stamped ``k * dt``
  (every command names the sample it answers; any other is dropped, counted as ``stale`` or
  ``future``), steps one period with it, and publishes sample ``k + 1`` and ``/clock``. The order is
  ``hydro-sim``'s, so the run is deterministic and equals it. No command, no step: after
  ``lockstep_warn_after`` seconds it warns (and says so on ``/diagnostics``) but keeps waiting.
- ``realtime``: a steady-clock timer at ``control_rate_hz``. Tick ``k`` integrates the period that
  just ended, ``[t_(k-1), t_k]``, then publishes sample ``k`` (wall-clock stamp on the grid
  ``epoch + k * dt``). A command acts from its measured arrival time within the period (steady
  clock, relative to the grid) plus ``actuation.delay``: the plant integrates the part of the
  period before it with the previous command and the rest with the new one, as a machine's valves
  see it. A period is on time when the answer to its sample arrived before the next tick; an answer
  to an older sample is still applied from its arrival (late is not lost), one older than the last
  taken is dropped as ``stale``. A
  command older than ``command_timeout_periods`` periods puts the plant in its safe hold (below)
  until commands come back, with a warning and a WARN status. Until the first command the physics
  holds still (the arm rests, valves closed) while samples go out; its simulated time starts then.

Managed node (lifecycle): ``configure`` creates the publishers, the command subscription and the
timers; the first ``activate`` waits for the expected subscribers and command publisher
(``start.*`` parameters), so nobody misses the first sample, then runs. ``deactivate`` puts the
plant in its safe hold and refuses commands (dropped, counted as ``inactive``); as a machine's
hardware does when inactive, a realtime plant goes on publishing its state. The next ``activate``
takes commands again (in lockstep a sample whose command was refused meanwhile is stepped in the
hold, so the loop goes on). ``cleanup`` releases everything and resets the simulation to its
initial state; ``shutdown`` ends the process. ``autostart`` (default true) configures and activates
the node once built, as ``ros2 run`` starts it; ``hydro-stack`` sets it false and drives the
transitions through the standard services.

Safety layer (docs/safety.md): ``safe_hold`` = valves null (commands in flight dropped) and the
load-holding valves locked, entered on a command timeout or deactivate, left with the first
command accepted; ``/diagnostics`` carries ``safety_state`` (``running`` or ``safe_hold``) and
``safety_reason``, ``valve_states`` the locks in ``effort``.

Its run goes out once on ``plant/time_reference`` (transient-local, so a node started later gets
it): the stamp of sample 0 and the system time the run started; a restarted trajectory continues
on that time, a controller follows a restarted plant onto its new grid (docs/safety.md,
"Recovery"). In lockstep a sample waiting for its command is sent again (with its ``/clock``):
after ``RESEND_AFTER`` when a node joined the graph lately (a restarted controller or trajectory
never saw it), and every ``RESEND_EVERY`` whatever the graph did (a node that learned a new run
only after it had dropped sample 0); a second answer to it is stale by its stamp.
``duration`` > 0 stops the run after that many simulated seconds (the node keeps running, idle,
until it is stopped). No mathematics here beyond ``x3 = A1 p1 - A2 p2`` for the ``actuator_pressures`` effort field.
"""

from __future__ import annotations

import sys
from time import perf_counter_ns, process_time_ns
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.subscription import Subscription
from rclpy.timer import Timer
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState, TimeReference

from hydro_common.errors import ConfigError, MessageError
from hydro_common.params import ParamSpec, parse_params
from hydro_plant.fast import compiled_rk4
from hydro_plant.plant import HydraulicManipulatorPlant, measure, plant_specs, truth
from hydro_ros.cdr import CommandCodec, JointStateCodec, encode_clock
from hydro_ros.looptime import GcPauses, IdleCollector, OverloadMonitor, PeriodProfile, set_timer_slack
from hydro_ros.msgs import (
    ACTUATOR_PRESSURES,
    CLOCK,
    DIAGNOSTICS,
    JOINT_STATES,
    TIME_REFERENCE,
    TRUE_JOINT_STATES,
    VALVE_COMMAND,
    VALVE_STATES,
    SampleGrid,
    run_reference,
)
from hydro_ros.node import (
    CLOCK_QOS,
    COMMAND_QOS,
    DIAGNOSTICS_QOS,
    ERROR,
    LOCKSTEP_SPECS,
    LOOP_NODE_SPECS,
    MANAGED_NODE_SPECS,
    OK,
    STATE_QOS,
    TIME_REFERENCE_QOS,
    VALVE_STATES_QOS,
    WARN,
    DropCounter,
    Histogram,
    ManagedHydroNode,
    RCLError,
    diagnostics,
    freeze_heap,
    keep_all,
    run_node,
    steady_clock,
)
from hydro_ros.owner import CommandOwner
from hydro_ros.params import declare_and_read
from hydro_ros.source import attach

NODE_NAME = "plant"
MODES = ("lockstep", "realtime")

#: Parameters of the node itself (the model's are :func:`~hydro_plant.plant.plant_specs`).
PLANT_NODE_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("mode", str, "lockstep: wait for each command, publish /clock; realtime: wall-clock timer",
              choices=MODES, default="realtime"),
    ParamSpec("duration", float, "simulated time after which the plant stops stepping; 0 runs until stopped",
              "s", low=0.0, default=0.0),
    ParamSpec("command_timeout_periods", int, "realtime: a late command is not a lost one: the last command "
              "is kept until it is older than this many control periods, then the safe hold (valves null, "
              "load-holding valves locked); 20 as libfranka's 20 lost packets (docs/safety.md)",
              low=1, high=1000000, default=20),
    ParamSpec("lockstep_warn_after", float, "lockstep: warn when a command is awaited longer than this",
              "s", low=0.0, low_open=True, default=2.0),
    ParamSpec("start.joint_states_subscribers", int,
              "matched joint_states subscriptions awaited before the first sample", low=0, default=1),
    ParamSpec("start.actuator_pressures_subscribers", int,
              "matched actuator_pressures subscriptions awaited before the first sample", low=0, default=1),
    ParamSpec("start.command_publishers", int, "matched valve_command publishers awaited before the first "
              "sample", low=0, default=1),
    ParamSpec("start.true_joint_states_subscribers", int, "matched plant/true_joint_states subscriptions "
              "awaited before the first sample (published with non-ideal sensors only)", low=0, default=0),
    ParamSpec("start.valve_states_subscribers", int, "matched valve_states subscriptions awaited before the first "
              "sample", low=0, default=0),
    ParamSpec("start.clock_subscribers", int, "lockstep: matched /clock subscriptions awaited before the first "
              "sample", low=0, default=0),
    ParamSpec("command_owner", str, "the node whose valve_command is obeyed (the stack's own controller); a new "
              "publisher of that node takes over only once the old one is gone (a restart); empty: the first "
              "publisher heard. Any other publisher's commands are refused, one by one (hydro_ros.owner)",
              default="controller"),
    ParamSpec("diagnostics_period", float, "period of the /diagnostics status (wall clock)", "s",
              low=0.0, low_open=True, default=1.0),
    ParamSpec("realtime_engine", str, "realtime: each RK4 step as one compiled call (hydro_plant.fast; "
              "the model's rigid body compiled, checked against pinocchio) or pinocchio's ABA called from Python "
              "(reference, as lockstep and hydro-sim's reference path)", choices=("compiled", "reference"),
              default="compiled"),
    ParamSpec("overload.window", float, "realtime: the sliding window over which late periods are counted", "s",
              low=0.0, low_open=True, default=1.0),
    ParamSpec("overload.max_late_share", float, "realtime: the weakly-hard bound: more than this share of any "
              "window's periods late (no command within the period, or a tick missed) trips the plant to its "
              "safe hold, reason overload (a starved loop); 1 turns the trip off", low=0.0, high=1.0, default=0.8),
    ParamSpec("overload.resume_late_share", float, "realtime: after an overload trip, commands are obeyed again "
              "once a whole window has passed since the trip with at most this share late (as a loaded machine "
              "keeps up: the hysteresis)", low=0.0, high=1.0, default=0.5),
    ParamSpec("overload.auto_resume", bool, "realtime: resume after an overload trip by itself (false: stay in "
              "the safe hold until the node is deactivated and activated again)", default=True),
    ParamSpec("early_integration", bool, "realtime: integrate a period as soon as its command is in (taken back "
              "if another comes before the period ends), so the tick that ends it only publishes; false: the tick "
              "integrates", default=True),
    ParamSpec("gc_when_idle", bool, "garbage collection at the loop's idle points instead of inside it "
              "(hydro_ros.looptime.IdleCollector)", default=False),
    *MANAGED_NODE_SPECS,
    *LOOP_NODE_SPECS,
    *LOCKSTEP_SPECS,
)

_US = 1e-3  # ns -> us
#: Lockstep: a sample awaiting its command this long [ns] is sent again when an endpoint joined.
RESEND_AFTER = 250_000_000
#: ... for this long [ns] after the graph changed.
RESEND_FOR = 3_000_000_000
#: Lockstep: a sample awaiting its command this long [ns] is sent again, and again each as long.
RESEND_EVERY = 1_000_000_000


class PlantNode(ManagedHydroNode):
    """The plant in a managed node; see the module docstring for the protocol and the lifecycle."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        specs = plant_specs() + PLANT_NODE_SPECS
        values = declare_and_read(self, specs, NODE_NAME)
        core_names = {s.name for s in plant_specs()}
        self.plant = HydraulicManipulatorPlant({k: v for k, v in values.items() if k in core_names}, NODE_NAME)
        own = parse_params(PLANT_NODE_SPECS, {k: v for k, v in values.items() if k not in core_names},
                           self.plant.n, NODE_NAME)
        self.mode: str = own["mode"]
        self.keep_all = self.mode == "lockstep" and bool(own["lockstep_keep_all"])
        self.names = list(self.plant.joint_names)
        self.n = self.plant.n
        self._rate = values["control_rate_hz"]
        self.grid = SampleGrid(self._rate)
        dt = self.plant.control_period
        self.max_steps = max(1, round(own["duration"] / dt)) if own["duration"] > 0.0 else None
        self.timeout_ns = own["command_timeout_periods"] * self.grid.dt_ns
        self.warn_after_ns = int(own["lockstep_warn_after"] * 1e9)
        self.start_counts = (own["start.joint_states_subscribers"], own["start.actuator_pressures_subscribers"],
                             own["start.command_publishers"], own["start.clock_subscribers"])
        self.truth_start, self.valve_start = own["start.true_joint_states_subscribers"], own[
            "start.valve_states_subscribers"]
        self._diagnostics_period = own["diagnostics_period"]
        self._A1, self._A2 = self.plant.hydraulics.A1, self.plant.hydraulics.A2
        self._early_enabled: bool = own["early_integration"]
        if own["overload.resume_late_share"] > own["overload.max_late_share"]:
            raise ConfigError(f"{NODE_NAME}.overload.resume_late_share",
                              f"{own['overload.resume_late_share']} is above overload.max_late_share "
                              f"({own['overload.max_late_share']}): the trip would clear as it trips")
        self._overload_args = (max(1, round(own["overload.window"] / dt)), own["overload.max_late_share"],
                               own["overload.resume_late_share"], own["overload.auto_resume"])
        self.engine = "reference"
        if self.mode == "realtime" and own["realtime_engine"] == "compiled":
            rk4 = compiled_rk4(self.plant)
            if rk4 is not None:  # else the URDF is no serial chain: pinocchio's ABA it is
                self.plant.rk4, self.engine = rk4, "compiled"
        self.plant.step(np.zeros(self.n))  # compiles the integrator before the first sample
        self.plant.reset()
        self._js_codec = JointStateCodec(self.names, JOINT_STATES)
        self._ap_codec = JointStateCodec(self.names, ACTUATOR_PRESSURES)
        self._cmd_codec = CommandCodec(self.names)
        self._valve_codec = JointStateCodec(self.names, VALVE_STATES)
        self._truth_codec = JointStateCodec(self.names, TRUE_JOINT_STATES)
        self.drops = DropCounter(self.get_logger().warning, VALVE_COMMAND)
        self._command_owner: str = own["command_owner"]
        self.owner: Any = None  # CommandOwner of the valve_command subscription, made by configure
        self._steady = steady_clock()
        self._system = Clock(clock_type=ClockType.SYSTEM_TIME)
        self._entities: list[Any] = []
        # created by configure, released by cleanup (Any: the hot paths do not test them for None)
        self.js_pub: Any = None
        self.ap_pub: Any = None
        self.clock_pub: Any = None
        self.diag_pub: Any = None
        self.cmd_sub: Any = None
        self.valve_pub: Any = None
        self.truth_pub: Any = None
        self.run_pub: Any = None
        self._reset_run()
        self.get_logger().info(
            f"{self.mode} plant, {self.n} joints at {self._rate} Hz"
            + (f", {self.max_steps} steps" if self.max_steps else ""))
        freeze_heap()  # before the subscriptions match: no collection pause when the first samples come
        set_timer_slack(own["timer_slack_ns"])
        self._thread_priority: int = own["thread_priority"] if self.mode == "realtime" else 0
        if own["gc_when_idle"]:
            self.collect_when_idle()
        if own["autostart"]:
            self.start_by_itself()

    def _reset_run(self) -> None:
        """The run's state and counters as at construction (and after ``cleanup``)."""
        self.state = "unconfigured"  # unconfigured -> idle -> waiting -> running -> finished | failed
        self.grid = SampleGrid(self._rate)
        self.k = 0  # index of the sample published last (or to publish next, before the start)
        self.u = np.zeros(self.n)  # the latest command accepted (null in the safe hold)
        #: ``running``, or ``safe_hold`` (valves null, load-holding valves locked); why, in ``safety_reason``
        self.safety = "running"
        self.safety_reason = ""
        self.safe_holds: dict[str, int] = {}  # entries into the safe hold, by reason
        self.overload = OverloadMonitor(*self._overload_args)  # realtime: late periods, the overload trip
        self.published = 0
        self.commands = 0
        self.inactive_commands = 0
        # lockstep
        self._awaiting = False
        self._await_since = 0
        self.stalls = 0
        self._stalled = False
        # realtime
        self._tick_timer: Timer | None = None
        self._start_timer: Timer | None = None
        self._epoch_steady = 0
        self._last_cmd: int | None = None  # steady clock [ns]: the last command's arrival the ticks have passed
        self._arrivals: list[int] = []  # steady clock [ns]: arrivals of the commands taken since, ascending
        self._hold_ended_at: int | None = None  # steady [ns]: the arrival that ended a timeout hold, this wake
        self._published_at = 0
        self._timed_out = False
        self.periods = 0  # realtime: periods ended since the first command (while active)
        self.on_time = 0  # ... in which the answer to their own sample came
        self.late = 0  # ... in which no command came at all (the overload rule counts these)
        self._commanded = False  # a command came in the current period
        self.missed_ticks = 0
        self.early_ticks = 0
        self.startup_periods = 0
        self.timeouts = 0
        self.null_periods = 0
        self.lateness = Histogram()
        self.round_trip = Histogram()
        self.arrival = Histogram()  # a command's reception after the start of its sample's period
        # realtime: a tick's integration of the ended periods and its sample's publishing [us]
        self.profile = PeriodProfile("tick", ("step", "publish"))
        self.command_cost = Histogram(resolution_us=1.0)  # realtime: decoding and scheduling a command [us]
        # realtime: the period integrated as soon as its command is in, and how often that was undone
        self._early: Any = None  # the PlantCheckpoint before it
        self._cpu_start: int | None = None
        self.early_cost = Histogram(resolution_us=1.0)
        self.early_undone = 0
        self.gc_pauses = GcPauses.install()
        self.late_applied = 0
        self.last_received_ns = 0  # system clock
        self.max_in_flight = 0
        self.resent = 0  # lockstep: samples sent again (no command came for them)
        self._watched: frozenset[bytes] | None = None  # the endpoints the watchdog saw last
        self._joined_at: int | None = None  # steady clock [ns]: when an endpoint last joined
        self._resent_at = 0  # steady clock [ns]: the last sample sent again
        # commands pair with samples by stamp: each names the sample it answers
        self._last_answered = -1  # the newest sample a command was taken for
        self._inactive_answer = -1  # the sample the last command refused while inactive answered
        self.late_answers = 0  # realtime: commands taken for a sample older than the last published
        self.command_age = Histogram()  # realtime: a command's reception after its sample's stamp [us]

    # -- lifecycle ---------------------------------------------------------------------------
    def configure(self) -> None:
        """Create the publishers, the command subscription and the timers; the plant is ``idle``."""
        # lockstep: keep-all, so a slow recorder or monitor loses nothing and the loop waits for it
        state_qos, valve_qos, clock_qos = ((keep_all(STATE_QOS), keep_all(VALVE_STATES_QOS), keep_all(CLOCK_QOS))
                                           if self.keep_all else (STATE_QOS, VALVE_STATES_QOS, CLOCK_QOS))
        self.js_pub = self.create_publisher(JointState, JOINT_STATES, state_qos)
        self.ap_pub = self.create_publisher(JointState, ACTUATOR_PRESSURES, state_qos)
        self.clock_pub = self.create_publisher(ClockMsg, CLOCK, clock_qos) if self.mode == "lockstep" else None
        self.diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS, DIAGNOSTICS_QOS)
        self.valve_pub = self.create_publisher(JointState, VALVE_STATES, valve_qos)
        self.run_pub = self.create_publisher(TimeReference, TIME_REFERENCE, TIME_REFERENCE_QOS)
        self.truth_pub = (None if self.plant.sensors.ideal
                          else self.create_publisher(JointState, TRUE_JOINT_STATES, state_qos))
        # the hot topics go as CDR bytes (hydro_ros.cdr): the same messages, without the object cost
        on_command: Any = self._on_command
        self.cmd_sub = self.create_subscription(JointState, VALVE_COMMAND, on_command, COMMAND_QOS, raw=True)
        # each command with its publisher's GID (the owner is a publisher, not a name) and reception time
        if not attach(self.cmd_sub, received=True):
            raise ConfigError(f"{NODE_NAME}.command_owner", "rcl is not reachable through ctypes: the plant cannot "
                              "tell which publisher sent a command, and obeys none")
        self.owner = CommandOwner(self, self.cmd_sub, self._command_owner)
        self._entities = [e for e in (self.js_pub, self.ap_pub, self.clock_pub, self.diag_pub, self.valve_pub,
                                      self.truth_pub, self.run_pub, self.cmd_sub) if e is not None]
        self._entities.append(self.create_timer(0.1, self._watchdog, clock=self._steady))
        self._entities.append(self.create_timer(self._diagnostics_period, self.publish_diagnostics,
                                                clock=self._steady))
        self.state = "idle"

    def activate(self) -> None:
        """First activation: wait for the ``start.*`` subscribers, then run. Later ones: take commands
        again (the safe hold ends with the first one; lockstep: a sample whose command was refused
        while inactive is stepped in the hold, so the loop goes on)."""
        if self.state == "idle":
            self.enter_realtime(self._thread_priority)  # the loop's threads (mlockall takes ~0.5 s), realtime only
            self.state = "waiting"
            self.get_logger().info(
                f"waiting for subscribers (joint_states {self.start_counts[0]}, actuator_pressures "
                f"{self.start_counts[1]}, valve_command publishers {self.start_counts[2]})")
            self._start_timer = self.create_timer(0.005, self._try_start, clock=self._steady)
            return
        self.overload.reset()  # an activation is the operator's reset of an overload trip
        if self.mode == "lockstep" and self.state == "running" and self._awaiting and self._inactive_answer == self.k:
            self._inactive_answer = -1
            self._awaiting = False
            self._last_answered = self.k  # its answers, should more come, are stale
            if self._advance():
                self._publish_sample(self.grid.stamp_ns(self.k))
                self._await()

    def deactivate(self) -> None:
        """Valves to null, load-holding valves locked; commands are refused until activate."""
        self._enter_safe_hold("inactive", "deactivated")
        if self.state == "waiting":  # not started yet: back to idle
            self._stop_start_timer()
            self.state = "idle"

    def cleanup(self) -> None:
        """Release every entity and reset the simulation to its initial state."""
        self._stop_start_timer()
        if self._tick_timer is not None:
            self.destroy_timer(self._tick_timer)
        for entity in self._entities:
            if isinstance(entity, Timer):
                self.destroy_timer(entity)
            elif isinstance(entity, Subscription):
                self.destroy_subscription(entity)
            else:
                self.destroy_publisher(entity)
        self._entities = []
        self.js_pub = self.ap_pub = self.clock_pub = self.diag_pub = self.cmd_sub = None
        self.valve_pub = self.truth_pub = self.run_pub = self.owner = None
        self.plant.reset()
        self._reset_run()

    def _stop_start_timer(self) -> None:
        if self._start_timer is not None:
            self._start_timer.cancel()
            self.destroy_timer(self._start_timer)
            self._start_timer = None

    # -- the safety layer --------------------------------------------------------------------
    def _enter_safe_hold(self, reason: str, detail: str) -> None:
        """Valves to null and load-holding valves locked, for ``reason`` (kept in ``safety_reason``)."""
        self._undo_early()
        self.u = np.zeros(self.n)
        self.plant.override(self.u)  # commands still in flight (actuation delay) do not act either
        self.plant.lock()
        if self.safety != "safe_hold" or self.safety_reason != reason:
            self.safety, self.safety_reason = "safe_hold", reason
            self.safe_holds[reason] = self.safe_holds.get(reason, 0) + 1
            # throttled: on a loaded machine short timeouts may come and go many times a second
            self.get_logger().warning(f"safe hold ({reason}): {detail}; valves null, load-holding valves locked "
                                      f"(safe holds so far: {self.safe_holds})", throttle_duration_sec=1.0)

    def _release(self) -> None:
        self._undo_early()
        self.plant.unlock()
        if self.safety != "running":
            self.get_logger().info(f"valve commands accepted again after the safe hold ({self.safety_reason})",
                                   throttle_duration_sec=1.0)
            self.safety, self.safety_reason = "running", ""

    # -- start -------------------------------------------------------------------------------
    def ready(self) -> bool:
        """True once the ``start.*`` subscribers and publishers have matched."""
        js, ap, cmd, clock = self.start_counts
        return (self.js_pub.get_subscription_count() >= js and self.ap_pub.get_subscription_count() >= ap
                and self.cmd_sub.get_publisher_count() >= cmd
                and (self.clock_pub is None or self.clock_pub.get_subscription_count() >= clock)
                and self.valve_pub.get_subscription_count() >= self.valve_start
                and (self.truth_pub is None or self.truth_pub.get_subscription_count() >= self.truth_start))

    def _try_start(self) -> None:
        if self.state != "waiting" or not self.ready():
            return
        self._stop_start_timer()
        self.state = "running"
        self.get_logger().info("subscribers matched: running")
        started = self._system.now().nanoseconds
        if self.mode == "lockstep":
            self.run_pub.publish(run_reference(self.grid.origin_ns, started))
            self._publish_sample(self.grid.stamp_ns(0))
            self._await()
        else:
            self._tick_timer = self.create_timer(self.grid.dt, self._tick, clock=self._steady)
            self._epoch_steady, origin = self._tick_epoch(self._tick_timer)
            self.grid = self.grid.with_origin(origin)
            self.run_pub.publish(run_reference(self.grid.origin_ns, started))
            self._cpu_start = process_time_ns()  # the process's CPU time per period, in stats()
            self._tick()

    def _tick_epoch(self, timer: Timer) -> tuple[int, int]:
        """The tick timer's phase [ns, steady clock] and the same instant on the system clock, the
        origin of the sample grid: sample ``k`` is stamped at the instant its tick is due.

        Both come from one pair of clock reads, nothing between them: the stamps and the arrival times
        measured against them are system time, the ticks steady time, and any offset between the two
        epochs would be a delay of the plant's own making in every period (a publish between the reads
        once put the grid 0.6 ms before the ticks: every sample went out 0.6 ms after its stamp and every
        command acted that much later than the controller's nominal delay)."""
        steady, system = self._steady.now().nanoseconds, self._system.now().nanoseconds
        until = timer.time_until_next_call()
        # the timer fires at its creation + k periods (rcl: drift-free); it was created before the reads
        epoch = steady + (until if until is not None else 0) - self.grid.dt_ns
        return epoch, system - (steady - epoch)

    # -- samples -----------------------------------------------------------------------------
    def _publish_sample(self, stamp_ns: int) -> None:
        self.published += 1
        m = measure(self.plant)
        try:
            self.js_pub.publish(self._js_codec.encode(stamp_ns, m.position, m.velocity, m.effort))
            x3 = self._A1 * m.pressure_1 - self._A2 * m.pressure_2
            self.ap_pub.publish(self._ap_codec.encode(stamp_ns, m.pressure_1, m.pressure_2, x3))
            self._publish_plant_states(stamp_ns)
            if self.clock_pub is not None:
                self.clock_pub.publish(encode_clock(stamp_ns))
        except RCLError as exc:  # keep-all: a reader took nothing for the writers' whole max_blocking_time
            self.state = "failed"
            self.fail(f"sample {self.k} could not be published ({str(exc).split(',')[0]}): a reliable subscriber "
                      f"has not taken the last samples (lockstep_keep_all waits for it up to max_blocking_time)")

    # -- valve states and the truth ----------------------------------------------------------
    def _publish_plant_states(self, stamp_ns: int) -> None:
        """``valve_states`` of the sample (spool positions; the command acting at its instant, i.e.
        over the end of the period that led to it), and the truth if the sensors are not ideal."""
        plant = self.plant
        locked = np.full(self.n, 1.0 if plant.locked else 0.0)  # every joint's valves lock together
        self.valve_pub.publish(self._valve_codec.encode(stamp_ns, plant.spool, plant.applied_command, locked))
        if self.truth_pub is not None:
            t = truth(plant)
            self.truth_pub.publish(self._truth_codec.encode(stamp_ns, t.position, t.velocity, t.effort))

    def _step(self, u: np.ndarray) -> bool:
        """Lockstep: hand over ``u`` and step one period; False (and the node failed) if it diverged."""
        self.plant.step(u)
        return self._check_finite()

    def _integrate(self) -> bool:
        """Realtime: the period that ended, with the commands as they arrived; False if it diverged."""
        self.plant.advance()
        return self._check_finite()

    def _check_finite(self) -> bool:
        if not np.all(np.isfinite(self.plant.x)):
            self.state = "failed"
            self.fail(f"the simulation diverged at t = {self.plant.t:.4f} s (non-finite state)")
            return False
        return True

    def _advance(self) -> bool:
        """Step one period with the held command; False when the run is over (finished or failed).

        In realtime the physics holds still until the first valve command arrives (the machine rests
        with its valves closed while the controller starts); the sample grid goes on meanwhile.
        """
        if self.mode == "lockstep":
            if not self._step(self.u):
                return False
        elif self._early is not None:  # integrated when its command came in
            self._early = None
        elif self.commands and not self._integrate():
            return False
        self.k += 1
        if self.max_steps is not None and self.k >= self.max_steps:
            self._finish()
            return False
        return True

    def _finish(self) -> None:
        self.state = "finished"
        self._awaiting = False
        if self._tick_timer is not None:
            self._tick_timer.cancel()
        self.get_logger().info(f"finished: {self.published} samples, last t = {self.grid.time(self.k - 1):.4f} s")
        self.publish_diagnostics()

    # -- lockstep ----------------------------------------------------------------------------
    def _await(self) -> None:
        self._awaiting = True
        self._await_since = self._steady.now().nanoseconds

    def _answered(self, stamp: int) -> int:
        """The index of the sample a command answers (its stamp); raises :class:`MessageError` for a
        stamp that names no sample of this run awaiting a command: off the grid (``stamp``), of a
        sample not published yet (``future``), or answered already or of an earlier run (``stale``).
        Lockstep takes only the answer to the sample it waits for; realtime any newer than the last
        taken (late is not lost)."""
        j, rest = divmod(stamp - self.grid.origin_ns, self.grid.dt_ns)
        if rest:
            raise MessageError("stamp", f"stamp {stamp} ns names no sample: off the grid {self.grid.origin_ns} + "
                                        f"k * {self.grid.dt_ns} ns")
        if not self.published or j > self.k:
            raise MessageError("future", f"it answers sample {j}, not published yet")
        if j < 0 or j <= self._last_answered or (self.mode == "lockstep" and (j < self.k or not self._awaiting)):
            raise MessageError("stale", f"it answers sample {j}, answered already or not awaited (the last "
                                        f"published is {self.k})")
        return int(j)

    def _on_command(self, msg: bytes, gid: bytes, received_ns: int = 0) -> None:
        t0 = perf_counter_ns()
        try:
            stamp, u = self._cmd_codec.decode(msg)
        except MessageError as exc:
            self.drops.drop(exc.reason, exc.message)
            return
        if (refused := self.owner.admit(gid)) is not None:
            self.drops.drop("foreign_publisher", f"{refused}; not applied")
            return
        try:
            j = self._answered(stamp)
        except MessageError as exc:
            self.drops.drop(exc.reason, f"{exc.message}; not applied")
            return
        if not self.is_active:
            self.inactive_commands += 1
            self._inactive_answer = j  # activate steps the sample waiting for it, in the hold
            self.drops.drop("inactive", f"the plant is {self.lifecycle_state}; not applied")
            return
        if self.safety != "running" and not self.overload.tripped:
            self._release()
        self._last_answered = j
        if self.mode == "lockstep":
            self.commands += 1
            if self._stalled:
                self._stalled = False
                self.get_logger().info("valve command arrived: lockstep continues")
            self._awaiting = False
            self.u = u
            if self._advance():
                self._publish_sample(self.grid.stamp_ns(self.k))
                self._await()
        elif self.overload.tripped:  # the overload's safe hold: the command is timed, not applied
            self._arrivals.append(self._steady.now().nanoseconds)
            self._timed_out = False
            self._commanded = True
            if self._awaiting and j == self.k:
                self._awaiting = False
                self.on_time += 1
            self.drops.drop("overload", "the plant is in its overload safe hold; not applied")
        else:
            now = self._steady.now().nanoseconds
            system_now = self._system.now().nanoseconds
            self.u = u
            # acts from its arrival within the current period (that of sample k), plus the delay
            self.last_received_ns = received_ns or self._system.now().nanoseconds
            arrival_ns = self.last_received_ns - self.grid.stamp_ns(self.k)
            if arrival_ns < 0:  # received in a period the physics has integrated already: acts from now
                self.late_applied += 1
            self.arrival.add(arrival_ns * _US)
            self._undo_early()  # a second command in this period: the period is integrated again
            self.plant.command(u, arrival_ns * 1e-9)
            self.max_in_flight = max(self.max_in_flight, self.plant.schedule.in_flight)
            self.commands += 1
            # its arrival on the steady clock: taken late (a stalled loop), it still counts from then
            arrived = now - max(0, system_now - self.last_received_ns)
            self._arrivals.append(arrived)
            if self._timed_out and self._hold_ended_at is None:  # it ends the timeout: the periods before it
                self._hold_ended_at = arrived  # that the tick has still to pass were in that hold
            self._timed_out = False
            self._commanded = True
            self.command_age.add((self.last_received_ns - stamp) * _US)
            if j < self.k:
                self.late_answers += 1  # late is not lost: it acts from its arrival on
            elif self._awaiting:  # the answer to the sample that went out last, within its period
                self._awaiting = False
                self.on_time += 1
                self.round_trip.add((now - self._published_at) * _US)
            self.command_cost.add((perf_counter_ns() - t0) * _US)
            self._integrate_early()
        IdleCollector.collect_if_due()  # the period's command is in: nothing is due before the next tick

    def _integrate_early(self) -> None:
        """Realtime: integrate the current period now that its command is in, so the tick that ends
        it only publishes (the sample-to-command chain then holds no integration). What comes
        before the period ends (another command, a safe hold) takes it back (:meth:`_undo_early`)."""
        if (not self._early_enabled or self._early is not None or self.state != "running" or not self.published
                or not self.commands or not self.is_active or self.safety != "running"):
            return
        t0 = perf_counter_ns()
        saved = self.plant.checkpoint()
        if self._integrate():
            self._early = saved
            self.early_cost.add((perf_counter_ns() - t0) * _US)

    def _undo_early(self) -> None:
        """Take back the early integration of the current period (its inputs changed)."""
        if self._early is not None:
            self.plant.restore(self._early)
            self._early = None
            self.early_undone += 1

    def _watchdog(self) -> None:
        if self.mode != "lockstep":
            return
        self._watch_graph()
        if not self._awaiting:
            return
        waited = self._steady.now().nanoseconds - self._await_since
        self._resend_if_missed(waited)
        if waited > self.warn_after_ns and not self._stalled:
            self._stalled = True
            self.stalls += 1
            self.get_logger().warning(f"lockstep: no valve command for sample {self.k} "
                                      f"(t = {self.grid.time(self.k):.4f} s) after {waited * 1e-9:.1f} s; waiting")
            self.publish_diagnostics()

    def _graph(self) -> frozenset[bytes]:
        """The endpoints that take the sample or answer it: a set, not counts, so a node that joins as
        a killed one's lease ends is still a change."""
        ids: set[bytes] = set()
        for topic, info in ((self.js_pub.topic_name, self.get_subscriptions_info_by_topic),
                            (self.ap_pub.topic_name, self.get_subscriptions_info_by_topic),
                            (self.clock_pub.topic_name, self.get_subscriptions_info_by_topic),
                            (self.cmd_sub.topic_name, self.get_publishers_info_by_topic)):
            ids.update(bytes(i.endpoint_gid) for i in info(topic))
        return frozenset(ids)

    def _watch_graph(self) -> None:
        """Note when an endpoint joined (whether or not a sample waits: one that joined just before
        the wait began may have missed the sample too)."""
        graph = self._graph()
        if self._watched is not None and graph - self._watched and self.commands:
            self._joined_at = self._steady.now().nanoseconds  # (not the matching at start-up)
        self._watched = graph

    def _resend_if_missed(self, waited: int) -> None:
        """Send the waiting sample (and its ``/clock``) again: every watchdog tick once it waited
        :data:`RESEND_AFTER` if an endpoint joined within the last :data:`RESEND_FOR` (a restarted
        controller or trajectory never got it: volatile topics; a subscription the plant matched may
        not have matched the plant yet), and every :data:`RESEND_EVERY` once it waited that long
        whatever the graph did (a node that learned a new run only after its sample 0 dropped it)."""
        now = self._steady.now().nanoseconds
        joined = self._joined_at is not None and now - self._joined_at < RESEND_FOR
        if not ((joined and waited >= RESEND_AFTER)
                or (waited >= RESEND_EVERY and now - self._resent_at >= RESEND_EVERY)):
            return
        self._resent_at = now
        self.resent += 1
        self.get_logger().info(f"lockstep: sample {self.k} sent again (no command for it after "
                               f"{waited * 1e-9:.2f} s{', a node joined' if joined else ''})",
                               throttle_duration_sec=1.0)
        self._publish_sample(self.grid.stamp_ns(self.k))
        self.published -= 1  # the same sample: counted once

    # -- realtime ----------------------------------------------------------------------------
    def _tick(self) -> None:
        """Integrate the periods that ended (with the commands as they arrived), then publish the sample."""
        if self.state != "running":
            return
        now = self._steady.now().nanoseconds
        due = (now - self._epoch_steady) // self.grid.dt_ns
        if self.published and due <= self.k:  # a late timer catching up: sample k is out, its period not over
            self.early_ticks += 1
            return
        self.profile.begin()
        if self.published:
            late = False
            missed = max(0, due - self.k - 1)
            if self.commands and self.is_active:
                self.periods += 1 + missed
            if not self._commanded and self.is_active:  # no command came during the last period
                if self.commands:
                    self.late += 1
                    late = True
                else:
                    self.startup_periods += 1  # the controller has not answered yet
            self.missed_ticks += missed  # the executor skipped ticks: the physics does not wait
            if self.commands and (self.safety == "running" or self.overload.tripped):
                self._watch_load(late, missed)
            while self.k < due:
                # each period ends at its own grid instant: a tick that comes late (the process was
                # descheduled) must not stretch the last command over the periods it missed
                instant = min(now, self._epoch_steady + (self.k + 1) * self.grid.dt_ns)
                # the period that ends now counts every command taken (one may have come while the
                # tick was late); a period missed before it only those that had come by its end
                self._pass_arrivals(instant if self.k < due - 1 else None)
                self._check_timeout(instant)
                if not self._advance():
                    return
            self._pass_arrivals(None)
        self._hold_ended_at = None
        self.profile.lap("step")
        self.lateness.add((now - (self._epoch_steady + self.k * self.grid.dt_ns)) * _US)
        self._publish_sample(self.grid.stamp_ns(self.k))
        self._published_at = now
        self._awaiting = True
        self._commanded = False
        self.profile.lap("publish")
        self.profile.end()

    def _watch_load(self, late: bool, missed: int) -> None:
        """Count the periods that ended (a missed tick is a late period) and trip or clear the overload."""
        monitor = self.overload
        for i in range(1 + missed):
            change = monitor.record(late or i > 0)
            if change is True:
                share = monitor.late_share
                self._enter_safe_hold("overload", f"{100 * share:.0f} % of the last {monitor.window} periods "
                                      f"late (limit {100 * monitor.max_late / monitor.window:.0f} %): the loop "
                                      "cannot keep up")
                self.get_logger().error(f"overload: {100 * share:.0f} % of the last {monitor.window} periods late; "
                                        "safe hold until the loop keeps up again", throttle_duration_sec=1.0)
                self.publish_diagnostics()
            elif change is False:
                self.get_logger().info("overload cleared: the loop keeps up again; the next command is obeyed",
                                       throttle_duration_sec=1.0)

    def _pass_arrivals(self, until: int | None) -> None:
        """``_last_cmd``: the latest arrival at or before ``until`` (None: all of them). A tick that
        catches up several periods checks each against the commands that had come by its end, not
        against one that came later in the stall."""
        arrivals = self._arrivals
        while arrivals and (until is None or arrivals[0] <= until):
            self._last_cmd = arrivals.pop(0)

    def _check_timeout(self, now: int) -> None:
        """Safe hold when the last command is older than the timeout (inactive: the hold is on already)."""
        if (self._last_cmd is None or now - self._last_cmd <= self.timeout_ns
                or self.safety_reason in ("inactive", "overload")):
            return
        if self._hold_ended_at is not None and now < self._hold_ended_at:
            self.null_periods += 1  # still the hold a command taken this wake ended, later: not a new timeout
            return
        if not self._timed_out:
            self._timed_out = True
            self.timeouts += 1
            self._enter_safe_hold("command_timeout", f"no valve command for {(now - self._last_cmd) * 1e-6:.1f} "
                                  f"ms (timeout {self.timeout_ns * 1e-6:.1f} ms)")
        self.null_periods += 1

    # -- health ------------------------------------------------------------------------------
    def stats(self) -> dict[str, Any]:
        """Counters and timing of the run so far (the values of the ``/diagnostics`` status)."""
        values: dict[str, Any] = {
            "mode": self.mode, "engine": self.engine, "state": self.state, "samples": self.published,
            "sim_time": self.grid.time(max(self.published - 1, 0)),
            "commands": self.commands, "dropped_commands": self.drops.total,
            "dropped_by_reason": self.drops.counts,
            "command_publishers": self.cmd_sub.get_publisher_count() if self.cmd_sub is not None else 0,
            "command_owner": self.owner.owner if self.owner is not None else "",
            "foreign_publishers": ",".join(self.owner.intruders) if self.owner is not None else "",
            "lifecycle_state": self.lifecycle_state, "safety_state": self.safety,
            "safety_reason": self.safety_reason or "none", "safe_holds": self.safe_holds,
            "scheduler": self.realtime_setup.scheduler, "loop_thread_cpu_share": self.loop_share,
        }
        if self.mode == "lockstep":
            values["stalls"] = self.stalls
            values["resent_samples"] = self.resent
        else:
            periods = self.periods
            values.update({
                "periods": periods, "on_time": self.on_time, "late": self.late,
                # every thread of the process (the middleware's too; in-process: the other nodes' as well)
                "cpu_per_period_us": ((process_time_ns() - self._cpu_start) * _US / periods
                                      if periods and self._cpu_start is not None else float("nan")),
                "on_time_share": self.on_time / periods if periods else float("nan"),
                "startup_periods": self.startup_periods, "missed_ticks": self.missed_ticks,
                "early_ticks": self.early_ticks,
                "timeouts": self.timeouts, "null_periods": self.null_periods,
                **self.lateness.summary("tick_lateness"), **self.round_trip.summary("command_round_trip"),
                **self.arrival.summary("command_arrival"), **self.profile.summary(), **self.gc_pauses.summary(),
                "gc_when_idle": self._holds_collector, "gc_idle_collections": IdleCollector.collections,
                **self.command_cost.summary("command_handling"), **self.command_age.summary("command_age"),
                "late_answers": self.late_answers,
                **self.early_cost.summary("early_step"), "early_steps_undone": self.early_undone,
                "command_arrival_p90_us": self.arrival.percentile(90.0),
                "max_commands_in_flight": self.max_in_flight,
                "late_applied_commands": self.late_applied,
                "overload_trips": self.overload.trips, "overload_tripped": self.overload.tripped,
                "late_share_window": self.overload.late_share, "late_share_window_max": self.overload.worst_share,
            })
        return values

    def publish_diagnostics(self) -> None:
        IdleCollector.collect_if_due()  # a backstop, should the loop's idle points not come (no commands)
        if self.diag_pub is None:  # not configured
            return
        self.look_at_loop_load()
        self.owner.look()
        if self.failure is not None:
            level, message = ERROR, self.failure
        elif self.owner.intruders:
            level, message = ERROR, (f"valve_command: commands from {', '.join(self.owner.intruders)} refused; "
                                     f"only {self.owner.owner}'s publisher is obeyed")
        elif self._stalled:
            level, message = WARN, f"lockstep stalled: waiting for the valve command of sample {self.k}"
        elif self.overload.tripped:
            level, message = ERROR, (f"overload: {100 * self.overload.late_share:.0f} % of the last "
                                     f"{self.overload.window} periods late; safe hold, valves null, load-holding "
                                     "valves locked")
        elif self.safety != "running":
            level, message = WARN, f"safe hold ({self.safety_reason}): valves null, load-holding valves locked"
        elif self.state == "waiting":
            level, message = OK, "waiting for subscribers"
        else:
            level, message = OK, self.state
        self.diag_pub.publish(diagnostics(self, level, message, self.stats()))


def main(args: list[str] | None = None) -> int:
    """``ros2 run hydro_plant plant_node --ros-args --params-file config/wrist_3dof.yaml``."""
    return run_node(PlantNode, args, NODE_NAME)


if __name__ == "__main__":
    sys.exit(main())
