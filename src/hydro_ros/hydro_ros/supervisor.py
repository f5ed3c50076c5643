"""The arm node's safety supervisor: one state machine over the arm's safe hold (ROS-free).

``running`` or ``safe_hold`` with a reason: ``inactive`` (deactivated), ``command_timeout`` (the
last command older than the timeout: late is not lost, lost is held), ``overload`` (the
weakly-hard rule of :class:`~hydro_ros.looptime.OverloadMonitor` tripped). Entering the hold is
the arm's :meth:`~hydro_common.arm.ArmInterface.hold`, leaving it its
:meth:`~hydro_common.arm.ArmInterface.release`. Times are steady-clock nanoseconds. docs/safety.md
says why each rule is what it is.
"""

from __future__ import annotations

from collections.abc import Callable

from hydro_common.arm import ArmInterface
from hydro_ros.looptime import OverloadMonitor

RUNNING = "running"
SAFE_HOLD = "safe_hold"


class SafetySupervisor:
    """The safe hold of one arm, the command-timeout rule and the overload rule.

    Args:
        arm: the arm it holds and releases.
        timeout_ns: a command older than this [ns] (steady clock) puts the arm in the hold.
        overload: the weakly-hard rule over the periods without a command.
        warn: logs a line (entering the hold).
        info: logs a line (leaving it).
        on_hold: called on every entry (the node forgets the command it held).
    """

    def __init__(self, arm: ArmInterface, timeout_ns: int, overload: OverloadMonitor, warn: Callable[[str], None],
                 info: Callable[[str], None], on_hold: Callable[[], None]) -> None:
        self.arm = arm
        self.timeout_ns = timeout_ns
        self.overload = overload
        self._warn, self._info, self._on_hold = warn, info, on_hold
        self.state = RUNNING
        self.reason = ""
        self.holds: dict[str, int] = {}  # entries into the safe hold, by reason
        self.timeouts = 0
        self.null_periods = 0  # periods that ended in a command-timeout hold
        self.timed_out = False
        self._last_cmd: int | None = None  # the last command's arrival the ticks have passed
        self._arrivals: list[int] = []  # arrivals of the commands taken since, ascending
        self._hold_ended_at: int | None = None  # the arrival that ended a timeout hold, this wake

    @property
    def running(self) -> bool:
        return self.state == RUNNING

    # -- the hold ------------------------------------------------------------------------------
    def enter(self, reason: str, detail: str) -> None:
        """Valves to null and load-holding valves locked, for ``reason`` (kept in :attr:`reason`)."""
        self._on_hold()
        self.arm.hold()
        if self.state != SAFE_HOLD or self.reason != reason:
            self.state, self.reason = SAFE_HOLD, reason
            self.holds[reason] = self.holds.get(reason, 0) + 1
            self._warn(f"safe hold ({reason}): {detail}; valves null, load-holding valves locked "
                       f"(safe holds so far: {self.holds})")

    def release(self) -> None:
        """Out of the hold: the arm's valves open; the next command acts."""
        self.arm.release()
        if self.state != RUNNING:
            self._info(f"valve commands accepted again after the safe hold ({self.reason})")
            self.state, self.reason = RUNNING, ""

    # -- the command timeout --------------------------------------------------------------------
    def command_arrived(self, arrived_ns: int, obeyed: bool) -> None:
        """A command arrived at ``arrived_ns``; ``obeyed``: applied (not refused in the overload hold),
        so it ends a timeout hold, and the periods before it that are still to pass were in that hold."""
        self._arrivals.append(arrived_ns)
        if obeyed and self.timed_out and self._hold_ended_at is None:
            self._hold_ended_at = arrived_ns
        self.timed_out = False

    def pass_arrivals(self, until: int | None) -> None:
        """The latest arrival at or before ``until`` (None: all of them) becomes the last command. A tick
        that catches up several periods checks each against the commands that had come by its end, not
        against one that came later in the stall."""
        arrivals = self._arrivals
        while arrivals and (until is None or arrivals[0] <= until):
            self._last_cmd = arrivals.pop(0)

    def check_timeout(self, now_ns: int) -> None:
        """The hold when the last command is older than the timeout at ``now_ns`` (the end of a period;
        inactive or overloaded: the hold is on already)."""
        if (self._last_cmd is None or now_ns - self._last_cmd <= self.timeout_ns
                or self.reason in ("inactive", "overload")):
            return
        if self._hold_ended_at is not None and now_ns < self._hold_ended_at:
            self.null_periods += 1  # still the hold a command taken this wake ended, later: not a new timeout
            return
        if not self.timed_out:
            self.timed_out = True
            self.timeouts += 1
            self.enter("command_timeout", f"no valve command for {(now_ns - self._last_cmd) * 1e-6:.1f} ms "
                                          f"(timeout {self.timeout_ns * 1e-6:.1f} ms)")
        self.null_periods += 1

    def end_wake(self) -> None:
        """The tick passed every period it had to: a command taken from now on ends a hold anew."""
        self._hold_ended_at = None

    # -- the overload ---------------------------------------------------------------------------
    def watch_load(self, late: bool, missed: int) -> bool | None:
        """Count the periods that ended (``late``: no command in the last; ``missed`` ticks before it,
        each a late period); True if the overload tripped (the arm is held), False if it cleared."""
        monitor = self.overload
        change: bool | None = None
        for i in range(1 + missed):
            step = monitor.record(late or i > 0)
            if step is True:
                share = monitor.late_share
                self.enter("overload", f"{100 * share:.0f} % of the last {monitor.window} periods late (limit "
                                       f"{100 * monitor.max_late / monitor.window:.0f} %): the loop cannot keep up")
            if step is not None:
                change = step
        return change
