"""``controller_node``: the law chosen by ``controller_type`` as a managed ROS 2 node.

Each complete sample (``joint_states``, ``actuator_pressures`` and ``reference``, paired by stamp in
:mod:`hydro_controller.pairing`) gets one law update and one ``valve_command`` naming that sample,
then ``controller/signals``. Time, rejoins and restarts are :mod:`hydro_controller.run_follow`'s; the
lifecycle, the parameters (``gains.*`` and ``pid.*`` change at run time) and the topics are in
docs/ros_stack.md and docs/interfaces.md.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.parameter import Parameter
from rclpy.timer import Timer
from sensor_msgs.msg import JointState, TimeReference
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory

from hydro_common.errors import ConfigError, MessageError
from hydro_common.params import parse_params
from hydro_controller.answer_timing import AnswerTiming, warm_up
from hydro_controller.base import RejectedUpdateError
from hydro_controller.factory import make_controller
from hydro_controller.input_bounds import InputBounds
from hydro_controller.node_counters import ArrivalGap, GainChanges, RunCounters
from hydro_controller.node_params import CONTROLLER_NODE_SPECS, NodeSettings, is_runtime_parameter
from hydro_controller.pairing import SampleIntake, SamplePairing
from hydro_controller.params import controller_specs
from hydro_controller.run_follow import RunFollower
from hydro_controller.setup_check import setup_warnings
from hydro_model.rigid_body import RigidBodyModel, resolve_urdf
from hydro_ros.cdr import CommandCodec, JointStateCodec, ReferenceCodec, SignalsWriter, ValveStatesCodec
from hydro_ros.executor import make_passive
from hydro_ros.handoff import LocalReader, LoopPublisher, local_topics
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
    decode_run,
    read_run_reference,
)
from hydro_ros.node import (
    COMMAND_QOS,
    DIAGNOSTICS_QOS,
    ERROR,
    OK,
    REFERENCE_QOS,
    REFERENCE_SPAN_POINTS,
    SIGNALS_QOS,
    TIME_REFERENCE_QOS,
    WARN,
    DropCounter,
    ManagedHydroNode,
    diagnostics,
    keep_all,
    qos,
    steady_clock,
)
from hydro_ros.params import declare_and_read, parameters_to_dict, set_result
from hydro_ros.runtime import run_node
from hydro_ros.source import SourcedSubscriptions, describe_intruders

NODE_NAME = "controller"
#: Messages kept that belong to no run known yet: a restarted plant's first samples and their
#: reference points can come before its ``plant/time_reference``; they are taken once it has come.
MAX_HELD_BACK = 2 * REFERENCE_SPAN_POINTS


class ControllerNode(ManagedHydroNode):
    """The controller in a managed node; see the module docstring."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self.build_or_destroy(self._build)

    def _build(self) -> None:
        """Read and check the parameters, build the law and the intake; start by itself with ``autostart``."""
        specs = controller_specs() + CONTROLLER_NODE_SPECS
        values = declare_and_read(self, specs, NODE_NAME, runtime=is_runtime_parameter)
        core_names = {s.name for s in controller_specs()}
        self.sim_time: bool = self.get_parameter("use_sim_time").value
        self.controller = make_controller({k: v for k, v in values.items() if k in core_names}, section=NODE_NAME,
                                          wall_time=not self.sim_time)
        names: list[str] = list(values["joint_names"])
        self.n = len(names)
        warm_up(self.controller, self.n, 0.5 * (values["hydraulics.supply_pressure"]
                                                + values["hydraulics.return_pressure"]), self.get_logger().debug)
        own = parse_params(CONTROLLER_NODE_SPECS, {k: v for k, v in values.items() if k not in core_names},
                           self.n, NODE_NAME)
        self.settings = NodeSettings.read(own, self.sim_time, NODE_NAME)
        self.realtime_priority = self.settings.thread_priority  # the loop's threads, from activation on
        self._local_readers: list[LocalReader] = []
        self._sources = SourcedSubscriptions(self, f"{NODE_NAME}.sources.plant")  # remade by configure
        urdf = RigidBodyModel(resolve_urdf(values["robot_description_file"]), names).model
        bounds = InputBounds.from_limits(urdf.lowerPositionLimit, urdf.upperPositionLimit, urdf.velocityLimit,
                                         values["hydraulics.supply_pressure"], own)
        self.use_valves = bool(values["valve_states.use"])
        # the loop's topics go as CDR bytes (hydro_ros.cdr): the same messages, without the object cost
        valve_states = ValveStatesCodec(names, VALVE_STATES)
        self.follow = RunFollower.from_params(own, values["control_rate_hz"], self.sim_time, valve_states,
                                              self.get_logger().info)
        self.timing = AnswerTiming(not self.sim_time, (JOINT_STATES, ACTUATOR_PRESSURES)
                                   + ((VALVE_STATES,) if self.use_valves else ()), self.controller,
                                   float(values["timing.max_step"]), 1.0 / values["control_rate_hz"],
                                   float(values["timing.actuation_delay"]))
        self.pairing = SamplePairing(not self.sim_time, self.use_valves, 2 * REFERENCE_SPAN_POINTS, MAX_HELD_BACK)
        decoders = {JOINT_STATES: JointStateCodec(names, JOINT_STATES),
                    ACTUATOR_PRESSURES: JointStateCodec(names, ACTUATOR_PRESSURES), VALVE_STATES: valve_states}
        self.intake = SampleIntake(self.pairing, decoders, ReferenceCodec(names), bounds, self.follow, self.timing,
                                   sim_time=self.sim_time, clock_ns=lambda: self.get_clock().now().nanoseconds,
                                   drop=self._drop, again=self._send_again)
        self._cmd_codec = CommandCodec(names)
        self._signal_writer = SignalsWriter(self.n, COMPUTE_TIME)
        warn = self.get_logger().warning
        self.drops = {topic: DropCounter(warn, topic) for topic in (JOINT_STATES, ACTUATOR_PRESSURES, REFERENCE)
                      + ((VALVE_STATES,) if self.use_valves else ())}
        self.gain_changes = GainChanges()
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._entities: list[Any] = []
        # created by configure, released by cleanup (Any: the hot paths do not test them for None)
        self.subs: dict[str, Any] = {}  # by topic
        self.cmd_pub: Any = None
        self.sig_pub: Any = None
        self.diag_pub: Any = None
        self._start_timer: Timer | None = None
        self._reset_run()
        self.get_logger().info(f"{self.controller.name} controller, {self.n} joints, "
                               + ("sim time" if self.sim_time else "wall time"))
        for line in setup_warnings(values):
            self.get_logger().warning(line)
        self.timer_slack_ns: int = own["timer_slack_ns"]  # set on the loop thread by hydro_ros.runtime
        if own["autostart"]:
            self.start_by_itself()

    def _reset_run(self) -> None:
        """Buffers and counters as at construction (and after ``cleanup``)."""
        self.pairing.reset()
        self.follow.reset()
        self.timing.reset()
        self.updates = 0
        self._states_gap = ArrivalGap()
        self.counts = RunCounters()
        self.started = False
        self._last_command: bytes | None = None  # the last valve_command sent (lockstep: sent again on a re-send)

    # -- lifecycle ---------------------------------------------------------------------------
    def configure(self) -> None:
        """Create the subscriptions, the publishers and the diagnostics timer."""
        cfg = self.settings
        depth = 10 if self.sim_time else 1  # realtime: only the newest sample matters
        # lockstep keep-all: nothing a stray publisher floods in can push one of the loop's samples out
        state_qos = keep_all(qos(depth)) if cfg.keep_all else qos(depth)
        ref_qos = keep_all(REFERENCE_QOS) if cfg.keep_all else REFERENCE_QOS
        self._sources = SourcedSubscriptions(self, f"{NODE_NAME}.sources.plant")
        plant = cfg.plant_source
        # without valve_states.use: the plant's safe hold and the command it applies (a bumpless start needs it)
        on_valves = self._on_valve_states if self.use_valves else self.follow.hold.note
        subs, sub = self.subs, self._subscribe
        if cfg.handoff:  # the in-process plant's sample, without the middleware (valve_states first: a hold
            # is known before the sample it applies to is answered)
            self._local_readers = [self._read_local(VALVE_STATES, on_valves, depth),
                                   self._read_local(JOINT_STATES, self._on_joint_states, depth),
                                   self._read_local(ACTUATOR_PRESSURES, self._on_pressures, depth)]
        else:
            subs[JOINT_STATES] = sub(JointState, JOINT_STATES, self._on_joint_states, state_qos, plant)
            subs[ACTUATOR_PRESSURES] = sub(JointState, ACTUATOR_PRESSURES, self._on_pressures, state_qos, plant)
            valves_qos = state_qos if self.use_valves else qos(1)
            subs[VALVE_STATES] = sub(JointState, VALVE_STATES, on_valves, valves_qos, plant)
            if not self.use_valves and not self.sim_time:
                # realtime: taken when a sample wakes the node, a wake per period saved (latency p50 x0.91 in
                # interleaved rounds, docs/journal/2026-12-realtime-rounds.md)
                make_passive(subs[VALVE_STATES])
        subs[TIME_REFERENCE] = sub(TimeReference, TIME_REFERENCE, self._on_run_bytes, TIME_REFERENCE_QOS, plant)
        subs[REFERENCE] = sub(JointTrajectory, REFERENCE, self._on_reference, ref_qos, cfg.trajectory_source)
        self.cmd_pub = self.create_publisher(JointState, VALVE_COMMAND,
                                             keep_all(COMMAND_QOS) if cfg.keep_all else COMMAND_QOS)
        self.sig_pub = self.create_publisher(Float64MultiArray, CONTROLLER_SIGNALS,
                                             keep_all(SIGNALS_QOS) if cfg.keep_all else SIGNALS_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS, DIAGNOSTICS_QOS)
        self._entities = [*subs.values(), self.cmd_pub, self.sig_pub, self.diag_pub]
        if cfg.handoff:
            self.cmd_pub = LoopPublisher(self, self.cmd_pub)
        self._entities.append(self.create_timer(cfg.diagnostics_period, self.publish_diagnostics,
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
            self.pairing.drop_samples()
            self.follow.reactivate(self.updates > 0)
            self.timing.forget_transport(self.follow.hold)  # the plant held meanwhile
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
        self.subs = {}
        self.cmd_pub = self.sig_pub = self.diag_pub = None
        self.controller.reset()
        self._reset_run()

    def _stop_start_timer(self) -> None:
        if self._start_timer is not None:
            self._start_timer.cancel()
            self.destroy_timer(self._start_timer)
            self._start_timer = None

    # -- inputs ------------------------------------------------------------------------------
    def _subscribe(self, msg_type: Any, topic: str, handle: Callable[[bytes], None], profile: Any, source: str) -> Any:
        """A raw subscription whose messages go to ``handle`` if the node ``source`` published them
        (hydro_ros.source; empty ``source``: any publisher's)."""
        return self._sources.create(msg_type, topic, handle, profile, source,
                                    lambda name: self._drop(topic, "foreign_publisher",
                                                            f"from {name}; only /{source}'s are read"))

    def _read_local(self, topic: str, handle: Callable[[bytes], None], depth: int) -> LocalReader:
        """``topic`` by hand-off from the in-process plant (``loop_handoff``): another node's is dropped."""
        source = self.settings.plant_source
        wanted = ("/" + source.lstrip("/")) if source else ""

        def on_local(msg: bytes, sender: str) -> None:
            if wanted and sender != wanted:
                self._drop(topic, "foreign_publisher", f"from {sender}; only {wanted}'s are read")
                return
            handle(msg)

        return local_topics(self).read(self, topic, on_local, depth)

    def _drop(self, topic: str, reason: str, message: str) -> None:
        """Count a dropped message of ``topic`` (its counter made on the first)."""
        if topic not in self.drops:
            self.drops[topic] = DropCounter(self.get_logger().warning, topic)
        self.drops[topic].drop(reason, message)

    def _on_run_bytes(self, msg: bytes) -> None:
        """The plant's run (``plant/time_reference``): the first one seen is taken as the current run; a
        different one is a restarted plant, followed onto its new grid."""
        try:
            run = read_run_reference(decode_run(msg))
        except MessageError as exc:
            self._drop(TIME_REFERENCE, exc.reason, exc.message)
            return
        restarted = self.follow.follow(run, self.updates > 0)
        if restarted is None:
            return
        if restarted:
            self.get_logger().warning(f"the plant started a new run (sample 0 at {run[0] * 1e-9:.6f} s): following "
                                      "it onto its grid, rejoining the trajectory")
            self.pairing.restart()
            self.timing.forget_transport(self.follow.hold)
        self.intake.take_held_back()

    def _on_joint_states(self, msg: bytes) -> None:
        self._states_gap.note(time.monotonic_ns())
        self._take(JOINT_STATES, msg, self._on_joint_states)

    def _on_pressures(self, msg: bytes) -> None:
        self._take(ACTUATOR_PRESSURES, msg, self._on_pressures)

    def _on_valve_states(self, msg: bytes) -> None:
        self._take(VALVE_STATES, msg, self._on_valve_states)

    def _take(self, topic: str, msg: bytes, callback: Callable[[bytes], None]) -> None:
        """Hand one part of a sample to the intake; answer its sample if that completed it."""
        self.timing.profile.begin()
        stamp = self.intake.sample(topic, msg, callback)
        if stamp is not None:
            self._try(stamp)
            self.intake.replay_if_due()

    def _on_reference(self, msg: bytes) -> None:
        self.timing.profile.begin()
        stamps = self.intake.reference(msg, self._on_reference)  # every point of the message, or none
        for stamp in stamps:
            self._try(stamp)
        if stamps:
            self.intake.replay_if_due()

    def _send_again(self, stamp: int) -> bool:
        """Lockstep: the plant sent sample ``stamp`` again, answered already: send that answer again."""
        if self._last_command is None:
            return False
        if self.publish_or_fail(self.cmd_pub, self._last_command, f"the command for sample {stamp} (again)"):
            self.counts.repeated_commands += 1
        return True

    # -- the update --------------------------------------------------------------------------
    def _try(self, stamp: int) -> None:
        if self.started and self.pairing.complete(stamp):
            self._answer(stamp)

    def _try_start(self) -> None:
        """Answer nothing before the command's subscribers (``start.*``) have matched: none misses one."""
        commands, signals = self.settings.start_counts
        if self.cmd_pub.get_subscription_count() < commands or self.sig_pub.get_subscription_count() < signals:
            return
        if not self.sim_time and self.follow.run is None and self.subs[TIME_REFERENCE].get_publisher_count() > 0:
            return  # the plant publishes its run (transient-local, it comes once matched): its grid gives t
        self.started = True
        self._stop_start_timer()
        for stamp in sorted(self.pairing.states):
            self._try(stamp)

    def _answer(self, stamp: int) -> None:
        state, ref, valves = self.pairing.take(stamp)
        timing, follow = self.timing, self.follow
        timing.profile.lap("take")
        t = follow.time(stamp)
        if not self.sim_time:
            timing.input_age.add((time.time_ns() - stamp) * 1e-3)
            if self.pairing.last_stamp is not None and follow.awaits_run(
                    self._states_gap.silence_ns, time.monotonic_ns(), self._publishes_run):
                # perhaps a restarted plant's sample, come before its run: unanswered (the plant stays in its
                # hold, load-holding valves locked; a null would release them)
                self.pairing.forget(stamp)
                return
        followed = follow.reference_for(stamp, t, state, ref, valves, self.pairing.last_stamp, self.controller)
        if followed is None:
            self._hold(stamp)
            return
        timing.report_acting(stamp, valves, follow.hold)
        timing.feed_age(stamp)
        t0 = time.perf_counter()
        try:
            u = self.controller.update(t, state, followed, valves)
        except RejectedUpdateError as exc:  # its state is as before the update; no command comes of it
            self.counts.rejected_updates += 1
            self.get_logger().warning(f"{exc} (rejected so far: {self.counts.rejected_updates})",
                                      throttle_duration_sec=2.0)
            self.pairing.forget(stamp)
            return
        except Exception as exc:
            self.fail(f"{self.controller.name}.update failed at t = {t:.4f} s: {type(exc).__name__}: {exc}")
            return
        compute = time.perf_counter() - t0
        timing.profile.lap("update")
        if (scale := self.controller.gain_scale) < 1.0:  # the updates come too far apart for k2 as set
            self.counts.paced_updates += 1
            self.counts.gain_scale_min = min(self.counts.gain_scale_min, scale)
        self.pairing.forget(stamp)
        if not np.all(np.isfinite(u)):
            self.counts.non_finite_commands += 1
            self.get_logger().warning(f"non-finite valve command at t = {t:.4f} s not published: {u.tolist()}",
                                      throttle_duration_sec=2.0)
            return
        command = self._cmd_codec.encode(self.pairing.answer_stamp(stamp), u)  # it names the sample it answers
        if not self.publish_or_fail(self.cmd_pub, command, f"the command for sample {stamp}"):
            return
        self._last_command = command
        timing.published(stamp, t0, u)
        timing.profile.lap("publish")
        self.updates += 1
        timing.updated(compute)
        if self.settings.publish_signals and self.sig_pub.get_subscription_count() > 0:  # nobody reads: nothing
            self._publish_signals(compute)
        timing.profile.lap("signals")
        timing.profile.end()

    def _publishes_run(self) -> bool:
        """Whether a publisher of the plant's run (``plant/time_reference``) is in the graph."""
        sub = self.subs.get(TIME_REFERENCE)
        return sub is not None and sub.get_publisher_count() > 0

    def _hold(self, stamp: int) -> None:
        """The plant has held (valves null, locked) for ``recovery.gap`` or more: send the null it holds,
        without running the law (nothing winds up against locked valves), and rejoin once it runs
        again. The plant takes the null as the end of a command timeout, or (re-activated) as its
        first command: either way its valves do not step."""
        self.pairing.forget(stamp)
        self.timing.forget_transport(self.follow.hold)
        self._last_command = self._cmd_codec.encode(self.pairing.answer_stamp(stamp), np.zeros(self.n))
        if not self.publish_or_fail(self.cmd_pub, self._last_command, f"the held null for sample {stamp}"):
            return
        self.follow.hold.commands += 1
        if self.follow.resume is None:
            self.follow.resume = "hold"

    def _publish_signals(self, compute: float) -> None:
        message = self._signal_writer.encode(self.controller.signals, compute)
        self.publish_or_fail(self.sig_pub, message, "controller/signals")

    # -- parameters --------------------------------------------------------------------------
    def _on_set_parameters(self, params: list[Parameter]) -> Any:
        gains = {name: value for name, value in parameters_to_dict(params).items() if is_runtime_parameter(name)}
        if not gains:
            return set_result(True)
        try:
            self.controller.set_gains(gains)
        except ConfigError as exc:
            self.gain_changes.refused += 1
            self.get_logger().warning(f"gain change refused: {exc}")
            return set_result(False, str(exc))
        self.gain_changes.applied += 1
        self.get_logger().info(f"gains changed: {', '.join(sorted(gains))}")
        return set_result(True)

    # -- health ------------------------------------------------------------------------------
    def stats(self) -> dict[str, Any]:
        """Counters and timing (the values of the ``/diagnostics`` status)."""
        follow, timing, clock, counts = self.follow, self.timing, self.follow.clock, self.counts
        values: dict[str, Any] = {
            "controller_type": self.controller.name, "lifecycle_state": self.lifecycle_state,
            "scheduler": self.realtime_setup.scheduler, "loop_thread_cpu_share": self.loop_share,
            "loop_thread_cpu_share_max": self.loop_share_max,
            "updates": self.updates,
            "unpaired_samples": self.pairing.unpaired, "non_finite_commands": counts.non_finite_commands,
            "rejected_updates": counts.rejected_updates,
            "gain_scale": self.controller.gain_scale, "gain_scale_min": counts.gain_scale_min,
            "paced_updates": counts.paced_updates,
            "gain_changes": self.gain_changes.applied, "refused_gain_changes": self.gain_changes.refused,
            "plant_runs": follow.runs, "rejoins": follow.rejoins, "joining": follow.join is not None,
            "hold_commands": follow.hold.commands, "repeated_commands": counts.repeated_commands,
            **timing.compute.summary("compute"),
            # every thread of the process (in-process: the other nodes' as well), per update after the first
            "cpu_per_update_us": timing.cpu_per_update_us(self.updates),
        }
        values.update(timing.summary())
        values["foreign_publishers"] = describe_intruders(self._sources.intruders())
        values["sample_age_min_us"] = clock.min_age_us  # a second's freshest sample: delay + clock offset
        values["clock_refused"] = clock.refusal is not None
        values["loop_handoff"] = self.settings.handoff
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
            return ERROR, self.failure
        if intruders:
            return ERROR, f"refused messages of other nodes: {describe_intruders(intruders)}"
        if self.follow.clock.refusal is not None:
            return ERROR, self.follow.clock.refusal
        if not self.started:
            return OK, f"{self.lifecycle_state}: not commanding"
        if self.updates == 0:
            return OK, "waiting for a complete state and reference"
        counts = self.counts
        if dropped or counts.non_finite_commands or counts.rejected_updates:
            return WARN, (f"{dropped} messages dropped, {counts.non_finite_commands} non-finite commands, "
                          f"{counts.rejected_updates} updates rejected (state kept)")
        return OK, "running"


def main(args: list[str] | None = None) -> int:
    """``ros2 run hydro_controller controller_node --ros-args --params-file config/wrist_3dof.yaml``."""
    return run_node(ControllerNode, args, NODE_NAME)


if __name__ == "__main__":
    sys.exit(main())
