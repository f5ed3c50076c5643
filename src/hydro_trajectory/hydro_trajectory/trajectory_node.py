"""``trajectory_node``: publishes the reference ahead of time, off the control loop's critical path.

Every sample time ``t_k`` of the run gets one reference point (position, velocity, acceleration,
and the jerk in ``effort``) for the ``joint_states`` sample stamped ``t_k``. The node publishes the
points whose stamp is at most ``horizon`` seconds ahead of its clock, topping up from a wall-clock
timer every ``publish_period``; each top-up's new points go out as one ``reference`` message
(``JointTrajectory``; several of at most ``REFERENCE_MAX_POINTS`` points if more are due):
``header.stamp`` is the first point's stamp, point ``i``'s ``time_from_start`` is ``i * dt`` (the
grid's period in integer ns). The controller buffers the points by stamp, so a control step never
waits for this node. ``reference`` is reliable and transient-local with 5 s of history, so a late
subscriber gets the points already published.

- With ``use_sim_time`` (lockstep) the grid starts at 0: point ``k`` is stamped ``k * dt`` and
  sampled at ``t = k * dt`` (the float ``hydro-sim`` uses), ahead of the ``/clock`` the plant
  publishes. The first points go out once ``start.reference_subscribers`` have matched.
- With wall time (realtime) the grid is the plant's: it starts at the stamp of the plant's sample
  0, which the plant publishes on ``plant/time_reference`` (transient-local), and ``t = 0`` there.
  Without that topic (another plant), the stamp of the first ``joint_states`` sample received.

Time is the plant's clock, not this node's start: a restarted trajectory continues where the run
is (its first point is the sample the plant is at), and a restarted plant (a new
``plant/time_reference``, or in lockstep a clock that went back) is followed onto its new grid,
its time starting at 0 again (docs/safety.md, "Recovery").
"""

from __future__ import annotations

import math
import sys
import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import JointState, TimeReference
from trajectory_msgs.msg import JointTrajectory

from hydro_common.errors import ConfigError, MessageError
from hydro_common.params import ParamSpec, parse_params
from hydro_model.common import COMMON_SPECS
from hydro_model.rigid_body import check_urdf_joints, resolve_urdf, urdf_joint_names
from hydro_model.trajectories import REFERENCE_SPECS, trajectory_from_params
from hydro_ros.cdr import JointStateCodec, ReferenceCodec
from hydro_ros.msgs import (
    DIAGNOSTICS,
    JOINT_STATES,
    REFERENCE,
    TIME_REFERENCE,
    SampleGrid,
    decode_run,
    is_new_run,
    read_run_reference,
)
from hydro_ros.node import (
    DIAGNOSTICS_QOS,
    ERROR,
    LOCKSTEP_SPECS,
    OK,
    REFERENCE_SPAN_POINTS,
    THREAD_PRIORITY_SPEC,
    TIME_REFERENCE_QOS,
    DropCounter,
    HydroNode,
    RCLError,
    diagnostics,
    keep_all,
    qos,
    reference_writer_qos,
    steady_clock,
)
from hydro_ros.params import declare_and_read
from hydro_ros.runtime import run_node
from hydro_ros.source import PLANT_SOURCE, SourcedSubscriptions, describe_intruders
from hydro_ros.topics import REFERENCE_MAX_POINTS

NODE_NAME = "trajectory"
#: Wall time: a first joint_states stamp farther than this from the node's clock is not taken as the origin.
MAX_CLOCK_GAP_S = 60.0
#: Wall time: seconds after the first ``joint_states`` sample during which the plant's
#: ``plant/time_reference`` is awaited before a sample's stamp is taken as the origin instead (a
#: plant that does not publish its run; while its publisher is matched, the message is awaited).
RUN_WAIT_S = 1.0

TRAJECTORY_NODE_SPECS: tuple[ParamSpec, ...] = (
    PLANT_SOURCE,
    ParamSpec("horizon", float, "how far ahead of the clock reference points are published", "s",
              low=0.0, low_open=True, default=0.2),
    ParamSpec("publish_period", float, "period of the wall-clock timer that tops the horizon up", "s",
              low=0.0, low_open=True, default=0.01),
    ParamSpec("start.reference_subscribers", int, "matched reference subscriptions awaited before the first "
              "point", low=0, default=1),
    ParamSpec("diagnostics_period", float, "period of the /diagnostics status (wall clock)", "s",
              low=0.0, low_open=True, default=1.0),
    THREAD_PRIORITY_SPEC,
    *LOCKSTEP_SPECS,
)


class TrajectoryNode(HydroNode):
    """The reference generator in a node; see the module docstring."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self.build_or_destroy(self._build)

    def _build(self) -> None:
        """Read and check the parameters, build the trajectory, its subscriptions and timers."""
        specs = COMMON_SPECS + REFERENCE_SPECS + TRAJECTORY_NODE_SPECS
        # not strict: the /** section also holds the model parameters the other nodes read
        values = declare_and_read(self, specs, NODE_NAME, strict=False)
        names = values.get("joint_names")
        n = len(names) if isinstance(names, list) else None
        p = parse_params(specs, values, n, NODE_NAME)
        if not n:
            raise ConfigError(f"{NODE_NAME}.joint_names", "expected a non-empty list of joint names")
        self.names: list[str] = list(p["joint_names"])
        try:  # the reference is for the arm's joints: the same names as the URDF, in its order
            check_urdf_joints(urdf_joint_names(resolve_urdf(p["robot_description_file"])), self.names)
        except ConfigError as exc:
            raise ConfigError(f"{NODE_NAME}.{exc.key}", exc.message) from exc
        self.trajectory = trajectory_from_params(values, len(self.names))
        self.grid = SampleGrid(p["control_rate_hz"])
        self.horizon_ns = int(p["horizon"] * 1e9)
        ahead = self.horizon_ns // self.grid.dt_ns
        if ahead > REFERENCE_SPAN_POINTS // 2:
            raise ConfigError(f"{NODE_NAME}.horizon", f"{p['horizon']} s is {ahead} points ahead; at most "
                              f"{REFERENCE_SPAN_POINTS // 2} fit the readers' reference queues "
                              f"({REFERENCE_SPAN_POINTS} points)")
        self.trajectory.sample(0.0)  # compiles the trajectory before the first point
        self.start_subscribers: int = p["start.reference_subscribers"]
        self.sim_time: bool = self.get_parameter("use_sim_time").value
        # per top-up. Wall time: twice what a period of the timer uses, so the horizon fills over its first
        # tenths of a second instead of in one burst (200 points at once, taken by the controller while
        # the plant already ran, held the loop past the command timeout in a quarter of the starts)
        self.max_points = (REFERENCE_SPAN_POINTS // 2 if self.sim_time
                           else max(2, math.ceil(2.0 * p["publish_period"] * 1e9 / self.grid.dt_ns)))

        # lockstep: keep-all (the oldest point acknowledged by every reader makes room), see hydro_ros.node.keep_all
        keep = self.sim_time and bool(p["lockstep_keep_all"])
        writer = reference_writer_qos(p["publish_period"])  # 5 s of messages, one per top-up
        self.ref_pub = self.create_publisher(JointTrajectory, REFERENCE, keep_all(writer) if keep else writer)
        self.diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS, DIAGNOSTICS_QOS)
        self.drops = DropCounter(self.get_logger().warning, JOINT_STATES)
        self._codec = ReferenceCodec(self.names)  # messages go out as CDR bytes (hydro_ros.cdr)
        self._js_codec = JointStateCodec(self.names)
        self._first_seen: float | None = None  # wall time: when the first joint_states sample came
        self.next_k = 0
        self.started = False  # the first point is out
        self.origin_known = self.sim_time
        self.run: tuple[int, int] | None = None  # the plant's run (plant/time_reference)
        self.runs = 0
        self.jumps = 0  # times the clock was not where the points were (a restart of this node or of the plant)
        self._js_sub = None
        self._source: str = p["sources.plant"]
        self._sources = SourcedSubscriptions(self, f"{NODE_NAME}.sources.plant")
        self._run_sub = self._subscribe(TimeReference, TIME_REFERENCE, self._on_run_bytes, TIME_REFERENCE_QOS)
        if not self.sim_time:
            # deep: the first sample must still be there when this node first spins
            self._js_sub = self._subscribe(JointState, JOINT_STATES, self._on_first_sample,
                                           qos(REFERENCE_SPAN_POINTS))  # 1 s of samples
        steady = steady_clock()
        self.create_timer(p["publish_period"], self.top_up, clock=steady)
        if self._sources.filters:  # the messages of a publisher the graph named late
            self.create_timer(0.05, self._sources.release_held, clock=steady)
        self.create_timer(p["diagnostics_period"], self.publish_diagnostics, clock=steady)
        self.get_logger().info(f"{self.trajectory.__class__.__name__} reference, {p['horizon']} s ahead, "
                               + ("sim time from 0" if self.sim_time else "wall time from the first joint_states"))
        self.realtime_priority = 0 if self.sim_time else p["thread_priority"]  # applied by the runtime

    def _subscribe(self, msg_type: Any, topic: str, handle: Any, profile: Any) -> Any:
        """A raw subscription whose messages go to ``handle`` if the plant node (``sources.plant``)
        published them; another node's are dropped and counted (empty ``sources.plant``: any)."""
        return self._sources.create(msg_type, topic, handle, profile, self._source, lambda name: self.drops.drop(
            "foreign_publisher", f"{topic} from {name}; only /{self._source}'s is read"))

    def _on_run_bytes(self, msg: bytes) -> None:
        try:
            run = decode_run(msg)
        except MessageError as exc:
            self.drops.drop(exc.reason, exc.message)
            return
        self._on_run(run)

    def _on_run(self, msg: TimeReference) -> None:
        """The plant's run: in realtime its grid is this node's (lockstep: sim time already is)."""
        run = read_run_reference(msg)
        if not is_new_run(self.run, run, self.sim_time):
            return
        self.run = run
        self.runs += 1
        self.get_logger().info(f"the plant's run: sample 0 at {run[0] * 1e-9:.6f} s"
                               + (" (a new run: following it)" if self.runs > 1 else ""))
        if not self.sim_time:
            self.grid = self.grid.with_origin(run[0])
            self.origin_known = True
            if self._js_sub is not None:
                self.destroy_subscription(self._js_sub)
                self._js_sub = None
            self.top_up()

    def _on_first_sample(self, msg: bytes) -> None:
        if self.origin_known:
            return
        # a plant that publishes its run: wait for it (transient-local, it comes once matched)
        if self._run_sub.get_publisher_count() > 0:
            return
        now = time.monotonic()
        if self._first_seen is None:
            self._first_seen = now
        if now - self._first_seen < RUN_WAIT_S:
            return
        try:
            stamp, _, _, _ = self._js_codec.decode(msg)
        except MessageError as exc:
            self.drops.drop(exc.reason, exc.message)
            return
        gap = abs(stamp - self.get_clock().now().nanoseconds) * 1e-9
        if gap > MAX_CLOCK_GAP_S:
            self.drops.drop("clock", f"joint_states stamp {stamp * 1e-9:.3f} s is {gap:.0f} s from this node's wall "
                            "clock: a lockstep plant (sim time) needs use_sim_time:=true here")
            return
        self.grid = self.grid.with_origin(stamp)
        self.origin_known = True
        if self._js_sub is not None:
            self.destroy_subscription(self._js_sub)
            self._js_sub = None
        self.top_up()

    def top_up(self) -> None:
        """Publish every point whose stamp is at most ``horizon`` ahead of the node's clock."""
        if not self.origin_known:
            return
        if not self.started and self.ref_pub.get_subscription_count() < self.start_subscribers:
            return
        self.started = True
        now = self.get_clock().now().nanoseconds
        current = max(0, (now - self.grid.origin_ns) // self.grid.dt_ns)  # the sample the plant is at
        if not current <= self.next_k <= current + self.horizon_ns // self.grid.dt_ns + 1:
            # started mid-run (the points before are past), or the plant's clock went back (a new run)
            self.get_logger().info(f"points from sample {current} (t = {self.grid.time(current):.3f} s) on, where "
                                   f"the plant's clock is (the next point was {self.next_k})")
            self.next_k = current
            self.jumps += 1
        end = max(now, self.grid.origin_ns) + self.horizon_ns
        # bounded: a clock jump must not turn into a publishing loop
        due = min(self.max_points, max(0, (end - self.grid.stamp_ns(self.next_k)) // self.grid.dt_ns + 1))
        while due > 0:
            count = min(due, REFERENCE_MAX_POINTS)
            self.publish_points(self.next_k, count)
            self.next_k += count
            due -= count

    def publish_points(self, k: int, count: int) -> None:
        """Publish the reference for samples ``k`` to ``k + count - 1`` in one message: ``header.stamp``
        that of sample ``k``, point ``i`` ``time_from_start`` = ``i * dt_ns`` (on the grid, exact)."""
        samples = [self.trajectory.sample(self.grid.time(k + i)) for i in range(count)]
        dt_ns = self.grid.dt_ns
        try:
            self.ref_pub.publish(self._codec.encode_points(
                self.grid.stamp_ns(k), [i * dt_ns for i in range(count)], [s.position for s in samples],
                [s.velocity for s in samples], [s.acceleration for s in samples], [s.jerk for s in samples]))
        except RCLError as exc:  # keep-all: a reader took nothing for the writers' whole max_blocking_time
            self.fail(f"reference points {k}-{k + count - 1} could not be published ({str(exc).split(',')[0]}): a "
                      f"reliable subscriber has not taken the last points (lockstep_keep_all waits up to "
                      f"max_blocking_time)")

    def publish_diagnostics(self) -> None:
        level, message = self.status()
        values = {"points": self.next_k, "last_time": self.grid.time(max(self.next_k - 1, 0)),
                  "scheduler": self.realtime_setup.scheduler,
                  "horizon": self.horizon_ns * 1e-9, "sim_time": self.sim_time,
                  "dropped_joint_states": self.drops.total, "plant_runs": self.runs, "clock_jumps": self.jumps,
                  "origin_ns": self.grid.origin_ns, "foreign_publishers": describe_intruders(self._sources.intruders())}
        self.diag_pub.publish(diagnostics(self, level, message, values))

    def status(self) -> tuple[bytes, str]:
        """The diagnostic level and message: ERROR while another node's time reference is refused
        (naming it), else OK."""
        intruders = self._sources.intruders()
        if intruders:
            return ERROR, f"refused messages of other nodes: {describe_intruders(intruders)}"
        if not self.origin_known:
            message = "waiting for the first joint_states sample"
        elif not self.started:
            message = "waiting for reference subscribers"
        else:
            message = "publishing"
        return OK, message


def main(args: list[str] | None = None) -> int:
    """``ros2 run hydro_trajectory trajectory_node --ros-args --params-file config/wrist_3dof.yaml``."""
    return run_node(TrajectoryNode, args, NODE_NAME)


if __name__ == "__main__":
    sys.exit(main())
