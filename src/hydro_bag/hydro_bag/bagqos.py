"""Offered QoS profiles as rosbag2 stores them: in ``metadata.yaml``, MCAP channels and sqlite3 topics.

rosbag2 before metadata version 9 stores a YAML *string* with the policies as integers; version 9
(Jazzy) stores a YAML list in ``metadata.yaml`` and a YAML string in the storage file, with the
policies as names (``keep_last``, ``reliable``, ...). Durations are ``{sec, nsec}``; ``{0, 0}`` is
"unspecified" and ``{9223372036, 854775807}`` infinite, and bags from Foxy hold the older
infinities of their middleware (``{2147483647, 4294967295}`` for Fast DDS), which rosbag2 reads as
infinite (:func:`normalised`). The same topic can therefore carry differently written, equivalent
profiles in the metadata and in the storage file: the readers here take each as written and never
compare them.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import yaml
from rosbags.interfaces import Qos, QosTime
from rosbags.rosbag2 import ReaderError
from rosbags.rosbag2.metadata import parse_qos

#: rmw's infinite duration (``RMW_DURATION_INFINITE``) as {sec, nsec}.
INFINITE = QosTime(9223372036, 854775807)
#: Infinities that Foxy-era middlewares reported; rosbag2 reads them as :data:`INFINITE`.
_FOXY_INFINITE = (QosTime(0x7FFFFFFF, 0xFFFFFFFF), QosTime(0x7FFFFFFF, 0x7FFFFFFF), INFINITE)


def parse_profiles(value: Any) -> tuple[Qos, ...]:
    """Profiles from a metadata or storage entry (YAML string, list, or empty); ``()`` if unreadable."""
    if not value:
        return ()
    try:
        return tuple(parse_qos(value))
    except (ReaderError, KeyError, TypeError, ValueError, AttributeError):
        return ()


def _time(t: QosTime) -> QosTime:
    if t in _FOXY_INFINITE or t.sec * 1_000_000_000 + t.nsec >= 0x7FFFFFFFFFFFFFFF:
        return INFINITE
    return t


def normalised(qos: Qos) -> Qos:
    """``qos`` with the Foxy infinities replaced by rmw's (as rosbag2 reads them)."""
    return qos._replace(deadline=_time(qos.deadline), lifespan=_time(qos.lifespan),
                        liveliness_lease_duration=_time(qos.liveliness_lease_duration))


def profile_dicts(profiles: Sequence[Qos]) -> list[dict[str, Any]]:
    """Profiles as rosbag2 metadata version 9 writes them (policy names, durations as {sec, nsec})."""
    def dur(t: QosTime) -> dict[str, int]:
        return {"sec": int(t.sec), "nsec": int(t.nsec)}

    return [{"history": q.history.name.lower(), "depth": int(q.depth), "reliability": q.reliability.name.lower(),
             "durability": q.durability.name.lower(), "deadline": dur(q.deadline), "lifespan": dur(q.lifespan),
             "liveliness": q.liveliness.name.lower(), "liveliness_lease_duration": dur(q.liveliness_lease_duration),
             "avoid_ros_namespace_conventions": bool(q.avoid_ros_namespace_conventions)} for q in profiles]


def profiles_yaml(profiles: Sequence[Qos]) -> str:
    """The YAML string rosbag2 Jazzy stores in an MCAP channel's ``offered_qos_profiles`` (``""`` if none)."""
    if not profiles:
        return ""
    return yaml.safe_dump(profile_dicts(profiles), sort_keys=False, default_flow_style=False).rstrip("\n")


def describe(qos: Qos) -> str:
    """One line for ``hydro-bag info``: reliability, durability, history and depth, and any set deadline or lifespan."""
    q = normalised(qos)
    parts = [q.reliability.name.lower(), q.durability.name.lower(),
             f"{q.history.name.lower()}({q.depth})" if q.history.name == "KEEP_LAST" else q.history.name.lower()]
    for name in ("deadline", "lifespan"):
        t: QosTime = getattr(q, name)
        if t not in (INFINITE, QosTime(0, 0)):
            parts.append(f"{name} {t.sec + 1e-9 * t.nsec:g} s")
    return ", ".join(parts)
