"""The loop's topics handed from node to node inside one process, without the middleware.

rclpy has no intra-process transport: two nodes in one process still pass each message through DDS,
a take and a wake per message. With ``loop_handoff`` (hydro-stack ``--in-process`` in realtime) the
plant's sample and the controller's command go straight to the reader in the same process, as
rclcpp's intra-process communication does: the publisher puts the CDR bytes in the reader's queue
(keep-last, its depth) and triggers the reader's guard condition, and the executor runs the
reader's handler on its next wake. The middleware still carries every message to the readers in
other processes (a recorder, the monitor, ``ros2 topic echo``); a reader that takes a topic by
hand-off does not subscribe to it, so nothing outside the process reaches it on that topic.
"""

from __future__ import annotations

import weakref
from collections import deque
from collections.abc import Callable
from typing import Any

from rclpy.context import Context
from rclpy.node import Node

#: A reader's handler: the message's CDR bytes and the publishing node's fully qualified name.
Handler = Callable[[bytes, str], None]


class LocalReader:
    """One node's reading of one topic by hand-off: a keep-last queue and the guard that wakes it."""

    def __init__(self, node: Node, topic: str, handler: Handler, depth: int) -> None:
        self.topic = topic
        self.handler = handler
        self.queue: deque[tuple[bytes, str]] = deque()
        self.depth = max(1, int(depth))
        self.overflows = 0  # messages pushed out by newer ones before they were handled
        self.guard = node.create_guard_condition(self._drain)
        self._node = node

    def put(self, msg: bytes, sender: str, wake: bool) -> None:
        """Queue ``msg`` (the oldest goes when the queue is full); ``wake``: trigger the reader's guard."""
        if len(self.queue) >= self.depth:
            self.queue.popleft()
            self.overflows += 1
        self.queue.append((msg, sender))
        if wake:
            self.guard.trigger()

    def _drain(self) -> None:
        queue = self.queue
        while queue:
            msg, sender = queue.popleft()
            self.handler(msg, sender)

    def destroy(self) -> None:
        """Stop reading: the guard condition goes with it."""
        self.queue.clear()
        self._node.destroy_guard_condition(self.guard)


class LocalTopics:
    """The hand-off readers and publishers of one context (one process's nodes), by resolved topic."""

    def __init__(self) -> None:
        self.readers: dict[str, list[LocalReader]] = {}
        self.publishers: dict[str, int] = {}
        #: set by an executor that calls :meth:`drain` after its callbacks (hydro_ros.executor): the
        #: readers' guards are then not triggered, which would cost that executor a second wake
        self.drained_by_executor = False
        self._order: list[LocalReader] = []

    def drain(self) -> None:
        """Run every queued message's handler, readers in the order they were made, until no queue holds
        one (a handler's own hand-offs included: the command answering a sample goes in the same pass)."""
        order = self._order
        busy = True
        while busy:
            busy = False
            for reader in order:
                if reader.queue:
                    busy = True
                    reader._drain()

    def read(self, node: Node, topic: str, handler: Handler, depth: int) -> LocalReader:
        """``node`` takes ``topic`` by hand-off: ``handler`` gets every message a local publisher sends."""
        reader = LocalReader(node, node.resolve_topic_name(topic), handler, depth)
        self.readers.setdefault(reader.topic, []).append(reader)
        self._order.append(reader)
        return reader

    def unread(self, reader: LocalReader) -> None:
        """Undo :meth:`read`."""
        readers = self.readers.get(reader.topic, [])
        if reader in readers:
            readers.remove(reader)
        if reader in self._order:
            self._order.remove(reader)
        reader.destroy()

    def reader_count(self, topic: str) -> int:
        """Hand-off readers of the resolved ``topic``."""
        return len(self.readers.get(topic, ()))

    def publisher_count(self, topic: str) -> int:
        """Hand-off publishers of the resolved ``topic``."""
        return self.publishers.get(topic, 0)


_CONTEXTS: weakref.WeakKeyDictionary[Context, LocalTopics] = weakref.WeakKeyDictionary()


def local_topics(node: Node) -> LocalTopics:
    """The hand-off table of ``node``'s context (made on first use)."""
    return context_topics(node.context)


def context_topics(context: Context) -> LocalTopics:
    """The hand-off table of ``context`` (made on first use)."""
    table = _CONTEXTS.get(context)
    if table is None:
        table = _CONTEXTS[context] = LocalTopics()
    return table


class LoopPublisher:
    """A publisher that hands each message to the process's hand-off readers of its topic, then
    publishes it through the middleware for every other reader; what nodes need of rclpy's."""

    def __init__(self, node: Node, publisher: Any) -> None:
        self.publisher = publisher
        self.topic_name: str = publisher.topic_name
        self._sender = node.get_fully_qualified_name()
        self._table = local_topics(node)
        self._table.publishers[self.topic_name] = self._table.publishers.get(self.topic_name, 0) + 1
        self._closed = False

    def publish(self, msg: bytes) -> None:
        """Hand ``msg`` (CDR bytes) to the local readers, then publish it."""
        table = self._table
        for reader in table.readers.get(self.topic_name, ()):
            reader.put(msg, self._sender, not table.drained_by_executor)
        self.publisher.publish(msg)

    def get_subscription_count(self) -> int:
        """Readers in other processes plus hand-off readers."""
        count: int = self.publisher.get_subscription_count()
        return count + self._table.reader_count(self.topic_name)

    def close(self) -> None:
        """No longer a hand-off publisher (the middleware publisher is the node's to destroy)."""
        if not self._closed:
            self._closed = True
            self._table.publishers[self.topic_name] -= 1
