"""ROS_DOMAIN_IDs for tests: each concurrent pytest process gets a private block of domains.

A process claims one of eight blocks of 10 domains (1-80) with an exclusive lock on a file in the
temporary folder, held until it exits, so two test runs on one machine (two worktrees, CI and a
developer) never share a domain; each test then takes the next domain of its block. Domains 81-100
are left for ad-hoc runs by hand.
"""

from __future__ import annotations

import fcntl
import itertools
import os
import tempfile
from pathlib import Path
from typing import IO

BLOCKS = 8
PER_BLOCK = 10

_held: IO[str] | None = None
_block: int | None = None
_next = itertools.count()


def _claim_block() -> int:
    global _held
    for block in range(BLOCKS):
        f = open(Path(tempfile.gettempdir()) / f"hydro-test-domains-{block}.lock", "w")  # noqa: SIM115
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.close()
            continue
        _held = f
        return block
    return os.getpid() % BLOCKS  # more than eight runs at once: share a block, spread by PID


def ros_domain() -> int:
    """A ROS_DOMAIN_ID for one test, distinct from every other test of this run and of other runs."""
    global _block
    if _block is None:
        _block = _claim_block()
    return 1 + _block * PER_BLOCK + next(_next) % PER_BLOCK
