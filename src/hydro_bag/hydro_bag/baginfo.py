"""``hydro-bag info BAG [--json]``: what ``ros2 bag info`` prints, for any bag :mod:`hydro_bag.bagio` reads.

Storage, metadata version, ROS distro, compression, files and size, duration, start and end
(UTC, and nanoseconds since the epoch), message count and, per topic, its type, message count,
serialization format, type hash and offered QoS profiles. Counts are what can be read from the
storage files (for a bag cut short, up to where it was cut, which the output says). ``--json``
prints the same as one JSON object. Every storage file's checksums are verified
(:mod:`hydro_bag.bagcheck`: MCAP chunk and data-section CRCs, sqlite3's ``quick_check``) unless
``--no-verify``, and the output says which. Exit status 0; 1 when a checksum fails (the rest is
still printed); 2 with a one-line message for a path that is not a readable bag.
"""

from __future__ import annotations

import argparse
import json
import sys
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from hydro_bag.bagcheck import FileCheck, verify
from hydro_bag.bagio import Bag, open_bag
from hydro_bag.bagqos import describe, profile_dicts
from hydro_common.cli import console
from hydro_common.errors import HydroError


def _utc(ns: int | None) -> str | None:
    if ns is None:
        return None
    sec, rem = divmod(ns, 1_000_000_000)
    return datetime.fromtimestamp(sec, UTC).strftime("%Y-%m-%dT%H:%M:%S") + f".{rem:09d}Z"


def _size(path: Path) -> int:
    if path.is_file():
        return path.stat().st_size
    return sum(p.stat().st_size for p in path.iterdir() if p.is_file())


def bag_info(bag: Bag) -> dict[str, Any]:
    """The facts ``hydro-bag info`` prints about the open ``bag`` (JSON-ready)."""
    start, end = bag.start_ns, bag.end_ns
    return {
        "path": str(bag.path),
        "storage": bag.storage,
        "version": bag.info.version or None,
        "ros_distro": bag.info.ros_distro or None,
        "compression_format": bag.info.compression_format,
        "compression_mode": bag.info.compression_mode,
        "files": [{"path": f.path, "messages": f.count} for f in bag.files],
        "size_bytes": _size(bag.path),
        "duration_s": 1e-9 * (end - start) if start is not None and end is not None else 0.0,
        "start_ns": start, "end_ns": end, "start": _utc(start), "end": _utc(end),
        "message_count": bag.message_count,
        "declared_message_count": bag.info.message_count,
        "cut_short": bag.truncation,
        "custom_data": dict(bag.custom_data),
        "topics": [{"name": t.name, "type": t.msgtype, "count": t.count,
                    "serialization_format": t.serialization_format, "type_hash": t.digest,
                    "qos": profile_dicts(t.qos)} for t in sorted(bag.topics.values(), key=lambda t: t.name)],
    }


def check_info(checks: list[FileCheck] | None) -> list[dict[str, Any]] | None:
    """The checks of :func:`~hydro_bag.bagcheck.verify` as JSON (None: not verified)."""
    if checks is None:
        return None
    return [{"path": c.path, "ok": c.ok, "detail": c.detail} for c in checks]


def _checksums(checks: list[dict[str, Any]] | None) -> list[tuple[str, str]]:
    if checks is None:
        return [("Checksums", "not verified (--no-verify)")]
    rows = []
    for c in checks:
        verdict = {True: "ok", False: "FAILED", None: "-"}[c["ok"]]
        rows.append(("Checksums", f"{c['path']}: {verdict}: {c['detail']}"))
    return rows


def format_info(info: dict[str, Any], bag: Bag) -> str:
    """``info`` (from :func:`bag_info`) as the aligned text ``ros2 bag info`` prints."""
    rows = [("Files", ", ".join(f["path"] for f in info["files"])),
            ("Bag size", f"{info['size_bytes'] / 1e6:.3f} MB"),
            ("Storage id", info["storage"]),
            ("Metadata version", str(info["version"] or "- (no metadata.yaml)")),
            ("ROS distro", info["ros_distro"] or "-"),
            ("Compression", f"{info['compression_format']} ({info['compression_mode']})"
             if info["compression_mode"] else "none"),
            ("Duration", f"{info['duration_s']:.9f} s"),
            ("Start", f"{info['start']} ({info['start_ns']})" if info["start_ns"] is not None else "-"),
            ("End", f"{info['end']} ({info['end_ns']})" if info["end_ns"] is not None else "-"),
            ("Messages", str(info["message_count"]))]
    if info["cut_short"]:
        rows.append(("Cut short", info["cut_short"]))
    if "checksums" in info:
        rows += _checksums(info["checksums"])
    for key, value in info["custom_data"].items():
        rows.append(("Custom data", f"{key}={value}"))
    width = max(len(k) for k, _ in rows) + 2
    lines = [f"{k + ':':<{width}}{v}" for k, v in rows]
    lines.append("Topic information:")
    for t in info["topics"]:
        qos = "; ".join(describe(q) for q in bag.topics[t["name"]].qos) or "-"
        lines.append(f"  Topic: {t['name']} | Type: {t['type']} | Count: {t['count']} | "
                     f"Serialization Format: {t['serialization_format']} | QoS: {qos}")
    return "\n".join(lines)


@console
def main(argv: list[str] | None = None) -> int:
    """``hydro-bag info BAG [--json]``; return the exit status."""
    parser = argparse.ArgumentParser(prog="hydro-bag", description="Inspect rosbag2 bags.")
    sub = parser.add_subparsers(dest="command", required=True)
    info_parser = sub.add_parser("info", help="storage, version, duration, start and end, and per topic its type, "
                                              "count and QoS")
    info_parser.add_argument("bag", type=Path, help="bag folder, or one storage file (.mcap, .db3, .zstd)")
    info_parser.add_argument("--json", action="store_true", help="print one JSON object")
    info_parser.add_argument("--no-verify", action="store_true",
                             help="do not read the storage files through to verify their checksums")
    args = parser.parse_args(argv)
    try:
        with open_bag(args.bag, warn=False) as bag:
            info = bag_info(bag)
            info["checksums"] = None if args.no_verify else check_info(verify(bag))
            text = json.dumps(info, indent=2) if args.json else format_info(info, bag)
    except HydroError as exc:
        print(f"hydro-bag: {exc}", file=sys.stderr)
        return 2
    print(text)
    failed = [c for c in info["checksums"] or [] if c["ok"] is False]
    for c in failed:
        print(f"hydro-bag: {c['path']}: {c['detail']}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
