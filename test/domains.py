"""ROS_DOMAIN_IDs for tests: each concurrent pytest process gets a private block of domains.

A process claims one of four blocks of 55 domains (1-220; Fast DDS's ports allow at most 232) with
an exclusive lock on a file in the temporary folder, held until it exits, so two test runs on one
machine (two worktrees, CI and a developer) never share a domain; each test then takes the next domain of its block.

A domain that this process itself joined (:func:`taint`: a context of the test process) is not
handed out again while an untouched one is left: rclpy keeps a context's DDS participant alive as
long as any of its nodes is, so a node a test did not destroy would still be matched, for example
as a second ``valve_command`` publisher, by the node processes of a later test on that domain.
"""

from __future__ import annotations

import fcntl
import itertools
import os
import tempfile
from pathlib import Path
from typing import IO

BLOCKS = 4
PER_BLOCK = 55  # more than the suite's in-process tests: a domain joined here is never reused

_held: IO[str] | None = None
_block: int | None = None
_next = itertools.count()
_tainted: set[int] = set()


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
    return os.getpid() % BLOCKS  # more than four runs at once: share a block, spread by PID


def ros_domain() -> int:
    """A ROS_DOMAIN_ID for one test, distinct from every other test of this run and of other runs."""
    global _block
    if _block is None:
        _block = _claim_block()
    first = None
    for _ in range(PER_BLOCK):
        domain = 1 + _block * PER_BLOCK + next(_next) % PER_BLOCK
        first = domain if first is None else first
        if domain not in _tainted:
            return domain
    return first  # every domain of the block was joined here: reuse in turn


def taint(domain: int) -> None:
    """Mark ``domain`` as joined by this process (a context of the test process itself)."""
    _tainted.add(domain)
