"""One owner per command interface: which publisher of a command topic a node takes commands from.

ros2_control gives each command interface one owner; here the plant's ``valve_command`` has one
publisher it obeys, the controller matched first (its node name is kept, so a restarted controller
is the owner again) or one named by a parameter. rclpy does not tell which publisher a received
message came from (its ``MessageInfo`` has no publisher GID in Jazzy), so the rule uses the graph:
commands are taken only while the owner is the one publisher matched. While another publisher is
matched every command is dropped (counted as ``foreign_publisher``) and the node reports ERROR
naming the intruder; the plant's command timeout then puts the valves to null and locks them.
A stray publisher can stop the arm, never drive it. DDS security (SROS2) is what keeps one out.

A restarted owner: a controller killed without a goodbye (SIGKILL, a crash) stays matched until the
middleware's lease of its participant ends (5 s, hydro_ros/fastdds_profiles.xml; Fast DDS's default 20 s), so its
successor is a second publisher. When every publisher listed carries the owner's name and the owner
had been silent for :data:`SUCCESSOR_SILENCE` when the second came, the newcomer is taken as the
owner restarted, and its commands are admitted (an owner that is still commanding when a namesake
comes is not silent: both are refused, as for any stranger).
"""

from __future__ import annotations

import time
from collections.abc import Callable

from rclpy.node import Node
from rclpy.subscription import Subscription

#: What the graph names an endpoint whose node it has not discovered yet.
UNKNOWN = "_NODE_NAME_UNKNOWN_"
#: Seconds between two looks at the graph for the publishers' names (the count is read per message).
LOOK_PERIOD = 0.2
#: Seconds between looks while the matched count disagrees with the last look (a publisher came or left).
RELOOK_PERIOD = 0.01
#: Seconds without an admitted command after which a namesake of the owner is its successor.
SUCCESSOR_SILENCE = 0.1


class CommandOwner:
    """Admits a command only while its topic has exactly one matched publisher, the owner.

    ``owner`` is a node name (``controller`` or ``/ns/controller``); empty: the first publisher
    seen. :meth:`admit` is cheap (the matched count, and the names at most every
    :data:`LOOK_PERIOD`); :attr:`intruders` names the other publishers matched at the last look.
    """

    def __init__(self, node: Node, subscription: Subscription, owner: str = "",
                 clock: Callable[[], float] = time.monotonic) -> None:
        self._node = node
        self._sub = subscription
        self._topic = subscription.topic_name
        self.owner = _qualified(owner) if owner else ""
        self._clock = clock
        self._looked = -1.0
        self._names: set[str] = set()
        self.intruders: list[str] = []
        self.refused = 0
        self._admitted = clock()  # when a command was last admitted
        #: publishers listed last, by endpoint (a restarted owner is listed twice until its old lease ends)
        self._listed: list[str] = []
        self.successor = False  # a restarted owner is on the topic beside its old, silent self
        self.successions = 0

    def look(self) -> None:
        """Read the topic's publishers from the graph (the status calls it too, so it is fresh without commands).

        The graph is only a view: it can list a publisher before its node's name is known (a
        placeholder name), twice, or after it left, while the matched count (the middleware's) is
        exact. So the count decides whether a second publisher is there; the names only say who.
        """
        self._looked = self._clock()
        self._listed = [_qualified(f"{i.node_namespace.rstrip('/')}/{i.node_name}")
                        for i in self._node.get_publishers_info_by_topic(self._topic)]
        self._names = {n for n in self._listed if UNKNOWN not in n}
        if not self.owner and len(self._names) == 1 and self._sub.get_publisher_count() == 1:
            self.owner = next(iter(self._names))  # the first publisher matched
            self._node.get_logger().info(f"{self._topic}: commands from {self.owner} (its owner)")
        count = self._sub.get_publisher_count()
        self._succession(count)
        others = [] if self.successor else self._strangers(count)
        if others != self.intruders and others:
            self._node.get_logger().error(f"{self._topic}: publisher(s) {', '.join(others)} besides the owner "
                                          f"{self.owner or '(none yet)'}; every command is refused while they are")
        self.intruders = others

    def _succession(self, count: int) -> None:
        """Whether the publishers beside the owner are its restarted self (the class docstring)."""
        namesakes = (bool(self.owner) and count > 1 and len(self._listed) == count
                     and all(name == self.owner for name in self._listed))
        if not namesakes:
            self.successor = False
        elif not self.successor and self._clock() - self._admitted > SUCCESSOR_SILENCE:
            self.successor = True
            self.successions += 1
            self._node.get_logger().info(f"{self._topic}: {self.owner} restarted (its old publisher is silent and "
                                         "stays listed until its lease ends): commands from the new one")

    def _strangers(self, count: int) -> list[str]:
        """Who, besides the owner, publishes: with one publisher matched, someone only if the owner is not
        in the view at all (a stranger alone); with more, every other name (or an unnamed one)."""
        others = sorted(self._names - {self.owner}) if self.owner else []
        if count <= 1:
            return others if self.owner and self._names and self.owner not in self._names else []
        return others or ["(an unnamed publisher)"]

    def admit(self) -> str | None:
        """None if a command just received may be applied, else why not (for the drop counter)."""
        count = self._sub.get_publisher_count()
        now = self._clock()
        since = now - self._looked
        shared = count > 1 and not self.successor
        stale_view = bool(self.intruders) != shared or (count == 1 and not self._names)
        if since > LOOK_PERIOD or (stale_view and since > RELOOK_PERIOD):
            self.look()
        if (count == 1 or self.successor) and not self.intruders:
            self._admitted = now
            return None
        self.refused += 1
        if self.intruders:
            return f"publisher(s) {', '.join(self.intruders)} besides the owner {self.owner or '(none yet)'}"
        return f"no owner ({self.owner or 'the first publisher'}) alone on {self._topic}"


def _qualified(name: str) -> str:
    return name if name.startswith("/") else "/" + name
