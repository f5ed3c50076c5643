"""What every hydro node shares on the ROS side: QoS, drop counting, diagnostics, the main loop.

QoS of the topic contract (docs/interfaces.md has the table):

- ``joint_states``, ``actuator_pressures``: reliable, volatile, keep-last :data:`STATE_DEPTH`.
- ``reference``: reliable, transient-local, keep-last :data:`REFERENCE_HISTORY` messages on the writer
  (:func:`reference_writer_qos`) and :data:`REFERENCE_DEPTH` on the readers; the trajectory node
  publishes points ahead of time, several a message, and a late subscriber gets the history.
- ``valve_command``: reliable, volatile, keep-last 10.
- ``controller/signals``, ``/diagnostics``: reliable, volatile, keep-last 100 / 10.
- ``/clock``: reliable, volatile, keep-last 1 (rclpy's time source subscribes best effort).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from lifecycle_msgs.srv import ChangeState, GetAvailableStates, GetAvailableTransitions, GetState
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.lifecycle import LifecycleNodeMixin, LifecycleState, TransitionCallbackReturn
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.subscription import Subscription
from rclpy.task import Future
from rclpy.timer import Timer

from hydro_common.errors import HydroError, StackError
from hydro_common.params import ParamSpec
from hydro_ros import realtime
from hydro_ros.looptime import Histogram as Histogram  # re-exported: the nodes import it from here

RCLError = _rclpy.RCLError

#: Keep-last depth of the plant's state publishers (a slow reader may lag this many samples).
STATE_DEPTH = 100
#: Points per ``reference`` message in the steady state: the trajectory node sends the points due
#: since its last top-up in one message, every ``publish_period`` (10 ms by default): 10 at 1 kHz.
REFERENCE_POINTS_PER_MESSAGE = 10
#: The span [points, 1 kHz] a ``reference`` reader's queue keeps (1 s); the trajectory node keeps its
#: horizon below half of it, and the controller buffers twice as many points by stamp.
REFERENCE_SPAN_POINTS = 1000
#: The span [points, 1 kHz] of the trajectory's ``reference`` writer history: what a late reader gets
#: (5 s: hydro-stack's monitor, in a realtime run that does not wait for it, once matched the trajectory
#: 2.3 s after the plant started, discovery on a quiet machine, and had lost the first 1.5 s).
REFERENCE_HISTORY_POINTS = 5000
# QoS depths count messages, not points. Invariant: depth [messages] = span [points] /
# REFERENCE_POINTS_PER_MESSAGE, so at the trajectory's packaging the queues keep the spans above. A
# publisher of fewer points per message (one each, as other publishers may send) gets a proportionally
# shorter span; the trajectory node sizes its writer from its own publish_period (reference_writer_qos).
#: Keep-last depth of ``reference`` readers [messages]: 100, 1 s of the trajectory's messages.
REFERENCE_DEPTH = REFERENCE_SPAN_POINTS // REFERENCE_POINTS_PER_MESSAGE
#: Keep-last depth of the ``reference`` writer at the default period [messages]: 500, 5 s.
REFERENCE_HISTORY = REFERENCE_HISTORY_POINTS // REFERENCE_POINTS_PER_MESSAGE
#: The writer history's span [s] (REFERENCE_HISTORY_POINTS at 1 kHz).
REFERENCE_HISTORY_S = 5.0


def qos(depth: int, transient_local: bool = False, reliable: bool = True) -> QoSProfile:
    """A keep-last profile."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if transient_local else DurabilityPolicy.VOLATILE)


def keep_all(profile: QoSProfile) -> QoSProfile:
    """``profile`` with history keep-all (lockstep's backpressure, :data:`LOCKSTEP_SPECS`).

    A reliable keep-all writer keeps every sample until each matched reliable reader has
    acknowledged it, where a keep-last writer drops the oldest unacknowledged ones to make room: a
    recorder or monitor that falls behind then loses nothing. When its history is full (Fast DDS's
    default resource limit, 5000 samples) ``publish`` waits for room, up to the writers'
    ``max_blocking_time`` of ``fastdds_profiles.xml``, so the lockstep loop waits for the slowest
    reader instead of running past it.
    """
    return QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=profile.depth, reliability=profile.reliability,
                      durability=profile.durability)


STATE_QOS = qos(STATE_DEPTH)
REFERENCE_QOS = qos(REFERENCE_DEPTH, transient_local=True)
COMMAND_QOS = qos(10)
SIGNALS_QOS = qos(100)
VALVE_STATES_QOS = qos(100)  # the contract: reliable, volatile, keep-last 100
CLOCK_QOS = qos(1)
DIAGNOSTICS_QOS = qos(10)
TIME_REFERENCE_QOS = qos(1, transient_local=True)  # the run's origin, for a node started late


def reference_writer_qos(publish_period_s: float) -> QoSProfile:
    """The trajectory's ``reference`` writer: transient-local, REFERENCE_HISTORY_S of its messages (one
    per top-up of ``publish_period_s``), at most REFERENCE_HISTORY_POINTS messages (one point each)."""
    depth = min(REFERENCE_HISTORY_POINTS, math.ceil(REFERENCE_HISTORY_S / publish_period_s))
    return qos(depth, transient_local=True)


OK = DiagnosticStatus.OK
WARN = DiagnosticStatus.WARN
ERROR = DiagnosticStatus.ERROR


def steady_clock() -> Clock:
    """A monotonic clock for wall-time timers (they tick in lockstep, where the node clock is sim time)."""
    return Clock(clock_type=ClockType.STEADY_TIME)


class DropCounter:
    """Counts dropped messages by reason and warns about them, at most once per ``period`` seconds.

    The first drop warns at once; later ones are summed into the next warning. ``counts`` and
    ``total`` go into ``/diagnostics``.
    """

    def __init__(self, warn: Callable[[str], None], what: str, period: float = 2.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self._warn = warn
        self.what = what
        self.period = period
        self._clock = clock
        self.counts: dict[str, int] = {}
        self.total = 0
        self._last_warn: float | None = None
        self._since_warn = 0

    def drop(self, reason: str, detail: str) -> None:
        """Count one dropped message; warn if the last warning is older than ``period``."""
        self.counts[reason] = self.counts.get(reason, 0) + 1
        self.total += 1
        self._since_warn += 1
        now = self._clock()
        if self._last_warn is None or now - self._last_warn >= self.period:
            more = f" (+{self._since_warn - 1} more since the last warning)" if self._since_warn > 1 else ""
            self._warn(f"dropped {self.what} message, {reason}: {detail}{more}; dropped so far: {self.counts}")
            self._last_warn = now
            self._since_warn = 0


def diagnostics(node: Node, level: bytes, message: str, values: Mapping[str, Any]) -> DiagnosticArray:
    """One ``DiagnosticArray`` with one status named after the node, values as strings."""
    status = DiagnosticStatus(level=level, name=node.get_fully_qualified_name().lstrip("/"), message=message,
                              hardware_id=node.get_name())
    full = {srv.srv_name: count for srv in node.services if (count := getattr(srv, "hydro_full_queue", 0))}
    if full:  # a burst of requests overflowed a service's queue (hydro_ros.executor): some went unanswered
        values = {**values, "service_queues_overflowed": full}
    status.values = [KeyValue(key=str(k), value=_text(v)) for k, v in values.items()]
    msg = DiagnosticArray()
    msg.header.stamp = node.get_clock().now().to_msg()
    msg.status = [status]
    return msg


def _text(value: Any) -> str:
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, Mapping):
        return ",".join(f"{k}={v}" for k, v in value.items())
    return str(value)


class HydroNode(Node):
    """An rclpy node with a ``done`` future: set to an exit code when the node fails at run time.

    ``fail(message)`` logs the error, publishes it on ``/diagnostics`` (the subclass's
    :meth:`publish_diagnostics`) and ends :func:`~hydro_ros.runtime.run_node`'s spin with exit code 1.
    """

    def __init__(self, name: str, **kwargs: Any) -> None:
        super().__init__(name, **kwargs)
        self.done: Future = Future()
        self.failure: str | None = None
        self.realtime_setup = realtime.RealtimeSetup(priority=0)
        #: the SCHED_FIFO priority this node asks for its process's loop threads (its ``thread_priority``
        #: on the wall clock; 0: none); :func:`hydro_ros.runtime.enter_realtime` applies it
        self.realtime_priority = 0
        self._loop_load: realtime.ThreadLoad | None = None  # from the first look on, in the loop's thread
        self._throttle_warned = False
        #: the loop thread's CPU share over the last status period (nan before the second status)
        self.loop_share = float("nan")
        #: its largest over the status periods so far (a run's figure: the last one may be an idle one)
        self.loop_share_max = float("nan")
        self.add_on_set_parameters_callback(_refuse_clock_change)

    def build_or_destroy(self, build: Callable[[], None]) -> None:
        """Run the subclass's ``build``; if it raises (a bad parameter), destroy the node first, so one that
        could not be built leaves nothing in its context."""
        try:
            build()
        except BaseException:
            self.destroy_node()
            raise

    def look_at_loop_load(self) -> None:
        """The loop thread's CPU share since the last call (a status timer calls it, in the loop's thread);
        warns once when a SCHED_FIFO loop is near the kernel's real-time budget (RT throttling)."""
        if self._loop_load is None:
            self._loop_load = realtime.ThreadLoad()
            return
        self.loop_share = self._loop_load.share()
        if not math.isnan(self.loop_share) and not self.loop_share_max >= self.loop_share:
            self.loop_share_max = self.loop_share
        warning = realtime.throttle_warning(self.realtime_setup, self.loop_share)
        if warning and not self._throttle_warned:
            self._throttle_warned = True
            self.get_logger().warning(warning)

    def destroy_node(self) -> None:
        from hydro_ros.runtime import leave_realtime

        leave_realtime(self)
        super().destroy_node()

    def fail(self, message: str) -> None:
        if self.failure is None:
            self.failure = message
            self.get_logger().error(message)
            self.publish_diagnostics()
            if not self.done.done():
                self.done.set_result(1)

    def publish_or_fail(self, publisher: Any, msg: Any, what: str) -> bool:
        """Publish ``msg``; if the middleware refuses (a keep-all writer whose reliable reader took
        nothing for the writers' whole ``max_blocking_time``), fail the node naming ``what``."""
        try:
            publisher.publish(msg)
        except RCLError as exc:
            self.fail(f"{what} could not be published ({str(exc).split(',')[0]}): a reliable subscriber that has "
                      "not taken the last messages holds a keep-all writer (lockstep_keep_all) beyond its "
                      "max_blocking_time, or the middleware refused it")
            return False
        return True

    def publish_diagnostics(self) -> None:
        """Publish the node's health; subclasses override."""


def _refuse_clock_change(params: list[Any]) -> SetParametersResult:
    """``use_sim_time`` is read-only once the node is built: the loop's stamps and timers follow the clock
    it started with (set at run time, the controller dropped every sample as ``future``)."""
    if any(p.name == "use_sim_time" for p in params):
        return SetParametersResult(successful=False, reason="use_sim_time is read-only once the node has started: "
                                   "start the node again with the clock it should use")
    return SetParametersResult(successful=True)


#: The parameter every managed node declares (``hydro-stack`` sets it false and drives the transitions).
MANAGED_NODE_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("autostart", bool, "configure and activate the node by itself once it is built (as `ros2 run` "
              "starts it); false: it waits unconfigured for a lifecycle manager's transitions", default=True),
)

#: The real-time set-up of a node on the loop's data path (the plant, the controller, the trajectory).
THREAD_PRIORITY_SPEC = ParamSpec(
    "thread_priority", int, "wall clock (realtime): SCHED_FIFO priority of the node's threads, with mlockall and "
    "/dev/cpu_dma_latency held at 0, as controller_manager's thread_priority (hydro_ros.realtime); the same for "
    "the plant, the controller and the trajectory (a trajectory below a busy FIFO loop starves); where that is "
    "not permitted the default scheduler, with one warning. 0 (the default until the loop's CPU per period fits "
    "the kernel's real-time budget, docs/realtime.md): the default scheduler", low=0, high=99, default=0)

#: Parameters of the nodes on the realtime loop (the plant and the controller).
#: The plant's and the controller's transport of the loop's topics inside one process (hydro_ros.handoff).
LOOP_HANDOFF_SPEC = ParamSpec(
    "loop_handoff", bool, "realtime, plant and controller in one process: pass the sample (joint_states, "
    "actuator_pressures, valve_states) and valve_command between them directly instead of through the "
    "middleware, which still carries them to every other reader (hydro-stack --in-process sets it)",
    default=False)

LOOP_NODE_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("timer_slack_ns", int, "the loop thread's kernel timer slack (Linux prctl; the default 50 us "
              "lets the period's timed wait end that late); 0 keeps the system's", "ns", low=0,
              high=50_000_000, default=1),
    THREAD_PRIORITY_SPEC,
    LOOP_HANDOFF_SPEC,
)

#: The parameter of the lockstep nodes' backpressure (the plant's samples and /clock, the controller's commands
#: and signals).
LOCKSTEP_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("lockstep_keep_all", bool, "lockstep: publish the loop's topics (and the trajectory's reference) "
              "reliable keep-all, so a recorder or monitor that falls behind loses nothing and the loop waits "
              "for it (hydro_ros.node.keep_all); false: keep-last as in realtime", default=True),
)

#: Requests each lifecycle service queues: a burst of this many is answered whole.
LIFECYCLE_QUEUE_DEPTH = 100
SUCCESS = TransitionCallbackReturn.SUCCESS
FAILURE = TransitionCallbackReturn.FAILURE


class ManagedHydroNode(LifecycleNodeMixin, HydroNode):
    """A :class:`HydroNode` that is a ROS 2 managed (lifecycle) node, as ``rclpy.lifecycle.Node``.

    The standard services (``~/change_state``, ``~/get_state``, ...) drive the standard state
    machine: unconfigured -> configure -> inactive -> activate -> active, and back with deactivate,
    cleanup, shutdown. Subclasses put their work in :meth:`configure`, :meth:`activate`,
    :meth:`deactivate`, :meth:`cleanup` (each returns nothing and raises :class:`HydroError` to
    refuse the transition; the reason is logged, rclpy's own wrapper would swallow it). A
    shutdown, from any state, ends :func:`~hydro_ros.runtime.run_node` with exit code 0. Parameters are read and
    checked in the constructor, so a bad one stops the node before any transition.
    """

    #: the real-time set-up comes with activation (:meth:`on_activate`), not when the loop is prepared
    REALTIME_ON_ACTIVATE = True

    def __init__(self, name: str, **kwargs: Any) -> None:
        HydroNode.__init__(self, name, **kwargs)
        # the services are made here, not by rcl_lifecycle, whose request queues (keep-last 10) lose a
        # burst's later requests unanswered
        LifecycleNodeMixin.__init__(self, enable_communication_interface=False)
        self._active = False  # kept here: the hot paths ask on every message
        self._serve_lifecycle()

    def _serve_lifecycle(self) -> None:
        """The standard lifecycle services, each queueing ``LIFECYCLE_QUEUE_DEPTH`` requests, on rclpy's
        handlers (``~/transition_event`` stays rcl_lifecycle's)."""
        mixin = "_LifecycleNodeMixin__"  # rclpy's handlers (private: rclpy binds them to rcl_lifecycle's services)
        depth = QoSProfile(depth=LIFECYCLE_QUEUE_DEPTH, reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.VOLATILE, history=HistoryPolicy.KEEP_LAST)
        for srv_type, service, handler in (
                (ChangeState, "change_state", self._guarded_change_state(getattr(self, mixin + "on_change_state"))),
                (GetState, "get_state", getattr(self, mixin + "on_get_state")),
                (GetAvailableStates, "get_available_states", getattr(self, mixin + "on_get_available_states")),
                (GetAvailableTransitions, "get_available_transitions",
                 getattr(self, mixin + "on_get_available_transitions")),
                (GetAvailableTransitions, "get_transition_graph", getattr(self, mixin + "on_get_transition_graph"))):
            self.create_service(srv_type, f"{self.get_fully_qualified_name()}/{service}", handler, qos_profile=depth)

    def release_entities(self, entities: Sequence[Any]) -> None:
        """Destroy the timers, subscriptions and publishers that ``configure`` made (for ``cleanup``)."""
        for entity in entities:
            if isinstance(entity, Timer):
                self.destroy_timer(entity)
            elif isinstance(entity, Subscription):
                self.destroy_subscription(entity)
            else:
                self.destroy_publisher(entity)

    def _guarded_change_state(self, callback: Callable[[Any, Any], Any]) -> Callable[[Any, Any], Any]:
        """``change_state`` that answers ``success = False`` to a transition the current state does not
        have (rclpy raises there, which would end the node's spin: any client could stop the node)."""

        def change_state(request: Any, response: Any) -> Any:
            try:
                return callback(request, response)
            except RCLError as exc:
                self.get_logger().warning(f"lifecycle transition {request.transition.id} "
                                          f"{request.transition.label!r} refused in state {self.lifecycle_state}: "
                                          f"{str(exc).split(',')[0]}")
                response.success = False
                return response

        return change_state

    @property
    def lifecycle_state(self) -> str:
        """The label of the current lifecycle state (``unconfigured``, ``inactive``, ``active``, ...)."""
        return str(self._state_machine.current_state[1])

    @property
    def is_active(self) -> bool:
        """True in the ``active`` state (from the end of ``activate`` to the start of ``deactivate``)."""
        return self._active

    def start_by_itself(self) -> None:
        """Configure, then activate (``autostart``); raises :class:`StackError` if either is refused."""
        for label, trigger in (("configure", self.trigger_configure), ("activate", self.trigger_activate)):
            if trigger() != SUCCESS:
                raise StackError(f"{self.get_name()}: the {label} transition failed"
                                 + (f": {self.transition_error}" if self.transition_error else ""))

    #: Why the last transition was refused (None: it was not).
    transition_error: str | None = None

    def _transition(self, what: str, work: Callable[[], None]) -> TransitionCallbackReturn:
        try:
            work()
        except HydroError as exc:
            self.transition_error = str(exc)
            self.get_logger().error(f"{what} refused: {exc}")
            return FAILURE
        except Exception as exc:  # a bug: rclpy would swallow it silently; error processing follows
            self.transition_error = f"{type(exc).__name__}: {exc}"
            self.get_logger().error(f"{what} failed: {self.transition_error}")
            return TransitionCallbackReturn.ERROR
        self.transition_error = None
        self.get_logger().info(f"{what}: now {_GOAL[what]}")
        return SUCCESS

    # rclpy's transition callbacks; the subclasses override the plain methods below
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        return self._transition("configure", self.configure)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        from hydro_ros.runtime import enter_realtime

        enter_realtime(self)  # the node's realtime_priority, before its work starts
        ret = self._transition("activate", self.activate)
        self._active = ret == SUCCESS
        return ret

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._active = False
        return self._transition("deactivate", self.deactivate)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        return self._transition("cleanup", self.cleanup)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._active = False
        ret = self._transition("shutdown", lambda: self.shut_down(state.label))
        if not self.done.done():
            self.done.set_result(0)
        return ret

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        """A transition raised: put the node into its safe state, back to unconfigured."""
        self._active = False
        return self._transition("error processing", self.shut_down_on_error)

    def configure(self) -> None:
        """unconfigured -> inactive: create the node's publishers, subscriptions and timers."""

    def activate(self) -> None:
        """inactive -> active: start the node's work."""

    def deactivate(self) -> None:
        """active -> inactive: stop the node's work (its safe state)."""

    def cleanup(self) -> None:
        """inactive -> unconfigured: release what :meth:`configure` created."""

    def shut_down(self, previous: str) -> None:
        """Any state -> finalized (``previous`` is the state's label): stop and release everything."""
        if previous == "active":
            self.deactivate()
        if previous in ("active", "inactive"):
            self.cleanup()

    def shut_down_on_error(self) -> None:
        """After a transition raised: to the safe state and release what was created."""
        self.shut_down("active")


_GOAL = {"configure": "inactive", "activate": "active", "deactivate": "inactive", "cleanup": "unconfigured",
         "shutdown": "finalized", "error processing": "unconfigured"}
