"""Replay schedule of a bag, without ROS: which messages, in which order, when.

:func:`schedule` turns a :class:`~hydro_bag.bagio.Bag` and :class:`ReplayOptions` into the
messages to publish in bag-time order, each with the wall-clock delay after the replay start at
which it is due: ``(t_bag - t_start) / rate``, with ``t_start`` the bag's first message plus
``start_offset``. A rate of ``math.inf`` (``fast``) gives no due times: publish as fast as the
subscribers take it. :class:`Pacer` waits for each due time on a monotonic clock.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

from hydro_bag.bagio import Bag, BagMessage
from hydro_common.errors import BagError, MissingTopicsError

CLOCK_TOPIC = "/clock"

#: How ``/clock`` is published: the bag's own (else generated), always generated, or not at all.
CLOCK_MODES = ("auto", "generate", "none")


@dataclass(frozen=True)
class ReplayOptions:
    """``rate`` (> 0; ``math.inf``: as fast as possible), ``start_offset`` [s] after the bag's first
    message, ``topics`` to replay (bag names or relative names; ``None``: all), ``clock`` mode.
    """

    rate: float = 1.0
    start_offset: float = 0.0
    topics: Sequence[str] | None = None
    clock: str = "auto"

    def check(self, bag: str) -> None:
        """Raise :class:`BagError` for a rate <= 0, a negative offset or an unknown clock mode."""
        if not self.rate > 0.0:
            raise BagError(bag, f"replay rate must be > 0, got {self.rate}")
        if not (self.start_offset >= 0.0 and math.isfinite(self.start_offset)):
            raise BagError(bag, f"start offset must be a finite number of seconds >= 0, got {self.start_offset}")
        if self.clock not in CLOCK_MODES:
            raise BagError(bag, f"unknown clock mode {self.clock!r}; expected one of {', '.join(CLOCK_MODES)}")


@dataclass(frozen=True)
class Scheduled:
    """A message and when to publish it: ``due`` [s] after the replay start (``None``: now)."""

    due: float | None
    message: BagMessage


def select_topics(bag: Bag, names: Sequence[str] | None) -> list[str]:
    """The bag topics ``names`` refer to (all if ``None``); raise :class:`MissingTopicsError` naming the absent."""
    if names is None:
        return sorted(bag.topics)
    chosen: list[str] = []
    missing: list[str] = []
    for name in names:
        topic = bag.resolve(name)
        if topic is None:
            missing.append(name)
        elif topic not in chosen:
            chosen.append(topic)
    if missing:
        raise MissingTopicsError(str(bag.path), missing, sorted(bag.topics))
    return chosen


def replay_plan(bag: Bag, options: ReplayOptions) -> tuple[list[str], bool]:
    """The topics to publish and whether to generate ``/clock`` from bag time (see :data:`CLOCK_MODES`).

    With ``generate``, a recorded ``/clock`` is left out (two time sources would fight); with
    ``auto``, a recorded ``/clock`` among the topics is replayed and none generated.
    """
    options.check(str(bag.path))
    topics = select_topics(bag, options.topics)
    if options.clock == "generate":
        return [t for t in topics if t != CLOCK_TOPIC], True
    if options.clock == "auto":
        return topics, CLOCK_TOPIC not in topics
    return topics, False


def schedule(bag: Bag, topics: Sequence[str], options: ReplayOptions) -> Iterator[Scheduled]:
    """The messages of ``topics`` from ``start_offset`` on, in bag-time order, with their due times."""
    options.check(str(bag.path))
    if bag.start_ns is None:
        return
    start = bag.start_ns + round(options.start_offset * 1e9)
    fast = math.isinf(options.rate)
    for msg in bag.messages(topics, start_ns=start):
        yield Scheduled(None if fast else (msg.timestamp - start) * 1e-9 / options.rate, msg)


class Pacer:
    """Waits until due times measured from :meth:`start`, on ``clock`` (monotonic seconds).

    ``stop()`` is polled at least every ``poll`` seconds so a long wait can be interrupted.
    """

    def __init__(self, clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep,
                 stop: Callable[[], bool] = lambda: False, poll: float = 0.05) -> None:
        self._clock = clock
        self._sleep = sleep
        self._stop = stop
        self._poll = poll
        self._t0 = clock()

    def start(self) -> None:
        """Take now as the replay start."""
        self._t0 = self._clock()

    def elapsed(self) -> float:
        """Seconds since :meth:`start`."""
        return self._clock() - self._t0

    def wait(self, due: float | None) -> bool:
        """Sleep until ``due`` [s] after the start (at once if ``None`` or past); ``False`` if stopped."""
        while not self._stop():
            if due is None:
                return True
            left = due - self.elapsed()
            if left <= 0.0:
                return True
            self._sleep(min(left, self._poll))
        return False
