"""How much later than the law was told its commands act, read from the plant's reports (ROS-free).

A law that measures its delay is told each sample's age when its command goes out. What the
publish, the delivery and the plant's take add after that is not in it; when that lasts (a slow
link, a driver's own latency, a loaded host for a while), a compensation told too little falls into
an oscillation between the valve stops (docs/robustness.md, "A transport the law is not told of").
The plant reports the command acting at each sample (``valve_states.velocity``). A command first
seen acting at one report was not acting at the report before, so it took longer than that report's
stamp minus its departure: a lower bound, within a period of the truth. :class:`UntoldTransport`
tells the law the largest of the last few such bounds, plus half a period, once the last two agree
that commands are late: a delay that lasts is told within a few periods, and a single late
command, which says nothing of the next, is not (telling it made the oscillation, not cured it).
"""

from __future__ import annotations

from collections import deque

import numpy as np

#: A command not seen acting within this many periods of its departure is lost, not late (the
#: plant's command timeout is 20 periods): it is dropped and bounds nothing.
MAX_PENDING_PERIODS = 20
#: The last bounds that must all be late before a delay is told: one is a single late command, which
#: says nothing of the next; two in a row are a delay that lasts.
AGREEING_BOUNDS = 2
#: Bounds kept; the largest of them is told (lower bounds: the largest is the closest).
KEPT_BOUNDS = 4


class UntoldTransport:
    """Lower bounds [s] on the time from each command's departure to its acting at the plant.

    Stamps and departures are on the sample stamps' clock [ns]; commands are the law's outputs, -1..1
    after saturation, as the plant applies them. Joints the plant holds (locked) are not compared.
    ``period_s`` is the control period [s].
    """

    def __init__(self, period_s: float) -> None:
        self.period_s = float(period_s)
        self.max_pending_ns = round(MAX_PENDING_PERIODS * period_s * 1e9)
        self._bounds: deque[float] = deque(maxlen=KEPT_BOUNDS)  # of the commands last seen acting first
        self._pending: deque[tuple[int, np.ndarray]] = deque()  # (departure ns, command), oldest first
        self._last_report: int | None = None
        self.reports = 0
        self.matched = 0

    def reset(self) -> None:
        """Forget every command and report (a hold, a new run of the plant)."""
        self._bounds.clear()
        self._pending.clear()
        self._last_report = None

    def sent(self, departed_ns: int, command: np.ndarray) -> None:
        """A command left at ``departed_ns``."""
        self._pending.append((int(departed_ns), np.clip(np.asarray(command, dtype=float), -1.0, 1.0)))
        if len(self._pending) > MAX_PENDING_PERIODS:
            self._pending.popleft()

    def report(self, stamp_ns: int, acting: np.ndarray, locked: np.ndarray) -> None:
        """The plant reports ``acting`` acting at sample ``stamp_ns``, ``locked`` nonzero where it holds a joint."""
        previous = self._last_report
        if previous is not None and stamp_ns <= previous:
            return  # no newer than one taken: it tells nothing new
        self._last_report = stamp_ns
        self.reports += 1
        pending = self._pending
        while pending and stamp_ns - pending[0][0] > self.max_pending_ns:
            pending.popleft()
        free = np.asarray(locked) == 0.0
        if not free.any():
            pending.clear()  # every joint held: nothing the commands do shows
            return
        acting = np.asarray(acting, dtype=float)[free]
        found = None
        for i, (_, command) in enumerate(pending):
            if np.array_equal(command[free], acting):
                found = i  # the newest equal one: an older equal one was superseded by it
        if found is None:
            return
        departed = pending[found][0]
        for _ in range(found + 1):
            pending.popleft()
        self.matched += 1
        if previous is not None:
            self._bounds.append(max(0.0, (previous - departed) * 1e-9))  # not acting at the previous report

    def extra_s(self) -> float:
        """The time to add to the next command's age [s]: 0 unless the last two bounds agree that commands
        are late, then the largest of the last four plus half a period (each bound is up to a period short)."""
        bounds = self._bounds
        if len(bounds) < AGREEING_BOUNDS or min(bounds[i] for i in range(-AGREEING_BOUNDS, 0)) <= 0.0:
            return 0.0
        return max(bounds) + 0.5 * self.period_s
