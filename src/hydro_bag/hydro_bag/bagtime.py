"""Bag timestamps of recorded messages: the time each one was received, in wall or simulated time.

The recorder takes messages in batches, so the time it handles one is not the time it arrived.
The middleware stamps each message on reception (``received_timestamp``, system clock); rosbag2
on Jazzy records that. With simulated time (``use_sim_time``) the bag time of a message is the
``/clock`` value current when it was received: :class:`SimTimeline` keeps the reception times of
the ``/clock`` messages and looks each message's reception time up in them.
"""

from __future__ import annotations

import bisect
import struct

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
