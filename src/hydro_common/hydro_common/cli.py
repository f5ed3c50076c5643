"""What every command-line tool shares: a closed output pipe ends it quietly (ROS-free)."""

from __future__ import annotations

import functools
import os
import sys
from collections.abc import Callable
from typing import ParamSpec

P = ParamSpec("P")

#: The exit code of a tool whose reader closed its output (as a shell reports a process that
#: SIGPIPE ended: 128 + 13).
CLOSED_PIPE_EXIT = 141


def console(main: Callable[P, int]) -> Callable[P, int]:
    """``main`` ended by a closed standard output (``hydro-sim ... | head``) without a traceback:
    the rest of its output goes nowhere and the tool exits with :data:`CLOSED_PIPE_EXIT`."""

    @functools.wraps(main)
    def run(*args: P.args, **kwargs: P.kwargs) -> int:
        try:
            code = main(*args, **kwargs)
            sys.stdout.flush()  # a closed pipe shows here, not in the interpreter's exit
            return code
        except BrokenPipeError:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())  # the interpreter's last flush must not fail again
            return CLOSED_PIPE_EXIT

    return run
