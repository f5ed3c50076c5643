"""One owner per command interface: which publisher of a command topic a node obeys, by its GID.

ros2_control gives each command interface one owner. Here the plant's ``valve_command`` is obeyed
from one publisher: the first one of the owner node (``command_owner``, by default the stack's
``controller``) whose message came. Each message comes with its publisher's GID
(:mod:`hydro_ros.source`), so a stranger's commands are refused one by one (counted, and the node's
status names it) while the owner's go on being obeyed: a stray publisher can neither drive the arm
nor stop it.

Ownership passes only to another publisher of the owner node, and only once the old one is gone: no
longer in the graph (a clean exit), or silent for :data:`SUCCESSOR_SILENCE` with its process dead.
A controller killed without a goodbye (SIGKILL, a crash) stays in the graph until the middleware's
lease of its participant ends (5 s); its process is known dead earlier from the GUID, which Fast DDS
builds from the host and the process id (:func:`process_alive`). What this cannot stop without DDS
security: a participant that takes the owner's node name after the owner died (docs/safety.md).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable

from rclpy.node import Node
from rclpy.subscription import Subscription

#: What the graph names an endpoint whose node it has not discovered yet.
UNKNOWN = "_NODE_NAME_UNKNOWN_"
#: Seconds between two looks at the graph for a publisher it did not name.
LOOK_PERIOD = 0.05
#: Seconds without a message from the owner's publisher before a namesake may succeed it (if it is gone).
SUCCESSOR_SILENCE = 0.02
#: Seconds a refused publisher stays named in :attr:`CommandOwner.intruders` after its last message.
INTRUDER_MEMORY = 2.0
#: How a refused publisher that the graph does not name yet is named.
UNNAMED = "(a publisher the graph does not name yet)"
#: Publishers remembered (by GID): a bound on what a flood of new publishers can make the node keep.
MAX_KNOWN = 256


def process_alive(gid: bytes, own_gid: bytes | None, proc: str = "/proc") -> bool | None:
    """Whether the process of the Fast DDS participant behind ``gid`` still runs: None where that cannot
    be told (another vendor or another host than ``own_gid``'s, one of this node's own GIDs).

    A Fast DDS GUID prefix is the vendor (bytes 0-1), the host (2-3), the low 16 bits of the process
    id (4-5), then random and participant bytes. A live process of this host with those 16 bits
    means alive (possibly another process with the same low bits: the safe side).
    """
    if own_gid is None or len(gid) < 6 or gid[:4] != own_gid[:4]:
        return None
    pid16 = gid[4] | gid[5] << 8
    try:
        entries = os.listdir(proc)
    except OSError:
        return None
    return any(entry.isdigit() and int(entry) & 0xFFFF == pid16 for entry in entries)


class CommandOwner:
    """Admits a command only from the owner's publisher; see the module docstring.

    ``owner`` is a node name (``controller`` or ``/ns/controller``); empty: the node of the first
    publisher whose message came. :meth:`admit` takes the message's publisher GID.
    """

    def __init__(self, node: Node, subscription: Subscription, owner: str = "controller",
                 clock: Callable[[], float] = time.monotonic,
                 alive: Callable[[bytes, bytes | None], bool | None] = process_alive) -> None:
        self._node = node
        self._topic = subscription.topic_name
        self.owner = _qualified(owner) if owner else ""
        self._clock = clock
        self._alive = alive
        self._looked = -1.0
        self._names: dict[bytes, str] = {}  # publishers listed at the last look, by GID
        self._heard: dict[bytes, float] = {}  # when each publisher's last message came
        self._refused_from: dict[bytes, float] = {}  # refused publishers, when last refused
        self._own_gid: bytes | None = None
        self.gid: bytes | None = None  # the publisher obeyed
        self.intruders: list[str] = []
        self.refused = 0
        self.successions = 0

    def look(self) -> None:
        """Read the topic's publishers from the graph (the status calls it too, so it is fresh without commands)."""
        self._looked = self._clock()
        self._names = {}
        for info in self._node.get_publishers_info_by_topic(self._topic):
            name = f"{info.node_namespace.rstrip('/')}/{info.node_name}"
            if info.node_name and UNKNOWN not in info.node_name:
                self._names[bytes(info.endpoint_gid)[:16]] = _qualified(name)
        now = self._looked
        recent = {self._names.get(gid, UNNAMED) for gid, at in self._refused_from.items()
                  if now - at < INTRUDER_MEMORY}
        listed = {name for gid, name in self._names.items() if gid != self.gid and self.owner and name != self.owner}
        self.intruders = sorted(recent | listed)

    def admit(self, gid: bytes) -> str | None:
        """None if a command just received from publisher ``gid`` may be applied, else why not."""
        now = self._clock()
        if len(self._heard) >= MAX_KNOWN and gid not in self._heard:
            self._heard.pop(next(iter(self._heard)))
        self._heard[gid] = now
        if gid == self.gid:
            return None
        name = self._name_of(gid, now)
        if name is not None and not self.owner:
            self.owner = name  # the first publisher heard
        if name is None or name != self.owner:
            return self._refuse(gid, name or UNNAMED, now)
        if self.gid is None:
            self.gid = gid
            self._node.get_logger().info(f"{self._topic}: commands from {self.owner} (its owner)")
            return None
        if self._gone(self.gid, now):
            self.gid = gid
            self.successions += 1
            self._node.get_logger().warning(f"{self._topic}: {self.owner} restarted (its old publisher is gone): "
                                            "commands from the new one")
            return None
        return self._refuse(gid, f"a second publisher of {self.owner} (the first is live)", now)

    def _refuse(self, gid: bytes, who: str, now: float) -> str:
        self.refused += 1
        first = gid not in self._refused_from or now - self._refused_from[gid] >= INTRUDER_MEMORY
        if len(self._refused_from) >= MAX_KNOWN and gid not in self._refused_from:
            self._refused_from.pop(next(iter(self._refused_from)))
        self._refused_from[gid] = now
        if first:
            self.look()
            self._node.get_logger().error(f"{self._topic}: commands from {who} refused; only {self.owner}'s "
                                          "publisher is obeyed")
        return f"from {who}, not the owner {self.owner}"

    def _name_of(self, gid: bytes, now: float) -> str | None:
        if gid not in self._names and now - self._looked >= LOOK_PERIOD:
            self.look()
        return self._names.get(gid)

    def _gone(self, gid: bytes, now: float) -> bool:
        """The owner's publisher has left the graph, or is silent and its process dead. Heard within
        :data:`SUCCESSOR_SILENCE` it is live, without asking the graph (a namesake's flood costs no graph
        call per message); the graph is looked at most every :data:`LOOK_PERIOD`."""
        if now - self._heard.get(gid, now) < SUCCESSOR_SILENCE:
            return False
        if now - self._looked >= LOOK_PERIOD:
            self.look()
        if gid not in self._names:
            return True
        return self._alive(gid, self._own()) is False

    def _own(self) -> bytes | None:
        """A GID of this node's own participant (its ``/rosout`` publisher), for the host and vendor."""
        if self._own_gid is None:
            me = self._node.get_name()
            for info in self._node.get_publishers_info_by_topic("/rosout"):
                if info.node_name == me and info.node_namespace == self._node.get_namespace():
                    self._own_gid = bytes(info.endpoint_gid)[:16]
                    break
        return self._own_gid


def _qualified(name: str) -> str:
    return name if name.startswith("/") else "/" + name


class LocalOwner:
    """:class:`CommandOwner` for commands handed over inside one process (:mod:`hydro_ros.handoff`):
    the sender is a node of this process, named by the hand-off, so the name is the identity."""

    def __init__(self, owner: str = "controller") -> None:
        self.owner = _qualified(owner) if owner else ""
        self.gid: bytes | None = None
        self.intruders: list[str] = []
        self.refused = 0
        self.successions = 0

    def look(self) -> None:
        """Nothing to look up: the hand-off names every sender."""

    def admit(self, sender: bytes) -> str | None:
        """None if a command from the in-process node named ``sender`` (UTF-8) may be applied, else why not."""
        name = sender.decode()
        if not self.owner:
            self.owner = name  # the first sender
        if name == self.owner:
            return None
        self.refused += 1
        if name not in self.intruders:
            self.intruders.append(name)
        return f"commands from {name}; only {self.owner}'s are obeyed"
