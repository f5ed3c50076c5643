"""Helpers of the ROS node tests: a private ROS domain per test, contexts, node processes, graph waits.

Every test that starts ROS entities gets its own ``ROS_DOMAIN_ID`` (``domains.ros_domain``: a block
per concurrent test run, so parallel runs do not cross-talk) and localhost-only discovery. Node
processes are stopped by their PID (SIGINT, then SIGKILL after a grace period).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import warnings
import weakref
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

import rclpy
from rclpy.context import Context
from rclpy.exceptions import InvalidHandle
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from domains import ros_domain as ros_domain  # re-exported: the tests take their domain from here
from domains import taint
from hydro_ros.executor import LeanExecutor

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "config" / "wrist_3dof.yaml"
PYTHON = sys.executable

#: every rclpy node a test process makes (weakly): :func:`ros_context` destroys the ones of its context a
#: test left alive. Such a node would otherwise live on (the nodes freeze the heap, ``gc.freeze``) with
#: its DDS readers matched, and a reliable keep-all writer of a later test on that domain would wait for
#: a reader that never takes.
_NODES: weakref.WeakSet[Node] = weakref.WeakSet()
_node_init = Node.__init__


def _tracked_init(self: Node, *args: object, **kwargs: object) -> None:
    _node_init(self, *args, **kwargs)  # type: ignore[arg-type]
    _NODES.add(self)


Node.__init__ = _tracked_init  # type: ignore[method-assign]


def live_nodes(context: Context) -> list[Node]:
    """The nodes of ``context`` not destroyed yet."""
    live = []
    for node in list(_NODES):
        if node.context is not context:
            continue
        try:
            with node.handle:
                pass
        except InvalidHandle:
            continue  # destroyed already
        live.append(node)
    return live


def _destroy_left_nodes(context: Context) -> list[str]:
    """Destroy the live nodes of ``context``; their names."""
    left = []
    for node in live_nodes(context):
        left.append(node.get_name())
        node.destroy_node()
    return left

def ros_env(domain: int, **extra: str) -> dict[str, str]:
    """The environment of node processes of a test: its domain, localhost discovery, unbuffered."""
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1",
               RCUTILS_COLORIZED_OUTPUT="0")
    env.update(extra)
    return env


@contextmanager
def ros_context(domain: int, args: Sequence[str] = ()) -> Iterator[Context]:
    """An initialised rclpy context on ``domain`` (no signal handlers), shut down at the end."""
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    taint(domain)
    context = Context()
    rclpy.init(args=["--ros-args", *args] if args else [], context=context, domain_id=domain,
               signal_handler_options=SignalHandlerOptions.NO)
    try:
        yield context
    finally:
        left = _destroy_left_nodes(context)
        if left:
            warnings.warn(f"nodes left alive by the test, destroyed: {', '.join(sorted(left))}", stacklevel=1)
        rclpy.try_shutdown(context=context)


@contextmanager
def ros_tester(args: Sequence[str] = ()) -> Iterator[tuple[Context, LeanExecutor, Node]]:
    """A context on a private domain (with ``args``, e.g. a params file), an executor, and a test node
    named ``tester``; every node on the executor is destroyed at the end."""
    with ros_context(ros_domain(), args) as ctx:
        executor = LeanExecutor(ctx)
        tester = Node("tester", context=ctx)
        executor.add_node(tester)
        try:
            yield ctx, executor, tester
        finally:
            nodes = {*executor.get_nodes(), tester}  # before shutdown, which removes them from the executor
            executor.shutdown()
            for node in nodes:
                node.destroy_node()


def spin_until(executor: LeanExecutor, condition: Callable[[], bool], timeout: float, what: str) -> None:
    """Spin until ``condition`` holds; fail naming ``what`` after ``timeout`` seconds."""
    if not executor.spin_until(condition, timeout_sec=timeout, poll=0.02):
        raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")


def node_names(node: Node) -> set[str]:
    return {name for name, _ in node.get_node_names_and_namespaces()}


class NodeProcess:
    """A process started by a test, with its output in a file; stopped by PID."""

    def __init__(self, cmd: Sequence[str], env: dict[str, str], log: Path) -> None:
        self.cmd = list(cmd)
        self.log_path = log
        self._log = log.open("w")
        self.proc = subprocess.Popen(self.cmd, stdout=self._log, stderr=subprocess.STDOUT, env=env,
                                     stdin=subprocess.DEVNULL)

    def stop(self, grace: float = 10.0) -> int:
        """SIGINT, then SIGKILL after ``grace`` seconds; the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=grace)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._log.close()
        return self.proc.returncode

    def output(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors="replace")


@contextmanager
def processes(*procs: NodeProcess) -> Iterator[tuple[NodeProcess, ...]]:
    """Stop every process at the end, whatever happens."""
    try:
        yield procs
    finally:
        for p in procs:
            p.stop()


def run(cmd: Sequence[str], env: dict[str, str], timeout: float) -> subprocess.CompletedProcess[str]:
    """Run a command to its end (killed after ``timeout``); output captured."""
    return subprocess.run(list(cmd), env=env, capture_output=True, text=True, timeout=timeout, check=False)


def wait_until(condition: Callable[[], bool], timeout: float, what: str, poll: float = 0.02) -> None:
    end = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > end:
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(poll)
