"""Helpers of the bag tests: ROS domains and contexts, node processes, bags of simulated runs."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from domains import ros_domain as ros_domain  # re-exported: the tests take their domain from here
from domains import taint
from hydro_analysis.sim import RunResult
from hydro_bag.recorder import BagRecorder, default_typestore


def wait_until(condition: Callable[[], bool], timeout: float, what: str, poll: float = 0.01) -> None:
    """Poll ``condition`` until it holds; fail the test naming ``what`` after ``timeout`` seconds."""
    end = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > end:
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(poll)


@contextmanager
def ros_node(name: str, domain: int) -> Iterator[Node]:
    """A node in its own context on ``domain`` (no signal handlers); shut down on exit."""
    taint(domain)
    context = Context()
    rclpy.init(context=context, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
    node = Node(name, context=context)
    try:
        yield node
    finally:
        node.destroy_node()
        context.try_shutdown()


class NodeProcess:
    """A node started as a process on ``domain``; output in ``log``; stopped by PID.

    :meth:`stop` sends SIGINT and SIGKILLs after ``grace`` seconds; :meth:`kill` SIGKILLs at once.
    """

    def __init__(self, args: list[str], domain: int, log: Path) -> None:
        env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                   PYTHONUNBUFFERED="1")
        self.log = log
        self._out = log.open("w")
        self.proc = subprocess.Popen([sys.executable, "-m", *args], env=env, stdout=self._out,
                                     stderr=subprocess.STDOUT, start_new_session=True)

    def output(self) -> str:
        """Everything the process printed so far."""
        return self.log.read_text()

    def wait_for_output(self, text: str, timeout: float) -> None:
        """Wait until the output contains ``text`` (fails early if the process exits)."""
        def seen() -> bool:
            if self.proc.poll() is not None and text not in self.output():
                raise AssertionError(f"process exited ({self.proc.returncode}) before printing {text!r}:\n"
                                     f"{self.output()}")
            return text in self.output()
        wait_until(seen, timeout, f"{text!r} in the output of {self.proc.args}")

    def stop(self, sig: int = signal.SIGINT, grace: float = 20.0) -> int:
        """Send ``sig``; SIGKILL if still running after ``grace`` seconds; return the exit status."""
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(grace)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self._out.close()
        return self.proc.returncode

    def kill(self) -> None:
        """SIGKILL now, as a crash would."""
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5)
        self._out.close()

    def wait(self, timeout: float) -> int:
        """Wait for the process to exit by itself; return its status."""
        try:
            return self.proc.wait(timeout)
        finally:
            if self.proc.poll() is None:
                self.stop()
            self._out.close()


# -- bags of simulated runs -------------------------------------------------------------------

def _time(ns: int) -> Any:
    store = default_typestore()
    sec, nanosec = divmod(int(ns), 1_000_000_000)
    return store.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec)


def _header(ns: int) -> Any:
    return default_typestore().types["std_msgs/msg/Header"](stamp=_time(ns), frame_id="")


def _layout(dims: list[tuple[str, int, int]]) -> Any:
    types = default_typestore().types
    return types["std_msgs/msg/MultiArrayLayout"](
        dim=[types["std_msgs/msg/MultiArrayDimension"](label=lab, size=size, stride=stride)
             for lab, size, stride in dims], data_offset=0)


def contract_messages(result: RunResult, dt_ns: int, controller_type: str | None, joints: slice = slice(None),
                      stamped_commands: bool = True, reference_points: int = 1) -> Iterator[tuple[int, str, str, Any]]:
    """``(bag time, topic, type, message)`` of ``result`` as the node stack publishes them, per step.

    Sample ``k`` is stamped ``k * dt_ns``; ``joints`` keeps a subset of the joints;
    ``stamped_commands`` false writes ``valve_command`` in its earlier ``Float64MultiArray`` layout. JointTrajectory
    ``effort`` (jerk) and ``actuator_pressures.effort`` (x3) are left empty: the run does not hold them.
    ``reference_points`` > 1 writes the reference as the trajectory node does, that many points a message
    (``header.stamp`` the first's, ``time_from_start`` ``i * dt_ns``), each message at its first sample's
    bag time; 1 writes one point a message (``time_from_start`` 0).
    """
    types = default_typestore().types
    names = list(np.array(result.joint_names)[joints])
    n = len(names)
    s = {k: v[:, joints] for k, v in result.series.items()}
    signal_names = [k.removeprefix("signal.") for k in s if k.startswith("signal.")]
    empty = np.zeros(0)
    if controller_type is not None:
        kv = types["diagnostic_msgs/msg/KeyValue"]
        status = types["diagnostic_msgs/msg/DiagnosticStatus"](
            level=0, name="controller", message="ok", hardware_id="controller",
            values=[kv(key="controller_type", value=controller_type), kv(key="updates", value="0")])
        yield 0, "/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", \
            types["diagnostic_msgs/msg/DiagnosticArray"](header=_header(0), status=[status])
    for k in range(result.t.size):
        ns = k * dt_ns
        yield ns, "/clock", "rosgraph_msgs/msg/Clock", types["rosgraph_msgs/msg/Clock"](clock=_time(ns))
        yield ns, "/joint_states", "sensor_msgs/msg/JointState", types["sensor_msgs/msg/JointState"](
            header=_header(ns), name=names, position=s["position"][k], velocity=s["velocity"][k],
            effort=s["effort"][k])
        yield ns, "/actuator_pressures", "sensor_msgs/msg/JointState", types["sensor_msgs/msg/JointState"](
            header=_header(ns), name=names, position=s["pressure_1"][k], velocity=s["pressure_2"][k], effort=empty)
        if k % reference_points == 0:
            duration = types["builtin_interfaces/msg/Duration"]
            points = [types["trajectory_msgs/msg/JointTrajectoryPoint"](
                positions=s["reference"][i], velocities=s["reference_velocity"][i],
                accelerations=s["reference_acceleration"][i], effort=empty,
                time_from_start=duration(sec=(i - k) * dt_ns // 1_000_000_000, nanosec=(i - k) * dt_ns % 1_000_000_000))
                for i in range(k, min(k + reference_points, result.t.size))]
            yield ns, "/reference", "trajectory_msgs/msg/JointTrajectory", types[
                "trajectory_msgs/msg/JointTrajectory"](header=_header(ns), joint_names=names, points=points)
        if stamped_commands:
            yield ns, "/valve_command", "sensor_msgs/msg/JointState", types["sensor_msgs/msg/JointState"](
                header=_header(ns), name=names, position=s["command"][k], velocity=empty, effort=empty)
        else:
            yield ns, "/valve_command", "std_msgs/msg/Float64MultiArray", types["std_msgs/msg/Float64MultiArray"](
                layout=_layout([("joints", n, n)]), data=s["command"][k])
        rows = np.array([s[f"signal.{name}"][k] for name in signal_names] + [np.zeros(n)])
        label = ",".join([*signal_names, "compute_time"])
        yield ns, "/controller/signals", "std_msgs/msg/Float64MultiArray", types["std_msgs/msg/Float64MultiArray"](
            layout=_layout([(label, rows.shape[0], rows.size), ("joints", n, n)]), data=rows.ravel())


def write_run_bag(result: RunResult, path: Path, *, storage: str = "mcap", controller_type: str | None = None,
                  dt_ns: int = 1_000_000, joints: slice = slice(None), skip_topics: tuple[str, ...] = (),
                  custom_data: dict[str, str] | None = None, stamped_commands: bool = True,
                  reference_points: int = 1) -> dict[str, list[bytes]]:
    """Write ``result`` into a bag at ``path`` as the stack would publish it (``reference_points`` a
    reference message, :func:`contract_messages`); return the bytes per topic."""
    store = default_typestore()
    written: dict[str, list[bytes]] = {}
    with BagRecorder(path, storage=storage, flush_interval=None, custom_data=custom_data) as rec:
        for ns, topic, msgtype, msg in contract_messages(result, dt_ns, controller_type, joints, stamped_commands,
                                                         reference_points):
            if topic in skip_topics:
                continue
            if not rec.has_topic(topic):
                rec.add_topic(topic, msgtype)
            data = store.serialize_cdr(msg, msgtype)
            rec.write(topic, ns, data)
            written.setdefault(topic, []).append(bytes(data))
    return written
