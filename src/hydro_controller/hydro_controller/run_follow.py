"""The controller node's view of the plant's run: sample grid and time, rejoins, holds, clocks; ROS-free.

Time: with sim time (lockstep) the law sees ``t_k = k * dt`` with ``k`` recovered exactly from the
stamp (``k * dt_ns``); with wall time ``k`` counts periods from the plant's sample 0, or from the first
sample answered for a plant that does not publish its run.

Recovery (docs/safety.md, "Recovery"): the node follows the plant's run on ``plant/time_reference``
(its sample grid's origin; a new message is a restarted plant, whose new grid it takes, with the
messages of that run that came before it). The first sample answered by a fresh law in the middle
of a run (a restarted controller), the first after a wall-time re-activate, after a new plant run,
after the plant held for ``recovery.gap``, or after a gap longer than ``recovery.gap`` (a restarted
trajectory) starts a *rejoin*: the law's integrals are set so that its first command equals the one
the plant applies (``Controller.start_bumpless``: the ``valve_states`` command; the null of the plant's
safe hold without one), and the reference is a minimum-jerk join from the measured state back onto the
trajectory (:class:`~hydro_controller.recovery.MinJerkJoin`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from hydro_common.errors import MessageError
from hydro_common.signals import Measurement, ValveState
from hydro_controller.base import Controller
from hydro_controller.recovery import MinJerkJoin
from hydro_model.trajectories import ReferenceSample
from hydro_ros.cdr import ValveStatesCodec
from hydro_ros.grid import SampleGrid, is_new_run


class RunFollower:
    """The plant's run (``(origin_ns, started_ns)``), its sample grid, and the rejoins.

    With sim time the grid starts at stamp 0 until a run is known; with wall time at the plant's run,
    or (a plant that does not publish it) at the first sample answered. ``resume`` is why the next
    answer starts a rejoin (None: it does not), ``join`` the join under way, ``rejoins`` the count
    by reason. ``clock`` checks the plant's clock against this node's (kept over :meth:`reset`).
    """

    def __init__(self, rate_hz: float, sim_time: bool, hold: PlantHold, *, stamp_tolerance_ns: int, max_lead_ns: int,
                 gap_ns: int, join_params: tuple[float, float, float], max_clock_offset_ns: int,
                 info: Callable[[str], None]) -> None:
        self.rate_hz = rate_hz
        self.sim_time = sim_time
        self.hold = hold
        self.stamp_tolerance_ns = stamp_tolerance_ns
        self.max_lead_ns = max_lead_ns
        self.gap_ns = gap_ns
        self.join_params = join_params  # join_time, max_velocity, max_acceleration
        self.clock = ClockCheck(max_clock_offset_ns)
        self._info = info  # logs each rejoin
        self.reset()

    @classmethod
    def from_params(cls, own: Mapping[str, Any], rate_hz: float, sim_time: bool, valve_states: ValveStatesCodec,
                    info: Callable[[str], None]) -> RunFollower:
        """From the controller node's parsed parameters (``stamp_tolerance``, ``max_stamp_lead``,
        ``max_clock_offset``, ``recovery.*``); ``info`` logs each rejoin."""
        gap_ns = int(own["recovery.gap"] * 1e9)
        join = (own["recovery.join_time"], own["recovery.max_velocity"], own["recovery.max_acceleration"])
        return cls(rate_hz, sim_time, PlantHold(valve_states, gap_ns),
                   stamp_tolerance_ns=int(own["stamp_tolerance"] * 1e9), max_lead_ns=int(own["max_stamp_lead"] * 1e9),
                   gap_ns=gap_ns, join_params=join, max_clock_offset_ns=int(own["max_clock_offset"] * 1e9), info=info)

    def reset(self) -> None:
        """As at construction: no run known, not holding, a rejoin due (``start``)."""
        self.grid: SampleGrid | None = SampleGrid(self.rate_hz) if self.sim_time else None
        self.run: tuple[int, int] | None = None
        self.runs = 0  # plant runs followed (1 + the restarts seen)
        self.resume: str | None = "start"
        self.join: MinJerkJoin | None = None
        self.rejoins: dict[str, int] = {}
        self.awaiting_since_ns: int | None = None  # wall time: a gap's rejoin waits for a new run since then
        self.hold.reset()

    def on_grid(self, stamp: int) -> int:
        """The stamp to file a message under: sim time ``stamp`` on the grid, wall time the grid point
        within ``stamp_tolerance_ns``; raises :class:`MessageError` (reason ``stamp``) off the grid."""
        if self.grid is not None:
            if self.sim_time:
                self.grid.index(stamp)
            else:
                stamp = self.grid.nearest(stamp, self.stamp_tolerance_ns)
        return stamp

    def points_on_grid(self, stamps: Sequence[int]) -> list[int]:
        """The stamps to file a reference message's points under: the first as :meth:`on_grid` files it,
        each later one on the grid point within ``stamp_tolerance_ns`` of it (sim time: exactly on it;
        before a wall-time grid is known, the grid through the first point), strictly after the one
        before. Raises :class:`MessageError`: reason ``stamp`` for the first point off the grid
        (perhaps a run not known yet), ``points`` for a later one off it or on its predecessor's."""
        first = self.on_grid(stamps[0])
        grid = self.grid if self.grid is not None else SampleGrid(self.rate_hz, first)
        tolerance = 0 if self.sim_time else self.stamp_tolerance_ns
        filed = [first]
        for i in range(1, len(stamps)):
            try:
                stamp = grid.nearest(stamps[i], tolerance)
            except MessageError as exc:
                raise MessageError("points", f"reference point {i}: {exc.message}") from None
            if stamp <= filed[-1]:
                raise MessageError("points", f"reference point {i} ({stamps[i]} ns) falls on the grid point of "
                                             f"point {i - 1} or before it")
            filed.append(stamp)
        return filed

    def within_lead(self, stamp: int, now_ns: int) -> int:
        """``stamp``; raises :class:`MessageError` (reason ``future``) more than ``max_lead_ns`` ahead of ``now_ns``."""
        if self.max_lead_ns and stamp - now_ns > self.max_lead_ns:
            raise MessageError("future", f"stamp {stamp * 1e-9:.3f} s is more than {self.max_lead_ns * 1e-9:g} s "
                               f"ahead of this node's clock")
        return stamp

    def follow(self, run: tuple[int, int], answered: bool) -> bool | None:
        """Take ``run`` if it is a new one: None if not, False for the first run seen, True for a
        restarted plant's (whatever is pending belongs to the old run). ``answered``: samples were."""
        if not is_new_run(self.run, run, self.sim_time):
            return None
        first = self.run is None
        self.run = run
        self.runs += 1
        counted_from = self.grid.origin_ns if self.grid is not None else None
        self.grid = SampleGrid(self.rate_hz, run[0])
        if first:
            if not self.sim_time and answered and counted_from != run[0]:
                # answers went out on a grid counted from the first set answered (the run came late): the
                # law's time jumps to the run's, so it starts again bumpless, not with one huge step
                self.resume = "plant_run"
            return False
        self.resume = "plant_restart"
        self.hold.locked_since = None
        self.awaiting_since_ns = None
        return True

    def awaits_run(self, silence_ns: int, now_ns: int, publishes_run: Callable[[], bool]) -> bool:
        """Wall time: whether the sample to answer now is to wait, unanswered, for a new run of the plant.

        After the plant's samples stopped for over ``gap_ns`` (``silence_ns``, before the latest
        ``joint_states`` came), a plant that publishes its run (``publishes_run()``, asked only then) may have been
        restarted, and its first samples can come before its run message: answered on the old run's
        grid, they would start a join toward the old run's time (a 98 mrad kick once). So for up to
        :data:`RUN_WAIT_NS` of this node's monotonic clock (``now_ns``) the samples wait; a new run
        (:meth:`follow`) ends the wait, and so does its end, after which the gap's rejoin goes ahead.
        Samples that kept coming (a late reference, a restarted trajectory) never wait; the node asks
        only once it has answered a sample of the current run (a fresh law has no old grid to mistake)."""
        if self.sim_time:
            return False
        if self.awaiting_since_ns is None:
            if silence_ns <= self.gap_ns or not publishes_run():
                return False
            self.awaiting_since_ns = now_ns
            self.resume = self.resume or "gap"  # the samples now waiting close the gap: the rejoin is due anyway
        if now_ns - self.awaiting_since_ns < RUN_WAIT_NS:
            return True
        self.awaiting_since_ns = None
        return False

    def reactivate(self, answered: bool) -> None:
        """Wall time, activated again: the grid starts afresh if no run is known, and a rejoin is due."""
        if self.run is None:
            self.grid = None
        if answered:
            self.resume = "activate"

    def time(self, stamp: int) -> float:
        """The law's time of sample ``stamp`` [s] (as ``hydro-sim`` computes it on the grid); without a
        grid yet the grid starts at ``stamp``."""
        if self.grid is None:
            self.grid = SampleGrid(self.rate_hz, stamp)
        try:
            return self.grid.time(self.grid.index(stamp))
        except MessageError:
            return (stamp - self.grid.origin_ns) * 1e-9

    def reference_for(self, stamp: int, t: float, state: Measurement, reference: ReferenceSample,
                      valves: ValveState | None, last_stamp: int | None, law: Controller) -> ReferenceSample | None:
        """The reference the law follows at sample ``stamp`` (time ``t``), a rejoin started first if one
        is due; None while the plant has held for ``gap_ns`` or more (the law is not to run).
        ``last_stamp``: the sample answered last."""
        if valves is not None:
            self.hold.track(stamp, bool(valves.locked.any()))
        if self.hold.held_long(stamp):
            return None
        if last_stamp is not None and stamp - last_stamp > self.gap_ns:
            self.resume = "gap"
        if self.resume is not None:
            self._rejoin(t, state, reference, valves, law)
        if self.join is not None:
            if not self.join.done(t):
                return self.join.apply(t, reference)
            self.join = None
        return reference

    def _rejoin(self, t: float, state: Measurement, reference: ReferenceSample, valves: ValveState | None,
                law: Controller) -> None:
        """Start the rejoin due: the law bumpless from the command the plant applies, the reference
        joined from the measured state. At the start of a run a fresh law starts as ``hydro-sim``'s does
        with sim time, and with wall time bumpless on the resting machine, without a join."""
        reason, self.resume = self.resume or "start", None
        if reason == "start" and t * 1e9 < self.gap_ns:
            if not self.sim_time:
                # wall time: the machine rests on the trajectory's start, valves null, until the first
                # command; the law takes it over from what it applies (hydro-sim's law starts its plant)
                law.start_bumpless(t, state, reference, valves, self.hold.applied(valves))
            return
        self.join = join = MinJerkJoin(t, state.position, state.velocity, reference, *self.join_params)
        law.start_bumpless(t, state, join.apply(t, reference), valves, self.hold.applied(valves))
        self.rejoins[reason] = self.rejoins.get(reason, 0) + 1
        self._info(f"rejoining the trajectory at t = {t:.3f} s ({reason}): minimum-jerk join over "
                   f"{join.duration:.2f} s from {np.round(state.position, 4).tolist()} rad")


#: Wall time: the longest a gap's rejoin waits for a restarted plant's run [ns] (its run message comes
#: within milliseconds of its first sample)
RUN_WAIT_NS = 200_000_000


class PlantHold:
    """Whether the plant holds (a load-holding valve locked, ``valve_states``) and since which
    sample, and the command it applies (a bumpless start begins from it)."""

    def __init__(self, codec: ValveStatesCodec, gap_ns: int) -> None:
        self.codec = codec
        self.gap_ns = gap_ns
        self.reset()

    def reset(self) -> None:
        """Nothing known: not holding."""
        self.commands = 0  # null commands the node sent while the plant held (the law not run)
        self.locked_since: int | None = None  # stamp of the first valve_states locked, in a row
        self._newest: bytes | None = None  # the newest valve_states noted
        self.newest_stamp: int | None = None  # its stamp [ns]; None before one, or if it was malformed

    def note(self, msg: bytes) -> None:
        """The newest ``valve_states`` (not part of the sample): kept, its hold tracked. A malformed one
        is only ignored (the sample's own topics are the checked ones; this one informs a rejoin)."""
        self._newest, self.newest_stamp = msg, None
        try:
            stamp, locked = self.codec.hold(msg)
        except MessageError:
            return
        self.newest_stamp = stamp
        self.track(stamp, locked)

    def newest(self) -> tuple[int, np.ndarray, np.ndarray] | None:
        """The newest noted ``valve_states`` as ``(stamp_ns, applied, locked)``; None before one, or if malformed."""
        if self._newest is None or self.newest_stamp is None:
            return None
        try:
            stamp, _, applied, locked = self.codec.decode(self._newest)
        except MessageError:
            return None
        return stamp, applied, locked

    def track(self, stamp: int, locked: bool) -> None:
        """Note whether any valve is locked at sample ``stamp``."""
        if not locked:
            self.locked_since = None
        elif self.locked_since is None or stamp < self.locked_since:
            self.locked_since = stamp

    def held_long(self, stamp: int) -> bool:
        """Whether the plant has held for ``gap_ns`` or more at sample ``stamp``."""
        return self.locked_since is not None and stamp - self.locked_since >= self.gap_ns

    def applied(self, valves: ValveState | None) -> np.ndarray:
        """The command the plant applies now (``valves``, else the newest noted), or the null of its safe hold."""
        if valves is not None:
            return np.asarray(valves.applied, dtype=float)
        if self._newest is not None:
            try:
                return self.codec.decode(self._newest)[2]
            except MessageError:
                pass
        return np.zeros(self.codec.n)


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
