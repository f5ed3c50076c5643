"""The recorder's loop: empty the subscriptions' queues in batches, in bag-time order."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Protocol

from rclpy.exceptions import InvalidHandle
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.subscription import Subscription

__all__ = ["Spinnable", "drain", "spin_recorder", "take_available", "take_order"]


class Spinnable(Protocol):
    """What :func:`spin_recorder` and :func:`drain` need of the recorder node."""

    @property
    def take_list(self) -> list[tuple[Subscription, bool]]:
        """The subscriptions in :func:`take_order`."""
        ...

    def release_received_before(self, received_ns: int) -> None:
        """Write, in bag-time order, the held messages received before ``received_ns`` (less a margin)."""
        ...

    def housekeeping(self) -> None:
        """What runs beside the messages (graph poll, status, due flushes)."""
        ...


def take_order(node: Node) -> list[tuple[Subscription, bool]]:
    """``node``'s subscriptions in the order :func:`take_available` empties them, each with whether its
    callback takes the message info: ``/clock`` first, since the bag time of the other messages is
    looked up in the ``/clock`` timeline."""
    subs = sorted(node.subscriptions, key=lambda s: s.topic_name != "/clock")
    return [(sub, sub._callback_type is Subscription.CallbackType.WithMessageInfo) for sub in subs]


def take_available(order: Sequence[tuple[Subscription, bool]]) -> int:
    """Take every message waiting on the subscriptions of ``order`` (:func:`take_order`) and run
    their callbacks; return how many.

    rclpy's executors take one message per subscription per wait (hundreds of microseconds each);
    a recorder has to keep up with the whole stack, so it empties each queue in one go.
    """
    taken = 0
    for sub, with_info in order:
        handle, msg_type, raw, callback = sub.handle, sub.msg_type, sub.raw, sub.callback
        while True:
            try:
                with handle:
                    got = handle.take_message(msg_type, raw)
            except InvalidHandle:  # destroyed meanwhile (resubscribed to match a publisher)
                break
            if got is None:
                break
            if with_info:
                callback(got[0], got[1])
            else:
                callback(got[0])
            taken += 1
    return taken


def spin_recorder(executor: SingleThreadedExecutor, node: Spinnable, stop: Callable[[], bool],
                  poll: float = 0.005) -> None:
    """Record until ``stop()``: empty the queues every ``poll`` seconds (at once while busy), run
    the housekeeping every 0.1 s and the executor (message-lost events, parameter services) every 0.25 s.

    Polling batches the messages of a lockstep step into one wake-up; an executor wait per message
    costs more CPU than the stack can spare on a small machine.

    Order: the queues are emptied topic by topic; the recorder holds what it takes and writes,
    sorted by bag time, what was received before the start of the last pass over every queue (less
    50 ms, :data:`~hydro_bag.bagtime.REORDER_MARGIN_NS`), so the bag's messages are in log-time
    order in the file, as ``ros2 bag`` readers expect.
    """
    next_house = next_events = time.monotonic()
    while not stop():
        pass_start = time.time_ns()  # the middleware's reception stamps are system time
        taken = take_available(node.take_list)
        node.release_received_before(pass_start)
        now = time.monotonic()
        if now >= next_house:
            next_house = now + 0.1
            node.housekeeping()
        if now >= next_events:  # an rclpy executor pass costs about a millisecond: rarely
            next_events = now + 0.25
            executor.spin_once(timeout_sec=0.0)
        if not taken:
            time.sleep(poll)


def drain(executor: SingleThreadedExecutor, node: Spinnable, quiet_s: float = 0.1, limit_s: float = 60.0) -> None:
    """Take what the middleware still holds: until nothing has arrived for ``quiet_s`` (at most ``limit_s``)."""
    end = time.monotonic() + limit_s
    quiet_since = time.monotonic()
    while time.monotonic() < end:
        pass_start = time.time_ns()
        taken = take_available(node.take_list)
        node.release_received_before(pass_start)
        if taken:
            quiet_since = time.monotonic()
        elif time.monotonic() - quiet_since >= quiet_s:
            return
        else:
            executor.spin_once(timeout_sec=0.002)
