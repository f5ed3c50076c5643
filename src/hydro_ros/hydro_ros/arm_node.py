"""The arm node: any :class:`~hydro_common.arm.ArmInterface` as a managed ROS 2 node.

The plant node (``hydro_plant.plant_node``) is this node over the simulator; a driver for a real
arm is this node over the driver's arm (docs/hardware.md). It publishes the sample
(``joint_states``, ``actuator_pressures``), ``valve_states``, the truth where the arm has it, its
run on ``plant/time_reference`` and its health on ``/diagnostics``, and writes each
``valve_command`` to the arm (docs/interfaces.md). The two modes are clocks of
:mod:`hydro_ros.arm_clock`: ``lockstep`` owns simulated time and steps when the answer to its
sample is in; ``realtime`` ticks on the wall clock and writes each command from its measured
arrival (docs/ros_stack.md). The lifecycle states and the safety layer's holds are those of
docs/ros_stack.md and docs/safety.md (:mod:`hydro_ros.supervisor`). No mathematics here beyond
``x3 = A1 p1 - A2 p2`` for the ``actuator_pressures`` effort field (the arm's ``areas``).
"""

from __future__ import annotations

from collections.abc import Callable
from time import perf_counter_ns, time_ns
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.timer import Timer
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState, TimeReference

from hydro_common.arm import ArmInterface
from hydro_common.errors import ConfigError, MessageError
from hydro_common.params import ParamSpec, parse_params
from hydro_ros.arm_clock import LockstepClock, RealtimeClock
from hydro_ros.arm_params import ARM_NODE_SPECS, ArmSettings
from hydro_ros.arm_topics import ArmCodecs, ArmTopics
from hydro_ros.cdr import encode_clock
from hydro_ros.handoff import LoopPublisher, local_topics
from hydro_ros.looptime import OverloadMonitor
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
)
from hydro_ros.node import (
    CLOCK_QOS,
    COMMAND_QOS,
    DIAGNOSTICS_QOS,
    ERROR,
    OK,
    STATE_QOS,
    TIME_REFERENCE_QOS,
    VALVE_STATES_QOS,
    WARN,
    DropCounter,
    ManagedHydroNode,
    RCLError,
    diagnostics,
    keep_all,
    steady_clock,
)
from hydro_ros.owner import CommandOwner, LocalOwner
from hydro_ros.params import declare_and_read
from hydro_ros.source import attach
from hydro_ros.supervisor import SafetySupervisor

#: ``(the arm's parameter values, the node's own) -> the arm``: how an arm node builds its arm.
ArmFactory = Callable[[dict[str, Any], dict[str, Any]], ArmInterface]


class ArmNode(ManagedHydroNode):
    """An arm in a managed node; see the module docstring for the protocol and the lifecycle.

    Args:
        node_name: the node's name, and its params-file section.
        arm_specs: the arm's own parameters (declared with the node's, :data:`ARM_NODE_SPECS`).
        make_arm: builds the arm from its parameter values and the node's (``mode`` among them).

    Raises:
        ConfigError: a parameter the node or the arm refuses (the node does not start).
    """

    def __init__(self, node_name: str, arm_specs: tuple[ParamSpec, ...], make_arm: ArmFactory,
                 **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        self.build_or_destroy(lambda: self._build(node_name, arm_specs, make_arm))

    def _build(self, node_name: str, arm_specs: tuple[ParamSpec, ...], make_arm: ArmFactory) -> None:
        """Read and check the parameters, make the arm and the codecs; start by itself with ``autostart``."""
        self.node_name = node_name
        values = declare_and_read(self, arm_specs + ARM_NODE_SPECS, node_name)
        arm_names = {s.name for s in arm_specs}
        own = parse_params(ARM_NODE_SPECS, {k: v for k, v in values.items() if k not in arm_names},
                           None, node_name)
        self.arm: ArmInterface = make_arm({k: v for k, v in values.items() if k in arm_names}, own)
        self.n = len(self.arm.joint_names)
        grid = SampleGrid(self.arm.control_rate_hz)
        self.settings = ArmSettings.read(own, 1.0 / self.arm.control_rate_hz, grid.dt_ns, node_name)
        self.realtime_priority = self.settings.thread_priority  # the loop's threads, from activation on
        self.codecs = ArmCodecs.of(self.arm)
        self.drops = DropCounter(self.get_logger().warning, VALVE_COMMAND)
        self._steady = steady_clock()
        self._system = Clock(clock_type=ClockType.SYSTEM_TIME)
        self.topics = ArmTopics()  # made by configure, released by cleanup
        self._reset_run()
        self.get_logger().info(
            f"{self.settings.mode} {node_name}, {self.n} joints at {self.arm.control_rate_hz} Hz"
            + (f", {self.settings.max_steps} steps" if self.settings.max_steps else ""))
        self.timer_slack_ns: int = own["timer_slack_ns"]  # set on the loop thread by hydro_ros.runtime
        if own["autostart"]:
            self.start_by_itself()

    def _reset_run(self) -> None:
        """The run's state and counters as at construction (and after ``cleanup``)."""
        self.state = "unconfigured"  # unconfigured -> idle -> waiting -> running -> finished | failed
        self.grid = SampleGrid(self.arm.control_rate_hz)
        self.k = 0  # index of the sample published last (or to publish next, before the start)
        self.u = np.zeros(self.n)  # the latest command accepted (null in the safe hold)
        log = self.get_logger()
        # throttled: on a loaded machine short timeouts may come and go many times a second
        self.supervisor = SafetySupervisor(
            self.arm, self.settings.timeout_ns, OverloadMonitor(*self.settings.overload),
            lambda line: log.warning(line, throttle_duration_sec=1.0),
            lambda line: log.info(line, throttle_duration_sec=1.0), self._forget_command)
        self.published = 0
        self.commands = 0
        self.inactive_commands = 0
        self._awaiting = False  # the sample published last waits for its answer
        self._start_timer: Timer | None = None
        # commands pair with samples by stamp: each names the sample it answers
        self._last_answered = -1  # the newest sample a command was taken for
        self._inactive_answer = -1  # the sample the last command refused while inactive answered
        self.clock: LockstepClock | RealtimeClock = (LockstepClock if self.settings.sim_time else RealtimeClock)(self)

    # -- lifecycle ---------------------------------------------------------------------------
    def configure(self) -> None:
        """Create the publishers, the command subscription and the timers; the plant is ``idle``."""
        cfg, t = self.settings, ArmTopics()
        self.topics = t
        # lockstep: keep-all, so a slow recorder or monitor loses nothing and the loop waits for it
        state_qos, valve_qos, clock_qos = ((keep_all(STATE_QOS), keep_all(VALVE_STATES_QOS), keep_all(CLOCK_QOS))
                                           if cfg.keep_all else (STATE_QOS, VALVE_STATES_QOS, CLOCK_QOS))
        t.joint_states = self.create_publisher(JointState, JOINT_STATES, state_qos)
        t.actuator_pressures = self.create_publisher(JointState, ACTUATOR_PRESSURES, state_qos)
        t.clock = self.create_publisher(ClockMsg, CLOCK, clock_qos) if cfg.sim_time else None
        t.diagnostics = self.create_publisher(DiagnosticArray, DIAGNOSTICS, DIAGNOSTICS_QOS)
        t.valve_states = self.create_publisher(JointState, VALVE_STATES, valve_qos)
        t.run = self.create_publisher(TimeReference, TIME_REFERENCE, TIME_REFERENCE_QOS)
        t.truth = (self.create_publisher(JointState, TRUE_JOINT_STATES, state_qos) if self.codecs.truth is not None
                   else None)
        t.entities = [e for e in (t.joint_states, t.actuator_pressures, t.clock, t.diagnostics, t.valve_states,
                                  t.truth, t.run) if e is not None]
        if cfg.handoff:  # the in-process controller's commands, and the sample to it, without the middleware
            t.loop_pubs = [LoopPublisher(self, pub) for pub in (t.joint_states, t.actuator_pressures, t.valve_states)]
            t.joint_states, t.actuator_pressures, t.valve_states = t.loop_pubs
            if t.truth is not None:
                t.truth = LoopPublisher(self, t.truth)
                t.loop_pubs.append(t.truth)
            t.local_command = local_topics(self).read(self, VALVE_COMMAND, self._on_local_command, COMMAND_QOS.depth)
            t.owner = LocalOwner(cfg.command_owner)
        else:
            # the hot topics go as CDR bytes (hydro_ros.cdr): the same messages, without the object cost
            on_command: Any = self._on_command
            t.command = self.create_subscription(JointState, VALVE_COMMAND, on_command, COMMAND_QOS, raw=True)
            # each command with its publisher's GID (the owner is a publisher, not a name) and reception time
            if not attach(t.command, received=True):
                raise ConfigError(f"{self.node_name}.command_owner", "rcl is not reachable through ctypes: the node "
                                  "cannot tell which publisher sent a command, and obeys none")
            t.owner = CommandOwner(self, t.command, cfg.command_owner)
            t.entities.append(t.command)
        t.entities.append(self.create_timer(0.1, self._watchdog, clock=self._steady))
        t.entities.append(self.create_timer(cfg.diagnostics_period, self.publish_diagnostics, clock=self._steady))
        self.state = "idle"

    def activate(self) -> None:
        """First activation: wait for the ``start.*`` subscribers, then run. Later ones: take commands
        again (the safe hold ends with the first one; lockstep: a sample whose command was refused
        while inactive is stepped in the hold, so the loop goes on)."""
        if self.state == "idle":
            self.state = "waiting"
            counts = self.settings.start_counts
            self.get_logger().info(
                f"waiting for subscribers (joint_states {counts[0]}, actuator_pressures "
                f"{counts[1]}, valve_command publishers {counts[2]})")
            self._start_timer = self.create_timer(0.005, self._try_start, clock=self._steady)
            return
        self.overload.reset()  # an activation is the operator's reset of an overload trip
        self.clock.reactivated()

    def deactivate(self) -> None:
        """Valves to null, load-holding valves locked; commands are refused until activate."""
        self._enter_safe_hold("inactive", "deactivated")
        if self.state == "waiting":  # not started yet: back to idle
            self._stop_start_timer()
            self.state = "idle"

    def cleanup(self) -> None:
        """Release every entity and reset the arm (a simulator: to its initial state)."""
        self._stop_start_timer()
        self.clock.stop()
        t = self.topics
        self.release_entities(t.entities)
        t.entities = []
        for pub in t.loop_pubs:
            pub.close()
        t.loop_pubs = []
        if t.local_command is not None:
            local_topics(self).unread(t.local_command)
            t.local_command = None
        self.topics = ArmTopics()
        self.arm.reset()
        self._reset_run()

    def _stop_start_timer(self) -> None:
        if self._start_timer is not None:
            self._start_timer.cancel()
            self.destroy_timer(self._start_timer)
            self._start_timer = None

    # -- the safety layer (hydro_ros.supervisor) -------------------------------------------
    @property
    def safety(self) -> str:
        """``running``, or ``safe_hold`` (valves null, load-holding valves locked)."""
        return self.supervisor.state

    @property
    def safety_reason(self) -> str:
        return self.supervisor.reason

    @property
    def overload(self) -> OverloadMonitor:
        return self.supervisor.overload

    @property
    def timeouts(self) -> int:
        return self.supervisor.timeouts

    @property
    def null_periods(self) -> int:
        return self.supervisor.null_periods

    def _forget_command(self) -> None:
        """The hold: the command held is null (lockstep steps with it)."""
        self.u = np.zeros(self.n)

    def _enter_safe_hold(self, reason: str, detail: str) -> None:
        self.supervisor.enter(reason, detail)

    def _release(self) -> None:
        self.supervisor.release()

    # -- start -------------------------------------------------------------------------------
    def ready(self) -> bool:
        """True once the ``start.*`` subscribers and publishers have matched."""
        t, cfg = self.topics, self.settings
        js, ap, cmd, clock = cfg.start_counts
        return (t.joint_states.get_subscription_count() >= js and t.actuator_pressures.get_subscription_count() >= ap
                and self.command_publishers() >= cmd
                and (t.clock is None or t.clock.get_subscription_count() >= clock)
                and t.valve_states.get_subscription_count() >= cfg.valve_start
                and (t.truth is None or t.truth.get_subscription_count() >= cfg.truth_start))

    def _try_start(self) -> None:
        if self.state != "waiting" or not self.ready():
            return
        self._stop_start_timer()
        self.state = "running"
        self.get_logger().info("subscribers matched: running")
        self.clock.start(self._system.now().nanoseconds)

    # -- samples -----------------------------------------------------------------------------
    def _publish_sample(self, stamp_ns: int) -> None:
        self.published += 1
        m = self.arm.read()
        t, codecs = self.topics, self.codecs
        try:
            t.joint_states.publish(codecs.joint_states.encode(stamp_ns, m.position, m.velocity, m.effort))
            t.actuator_pressures.publish(codecs.pressures(stamp_ns, m))
            self._publish_plant_states(stamp_ns)
            if t.clock is not None:
                t.clock.publish(encode_clock(stamp_ns))
        except RCLError as exc:  # keep-all: a reader took nothing for the writers' whole max_blocking_time
            self.state = "failed"
            self.fail(f"sample {self.k} could not be published ({str(exc).split(',')[0]}): a reliable subscriber "
                      f"has not taken the last samples (lockstep_keep_all waits for it up to max_blocking_time)")

    # -- valve states and the truth ----------------------------------------------------------
    def _publish_plant_states(self, stamp_ns: int) -> None:
        """``valve_states`` of the sample (spool positions; the command acting at its instant, i.e.
        over the end of the period that led to it), and the truth where the arm has it."""
        valves, topics, codecs = self.arm.valves(), self.topics, self.codecs
        topics.valve_states.publish(codecs.valve_states.encode(stamp_ns, valves.spool, valves.applied, valves.locked))
        if topics.truth is not None and codecs.truth is not None and (t := self.arm.truth()) is not None:
            topics.truth.publish(codecs.truth.encode(stamp_ns, t.position, t.velocity, t.effort))

    def _advance(self) -> bool:
        """Advance the arm one period (lockstep: with the held command written first); False when the
        run is over (finished, or failed: the arm's fault)."""
        self.clock.before_advance()
        self.arm.advance()
        if (fault := self.arm.fault()) is not None:
            self.state = "failed"
            self.fail(fault)
            return False
        self.k += 1
        if self.settings.max_steps is not None and self.k >= self.settings.max_steps:
            self._finish()
            return False
        return True

    def _finish(self) -> None:
        self.state = "finished"
        self._awaiting = False
        self.clock.stop()
        self.get_logger().info(f"finished: {self.published} samples, last t = {self.grid.time(self.k - 1):.4f} s")
        self.publish_diagnostics()

    # -- commands ----------------------------------------------------------------------------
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
        if j < 0 or j <= self._last_answered or not self.clock.accepts(j):
            raise MessageError("stale", f"it answers sample {j}, answered already or not awaited (the last "
                                        f"published is {self.k})")
        return int(j)

    def command_publishers(self) -> int:
        """The ``valve_command`` publishers matched (with ``loop_handoff``: those in this process)."""
        t = self.topics
        if t.local_command is not None:
            return local_topics(self).publisher_count(t.local_command.topic)
        return t.command.get_publisher_count() if t.command is not None else 0

    def _on_local_command(self, msg: bytes, sender: str) -> None:
        """A command handed over in this process (``loop_handoff``): its sender's name stands for the GID."""
        self._on_command(msg, sender.encode(), time_ns())

    def _on_command(self, msg: bytes, gid: bytes, received_ns: int = 0) -> None:
        t0 = perf_counter_ns()
        try:
            stamp, u = self.codecs.command.decode(msg)
        except MessageError as exc:
            self.drops.drop(exc.reason, exc.message)
            return
        if (refused := self.topics.owner.admit(gid)) is not None:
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
            self.drops.drop("inactive", f"the arm node is {self.lifecycle_state}; not applied")
            return
        if self.safety != "running" and not self.overload.tripped:
            self._release()
        self._last_answered = j
        self.clock.apply(j, u, stamp, received_ns, t0)

    def _watchdog(self) -> None:
        self.clock.watchdog()

    # -- health ------------------------------------------------------------------------------
    def stats(self) -> dict[str, Any]:
        """Counters and timing of the run so far (the values of the ``/diagnostics`` status)."""
        owner, local = self.topics.owner, self.topics.local_command
        values: dict[str, Any] = {
            "mode": self.settings.mode, **self.arm.stats(), "state": self.state, "samples": self.published,
            "sim_time": self.grid.time(max(self.published - 1, 0)),
            "commands": self.commands, "dropped_commands": self.drops.total,
            "dropped_by_reason": self.drops.counts,
            "command_publishers": self.command_publishers(),
            "command_owner": owner.owner if owner is not None else "",
            "command_successions": owner.successions if owner is not None else 0,
            "foreign_publishers": ",".join(owner.intruders) if owner is not None else "",
            "lifecycle_state": self.lifecycle_state, "safety_state": self.safety,
            "safety_reason": self.safety_reason or "none", "safe_holds": self.supervisor.holds,
            "scheduler": self.realtime_setup.scheduler, "loop_thread_cpu_share": self.loop_share,
            "loop_thread_cpu_share_max": self.loop_share_max,
            "loop_handoff": self.settings.handoff,
            "handoff_overflows": local.overflows if local is not None else 0,
        }
        values.update(self.clock.stats())
        return values

    def publish_diagnostics(self) -> None:
        owner = self.topics.owner
        if self.topics.diagnostics is None:  # not configured
            return
        self.look_at_loop_load()
        owner.look()
        if self.failure is not None:
            level, message = ERROR, self.failure
        elif owner.intruders:
            level, message = ERROR, (f"valve_command: commands from {', '.join(owner.intruders)} refused; "
                                     f"only {owner.owner}'s publisher is obeyed")
        elif (stalled := self.clock.status()) is not None:
            level, message = WARN, stalled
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
        self.topics.diagnostics.publish(diagnostics(self, level, message, self.stats()))

