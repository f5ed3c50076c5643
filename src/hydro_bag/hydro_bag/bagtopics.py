"""The topics of the contract (docs/interfaces.md) as the recorder, replay and report see them."""

from __future__ import annotations

from hydro_ros.topics import CONTRACT_TOPICS

__all__ = ["CONTRACT_TOPICS", "MAX_MESSAGE_BYTES", "REPORT_REQUIRED_TOPICS", "TRANSIENT_LOCAL_TOPICS",
           "contract_latched", "contract_type"]

#: The recorder's and replay's ``max_message_bytes`` by default: 1 MiB, hundreds of times the
#: contract's messages (a few kB, /diagnostics the largest) and far below a flood's 8 MiB.
MAX_MESSAGE_BYTES = 1 << 20

#: Topics whose publishers are transient-local (docs/interfaces.md): ``reference`` is published ahead
#: of time, so a late subscriber gets its history.
TRANSIENT_LOCAL_TOPICS: frozenset[str] = frozenset({"reference"})

#: Topics ``hydro-report`` cannot do without; the others only add figures.
REPORT_REQUIRED_TOPICS: tuple[str, ...] = ("joint_states", "reference")


def contract_type(topic: str) -> str | None:
    """Message type the contract gives ``topic`` (relative or resolved, e.g. ``/ns/joint_states``)."""
    if topic in CONTRACT_TOPICS:
        return CONTRACT_TOPICS[topic]
    for name, msgtype in CONTRACT_TOPICS.items():
        if name.startswith("/"):
            if topic == name:
                return msgtype
        elif topic == "/" + name or topic.endswith("/" + name):
            return msgtype
    return None


def contract_latched(topic: str) -> bool:
    """Whether the contract's publishers of ``topic`` (relative or resolved) are transient-local."""
    return any(topic == name or topic.endswith("/" + name) for name in TRANSIENT_LOCAL_TOPICS)
