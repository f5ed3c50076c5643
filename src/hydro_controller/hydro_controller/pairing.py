"""The controller node's intake: messages checked and paired by stamp into samples, or held back; ROS-free."""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence

import numpy as np

from hydro_common.errors import MessageError
from hydro_common.signals import Measurement, ValveState
from hydro_controller.answer_timing import AnswerTiming
from hydro_controller.input_bounds import InputBounds
from hydro_controller.run_follow import RunFollower
from hydro_model.trajectories import ReferenceSample
from hydro_ros.cdr import JointStateCodec, ReferenceCodec
from hydro_ros.topics import ACTUATOR_PRESSURES, JOINT_STATES, REFERENCE, VALVE_STATES

#: Unanswered state samples kept while their partner message or reference is missing.
MAX_PENDING = 50

Parts = tuple[np.ndarray, np.ndarray, np.ndarray]
#: A message to take again later: the callback that takes it and its bytes.
Held = tuple[Callable[[bytes], None], bytes]
_NONE_DUE: tuple[Held, ...] = ()


class SamplePairing:
    """The parts of the samples not answered yet, by stamp.

    A sample is complete with its ``joint_states``, ``actuator_pressures`` and reference (and its
    ``valve_states`` with ``use_valves``). With ``wall_time`` only the newest part of each topic is
    kept (an older one waiting for its partner would be stale when answered); at most
    :data:`MAX_PENDING` per topic otherwise. ``unpaired`` counts the parts dropped unanswered;
    ``last_stamp`` is the sample answered last (None: none yet in this run).
    """

    def __init__(self, wall_time: bool, use_valves: bool, max_references: int, held_back: int) -> None:
        self.wall_time = wall_time
        self.use_valves = use_valves
        self.max_references = max_references
        self.held_back = held_back
        self.reset()

    def reset(self) -> None:
        """Nothing pending, held back or answered (as at construction)."""
        self.states: dict[int, Parts] = {}
        self.pressures: dict[int, Parts] = {}
        self.valves: dict[int, Parts] = {}
        self._pending = {JOINT_STATES: self.states, ACTUATOR_PRESSURES: self.pressures, VALVE_STATES: self.valves}
        self.references: dict[int, ReferenceSample] = {}  # in stamp order (the trajectory's)
        self._sent: dict[int, int] = {}  # grid stamp -> the joint_states stamp as sent, where they differ
        self.last_stamp: int | None = None
        self.unpaired = 0
        self.held = HeldBack(self.held_back)

    def stale(self, stamp: int) -> bool:
        """Whether ``stamp`` is not after the sample answered last."""
        return self.last_stamp is not None and stamp <= self.last_stamp

    def add(self, topic: str, stamp: int, parts: Parts, sent: int) -> None:
        """File the parts of ``topic`` (joint_states, actuator_pressures, valve_states) under ``stamp``;
        ``sent`` is the joint_states stamp as sent (the answer names it)."""
        pending = self._pending[topic]
        pending[stamp] = parts
        if topic == JOINT_STATES and sent != stamp:
            self._sent[stamp] = sent
            if len(self._sent) > MAX_PENDING:
                del self._sent[next(iter(self._sent))]
        if self.wall_time:
            for old in [s for s in pending if s < stamp]:
                del pending[old]
                self.unpaired += 1
        while len(pending) > MAX_PENDING:
            pending.pop(min(pending))
            self.unpaired += 1

    def add_reference(self, stamp: int, reference: ReferenceSample) -> bool:
        """File a reference point; True if that pushed out the oldest one after an answer (an overflow
        to count: before any answer it is a late join's history, trimmed)."""
        refs = self.references
        refs[stamp] = reference
        if len(refs) <= self.max_references:
            return False
        refs.pop(next(iter(refs)))
        return self.last_stamp is not None

    def complete(self, stamp: int) -> bool:
        """Whether every part of the sample ``stamp`` is here."""
        return (stamp in self.states and stamp in self.pressures and stamp in self.references
                and (not self.use_valves or stamp in self.valves))

    def take(self, stamp: int) -> tuple[Measurement, ReferenceSample, ValveState | None]:
        """The complete sample ``stamp``, its parts removed: measurement, reference, valve states."""
        q, v, tau = self.states.pop(stamp)
        p1, p2, _ = self.pressures.pop(stamp)
        reference = self.references.pop(stamp)
        valves = ValveState(*self.valves.pop(stamp)) if self.use_valves else None
        return Measurement(q, v, tau, p1, p2), reference, valves

    def answer_stamp(self, stamp: int) -> int:
        """The stamp the answer to sample ``stamp`` names: its joint_states stamp as sent."""
        return self._sent.pop(stamp, stamp)

    def forget(self, stamp: int) -> None:
        """Mark ``stamp`` answered and drop everything buffered for it or earlier."""
        self.last_stamp = stamp
        for pending in (self.states, self.pressures, self.valves):
            for old in [s for s in pending if s <= stamp]:
                del pending[old]
                self.unpaired += 1
        refs = self.references
        while refs:
            first = next(iter(refs))
            if first > stamp:
                break
            del refs[first]

    def drop_samples(self) -> None:
        """Empty the pending samples (not the references), uncounted: what came while inactive."""
        for pending in (self.states, self.pressures, self.valves):
            pending.clear()

    def restart(self) -> None:
        """A new run of the plant: nothing pending, nothing answered in it yet."""
        self.drop_samples()
        self.references.clear()
        self.last_stamp = None


class HeldBack:
    """Messages refused for their stamp that may belong to a run not known yet, taken again later.

    A restarted plant's first samples (and their reference points) can come before its time
    reference; with sim time, messages can come ahead of a clock that has not started. At most
    ``limit`` are kept, the oldest dropped first.
    """

    def __init__(self, limit: int) -> None:
        self.limit = limit
        self._held: list[Held] = []
        self._clock_awaited = False  # some are held until the sim clock starts
        self._due = False

    def __len__(self) -> int:
        return len(self._held)

    def hold(self, callback: Callable[[bytes], None], msg: bytes, until_clock: bool = False) -> None:
        """Keep ``msg`` for ``callback``; ``until_clock``: taken again once the sim clock runs."""
        self._held.append((callback, msg))
        if len(self._held) > self.limit:
            del self._held[0]
        self._clock_awaited = self._clock_awaited or until_clock

    def clock_runs(self) -> None:
        """The sim clock has a time: what waited for it is due."""
        if self._clock_awaited:
            self._clock_awaited, self._due = False, True

    def take(self) -> list[Held]:
        """Every message held, oldest first; the buffer empty after."""
        held, self._held = self._held, []
        return held

    def due(self) -> Sequence[Held]:
        """The messages to take again now that the clock runs (none if it did not just start)."""
        if not self._due:
            return _NONE_DUE
        self._due = False
        return self.take()


class SampleIntake:
    """A message's bytes to a part of a sample filed in ``pairing``, or dropped with a reason.

    A part is decoded and checked (:mod:`hydro_ros.cdr`: names, lengths, finite), filed under its
    grid stamp (:meth:`RunFollower.on_grid`, no further ahead of ``clock_ns`` than the lead
    allowed) and within the bounds (:class:`InputBounds`: nothing absurd reaches the law's state),
    and not older than the sample answered last. ``drop(topic, reason, message)`` counts what is
    not filed; a message refused that may belong to a run not known yet is held back and taken
    again through its callback. ``again(stamp)`` is asked for a lockstep sample sent again after
    it was answered: True if the node has sent its answer again.
    """

    def __init__(self, pairing: SamplePairing, decoders: Mapping[str, JointStateCodec], references: ReferenceCodec,
                 bounds: InputBounds, follow: RunFollower, timing: AnswerTiming, *, sim_time: bool,
                 clock_ns: Callable[[], int], drop: Callable[[str, str, str], None],
                 again: Callable[[int], bool]) -> None:
        self.pairing = pairing
        self.decoders = decoders
        self.references = references
        self.bounds = bounds
        self.follow = follow
        self.timing = timing
        self.sim_time = sim_time
        self.clock_ns = clock_ns
        self.drop = drop
        self.again = again

    def sample(self, topic: str, msg: bytes, callback: Callable[[bytes], None]) -> int | None:
        """File one part of a sample (``joint_states``, ``actuator_pressures``, ``valve_states``); its
        stamp, None if dropped."""
        received = time.time_ns()  # the stamps' clock (system time)
        try:
            sent, a, b, c = self.decoders[topic].decode(msg)
            stamp = self._file_stamp(sent)
            if topic == JOINT_STATES:
                self.bounds.check_state(a, b)
            else:
                self.bounds.check_pressures(a, b)
        except MessageError as exc:
            self._refused(topic, exc, callback, msg)
            return None
        if not self.sim_time:
            self.timing.arrival[topic].add((received - stamp) * 1e-3)
            if topic == JOINT_STATES and (refusal := self.follow.clock.check(received, received - sent)) is not None:
                self.drop(topic, "clock", refusal)
                return None
        pairing = self.pairing
        last = pairing.last_stamp
        if last is not None and stamp <= last:
            # lockstep: the plant sends the sample it waits for again when a node joined; the answer went
            # out and was lost (e.g. refused while the plant's graph did not name a restarted controller
            # yet): the same command again, not a second update of the law
            if self.sim_time and topic == JOINT_STATES and stamp == last and self.again(stamp):
                return None
            if stamp < last:
                pairing.held.hold(callback, msg)  # older: perhaps a restarted lockstep plant's (its grid starts at 0)
            self.drop(topic, "stale", f"stamp {stamp} ns is not after the last answered one")
            return None
        pairing.add(topic, stamp, (a, b, c), sent)
        return stamp

    def reference(self, msg: bytes, callback: Callable[[bytes], None]) -> list[int]:
        """File the points of one reference message, all or none: the stamps filed, in order (empty if
        the message was dropped, or every point is for a sample answered already).

        The whole message is checked before any point is filed: decoded (names, lengths, finite,
        ``time_from_start`` not negative and increasing), every point on the grid and after the one
        before (:meth:`RunFollower.points_on_grid`), the last within the lead, each within the bounds;
        one failure drops it, counted once with its reason.
        """
        try:
            points = self.references.decode(msg)
            stamps = self.follow.points_on_grid(points.stamps_ns)
            self._clock_within_lead(stamps[-1])
            for i in range(len(points)):
                self.bounds.check_reference(*points.point(i)[1:])
        except MessageError as exc:
            self._refused(REFERENCE, exc, callback, msg)
            return []
        pairing = self.pairing
        last = pairing.last_stamp
        if last is not None and stamps[0] <= last:
            if self.sim_time and stamps[0] < last - self.follow.gap_ns:
                pairing.held.hold(callback, msg)  # perhaps for a restarted lockstep plant's run
            # points for samples already answered (e.g. transient-local history): not needed
            first = next((i for i, stamp in enumerate(stamps) if stamp > last), len(stamps))
        else:
            first = 0
        overflows = 0
        for i in range(first, len(stamps)):
            _, x, xd, xdd, xddd = points.point(i)
            overflows += pairing.add_reference(stamps[i], ReferenceSample(x, xd, xdd, xddd))
        for _ in range(overflows):
            self.drop(REFERENCE, "overflow", f"more than {pairing.max_references} points ahead buffered")
        return stamps[first:]

    def replay_if_due(self) -> None:
        """Take again what waited for the sim clock, once it runs."""
        for callback, msg in self.pairing.held.due():
            callback(msg)

    def take_held_back(self) -> None:
        """Take again every message held back (a run has become known)."""
        for callback, msg in self.pairing.held.take():
            callback(msg)

    def _file_stamp(self, stamp: int) -> int:
        """The stamp to file a message under; raises :class:`MessageError` off the grid or too far ahead."""
        return self._clock_within_lead(self.follow.on_grid(stamp))

    def _clock_within_lead(self, stamp: int) -> int:
        """``stamp`` (on the grid); raises :class:`MessageError` if too far ahead of the node's clock."""
        now = self.clock_ns()
        if now:
            self.pairing.held.clock_runs()
        return self.follow.within_lead(stamp, now)

    def _refused(self, topic: str, exc: MessageError, callback: Callable[[bytes], None], msg: bytes) -> None:
        """Drop a message refused; hold it back if it may belong to a run not known yet: off the grid (a
        restarted plant's, before its time reference), or ahead of a sim clock that has not started."""
        if exc.reason == "stamp":
            self.pairing.held.hold(callback, msg)
        elif exc.reason == "future" and self.sim_time and not self.clock_ns():
            self.pairing.held.hold(callback, msg, until_clock=True)
        self.drop(topic, exc.reason, exc.message)
        self.replay_if_due()
