"""The recorder's subscriptions: one per recorded topic, following its publishers' type and QoS."""

from __future__ import annotations

import functools
import time
from collections.abc import Callable, Iterable
from typing import Any

from rclpy.event_handler import QoSMessageLostInfo, SubscriptionEventCallbacks
from rclpy.exceptions import InvalidHandle
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
from rclpy.subscription import Subscription
from rosbags.interfaces import Qos

from hydro_bag.bagtopics import contract_latched, contract_type
from hydro_bag.msgtypes import message_class
from hydro_bag.recorder_qos import subscription_qos, to_rosbags_qos
from hydro_bag.recorder_spin import take_order

__all__ = ["GRAPH_POLL_MATCHED_S", "GRAPH_POLL_S", "MessageCallback", "TopicSubscriptions"]

#: Period of the graph poll (new publishers, their QoS, matching) [s]: fast until every topic has a
#: matched publisher, then slow (it still follows publishers that come and go).
GRAPH_POLL_S = 0.1
GRAPH_POLL_MATCHED_S = 0.5

#: What a subscription calls with each message: its topic, serialized bytes and message info.
MessageCallback = Callable[[str, bytes, dict[str, Any]], None]


class TopicSubscriptions:
    """Raw subscriptions to the recorded topics, each following what its publishers offer.

    Subscriptions are reliable, volatile and keep-all (``queue_depth`` 0): a reliable publisher's
    messages wait in the recorder's queue instead of being dropped when it falls behind. A volatile
    reader matches volatile and transient-local publishers; ``reference``, whose publisher is
    transient-local by the contract, is subscribed transient-local so that its history (points
    published ahead) is recorded too. A subscription that cannot match a discovered publisher is
    replaced, as rosbag2 adapts its QoS: best effort for a best-effort publisher, volatile for a
    volatile one. A topic outside the contract is subscribed once a publisher shows its type.

    Args:
        node: The recorder node (it owns the subscriptions).
        topics: The topics to record (relative names resolve in the node's namespace).
        queue_depth: The ``queue_depth`` parameter (0: keep all).
        on_message: Called with each message.
    """

    def __init__(self, node: Node, topics: Iterable[str], queue_depth: int, on_message: MessageCallback) -> None:
        self.node = node
        self.queue_depth = queue_depth
        self._on_message = on_message
        #: Resolved topic -> type (``None``: not known yet).
        self.wanted: dict[str, str | None] = {}
        for topic in topics:
            self.wanted[node.resolve_topic_name(topic)] = contract_type(topic)
        self.subs: dict[str, Subscription] = {}
        #: The node's subscriptions in :func:`~hydro_bag.recorder_spin.take_order`.
        self.take_list: list[tuple[Subscription, bool]] = take_order(node)
        self.best_effort: set[str] = set()
        self.transient_local: set[str] = set()
        #: The publishers' QoS, as last seen in the graph.
        self.offered: dict[str, list[Qos]] = {}
        #: Messages lost before reaching the recorder, per topic (the middleware's count).
        self.lost: dict[str, int] = {t: 0 for t in self.wanted}
        #: Publishers each subscription was matched with at the last :meth:`refresh_matched`.
        self.last_matched: dict[str, int] = {}

    @property
    def complete(self) -> bool:
        """Whether every topic is subscribed."""
        return len(self.subs) == len(self.wanted)

    @property
    def all_matched(self) -> bool:
        """Whether every subscription was matched with a publisher at the last :meth:`refresh_matched`."""
        return len(self.last_matched) == len(self.wanted) and all(self.last_matched.values())

    def _subscribe(self, topic: str, msgtype: str, best_effort: bool, transient_local: bool) -> None:
        old = self.subs.pop(topic, None)
        if old is not None:
            self.node.destroy_subscription(old)
        events = SubscriptionEventCallbacks(message_lost=functools.partial(self._on_lost, topic))
        self.subs[topic] = self.node.create_subscription(
            message_class(msgtype), topic, functools.partial(self._on_message, topic),
            subscription_qos(self.queue_depth, best_effort, transient_local), event_callbacks=events, raw=True)
        self.take_list = take_order(self.node)
        self.best_effort.discard(topic)
        self.transient_local.discard(topic)
        if best_effort:
            self.best_effort.add(topic)
        if transient_local:
            self.transient_local.add(topic)

    def follow_graph(self) -> None:
        """Subscribe to topics whose type became known; follow the publishers' QoS.

        A subscription is replaced only when it cannot match a publisher (so nothing it received
        is lost): best effort if a publisher offers best effort only, volatile if a publisher of a
        topic subscribed transient-local is volatile.

        Raises:
            UnknownMessageTypeError: A topic's type is not installed.
        """
        types: dict[str, list[str]] | None = None
        for topic, msgtype in self.wanted.items():
            pubs = self.node.get_publishers_info_by_topic(topic)
            if pubs:
                self.offered[topic] = [to_rosbags_qos(info) for info in pubs]
            if msgtype is None:
                if types is None:
                    types = dict(self.node.get_topic_names_and_types())
                if topic not in types or not types[topic]:
                    continue
                msgtype = types[topic][0]
                self.wanted[topic] = msgtype
                self.node.get_logger().info(f"{topic}: discovered type {msgtype}")
            best_effort = any(p.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for p in pubs)
            volatile = any(p.qos_profile.durability == DurabilityPolicy.VOLATILE for p in pubs)
            if topic not in self.subs:
                latched = bool(pubs) and not volatile if pubs else contract_latched(topic)
                self._subscribe(topic, msgtype, best_effort, latched and not best_effort)
            elif (best_effort and topic not in self.best_effort) or (volatile and topic in self.transient_local):
                what = "offers best effort only" if best_effort and topic not in self.best_effort else "is volatile"
                self.node.get_logger().warning(f"{topic}: a publisher {what}; resubscribing to match it")
                self._subscribe(topic, msgtype, best_effort, topic in self.transient_local and not volatile)

    def matched(self) -> dict[str, int]:
        """Publishers each subscription is matched with (by the middleware, not just seen in the graph)."""
        out = {}
        for topic, sub in self.subs.items():
            try:
                with sub.handle:
                    out[topic] = int(sub.handle.get_publisher_count())
            except InvalidHandle:
                out[topic] = 0
        return out

    def refresh_matched(self) -> dict[str, int] | None:
        """Count the matched publishers again (:attr:`last_matched`).

        Returns:
            The topics whose count changed, with their new count; ``None`` if nothing changed.
        """
        matched = self.matched()
        if matched == self.last_matched:
            return None
        changed = {t: n for t, n in matched.items() if self.last_matched.get(t) != n}
        self.last_matched = matched
        return changed

    def publishers_qos(self, topic: str, wait: float) -> list[Qos]:
        """The offered QoS of ``topic``'s publishers, for its entry in the bag.

        The graph may not list a publisher at its first message yet (it is updated apart from the
        data), or no longer (the recorder is behind and the publisher has gone): wait up to
        ``wait`` seconds for it, else use the publishers last seen by :meth:`follow_graph`.

        Args:
            topic: A resolved topic name.
            wait: How long to wait for the graph to list a publisher [s].
        """
        end = time.monotonic() + wait
        infos = self.node.get_publishers_info_by_topic(topic)
        while not infos and not self.offered.get(topic) and time.monotonic() < end:
            time.sleep(0.005)
            infos = self.node.get_publishers_info_by_topic(topic)
        return [to_rosbags_qos(info) for info in infos] if infos else self.offered.get(topic, [])

    def _on_lost(self, topic: str, info: QoSMessageLostInfo) -> None:
        self.lost[topic] = int(info.total_count)
