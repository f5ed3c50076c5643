"""How much later than the law was told its commands act, read from the plant's reports (ROS-free).

A law that measures its delay is told each sample's age when its command goes out. What the
publish, the delivery, the plant's take and a driver's own latency add after that is not in it;
when that lasts, a compensation told too little falls into an oscillation between the valve stops
(docs/robustness.md, "A transport the law is not told of"). The plant reports the command acting at
each sample (``valve_states.velocity``). A command first seen acting at one report was not acting
at the report before, so it took longer than that report's stamp minus its departure: a lower
bound, up to the time between the two reports short of the truth. :class:`UntoldTransport` tells
the largest of the last few bounds plus half that time (the middle of the bracket), once the last
two agree that commands are late: a delay that lasts is told within a few periods, and a single
late command, which says nothing of the next, is not.
"""

from __future__ import annotations

from collections import deque

import numpy as np

#: A command not seen acting this many periods after its departure is taken as lost, not late (about
#: the plant's default command timeout): it is dropped and bounds nothing.
MAX_PENDING_PERIODS = 20
#: The last bounds that must all be late before a delay is told: one late command says nothing of
#: the next (those queued behind it arrive with it); two in a row are a delay that lasts.
AGREEING_BOUNDS = 2
#: Bounds kept; the largest is told (each is a lower bound, so the largest is the closest).
KEPT_BOUNDS = 4
#: A reported command equal to a sent one within this [-] (a driver that reports it as float32).
MATCH_TOLERANCE = 1e-6


class UntoldTransport:
    """Lower bounds [s] on the time from each command's departure to its acting at the plant.

    Stamps and departures are on the sample stamps' clock [ns]; commands are the law's outputs, -1..1
    (the plant refuses others). Joints the plant holds (locked) are not compared. ``period_s`` is
    the control period [s].
    """

    def __init__(self, period_s: float) -> None:
        self.period_s = float(period_s)
        self.max_pending_ns = round(MAX_PENDING_PERIODS * period_s * 1e9)
        self._bounds: deque[tuple[float, float]] = deque(maxlen=KEPT_BOUNDS)  # of the commands first seen acting
        self._pending: deque[tuple[int, np.ndarray]] = deque()  # (departure ns, command), oldest first
        self._last_report: int | None = None
        self._extra = 0.0
        self.reports = 0
        self.matched = 0

    def reset(self) -> None:
        """Forget every command and report (a hold, a new run of the plant, a re-activation)."""
        self._bounds.clear()
        self._pending.clear()
        self._last_report = None
        self._extra = 0.0

    def sent(self, departed_ns: int, command: np.ndarray) -> None:
        """A command left at ``departed_ns``."""
        self._pending.append((int(departed_ns), np.array(command, dtype=float)))
        if len(self._pending) > MAX_PENDING_PERIODS:
            self._pending.popleft()

    def report(self, stamp_ns: int, acting: np.ndarray, locked: np.ndarray) -> None:
        """The plant reports ``acting`` acting at sample ``stamp_ns``, ``locked`` nonzero where it holds a joint."""
        previous = self._last_report
        if previous is not None and stamp_ns <= previous:
            if previous - stamp_ns <= self.max_pending_ns:
                return  # no newer than one taken: it tells nothing new
            self.reset()  # the stamps went back: another timeline, nothing of the last one holds
            previous = None
        self._last_report = stamp_ns
        self.reports += 1
        pending = self._pending
        while pending and stamp_ns - pending[0][0] > self.max_pending_ns:
            pending.popleft()
        free = np.asarray(locked) == 0.0
        if not free.any():
            pending.clear()  # every joint held: nothing the commands do shows
            return
        if not pending:
            return
        sent = np.array([command for _, command in pending])
        equal = np.flatnonzero(np.all(np.abs(sent[:, free] - np.asarray(acting, dtype=float)[free])
                                      <= MATCH_TOLERANCE, axis=1))
        if not len(equal):
            return
        # the commands before the acting one were superseded; with several equal ones it is not known
        # which acts, so only up to the oldest is forgotten and no bound is taken
        found = int(equal[0])
        departed = pending[found][0]
        for _ in range(found + 1):
            pending.popleft()
        self.matched += 1
        if previous is not None and len(equal) == 1:
            # not acting at the previous report, acting at this one: (lower bound, the gap between them) [s]
            self._bounds.append((max(0.0, (previous - departed) * 1e-9), (stamp_ns - previous) * 1e-9))
            self._extra = self._tell()

    def _tell(self) -> float:
        bounds = self._bounds
        if len(bounds) < AGREEING_BOUNDS or min(lower for lower, _ in list(bounds)[-AGREEING_BOUNDS:]) <= 0.0:
            return 0.0
        return max(lower + 0.5 * gap for lower, gap in bounds)  # the middle of each bracket

    def extra_s(self, stamp_ns: int) -> float:
        """The time to add to the age of the command for sample ``stamp_ns`` [s]: 0 unless the last two
        bounds agree that commands are late, then the largest of the last four plus half the time
        between the two reports that bracket it (half a period, or more after a sample not published);
        0 as well when the last report is older than a lost command's (the reports stopped)."""
        last = self._last_report
        if last is None or stamp_ns - last > self.max_pending_ns:
            return 0.0
        return self._extra
