"""Fuzzing the running nodes (issue 8, item 8): >= 10,000 malformed messages per loop topic, from our own client.

The plant and the controller run as processes, as ``ros2 run`` starts them. The controller's loop
topics are remapped under ``fz/`` so only this test feeds it (its ``/diagnostics`` stays global). For each node
the path is proven first with one valid message (the plant applies it, the controller answers
it), then the malformed ones go out: random byte mutations, cuts, lengths at 2^31, NaN, wrong
names, and for ``valve_command`` values outside [-1, 1]; each is checked to be rejected by the
decoder before it is sent. The plant runs in lockstep: after each command it awaits the next, so
any command that got through the checks would be applied (and counted). Afterwards: no crash,
nothing applied (the plant's ``commands`` and
the controller's ``updates`` unchanged, no command published), the drops counted, and one more
valid message still works.
"""

from __future__ import annotations

import os
import random
import struct
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from hydro_common.errors import MessageError
from hydro_ros.cdr import CommandCodec, JointStateCodec, ReferenceCodec
from hydro_ros.executor import LeanExecutor
from hydro_ros.node import COMMAND_QOS, REFERENCE_QOS, STATE_QOS
from ros_helpers import CONFIG, PYTHON, NodeProcess, processes, ros_context, ros_domain, ros_env, spin_until

NAMES = ["joint1", "joint2", "joint3"]
N = len(NAMES)
PER_TOPIC = int(os.environ.get('HYDRO_FUZZ_PER_TOPIC', '10000'))
BURST = 5  # messages between pauses of PAUSE seconds
PAUSE = 0.004
#: share of the malformed messages a node must be seen to drop: its keep-last readers (depth 10) overflow when
#: it is starved of CPU (seen: 47 % taken at load average 18 on the 2 cores); the rest never reached it
SEEN = 0.1
DT_NS = 1_000_000


def malformed(valid: bytes, decode: Callable[[bytes], Any], count: int, seed: int,
              extra: Callable[[random.Random], bytes] | None = None) -> list[bytes]:
    """``count`` messages derived from ``valid`` that ``decode`` rejects (each checked)."""
    rng = random.Random(seed)
    out: list[bytes] = []
    while len(out) < count:
        kind = rng.randrange(6 if extra is None else 7)
        buf = bytearray(valid)
        if kind == 0:  # byte mutations
            for _ in range(rng.randint(1, 8)):
                buf[rng.randrange(len(buf))] = rng.randrange(256)
        elif kind == 1:  # cut
            buf = buf[:rng.randrange(len(buf))]
        elif kind == 2:  # a length prefix at 2^31
            struct.pack_into("<I", buf, 4 * rng.randrange(1, len(buf) // 4), rng.choice((2**31, 2**31 - 1, 2**32 - 1)))
        elif kind == 3:  # random bytes behind a valid header
            buf = bytearray(valid[:4] + rng.randbytes(rng.randrange(len(valid) * 2)))
        elif kind == 4:  # NaN / inf in the last double
            struct.pack_into("<d", buf, len(buf) - 8, rng.choice((float("nan"), float("inf"), -float("inf"))))
        elif kind == 5:  # another joint name (same length)
            i = bytes(buf).find(b"joint2")
            if i >= 0:
                buf[i + 5] = ord("9")
        else:
            buf = bytearray(extra(rng))  # type: ignore[misc]
        data = bytes(buf)
        if rejected(decode, data) and rejected(decode, data + b"\0" * (-len(data) % 4)):
            out.append(data)  # also as delivered: the middleware pads a payload with zeros to 4 bytes
    return out


def rejected(decode: Callable[[bytes], Any], data: bytes) -> bool:
    try:
        decode(data)
    except MessageError:
        return True
    return False


class Client:
    """Our own rclpy client: publishers for every loop topic, the nodes' /diagnostics, the controller's commands."""

    def __init__(self, context: Any, executor: LeanExecutor) -> None:
        self.node = Node("fuzzer", context=context)
        executor.add_node(self.node)
        self.executor = executor
        self.cmd = self.node.create_publisher(JointState, "valve_command", COMMAND_QOS)
        self.js = self.node.create_publisher(JointState, "fz/joint_states", STATE_QOS)
        self.ap = self.node.create_publisher(JointState, "fz/actuator_pressures", STATE_QOS)
        self.ref = self.node.create_publisher(JointTrajectory, "fz/reference", REFERENCE_QOS)
        self.commands: list[bytes] = []
        self.node.create_subscription(JointState, "fz/valve_command", self.commands.append, COMMAND_QOS,
                                      raw=True)
        self.status: dict[str, dict[str, str]] = {}
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 100)

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for s in msg.status:
            self.status[s.hardware_id] = {kv.key: kv.value for kv in s.values}

    def value(self, node: str, key: str) -> int:
        return int(self.status.get(node, {}).get(key, "-1"))

    def flood(self, publisher: Any, messages: list[bytes]) -> None:
        for i in range(0, len(messages), BURST):
            for data in messages[i:i + BURST]:
                publisher.publish(data)
            time.sleep(PAUSE)  # a keep-last reader holds 10: let the node take them
            self.executor.spin_once(0.0)

    def settle(self, node: str, key: str, at_least: int, timeout: float = 60.0) -> None:
        """Wait until ``key`` of ``node``'s status is at least ``at_least`` and has stopped growing."""
        spin_until(self.executor, lambda: self.value(node, key) >= at_least, timeout,
                   f"{node} {key} >= {at_least} (status: {self.status.get(node)})")
        last, since = self.value(node, key), time.monotonic()
        while time.monotonic() - since < 1.0:  # a node that lags takes the rest of its queue
            self.executor.spin_once(0.05)
            if self.value(node, key) != last:
                last, since = self.value(node, key), time.monotonic()


def test_ten_thousand_malformed_messages_per_topic(tmp_path: Path) -> None:
    domain = ros_domain()
    env = ros_env(domain)
    plant_cmd = [PYTHON, "-m", "hydro_plant.plant_node", "--ros-args", "--params-file", str(CONFIG),
                 "-p", "plant:mode:=lockstep", "-p", "plant:start.joint_states_subscribers:=0",
                 "-p", "plant:start.actuator_pressures_subscribers:=0", "-p", "plant:diagnostics_period:=0.1",
                 "-p", "plant:command_owner:=fuzzer"]  # this test's client plays the controller for the plant
    ctrl_cmd = [PYTHON, "-m", "hydro_controller.controller_node", "--ros-args", "--params-file", str(CONFIG),
                *(x for t in ("joint_states", "actuator_pressures", "reference", "valve_command")
                  for x in ("-r", f"{t}:=fz/{t}")),
                "-p", "controller:use_sim_time:=true", "-p", "controller:diagnostics_period:=0.1",
                "-p", "controller:sources.plant:=fuzzer", "-p", "controller:sources.trajectory:=fuzzer"]
    plant = NodeProcess(plant_cmd, env, tmp_path / "plant.log")
    controller = NodeProcess(ctrl_cmd, env, tmp_path / "controller.log")
    js, ap, ref, cmd = (JointStateCodec(NAMES), JointStateCodec(NAMES, "actuator_pressures"), ReferenceCodec(NAMES),
                        CommandCodec(NAMES))
    zero, mid = np.zeros(N), np.full(N, 10.0e6)
    with processes(plant, controller), ros_context(domain) as ctx:
        executor = LeanExecutor(context=ctx)
        c = Client(ctx, executor)
        spin_until(executor, lambda: c.cmd.get_subscription_count() >= 1 and c.js.get_subscription_count() >= 1
                   and c.ref.get_subscription_count() >= 1, 120.0, "the nodes' subscriptions")

        # -- the plant: one valid command is applied, then none of 10,000 malformed ones
        c.settle("plant", "samples", 1)
        c.cmd.publish(cmd.encode(0, np.full(N, 0.01)))  # the answer to sample 0
        c.settle("plant", "commands", 1)

        def out_of_range(rng: random.Random) -> bytes:
            u = [rng.uniform(-0.5, 0.5) for _ in range(N)]
            u[rng.randrange(N)] = rng.choice((1.0 + 1e-9, -1.0 - 1e-9, 3.0, -7.5, 1e308))
            return cmd.encode(DT_NS, np.array(u))

        bad_commands = malformed(cmd.encode(DT_NS, np.full(N, 0.2)), cmd.decode, PER_TOPIC, 1, out_of_range)
        c.flood(c.cmd, bad_commands)
        c.settle("plant", "dropped_commands", int(SEEN * PER_TOPIC))
        assert c.value("plant", "commands") == 1, c.status["plant"]
        c.cmd.publish(cmd.encode(DT_NS, np.zeros(N)))  # sample 1's
        c.settle("plant", "commands", 2)

        # -- the controller: one valid set is answered, then no malformed half of a set is taken
        def valid_set(k: int) -> None:
            stamp = k * DT_NS
            c.ref.publish(ref.encode(stamp, zero, zero, zero, zero))
            c.js.publish(js.encode(stamp, zero, zero, zero))
            c.ap.publish(ap.encode(stamp, mid, mid, zero))

        valid_set(1)
        spin_until(executor, lambda: len(c.commands) == 1, 60.0, "the controller's answer to a valid set")
        c.settle("controller", "updates", 1)
        for topic, pub, codec_valid, decode, seed in (
                ("joint_states", c.js, js.encode(2 * DT_NS, zero, zero, zero), js.decode, 2),
                ("actuator_pressures", c.ap, ap.encode(2 * DT_NS, mid, mid, zero), ap.decode, 3),
                ("reference", c.ref, ref.encode(2 * DT_NS, zero, zero, zero, zero), ref.decode, 4)):
            c.flood(pub, malformed(codec_valid, decode, PER_TOPIC, seed))
            c.settle("controller", f"dropped_{topic}", int(SEEN * PER_TOPIC))
        assert c.value("controller", "updates") == 1 and len(c.commands) == 1, c.status["controller"]
        # fresh publishers: the flooding writers may still be repairing what the node's full queues lost
        c.js = c.node.create_publisher(JointState, "fz/joint_states", STATE_QOS)
        c.ap = c.node.create_publisher(JointState, "fz/actuator_pressures", STATE_QOS)
        c.ref = c.node.create_publisher(JointTrajectory, "fz/reference", REFERENCE_QOS)
        spin_until(executor, lambda: all(p.get_subscription_count() for p in (c.js, c.ap, c.ref)), 60.0, "matching")
        valid_set(3)
        spin_until(executor, lambda: len(c.commands) == 2, 60.0, f"an answer after the flood ({c.status})")

        assert plant.proc.poll() is None and controller.proc.poll() is None, "a node crashed"
        print(f"sent {PER_TOPIC} malformed per topic; dropped: plant {c.value('plant', 'dropped_commands')}, "
              + ", ".join(f"{t} {c.value('controller', f'dropped_{t}')}"
                          for t in ("joint_states", "actuator_pressures", "reference")))
        executor.shutdown()
        c.node.destroy_node()
    assert plant.proc.returncode == 0, plant.output()[-2000:]
    assert controller.proc.returncode == 0, controller.output()[-2000:]
