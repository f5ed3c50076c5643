"""hydro-shm-clean: remove the Fast DDS shared-memory segments of processes that are gone.

What ``fastdds shm clean`` does for the data segments in ``/dev/shm``; that tool is not in the
PyPI wheels.

Every Fast DDS participant on one host maps a data segment, ``fastrtps_<16 hex digits>`` (about 0.5
MB with rmw_fastrtps's defaults), and holds an exclusive ``flock`` on its lock file ``<name>_el``
while it lives. A process that ends without closing its participant (SIGKILL, a crash: every
restart test, every killed node) leaves both behind, and nothing removes them: after 17 hours of
test runs on the development machine ``/dev/shm`` held 1005 of them, 530 MB. A full ``/dev/shm``
stops new participants from creating their segment.

A segment is stale when its lock file exists, nobody holds its lock, and both files are older than
``--min-age`` (a process creating its segment locks it right after; the age keeps a segment being
born out of reach). It is unlinked with the lock held: a peer that still maps it keeps its mapping.

Listening ports (``fastrtps_port<N>``, a few kB each) are left alone. The hydro processes make
none of these files (they talk over UDP, hydro_ros.middleware); other Fast DDS processes do.
"""

from __future__ import annotations

import argparse
import fcntl
import os
import re
import sys
import time
from pathlib import Path

from hydro_common.cli import console
from hydro_ros.middleware import SHM_DIR, lock_is_free

#: a Fast DDS data segment's name (Fast DDS 2.x ``fastrtps_``, 3.x ``fastdds_``)
SEGMENT_NAME = re.compile(r"^fast(rtps|dds)_[0-9a-f]{16}$")
#: seconds a segment and its lock file must have existed before they may be taken for stale
MIN_AGE_S = 60.0


def stale_segments(shm_dir: Path = SHM_DIR, min_age_s: float = MIN_AGE_S, now: float | None = None) -> list[Path]:
    """The data segments in ``shm_dir`` whose owner is gone: the lock file exists, is not locked,
    and both it and the segment are at least ``min_age_s`` [s] old (modification time, against
    ``now``, the system clock)."""
    now = time.time() if now is None else now
    stale = []
    for path in sorted(shm_dir.iterdir()):
        if not SEGMENT_NAME.match(path.name):
            continue
        lock = path.with_name(path.name + "_el")
        try:
            if now - max(path.stat().st_mtime, lock.stat().st_mtime) < min_age_s:
                continue
        except OSError:  # no lock file (not a segment of Fast DDS's, or being made)
            continue
        if lock_is_free(lock):  # not held (its participant is gone), and ours to read
            stale.append(path)
    return stale


def remove_segments(segments: list[Path]) -> tuple[int, int]:
    """Unlink each segment and its lock file, each with its lock held; returns (segments removed,
    bytes freed). One whose lock was taken meanwhile, or that is not ours to remove, is skipped."""
    removed = freed = 0
    for path in segments:
        lock = path.with_name(path.name + "_el")
        try:
            fd = os.open(lock, os.O_RDONLY)
        except OSError:
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            size = path.stat().st_size
            path.unlink()
            lock.unlink()
        except OSError:
            continue
        finally:
            os.close(fd)
        removed += 1
        freed += size
    return removed, freed


@console
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="hydro-shm-clean", description=__doc__.splitlines()[0])
    parser.add_argument("--dir", type=Path, default=SHM_DIR, help=f"the shared-memory folder (default {SHM_DIR})")
    parser.add_argument("--min-age", type=float, default=MIN_AGE_S,
                        help=f"seconds a segment must have existed (default {MIN_AGE_S:g})")
    parser.add_argument("--dry-run", action="store_true", help="list the stale segments, remove nothing")
    args = parser.parse_args(argv)
    if not args.dir.is_dir():
        print(f"hydro-shm-clean: {args.dir} is not a folder", file=sys.stderr)
        return 2
    if args.min_age < 0.0:
        print(f"hydro-shm-clean: --min-age {args.min_age:g} is negative", file=sys.stderr)
        return 2
    segments = stale_segments(args.dir, args.min_age)
    if args.dry_run:
        for path in segments:
            print(path)
        total = sum(p.stat().st_size for p in segments if p.exists())
        print(f"{len(segments)} stale Fast DDS segments, {total / 1e6:.1f} MB (dry run: nothing removed)")
        return 0
    removed, freed = remove_segments(segments)
    print(f"removed {removed} stale Fast DDS segments of processes that are gone, {freed / 1e6:.1f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
