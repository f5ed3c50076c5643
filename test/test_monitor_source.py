"""hydro-stack's monitor takes samples only from the plant (issue 8, item 4).

A stray node publishes ``joint_states`` samples of 1e308 on the plant's sample grid throughout a
lockstep run, 500 per second (as fast as it can, faster than the nodes take messages, it fills
their queues and stalls lockstep: docs/safety.md). The monitor takes each message with its
publisher's GID (hydro_ros.source) and stores only the plant's: the run's metrics stay finite (a
monitor that took them had an RMS of inf), and run.json counts the stray's messages as foreign,
under its node's name (the proof that they reached the monitor).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from ros_helpers import CONFIG, PYTHON, ros_domain, ros_env, run

STRAY = """
import time, numpy as np, rclpy
from rclpy.node import Node
from sensor_msgs.msg import JointState
from hydro_ros.cdr import JointStateCodec
from hydro_ros.node import STATE_QOS
rclpy.init()
node = Node("stray")
pub = node.create_publisher(JointState, "joint_states", STATE_QOS)
codec = JointStateCodec(["joint1", "joint2", "joint3"])
big = np.full(3, 1e308)
while True:
    for k in range(2000):
        pub.publish(codec.encode(k * 1_000_000, big, big, big))
        time.sleep(0.002)
"""


def test_the_monitor_ignores_a_stray_joint_states_publisher(tmp_path: Path) -> None:
    env = ros_env(ros_domain())
    hydro_stack = Path(sys.executable).parent / "hydro-stack"
    cmd = [str(hydro_stack)] if hydro_stack.exists() else [PYTHON, "-m", "hydro_bringup.stack"]
    stray = subprocess.Popen([PYTHON, "-c", STRAY], env=env, start_new_session=True, stderr=subprocess.DEVNULL)
    try:
        proc = run([*cmd, "--config", str(CONFIG), "--mode", "lockstep", "--duration", "2", "--quiet",
                    "--out", str(tmp_path)], env, 600.0)
    finally:
        stray.kill()
        stray.wait()
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    info = json.loads((tmp_path / "run.json").read_text())
    assert info["sources_checked"], info
    foreign = info["foreign_messages"].get("joint_states", {})
    assert foreign.get("/stray", 0) > 0, info["foreign_messages"]  # the stray's samples did reach the monitor
    assert info["samples_received"] == 2000, info
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    for joint in metrics["joints"]:
        assert np.isfinite(joint["rms"]) and joint["max_abs"] < 0.5, joint
    assert "ignored" in proc.stderr and "/stray" in proc.stderr, proc.stderr[-2000:]
