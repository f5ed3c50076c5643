"""Parse rosbag2's ``metadata.yaml``, every version rosbag2 has written (1-9)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from hydro_bag.bagerrors import reason
from hydro_bag.bagqos import parse_profiles
from hydro_bag.bagrecords import BagInfo, BagTopic
from hydro_common.errors import CorruptBagError

__all__ = ["read_metadata"]


def _text(value: Any, what: str, label: str) -> str:
    if value is None:
        return ""
    if not isinstance(value, (str, int, float)):
        raise CorruptBagError(label, f"metadata.yaml: {what} is not a string")
    return str(value)


def read_metadata(folder: Path) -> BagInfo | None:
    """Parse ``folder/metadata.yaml`` (``None`` if there is none); raise :class:`CorruptBagError` if malformed.

    Accepts every version rosbag2 writes (1-9): the QoS profiles as a YAML string (up to 8) or list
    (9), the type hash from version 7, ``files`` from 5, ``custom_data`` from 6, ``ros_distro`` from 8.

    Args:
        folder: The bag folder.

    Raises:
        CorruptBagError: The file is not text, not YAML, or lacks what every version has.
    """
    path = folder / "metadata.yaml"
    label = str(folder)
    if not path.exists():
        return None
    try:
        doc = yaml.safe_load(path.read_text())
    except UnicodeDecodeError as exc:
        raise CorruptBagError(label, f"metadata.yaml is not text (byte {exc.start} is not UTF-8): it is damaged or "
                              "not a rosbag2 metadata file; move it aside and the storage files are read "
                              "without it") from exc
    except (OSError, yaml.YAMLError) as exc:
        raise CorruptBagError(label, f"unreadable metadata.yaml: {reason(exc)}") from exc
    info = doc.get("rosbag2_bagfile_information") if isinstance(doc, dict) else None
    if not isinstance(info, dict):
        raise CorruptBagError(label, "metadata.yaml has no rosbag2_bagfile_information mapping")
    version = info.get("version")
    if not isinstance(version, int) or version < 1:
        raise CorruptBagError(label, f"metadata.yaml: version must be a positive integer, got {version!r}")
    files = info.get("relative_file_paths")
    if not isinstance(files, list) or not all(isinstance(f, str) and f for f in files):
        raise CorruptBagError(label, "metadata.yaml: relative_file_paths must be a list of file names")
    topics: dict[str, BagTopic] = {}
    entries = info.get("topics_with_message_count") or []
    if not isinstance(entries, list):
        raise CorruptBagError(label, "metadata.yaml: topics_with_message_count must be a list")
    for i, entry in enumerate(entries):
        meta = entry.get("topic_metadata") if isinstance(entry, dict) else None
        if not isinstance(meta, dict) or not isinstance(meta.get("name"), str) or not isinstance(meta.get("type"), str):
            raise CorruptBagError(label, f"metadata.yaml: topic entry {i + 1} has no topic_metadata name and type")
        count = entry.get("message_count", 0)
        topics[meta["name"]] = BagTopic(meta["name"], meta["type"], count if isinstance(count, int) else 0,
                                        parse_profiles(meta.get("offered_qos_profiles")), "",
                                        _text(meta.get("type_description_hash"), "type_description_hash", label),
                                        _text(meta.get("serialization_format"), "serialization_format", label)
                                        or "cdr")
    custom = info.get("custom_data") or {}
    count = info.get("message_count")
    return BagInfo(version, _text(info.get("storage_identifier"), "storage_identifier", label),
                   _text(info.get("ros_distro"), "ros_distro", label),
                   _text(info.get("compression_format"), "compression_format", label),
                   _text(info.get("compression_mode"), "compression_mode", label).lower(),
                   count if isinstance(count, int) else None, [str(f) for f in files], topics,
                   {str(k): str(v) for k, v in custom.items()} if isinstance(custom, dict) else {})
