"""The recorder's QoS: of its subscriptions, of its status, and of publishers as a bag stores it."""

from __future__ import annotations

from typing import Any

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.topic_endpoint_info import TopicEndpointInfo
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

__all__ = ["STATUS_QOS", "subscription_qos", "to_rosbags_qos"]

#: ``~/status``: reliable and transient-local depth 1, so a late subscriber gets the latest.
STATUS_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


def to_rosbags_qos(info: TopicEndpointInfo) -> Qos:
    """The offered QoS of a discovered publisher as rosbags stores it in a bag.

    Args:
        info: The publisher, as the graph lists it.
    """
    p = info.qos_profile

    def qtime(duration: Any) -> QosTime:
        sec, nsec = divmod(int(duration.nanoseconds), 1_000_000_000)
        return QosTime(sec, nsec)

    return Qos(QosHistory(int(p.history)), int(p.depth), QosReliability(int(p.reliability)),
               QosDurability(int(p.durability)), qtime(p.deadline), qtime(p.lifespan),
               QosLiveliness(int(p.liveliness)), qtime(p.liveliness_lease_duration),
               bool(p.avoid_ros_namespace_conventions))


def subscription_qos(queue_depth: int, best_effort: bool, transient_local: bool) -> QoSProfile:
    """A recorder subscription's QoS: keep-all (``queue_depth`` 0) or keep-last ``queue_depth``.

    Args:
        queue_depth: The ``queue_depth`` parameter.
        best_effort: Best effort, to match a best-effort publisher (else reliable).
        transient_local: Transient-local, to get a latched publisher's history (else volatile).
    """
    history = HistoryPolicy.KEEP_LAST if queue_depth else HistoryPolicy.KEEP_ALL
    return QoSProfile(history=history, depth=queue_depth or 1,
                      reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if transient_local else DurabilityPolicy.VOLATILE)
