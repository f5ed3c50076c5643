"""``hydro-stack``'s monitor node: the run's samples, reference points and diagnostics, by stamp."""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory

from hydro_bringup.monitor_intake import HandOff, NodeStatuses, SourceChecks
from hydro_bringup.plan import MONITOR_NAME, NODE_NAMES, RECORDER_STATUS
from hydro_common.errors import MessageError
from hydro_common.series import RunSeries
from hydro_ros.cdr import JointStateCodec, ReferenceCodec
from hydro_ros.msgs import (
    DIAGNOSTICS,
    JOINT_STATES,
    REFERENCE,
    TRUE_JOINT_STATES,
    SampleGrid,
)
from hydro_ros.node import DIAGNOSTICS_QOS, REFERENCE_POINTS_PER_MESSAGE, STATE_DEPTH, keep_all, qos
from hydro_ros.source import SourceFilter, attach

#: Samples a hand-off queue holds between two drains (the executor drains after each callback).
HANDOFF_DEPTH = 1000
#: Realtime ``reference`` queue [messages]: the span of STATE_DEPTH samples (0.1 s) at the trajectory's
#: points per message (depth [messages] = span [points] / REFERENCE_POINTS_PER_MESSAGE, hydro_ros.node).
REFERENCE_QUEUE = max(1, STATE_DEPTH // REFERENCE_POINTS_PER_MESSAGE)


def published_samples(monitor: Monitor) -> int:
    """Samples the plant published: its last status's count, or what the monitor received if more."""
    try:
        said = int(monitor.statuses.of("plant").get("samples", "0"))
    except ValueError:
        said = 0
    return max(said, int(monitor.have_state.sum()))


class Monitor(Node):
    """Collects the run from the messages: every ``joint_states`` and ``reference`` sample, by stamp.

    With non-ideal sensors (``expect_truth``) the plant publishes its true state on
    ``plant/true_joint_states`` as well: the series ``position``, ``velocity``, ``effort`` are then
    the truth (what the metrics score) and ``measured_*`` what ``joint_states`` carried.
    """

    def __init__(self, names: Sequence[str], rate_hz: float, steps: int, lockstep: bool, measure: bool = True,
                 expect_truth: bool = False, handoff: bool = False, **kwargs: Any) -> None:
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
        #: the samples, truth and reference points by stamp, and the duplicate rule (hydro_common.series);
        #: ``have_*`` say which grid slots they fill
        self.filed = RunSeries()
        self.have_state = np.zeros(steps, dtype=bool)
        self.state_count = 0  # have_state's true entries (read at every wake: not summed each time)
        self.expect_truth = expect_truth
        self.have_truth = np.zeros(steps, dtype=bool)
        self._early_truth: list[bytes] = []
        self.have_reference = np.zeros(steps, dtype=bool)
        self.arrival = np.full(steps, np.nan)  # perf_counter() at reception of each joint_states sample
        self.malformed = 0
        self.last_index = -1
        self._early_refs: list[bytes] = []
        self.statuses = NodeStatuses()  # every node's latest /diagnostics status
        self._js_codec = JointStateCodec(self.names)
        self._ref_codec = ReferenceCodec(self.names)
        self.js_sub = self.ref_sub = self.truth_sub = None
        #: per topic, the publisher checks: samples only from the plant, points only from the trajectory;
        #: what others sent is counted in ``foreign`` and never stored
        self.sources = SourceChecks()
        #: ``handoff``: the in-process plant's samples by hand-off, decoded by :meth:`take_handed_over`
        self._handoff = HandOff()
        if measure and handoff:
            self._handoff.read(self, JOINT_STATES, self._on_state, HANDOFF_DEPTH)
            if expect_truth:
                self._handoff.read(self, TRUE_JOINT_STATES, self._on_truth, HANDOFF_DEPTH)
            self.ref_sub = self._sourced(JointTrajectory, REFERENCE, self._on_reference,
                                         qos(REFERENCE_QUEUE, transient_local=True), "trajectory")
        elif measure:
            # lockstep: keep-all, as the plant's writers, so a monitor that falls behind loses nothing;
            # realtime: the nodes' depth (a reader 5000 deep kept 86 MB of an 8 MiB flood, one 100 deep
            # nothing, and lost no sample of a run)
            state_qos = keep_all(qos(5000)) if lockstep else qos(STATE_DEPTH)
            self.js_sub = self._sourced(JointState, JOINT_STATES, self._on_state, state_qos, "plant")
            self.ref_sub = self._sourced(JointTrajectory, REFERENCE, self._on_reference,
                                         keep_all(qos(5000, transient_local=True)) if lockstep
                                         else qos(REFERENCE_QUEUE, transient_local=True), "trajectory")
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
        callback: Any = source  # two parameters: rclpy would pass its MessageInfo, the executor the GID
        sub = self.create_subscription(msg_type, topic, callback, profile, raw=True)
        self.sources.add(topic, source, attach(sub))
        return sub

    def take_handed_over(self) -> None:
        """Decode and store the samples handed over since the last call (another node's are counted)."""
        self._handoff.take()

    def release_held(self) -> None:
        """Handle or refuse the messages held while their sender was not named yet, as far as it is now."""
        self.sources.release_held()

    @property
    def foreign(self) -> dict[str, dict[str, int]]:
        """Messages refused per topic and sender (a node other than the topic's publisher)."""
        return {**self.sources.strangers(), **self._handoff.foreign}

    @property
    def duplicates(self) -> int:
        """Second samples of a stamp, with other values."""
        return self.filed.duplicates

    @property
    def resent(self) -> int:
        """Second samples of a stamp, the same (a lockstep plant sent it again)."""
        return self.filed.resent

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
        if k is None or not self.filed.add_state(stamp, q, v, tau):
            return
        received = self._handoff.received
        self.arrival[k] = time.perf_counter() if received is None else received
        self.have_state[k] = True
        self.state_count += 1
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
        if k is None or not self.filed.add_truth(stamp, q, v, tau):
            return
        self.have_truth[k] = True

    def scored_series(self) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """The run's series (the truth in ``position``, ``velocity``, ``effort`` when the plant
        published it, ``measured_*`` the sensors' readings) and the samples that carry the state."""
        self.take_handed_over()
        grid = self.grid or SampleGrid(self.rate_hz)
        gridded = self.filed.on_grid([grid.stamp_ns(k) for k in range(self.steps)], len(self.names))
        if not self.expect_truth:
            return gridded.series, self.have_state
        series = {key: value for key, value in gridded.series.items() if key not in gridded.truth}
        for key, value in gridded.truth.items():
            series[key] = value
            series[f"measured_{key}"] = gridded.series[key]
        return series, self.have_state & self.have_truth

    def _on_reference(self, msg: bytes) -> None:
        if self.grid is None:
            self._early_refs.append(msg)
            return
        try:  # a message's points are all taken or (one malformed, or off the grid) none
            points = self._ref_codec.decode(msg)
            ks = [self.grid.index(stamp) for stamp in points.stamps_ns]
        except MessageError:
            self.malformed += 1
            return
        for i, k in enumerate(ks):
            if k < self.steps and self.filed.add_reference(points.stamps_ns[i], points.position[i],
                                                           points.velocity[i], points.acceleration[i]):
                self.have_reference[k] = True

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        self.statuses.take(msg)

    def connected(self) -> bool:
        """The nodes are in the graph and their publishers matched our subscriptions."""
        names = {name for name, _ in self.get_node_names_and_namespaces()}
        if not all(n in names for n in NODE_NAMES):
            return False
        if self._handoff.readers:  # the plant in this process: its samples come by hand-off
            return self.ref_sub is None or self.ref_sub.get_publisher_count() >= 1
        return self.js_sub is None or self.ref_sub is None or (
            self.js_sub.get_publisher_count() >= 1 and self.ref_sub.get_publisher_count() >= 1
            and (self.truth_sub is None or self.truth_sub.get_publisher_count() >= 1))

    def plant_finished(self) -> bool:
        return self.statuses.of("plant").get("state") == "finished"

    def progress(self) -> int:
        """Samples so far: received here, or (not measuring) as the plant's status counts them."""
        if self.measure:
            self.take_handed_over()
            self.release_held()
            return self.state_count
        try:
            return int(self.statuses.of("plant").get("samples", "0"))
        except ValueError:
            return 0

    def complete(self) -> bool:
        """Every sample of the run and its reference arrived (realtime: the last sample arrived).

        Not measuring: the plant said it finished, or it left the graph after it had been in it (its
        final status can be missed: /diagnostics is volatile, and over a network link a subscription
        made here may match the remote plant's writer only after the run is over; the run is measured,
        and a failure reported, by the stack on the plant's host)."""
        self.take_handed_over()
        if not self.measure:
            if self.plant_finished():
                return True
            plant_in_graph = any(name == "plant" for name, _ in self.get_node_names_and_namespaces())
            self.plant_seen = self.plant_seen or plant_in_graph
            return self.plant_seen and not plant_in_graph
        if self.lockstep:
            return bool(self.have_state.all() and self.have_reference.all()
                        and (not self.expect_truth or self.have_truth.all()))
        return self.last_index >= self.steps - 1 or self.statuses.of("plant").get("state") == "finished"


# -- processes ---------------------------------------------------------------------------------


def monitor_loss_warning(run: dict[str, Any]) -> str | None:
    """The warning for a run whose monitor took fewer samples than the plant published (a monitor that
    fell behind on a loaded machine: its queues overflowed), or None. The metrics are then over the
    samples it took, which ``samples_received`` in ``run.json`` also says."""
    published, received = run.get("samples_published"), run.get("samples_received", 0)
    if not run.get("measured") or not published or received >= published:
        return None
    return (f"the monitor took {received} of the {published} samples the plant published (it fell behind: "
            "this machine could not keep up with it); the metrics are over the samples it took")
