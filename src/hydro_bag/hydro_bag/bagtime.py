"""Bag timestamps of recorded messages: the time each one was received, in wall or simulated time.

The recorder takes messages in batches, so the time it handles one is not the time it arrived.
The middleware stamps each message on reception (``received_timestamp``, system clock); rosbag2
on Jazzy records that. With simulated time (``use_sim_time``) the bag time of a message is the
``/clock`` value current when it was received: :class:`SimTimeline` keeps the reception times of
the ``/clock`` messages and looks each message's reception time up in them; :class:`BagClock`
stamps the recorder's messages with it.
"""

from __future__ import annotations

import bisect
import struct

#: How long before the start of a pass over the queues a message must have been received for the
#: recorder to write it (bag-time order, see :meth:`BagClock.release_cutoff`) [ns].
REORDER_MARGIN_NS = 50_000_000

_CLOCK = struct.Struct("<iI")  # builtin_interfaces/Time after the 4-byte CDR header (little endian)


def clock_ns(data: bytes) -> int | None:
    """The time [ns] in a serialized ``rosgraph_msgs/Clock`` (``None`` if it is not little-endian CDR)."""
    if len(data) < 4 + _CLOCK.size or data[1] != 0x01:
        return None
    sec, nanosec = _CLOCK.unpack_from(data, 4)
    return sec * 1_000_000_000 + nanosec


class SimTimeline:
    """``/clock`` values by the (system) time they were received; about the last ``keep`` of them.

    :meth:`at` gives the simulated time current at a reception time: the value of the last
    ``/clock`` received at or before it (``None`` before the first one).
    """

    def __init__(self, keep: int = 100_000) -> None:
        self._keep = keep
        self._received: list[int] = []
        self._values: list[int] = []

    def add(self, received_ns: int, sim_ns: int) -> None:
        """Note that ``/clock`` said ``sim_ns`` at reception time ``received_ns``."""
        if self._received and received_ns < self._received[-1]:
            i = bisect.bisect_right(self._received, received_ns)  # out of order: keep it sorted
            self._received.insert(i, received_ns)
            self._values.insert(i, sim_ns)
        else:
            self._received.append(received_ns)
            self._values.append(sim_ns)
        if len(self._received) > 2 * self._keep:
            del self._received[: self._keep]
            del self._values[: self._keep]

    def at(self, received_ns: int) -> int | None:
        """Simulated time [ns] current at ``received_ns``."""
        if not self._received or received_ns < self._received[0]:
            return None
        if received_ns >= self._received[-1]:
            return self._values[-1]
        return self._values[bisect.bisect_right(self._received, received_ns) - 1]


class BagClock:
    """The bag time of the recorder's messages, and up to when it has taken every message.

    Args:
        sim_time: The node runs on simulated time (``use_sim_time``).
        clock_topic: The resolved name of ``/clock``.
        clock_recorded: ``/clock`` is one of the recorded topics (without it, sim-time messages are
            stamped with the node clock as handled).
    """

    def __init__(self, sim_time: bool, clock_topic: str, clock_recorded: bool) -> None:
        self.sim_time = sim_time
        self.clock_topic = clock_topic
        self.clock_recorded = clock_recorded
        self.timeline = SimTimeline()

    def note(self, topic: str, received_ns: int, data: bytes) -> None:
        """Keep the value of a ``/clock`` message (with sim time) by its reception time.

        Args:
            topic: The message's topic; only ``/clock`` is kept.
            received_ns: Its reception time (system clock) [ns], 0 if the middleware gave none.
            data: Its serialized CDR bytes.
        """
        if topic == self.clock_topic and self.sim_time and received_ns:
            sim = clock_ns(data)
            if sim is not None:
                self.timeline.add(received_ns, sim)

    def stamp(self, received_ns: int) -> int | None:
        """When the message was received: sim time then (``/clock`` recorded), else system time.

        Args:
            received_ns: Its reception time (system clock) [ns], 0 if the middleware gave none.

        Returns:
            The bag time [ns], or ``None`` for the node clock now: the middleware gave no reception
            time, or (sim time) before the first ``/clock`` or when ``/clock`` is not recorded.
        """
        if received_ns:
            if not self.sim_time:
                return received_ns
            if self.clock_recorded:
                sim = self.timeline.at(received_ns)
                if sim is not None:
                    return sim
        return None

    def release_cutoff(self, received_ns: int) -> tuple[bool, int | None]:
        """Which held messages a pass over every queue that started at ``received_ns`` has taken.

        Those received before ``received_ns`` (system time) less :data:`REORDER_MARGIN_NS` (the
        margin covers a sample the middleware has stamped but not yet queued).

        Args:
            received_ns: The system time the pass started [ns].

        Returns:
            Whether to release, and the bag time [ns] to release the messages before (``None``:
            every one; with sim time and ``/clock`` not recorded they are stamped with the node
            clock as handled, in order already). Nothing is released before the first ``/clock``.
        """
        cutoff = received_ns - REORDER_MARGIN_NS
        if self.sim_time:
            if not self.clock_recorded:
                return True, None
            sim = self.timeline.at(cutoff)
            if sim is None:
                return False, None  # held until it comes (or until the bag is closed)
            cutoff = sim
        return True, cutoff
