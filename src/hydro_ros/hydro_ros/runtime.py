"""The process side of every node: start-up checks, signals, the spin, the teardown, the exit.

:func:`run_node` is each node executable's ``main()``: the middleware tactics of a node's process
(the domain check, the received-memory bound, the heap freeze, the loop thread's timer slack, the
real-time release, the exit without finalization) are applied here, not in the nodes.
"""

from __future__ import annotations

import contextlib
import faulthandler
import gc
import os
import signal
import sys
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, cast

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.signals import SignalHandlerOptions

from hydro_common.errors import HydroError
from hydro_common.params_file import read_params_file
from hydro_ros import realtime
from hydro_ros.executor import LeanExecutor
from hydro_ros.looptime import GcPauses, set_timer_slack
from hydro_ros.middleware import bound_received_memory, check_domain_id
from hydro_ros.params import describe_error

if TYPE_CHECKING:
    from hydro_ros.node import HydroNode


def freeze_heap() -> None:
    """Collect, then move every object so far out of the collector's generations (``gc.freeze``).

    Called once the nodes are built, before the first spin: later collections then only walk the
    objects of the loop, and the pause does not fall on a sample.
    """
    gc.collect()
    gc.freeze()
    GcPauses.restart()  # the pause statistics are the loop's, not the start-up's


def enter_realtime(node: HydroNode) -> None:
    """The real-time set-up of :mod:`hydro_ros.realtime` (SCHED_FIFO, mlockall) at the node's
    ``realtime_priority``, once per node (none at 0); warns on the node's log if the OS refuses it.
    A lifecycle node gets it when it activates (``HydroLifecycleNode.on_activate``), a plain node
    in :func:`prepare_loop`."""
    priority = node.realtime_priority
    if node.realtime_setup.priority or not priority:
        return
    node.realtime_setup = setup = realtime.apply(priority)
    if setup.refused:
        node.get_logger().warning(
            f"thread_priority {priority}: {'; '.join(setup.refused)}; the loop runs with {setup.scheduler} "
            "(grant CAP_SYS_NICE and CAP_IPC_LOCK, e.g. rtprio and memlock in /etc/security/limits.conf, "
            "or set thread_priority: 0 for the default scheduler)")
    else:
        node.get_logger().info(f"real-time set-up: {setup.scheduler}")


def leave_realtime(node: HydroNode) -> None:
    """Undo :func:`enter_realtime` for the node (when it is destroyed)."""
    if node.realtime_setup.priority:
        realtime.release()
        node.realtime_setup = realtime.RealtimeSetup(priority=0)


def prepare_loop(nodes: Sequence[object]) -> int | None:
    """Set up the thread that will spin ``nodes``, once they are built: the heap frozen
    (:func:`freeze_heap`), the kernel timer slack the loop nodes ask for (their ``timer_slack_ns``,
    the smallest one above 0), and the real-time set-up of the plain nodes that ask for it
    (:func:`enter_realtime`). Returns the slack in force [ns], None where none was set."""
    freeze_heap()
    for node in nodes:
        if getattr(node, "realtime_priority", 0) and not getattr(node, "REALTIME_ON_ACTIVATE", False):
            enter_realtime(cast("HydroNode", node))
    asked = [s for node in nodes if (s := int(getattr(node, "timer_slack_ns", 0) or 0)) > 0]
    return set_timer_slack(min(asked)) if asked else None


class StopSignals:
    """From construction until :meth:`restore`, SIGINT and SIGTERM only set this flag.

    The caller polls it (``bool(stop)``) and tears the node, the executor and the context down in
    its own thread; rclpy's own handler shuts the context down from another thread, which was seen
    to hang or crash at shutdown.
    """

    def __init__(self) -> None:
        self.signum = 0
        self._previous = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}

    def _on_signal(self, signum: int, _frame: object) -> None:
        self.signum = signum

    def __bool__(self) -> bool:
        return self.signum != 0

    def restore(self) -> None:
        """Put the previous handlers back."""
        for s, handler in self._previous.items():
            signal.signal(s, handler)


def start_process(name: str, bound_memory: bool) -> int | None:
    """The process side of a node executable that spins by itself (the recorder, replay), before
    ``rclpy.init``: the domain id checked, and with ``bound_memory`` what the middleware keeps of a
    received message bounded (:func:`hydro_ros.middleware.bound_received_memory`). Returns 2, the
    error printed on one line, if the process cannot start; None to go on."""
    try:
        check_domain_id()
    except HydroError as exc:
        print(f"{name}: {exc}", file=sys.stderr, flush=True)
        return 2
    if bound_memory:
        bound_received_memory()
    return None


def params_files(argv: Sequence[str]) -> list[str]:
    """The ``--params-file`` paths of a command line's ``--ros-args`` sections."""
    files, in_ros = [], False
    for i, arg in enumerate(argv):
        if arg == "--ros-args":
            in_ros = True
        elif arg == "--":
            in_ros = False
        elif in_ros and arg == "--params-file" and i + 1 < len(argv):
            files.append(argv[i + 1])
    return files


def one_line(text: str) -> str:
    """``text`` on one line (rcl's messages span lines and name its own sources)."""
    return " ".join(part.strip() for part in text.splitlines() if part.strip())


def run_node(factory: Callable[[], HydroNode], args: list[str] | None, name: str) -> int:
    """``main()`` of a node executable: :func:`serve_node`, then the end of the process.

    With ``args`` None (the process's own command line: a console script, ``ros2 run``) the
    process exits here, once everything was torn down in order, without the interpreter's
    finalization and the middleware library's static destructors. A controller whose plant had
    left (two hosts) once hung past its clean shutdown, beyond the point where SIGUSR1 prints the
    stacks (it died of the signal, printing none), until the launcher killed it; Fast DDS's
    destruction at exit is a known source of such hangs. With ``args`` given it returns the code.
    """
    code = serve_node(factory, args, name)
    if args is not None:
        return code
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    os._exit(code)


def serve_node(factory: Callable[[], HydroNode], args: list[str] | None, name: str) -> int:
    """``main()`` of a node executable: init, build the node, spin until SIGINT/SIGTERM or failure.

    Exit codes: 0 after SIGINT/SIGTERM, 1 if the node failed at run time, 2 if it could not start
    (a bad parameter: the message names it). The signals only set a flag that the spin loop polls
    (every 0.1 s): the node, the executor and the context are then torn down in this thread, in
    order, never under a callback or a wait (rclpy's own handler shuts the context down from
    another thread). SIGUSR1 prints every thread's Python stack (to find a hang; ``hydro-stack``
    sends it before it kills a node that did not stop).
    """
    argv = sys.argv if args is None else args
    faulthandler.register(signal.SIGUSR1, all_threads=True)

    try:  # our reader first: rcl's own errors on a bad file are several lines of parser jargon
        check_domain_id()
        for path in params_files(argv):
            read_params_file(path)
    except HydroError as exc:
        print(f"{name}: cannot start: {describe_error(exc)}", file=sys.stderr, flush=True)
        return 2
    bound_received_memory()  # before the middleware starts: its readers keep nothing of a taken message
    try:
        rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:  # rcl reports a bad argument this way
        print(f"{name}: cannot start: {one_line(describe_error(exc))}", file=sys.stderr, flush=True)
        return 2
    stop = StopSignals()
    node: HydroNode | None = None
    executor: LeanExecutor | None = None
    try:
        try:
            node = factory()
        except HydroError as exc:
            print(f"{name}: cannot start: {describe_error(exc)}", file=sys.stderr, flush=True)
            return 2
        prepare_loop([node])
        executor = LeanExecutor()
        executor.add_node(node)
        done = node.done
        try:
            executor.spin_until(lambda: bool(stop) or done.done(), poll=0.1)
        except ExternalShutdownException:
            return 0
        return int(done.result()) if done.done() and not stop else 0
    finally:
        realtime.release()  # a FIFO thread spinning in the middleware's teardown could starve the machine
        if executor is not None:
            executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()  # its peers hear it leave here: gone from their graph at once (measured)
        stop.restore()
