"""``hydro-stack``'s node processes: started, niced, stopped by PID."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TextIO

from hydro_bringup.plan import NodeLaunch
from hydro_bringup.spawn import wrap
from hydro_common.errors import StackError


class NodeStartError(StackError):
    """A node refused to start (exit code 2: a bad parameter); the message is its one line."""


# -- the monitor -------------------------------------------------------------------------------


class NodeProcess:
    """A node process with its log file; stopped by PID only."""

    def __init__(self, launch: NodeLaunch, config: Path, log_dir: Path, env: dict[str, str]) -> None:
        self.launch = launch
        self.log_path = log_dir / f"{launch.name}.log"
        self._log: TextIO = self.log_path.open("w")
        # its own session: a Ctrl-C in the terminal reaches hydro-stack only, which stops the nodes
        # in order (the recorder last); the wrapper ties the child to our life and sets its
        # scheduling before exec, where a preexec_fn would run in a fork of our threaded process
        command = wrap(launch.command(config), os.getpid(), launch.nice, cpus=launch.cpus)
        self.proc = subprocess.Popen(command, stdout=self._log, stderr=subprocess.STDOUT, env=env,
                                     stdin=subprocess.DEVNULL, start_new_session=True)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def poll(self) -> int | None:
        return self.proc.poll()

    def interrupt(self) -> None:
        if self.proc.poll() is None:
            if self.launch.params.get("thread_priority", 0) > 0:
                normal_scheduling(self.pid)  # a FIFO thread spinning at shutdown could starve the others
            self.proc.send_signal(signal.SIGINT)

    def wait(self, grace: float) -> int:
        """Wait for the exit after :meth:`interrupt`; SIGKILL after ``grace`` seconds."""
        try:
            code = self.proc.wait(timeout=grace)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(OSError):
                self.proc.send_signal(signal.SIGUSR1)  # the node prints its threads' stacks to its log
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.proc.wait(timeout=1.0)
            self.proc.kill()
            code = self.proc.wait()
        self._log.close()
        return code

    def start_error(self) -> str | None:
        """The node's ``cannot start`` line (what a node that exited with 2 printed), if any."""
        if not self._log.closed:
            self._log.flush()
        try:
            text = self.log_path.read_text(errors="replace")
        except OSError:
            return None
        return next((line.strip() for line in text.splitlines() if ": cannot start: " in line), None)

    def tail(self, lines: int = 15) -> str:
        if not self._log.closed:
            self._log.flush()
        try:
            text = self.log_path.read_text(errors="replace").splitlines()
        except OSError:
            return ""
        return "\n".join("    " + line for line in text[-lines:])


def set_niceness(value: int) -> bool:
    """Set this process's niceness (below 0 needs CAP_SYS_NICE); False if refused. Threads started
    afterwards (the middleware's) inherit it."""
    try:
        os.setpriority(os.PRIO_PROCESS, 0, value)
    except OSError:
        return False
    return True


def autogroup_niceness() -> int | None:
    """The niceness of this process's autogroup (its session's scheduling group); None without one."""
    try:
        with open("/proc/self/autogroup") as group:
            return int(group.read().split()[-1])
    except (OSError, ValueError, IndexError):
        return None


def set_autogroup_niceness(value: int) -> bool:
    """Set the autogroup's niceness: with autogroup scheduling a process's own niceness weighs only
    within its session, the group's against the other sessions. False if refused or absent."""
    try:
        with open("/proc/self/autogroup", "w") as group:
            group.write(str(value))
    except OSError:
        return False
    return True


def normal_scheduling(pid: int) -> None:
    """Put every thread of process ``pid`` back on the normal scheduler (SCHED_OTHER)."""
    try:
        tids = [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    except OSError:
        return
    for tid in tids:
        with contextlib.suppress(OSError):
            os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))


def stop_all(processes: Sequence[NodeProcess], grace: float = 10.0) -> dict[str, int]:
    """SIGINT every process (by PID), then wait; SIGKILL what is still running after ``grace`` s.

    The recorder goes last, once the nodes whose messages it records have stopped publishing.
    """
    codes: dict[str, int] = {}
    for group in ([p for p in processes if p.launch.name != "recorder"],
                  [p for p in processes if p.launch.name == "recorder"]):
        for p in group:
            p.interrupt()
        deadline = time.monotonic() + grace
        codes.update({p.launch.name: p.wait(max(0.1, deadline - time.monotonic())) for p in group})
    return codes


def stack_environment() -> dict[str, str]:
    """The environment of the node processes: ours, unbuffered output, localhost discovery by default."""
    env = dict(os.environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env["PYTHONUNBUFFERED"] = "1"
    env.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
    return env


# -- a run -------------------------------------------------------------------------------------
