"""The arm node's two clocks: sim time (lockstep) and the wall clock (realtime), one class each.

A clock decides when a period ends and what a command does: :class:`LockstepClock` steps the arm
when the answer to the waiting sample is in (``hydro-sim``'s order, so the run is deterministic);
:class:`RealtimeClock` ends a period on a steady-clock timer and writes each command with its
arrival time. :class:`~hydro_ros.arm_node.ArmNode` holds the arm, the topics, the command owner and
the safety supervisor and asks its clock; the module docstring there has the protocol.
"""

from __future__ import annotations

from time import perf_counter_ns, process_time_ns
from typing import TYPE_CHECKING, Any

import numpy as np
from rclpy.timer import Timer

from hydro_ros.looptime import GcPauses, PeriodProfile
from hydro_ros.msgs import run_reference
from hydro_ros.node import Histogram

if TYPE_CHECKING:
    from hydro_ros.arm_node import ArmNode

_US = 1e-3  # ns -> us
#: Lockstep: a sample awaiting its command this long [ns] is sent again when an endpoint joined.
RESEND_AFTER = 250_000_000
#: ... for this long [ns] after the graph changed.
RESEND_FOR = 3_000_000_000
#: Lockstep: a sample awaiting its command this long [ns] is sent again, and again each as long.
RESEND_EVERY = 1_000_000_000


class LockstepClock:
    """Sim time: sample ``k + 1`` goes out once the answer to sample ``k`` is in; ``/clock`` with it."""

    def __init__(self, node: ArmNode) -> None:
        self.node = node
        self.stalls = 0
        self.stalled = False
        self.resent = 0  # samples sent again (no command came for them)
        self._await_since = 0
        self._watched: frozenset[bytes] | None = None  # the endpoints the watchdog saw last
        self._joined_at: int | None = None  # steady clock [ns]: when an endpoint last joined
        self._resent_at = 0  # steady clock [ns]: the last sample sent again

    def start(self, started_ns: int) -> None:
        """Announce the run and publish sample 0."""
        node = self.node
        node.topics.run.publish(run_reference(node.grid.origin_ns, started_ns))
        node._publish_sample(node.grid.stamp_ns(0))
        self.awaiting()

    def awaiting(self) -> None:
        """The sample just published waits for its answer."""
        self.node._awaiting = True
        self._await_since = self.node._steady.now().nanoseconds

    def accepts(self, j: int) -> bool:
        """Only the answer to the sample that waits."""
        return j == self.node.k and self.node._awaiting

    def apply(self, j: int, u: np.ndarray, stamp: int, received_ns: int, t0: int) -> None:
        """Step the arm one period with the answer to the waiting sample and publish the next."""
        node = self.node
        node.commands += 1
        if self.stalled:
            self.stalled = False
            node.get_logger().info("valve command arrived: lockstep continues")
        node._awaiting = False
        node.u = u
        if node._advance():
            node._publish_sample(node.grid.stamp_ns(node.k))
            self.awaiting()

    def before_advance(self) -> None:
        """The held command (null in the safe hold) acts over the period."""
        self.node.arm.write(self.node.u, 0.0)

    def reactivated(self) -> None:
        """A sample whose answer was refused while inactive is stepped in the hold, so the loop goes on."""
        node = self.node
        if node.state == "running" and node._awaiting and node._inactive_answer == node.k:
            node._inactive_answer = -1
            node._awaiting = False
            node._last_answered = node.k  # its answers, should more come, are stale
            if node._advance():
                node._publish_sample(node.grid.stamp_ns(node.k))
                self.awaiting()

    def stop(self) -> None:
        """Nothing runs by itself in lockstep."""

    def watchdog(self) -> None:
        """Send a waiting sample again where it may have been missed; warn when the wait is long."""
        node = self.node
        self._watch_graph()
        if not node._awaiting:
            return
        waited = node._steady.now().nanoseconds - self._await_since
        self._resend_if_missed(waited)
        if waited > node.settings.warn_after_ns and not self.stalled:
            self.stalled = True
            self.stalls += 1
            node.get_logger().warning(f"lockstep: no valve command for sample {node.k} "
                                      f"(t = {node.grid.time(node.k):.4f} s) after {waited * 1e-9:.1f} s; waiting")
            node.publish_diagnostics()

    def _graph(self) -> frozenset[bytes]:
        """The endpoints that take the sample or answer it: a set, not counts, so a node that joins as
        a killed one's lease ends is still a change."""
        node = self.node
        ids: set[bytes] = set()
        t = node.topics
        for topic, info in ((t.joint_states.topic_name, node.get_subscriptions_info_by_topic),
                            (t.actuator_pressures.topic_name, node.get_subscriptions_info_by_topic),
                            (t.clock.topic_name, node.get_subscriptions_info_by_topic),
                            (t.command.topic_name, node.get_publishers_info_by_topic)):
            ids.update(bytes(i.endpoint_gid) for i in info(topic))
        return frozenset(ids)

    def _watch_graph(self) -> None:
        """Note when an endpoint joined (whether or not a sample waits: one that joined just before
        the wait began may have missed the sample too)."""
        graph = self._graph()
        if self._watched is not None and graph - self._watched and self.node.commands:
            self._joined_at = self.node._steady.now().nanoseconds  # (not the matching at start-up)
        self._watched = graph

    def _resend_if_missed(self, waited: int) -> None:
        """Send the waiting sample (and its ``/clock``) again: every watchdog tick once it waited
        :data:`RESEND_AFTER` if an endpoint joined within the last :data:`RESEND_FOR` (a restarted
        controller or trajectory never got it: volatile topics; a subscription the node matched may
        not have matched it yet), and every :data:`RESEND_EVERY` once it waited that long whatever
        the graph did (a node that learned a new run only after its sample 0 dropped it)."""
        node = self.node
        now = node._steady.now().nanoseconds
        joined = self._joined_at is not None and now - self._joined_at < RESEND_FOR
        if not ((joined and waited >= RESEND_AFTER)
                or (waited >= RESEND_EVERY and now - self._resent_at >= RESEND_EVERY)):
            return
        self._resent_at = now
        self.resent += 1
        node.get_logger().info(f"lockstep: sample {node.k} sent again (no command for it after "
                               f"{waited * 1e-9:.2f} s{', a node joined' if joined else ''})",
                               throttle_duration_sec=1.0)
        node._publish_sample(node.grid.stamp_ns(node.k))
        node.published -= 1  # the same sample: counted once

    def status(self) -> str | None:
        """A WARN status line while the loop waits long for a command."""
        return f"lockstep stalled: waiting for the valve command of sample {self.node.k}" if self.stalled else None

    def stats(self) -> dict[str, Any]:
        return {"stalls": self.stalls, "resent_samples": self.resent}


class RealtimeClock:
    """The wall clock: a steady-clock timer at the control rate ends each period; a command acts from
    its arrival, late ones too (late is not lost)."""

    def __init__(self, node: ArmNode) -> None:
        self.node = node
        self._tick_timer: Timer | None = None
        self.epoch_steady = 0  # steady clock [ns]: the tick timer's phase, the instant of sample 0
        self._published_at = 0
        self._commanded = False  # a command came in the current period
        self._cpu_start: int | None = None
        self.periods = 0  # periods ended since the first command (while active)
        self.on_time = 0  # ... in which the answer to their own sample came
        self.late = 0  # ... in which no command came at all (the overload rule counts these)
        self.missed_ticks = 0
        self.early_ticks = 0
        self.startup_periods = 0
        self.late_applied = 0
        self.late_answers = 0  # commands taken for a sample older than the last published
        self.last_received_ns = 0  # system clock
        self.lateness = Histogram()
        self.round_trip = Histogram()
        self.arrival = Histogram()  # a command's reception after the start of its sample's period
        self.command_age = Histogram()  # a command's reception after its sample's stamp [us]
        self.command_cost = Histogram(resolution_us=1.0)  # decoding and checking a command [us]
        self.write_cost = Histogram(resolution_us=1.0)  # the arm's write of a command [us]
        # a tick's advance over the ended periods and its sample's publishing [us]
        self.profile = PeriodProfile("tick", ("step", "publish"))
        self.gc_pauses = GcPauses.install()

    def start(self, started_ns: int) -> None:
        """Start the tick timer, put the sample grid on its phase, announce the run, publish sample 0."""
        node = self.node
        self._tick_timer = node.create_timer(node.grid.dt, self.tick, clock=node._steady)
        self.epoch_steady, origin = self._tick_epoch(self._tick_timer)
        node.grid = node.grid.with_origin(origin)
        node.topics.run.publish(run_reference(node.grid.origin_ns, started_ns))
        self._cpu_start = process_time_ns()  # the process's CPU time per period, in stats()
        self.tick()

    def _tick_epoch(self, timer: Timer) -> tuple[int, int]:
        """The tick timer's phase [ns, steady clock] and the same instant on the system clock, the
        origin of the sample grid: sample ``k`` is stamped at the instant its tick is due.

        Both come from one pair of clock reads, nothing between them: the stamps and the arrival times
        measured against them are system time, the ticks steady time, and any offset between the two
        epochs would be a delay of the node's own making in every period (a publish between the reads
        once put the grid 0.6 ms before the ticks: every sample went out 0.6 ms after its stamp and every
        command acted that much later than the controller's nominal delay)."""
        node = self.node
        steady, system = node._steady.now().nanoseconds, node._system.now().nanoseconds
        until = timer.time_until_next_call()
        # the timer fires at its creation + k periods (rcl: drift-free); it was created before the reads
        epoch = steady + (until if until is not None else 0) - node.grid.dt_ns
        return epoch, system - (steady - epoch)

    def accepts(self, j: int) -> bool:
        """Any answer newer than the last taken (the node's rule): late is not lost."""
        return True

    def apply(self, j: int, u: np.ndarray, stamp: int, received_ns: int, t0: int) -> None:
        """Write the command with its arrival within the current period (timed, not written, in the
        overload's safe hold)."""
        node, supervisor = self.node, self.node.supervisor
        if node.overload.tripped:
            supervisor.command_arrived(node._steady.now().nanoseconds, obeyed=False)
            self._commanded = True
            if node._awaiting and j == node.k:
                node._awaiting = False
                self.on_time += 1
            node.drops.drop("overload", "the arm is in its overload safe hold; not applied")
            return
        now = node._steady.now().nanoseconds
        system_now = node._system.now().nanoseconds
        node.u = u
        # acts from its arrival within the current period (that of sample k)
        self.last_received_ns = received_ns or node._system.now().nanoseconds
        arrival_ns = self.last_received_ns - node.grid.stamp_ns(node.k)
        if arrival_ns < 0:  # received in a period the arm has advanced over already: acts from now
            self.late_applied += 1
        self.arrival.add(arrival_ns * _US)
        t1 = perf_counter_ns()
        node.arm.write(u, arrival_ns * 1e-9)
        self.write_cost.add((perf_counter_ns() - t1) * _US)
        node.commands += 1
        # its arrival on the steady clock: taken late (a stalled loop), it still counts from then
        supervisor.command_arrived(now - max(0, system_now - self.last_received_ns), obeyed=True)
        self._commanded = True
        self.command_age.add((self.last_received_ns - stamp) * _US)
        if j < node.k:
            self.late_answers += 1  # late is not lost: it acts from its arrival on
        elif node._awaiting:  # the answer to the sample that went out last, within its period
            node._awaiting = False
            self.on_time += 1
            self.round_trip.add((now - self._published_at) * _US)
        self.command_cost.add((perf_counter_ns() - t0) * _US)

    def before_advance(self) -> None:
        """The commands were written as they came."""

    def reactivated(self) -> None:
        """The ticks went on while inactive."""

    def stop(self) -> None:
        """Stop the ticks (the run finished, or the node is cleaned up)."""
        if self._tick_timer is not None:
            self._tick_timer.cancel()
            self.node.destroy_timer(self._tick_timer)
            self._tick_timer = None

    def watchdog(self) -> None:
        """The ticks themselves watch the commands (the supervisor's timeout)."""

    def tick(self) -> None:
        """Advance over the periods that ended (with the commands as they arrived), then publish the sample."""
        node, supervisor = self.node, self.node.supervisor
        if node.state != "running":
            return
        now = node._steady.now().nanoseconds
        due = (now - self.epoch_steady) // node.grid.dt_ns
        if node.published and due <= node.k:  # a late timer catching up: sample k is out, its period not over
            self.early_ticks += 1
            return
        self.profile.begin()
        if node.published:
            late = False
            missed = max(0, due - node.k - 1)
            if node.commands and node.is_active:
                self.periods += 1 + missed
            if not self._commanded and node.is_active:  # no command came during the last period
                if node.commands:
                    self.late += 1
                    late = True
                else:
                    self.startup_periods += 1  # the controller has not answered yet
            self.missed_ticks += missed  # the executor skipped ticks: the physics does not wait
            if node.commands and (node.safety == "running" or node.overload.tripped):
                self._watch_load(late, missed)
            while node.k < due:
                # each period ends at its own grid instant: a tick that comes late (the process was
                # descheduled) must not stretch the last command over the periods it missed
                instant = min(now, self.epoch_steady + (node.k + 1) * node.grid.dt_ns)
                # the period that ends now counts every command taken (one may have come while the
                # tick was late); a period missed before it only those that had come by its end
                supervisor.pass_arrivals(instant if node.k < due - 1 else None)
                supervisor.check_timeout(instant)
                if not node._advance():
                    return
            supervisor.pass_arrivals(None)
        supervisor.end_wake()
        self.profile.lap("step")
        self.lateness.add((now - (self.epoch_steady + node.k * node.grid.dt_ns)) * _US)
        node._publish_sample(node.grid.stamp_ns(node.k))
        self._published_at = now
        node._awaiting = True
        self._commanded = False
        self.profile.lap("publish")
        self.profile.end()

    def _watch_load(self, late: bool, missed: int) -> None:
        """Count the periods that ended (a missed tick is a late period); say when the overload trips or clears."""
        node = self.node
        change = node.supervisor.watch_load(late, missed)
        monitor = node.overload
        if change is True:
            node.get_logger().error(f"overload: {100 * monitor.late_share:.0f} % of the last {monitor.window} periods "
                                    "late; safe hold until the loop keeps up again", throttle_duration_sec=1.0)
            node.publish_diagnostics()
        elif change is False:
            node.get_logger().info("overload cleared: the loop keeps up again; the next command is obeyed",
                                   throttle_duration_sec=1.0)

    def status(self) -> str | None:
        return None

    def stats(self) -> dict[str, Any]:
        node, periods = self.node, self.periods
        overload = node.overload
        return {
            "periods": periods, "on_time": self.on_time, "late": self.late,
            # every thread of the process (the middleware's too; in-process: the other nodes' as well)
            "cpu_per_period_us": ((process_time_ns() - self._cpu_start) * _US / periods
                                  if periods and self._cpu_start is not None else float("nan")),
            "on_time_share": self.on_time / periods if periods else float("nan"),
            "startup_periods": self.startup_periods, "missed_ticks": self.missed_ticks,
            "early_ticks": self.early_ticks,
            "timeouts": node.timeouts, "null_periods": node.null_periods,
            **self.lateness.summary("tick_lateness"), **self.round_trip.summary("command_round_trip"),
            **self.arrival.summary("command_arrival"), **self.profile.summary(), **self.gc_pauses.summary(),
            **self.command_cost.summary("command_handling"), **self.command_age.summary("command_age"),
            "late_answers": self.late_answers, **self.write_cost.summary("arm_write"),
            "command_arrival_p90_us": self.arrival.percentile(90.0),
            "late_applied_commands": self.late_applied,
            "overload_trips": overload.trips, "overload_tripped": overload.tripped,
            "late_share_window": overload.late_share, "late_share_window_max": overload.worst_share,
            "late_share_window_max_end_period": overload.worst_at,
        }
