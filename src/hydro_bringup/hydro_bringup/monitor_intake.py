"""How messages reach ``hydro-stack``'s monitor besides its plain subscriptions: the nodes' statuses,
the checks of who published a sample, and the in-process plant's hand-off."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node

from hydro_ros.handoff import LocalReader, local_topics
from hydro_ros.source import SourceFilter

#: The plant's qualified name: the samples' one sender.
PLANT = "/plant"


@dataclass
class NodeStatuses:
    """The latest ``/diagnostics`` status of each node, by its hardware id (the node's name)."""

    values: dict[str, dict[str, str]] = field(default_factory=dict)  # its key-value pairs
    messages: dict[str, str] = field(default_factory=dict)  # its message
    counts: dict[str, int] = field(default_factory=dict)  # statuses received so far

    def take(self, msg: DiagnosticArray) -> None:
        """File each status of ``msg`` under its node."""
        for status in msg.status:
            node = status.hardware_id or status.name
            self.values[node] = {kv.key: kv.value for kv in status.values}
            self.messages[node] = status.message
            self.counts[node] = self.counts.get(node, 0) + 1

    def of(self, node: str) -> dict[str, str]:
        """``node``'s latest values (empty: none came)."""
        return self.values.get(node, {})


class SourceChecks:
    """The publisher checks of the monitor's subscriptions (:mod:`hydro_ros.source`), by topic: what
    another node sent is counted in :meth:`strangers` and never stored."""

    def __init__(self) -> None:
        self.filters: dict[str, SourceFilter] = {}
        #: every subscription's GIDs are reachable (rcl through ctypes): the checks check
        self.checked = True

    def add(self, topic: str, source: SourceFilter, attached: bool) -> None:
        """``topic``'s filter, and whether its subscription gives the senders' GIDs."""
        self.filters[topic] = source
        self.checked = attached and self.checked

    def release_held(self) -> None:
        """Handle or refuse the messages held while their sender was not named yet, as far as it is now."""
        for source in self.filters.values():
            source.release_held()

    def strangers(self) -> dict[str, dict[str, int]]:
        """Messages refused per topic and sender."""
        return {topic: dict(f.check.strangers) for topic, f in self.filters.items() if f.check.strangers}


class HandOff:
    """The in-process plant's samples by hand-off (:mod:`hydro_ros.handoff`): kept as they come (topic,
    bytes, sender, reception) and handled by :meth:`take`, off the loop's chain."""

    def __init__(self) -> None:
        self.readers: list[LocalReader] = []
        #: messages refused per topic and sender (a node other than the plant)
        self.foreign: dict[str, dict[str, int]] = {}
        #: ``perf_counter()`` at the reception of the message being handled; None outside :meth:`take`
        self.received: float | None = None
        self._kept: list[tuple[str, Callable[[bytes], None], bytes, str, float]] = []

    def read(self, node: Node, topic: str, handle: Callable[[bytes], None], depth: int) -> None:
        """Take ``topic`` by hand-off, ``handle`` called for each of the plant's messages at :meth:`take`."""
        def keep(msg: bytes, sender: str) -> None:
            self._kept.append((topic, handle, msg, sender, time.perf_counter()))
        self.readers.append(local_topics(node).read(node, topic, keep, depth))

    def take(self) -> None:
        """Handle the messages kept since the last call (another node's are counted)."""
        kept, self._kept = self._kept, []
        for topic, handle, msg, sender, received in kept:
            if sender != PLANT:
                strangers = self.foreign.setdefault(topic, {})
                strangers[sender] = strangers.get(sender, 0) + 1
                continue
            self.received = received
            handle(msg)
        self.received = None
