"""Exec wrapper of ``hydro-stack``'s children: tie the child to its parent's life, set its scheduling, exec.

``python -m hydro_bringup.spawn --parent PID [--nice N] [--cpus LIST] -- COMMAND...`` runs in the new
process (its own session, from ``subprocess.Popen(start_new_session=True)``) and, before it
replaces itself with ``COMMAND``:

- asks the kernel for SIGTERM when the parent dies (``PR_SET_PDEATHSIG``, kept across ``exec``),
  then checks the parent is still ``PID`` (it may have died before the request), so a killed
  ``hydro-stack`` leaves no orphans: the node's own SIGTERM handler stops it cleanly;
- sets the niceness and CPU affinity the threads of ``COMMAND`` inherit (the loop nodes set their
  own real-time scheduling: ``thread_priority``, :mod:`hydro_ros.realtime`).

This is what a ``preexec_fn`` would do, without one: ``hydro-stack`` has the middleware's
threads running when it starts the nodes, and a ``preexec_fn`` runs Python between ``fork`` and
``exec`` in a copy of a multi-threaded process, where a lock held by another thread (the
allocator's, the logger's, the GIL's own state) can deadlock the child.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import sys

PR_SET_PDEATHSIG = 1


def die_with_parent(parent: int, signum: int = signal.SIGTERM) -> bool:
    """Have the kernel send ``signum`` to this process when its parent exits; False if unsupported.

    Exits at once (status 1) if the parent is no longer ``parent``: it died before the request.
    """
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        ok = libc.prctl(PR_SET_PDEATHSIG, signum, 0, 0, 0) == 0
    except (OSError, AttributeError):
        ok = False
    if os.getppid() != parent:
        os._exit(1)
    return ok


def set_scheduling(nice: int | None, cpus: tuple[int, ...] = ()) -> None:
    """Absolute niceness ``nice`` (None: inherited) and the CPUs the process may run on (``cpus``;
    empty: any); refusals ignored."""
    if cpus:
        with contextlib.suppress(OSError, ValueError):
            os.sched_setaffinity(0, cpus)
    if nice is not None:
        with contextlib.suppress(OSError):
            os.setpriority(os.PRIO_PROCESS, 0, nice)
        # with autogroup scheduling a niceness only weighs within its session's group, and this child
        # is alone in a new session: give the group the niceness, so it weighs against other sessions
        with contextlib.suppress(OSError), open("/proc/self/autogroup", "w") as group:
            group.write(str(nice))


def wrap(command: list[str], parent: int, nice: int | None = None, cpus: tuple[int, ...] = ()) -> list[str]:
    """The command line that runs ``command`` through this wrapper (with the same interpreter)."""
    out = [sys.executable, "-m", __name__, "--parent", str(parent)]
    if nice is not None:
        out += ["--nice", str(nice)]
    if cpus:
        out += ["--cpus", ",".join(str(c) for c in cpus)]
    return [*out, "--", *command]


def _parse(argv: list[str]) -> tuple[int, int | None, tuple[int, ...], list[str]]:
    if "--" not in argv:
        raise SystemExit("usage: python -m hydro_bringup.spawn --parent PID [--nice N] [--cpus LIST] "
                         "-- COMMAND...")
    split = argv.index("--")
    opts, command = argv[:split], argv[split + 1:]
    values = dict(zip(opts[::2], opts[1::2], strict=False))
    try:
        parent = int(values["--parent"])
        nice = int(values["--nice"]) if "--nice" in values else None
        cpus = tuple(int(c) for c in values["--cpus"].split(",")) if "--cpus" in values else ()
    except (KeyError, ValueError) as exc:
        raise SystemExit(f"hydro_bringup.spawn: bad options {opts}: {exc}") from exc
    if not command:
        raise SystemExit("hydro_bringup.spawn: no command after --")
    return parent, nice, cpus, command


def main(argv: list[str] | None = None) -> None:
    parent, nice, cpus, command = _parse(sys.argv[1:] if argv is None else argv)
    die_with_parent(parent)
    set_scheduling(nice, cpus)
    try:
        os.execv(command[0], command)
    except OSError as exc:
        print(f"hydro_bringup.spawn: cannot run {command[0]}: {exc.strerror}", file=sys.stderr, flush=True)
        os._exit(127)


if __name__ == "__main__":
    main()
