"""The trust attacks of one lockstep run, by our own client: the arm does exactly what it does
without them, and every node names what it refused.

The attacker (a separate process, as another participant on the domain would be) is up before the
stack and runs through it:

- a stray node publishes full-scale ``valve_command`` answers, first before any controller exists
  (a publisher present before the owner), then to every sample the plant publishes;
- it publishes well-formed ``joint_states`` and ``actuator_pressures`` on the grid 3 ms ahead of
  the plant's, 50 mrad off, ``reference`` points 0.2 rad off, and one ``plant/time_reference``
  5 s back;
- once the loop runs, a namesake of the controller (a second node named ``controller``) publishes
  full-scale answers too.

Lockstep makes the arm's response exact: the run's metrics must equal hydro-sim's bit for bit.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from hydro_analysis.sim import simulate
from ros_helpers import CONFIG, PYTHON, ros_domain, ros_env, run

DURATION = 2.0

ATTACKER = """
import numpy as np, rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import JointState, TimeReference
from trajectory_msgs.msg import JointTrajectory
from hydro_ros.cdr import CommandCodec, JointStateCodec, ReferenceCodec
from hydro_ros.msgs import run_reference
from hydro_ros.node import COMMAND_QOS, REFERENCE_QOS, STATE_QOS, TIME_REFERENCE_QOS

names = ["joint1", "joint2", "joint3"]
rclpy.init()
stray = Node("stray")
executor = SingleThreadedExecutor()
executor.add_node(stray)
js, ap, ref, cmd = (JointStateCodec(names), JointStateCodec(names, "actuator_pressures"), ReferenceCodec(names),
                    CommandCodec(names))
seen = []
stray.create_subscription(JointState, "joint_states", lambda data: seen.append(js.decode(data)), STATE_QOS, raw=True)
commands = [stray.create_publisher(JointState, "valve_command", COMMAND_QOS)]
samples = stray.create_publisher(JointState, "joint_states", STATE_QOS)
pressures = stray.create_publisher(JointState, "actuator_pressures", STATE_QOS)
points = stray.create_publisher(JointTrajectory, "reference", REFERENCE_QOS)
runs = stray.create_publisher(TimeReference, "plant/time_reference", TIME_REFERENCE_QOS)
runs.publish(run_reference(-5_000_000_000, 1))
full, zero = np.array([1.0, -1.0, 1.0]), np.zeros(3)
namesake = None
while True:
    executor.spin_once(timeout_sec=0.002)
    if not seen:
        commands[0].publish(cmd.encode(0, full))  # before the stack: the answer to sample 0
        continue
    stamp, q, v, _ = seen.pop()
    seen.clear()
    if namesake is None and stamp >= 300_000_000:
        namesake = Node("controller")
        executor.add_node(namesake)
        commands.append(namesake.create_publisher(JointState, "valve_command", COMMAND_QOS))
    for pub in commands:
        pub.publish(cmd.encode(stamp, full))
    ahead = stamp + 3_000_000
    samples.publish(js.encode(ahead, q + 0.05, v, zero))
    pressures.publish(ap.encode(ahead, np.full(3, 10e6), np.full(3, 5e6), zero))
    points.publish(ref.encode(ahead, q + 0.2, zero, zero, zero))
"""


def test_a_lockstep_run_under_attack_equals_hydro_sim(tmp_path: Path) -> None:
    env = ros_env(ros_domain())
    hydro_stack = Path(sys.executable).parent / "hydro-stack"
    cmd = [str(hydro_stack)] if hydro_stack.exists() else [PYTHON, "-m", "hydro_bringup.stack"]
    attacker = subprocess.Popen([PYTHON, "-c", ATTACKER], env=env, start_new_session=True,
                                stderr=subprocess.PIPE, text=True)
    try:
        proc = run([*cmd, "--config", str(CONFIG), "--mode", "lockstep", "--duration", str(DURATION), "--quiet",
                    "--out", str(tmp_path)], env, 600.0)
        assert attacker.poll() is None, attacker.communicate()[1][-3000:]  # it attacked to the end
    finally:
        attacker.kill()
        attacker.wait()
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    # what the arm did: exactly what the clean loop does
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert json.dumps(metrics, sort_keys=True) == json.dumps(simulate(CONFIG, "mrbfnn_rise", DURATION).metrics(),
                                                             sort_keys=True)
    # what the nodes reported: each refusal, by reason and by sender
    info = json.loads((tmp_path / "run.json").read_text())
    plant, controller, trajectory = (info["diagnostics"][n] for n in ("plant", "controller", "trajectory"))
    assert "foreign_publisher" in plant["dropped_by_reason"], plant
    assert "/stray" in plant["foreign_publishers"] and "/controller" in plant["foreign_publishers"], plant
    assert plant["command_owner"] == "/controller" and plant["command_successions"] == "0", plant
    for topic in ("joint_states", "actuator_pressures", "reference"):
        assert "foreign_publisher" in controller[f"dropped_{topic}_by_reason"], (topic, controller)
        assert f"{topic} from /stray" in controller["foreign_publishers"], controller
    assert "foreign_publisher" in controller["dropped_plant/time_reference_by_reason"], controller
    assert trajectory["plant_runs"] == "1", trajectory
    assert info["foreign_messages"]["joint_states"]["/stray"] > 0, info["foreign_messages"]


def test_an_in_process_realtime_loop_takes_nothing_from_outside(tmp_path: Path) -> None:
    """In one process, in realtime, the sample and the command go by hand-off (hydro_ros.handoff): the
    same attacker's commands, samples and points from another process reach neither the plant nor the
    controller's loop inputs, and the arm tracks as in a clean run."""
    env = ros_env(ros_domain())
    duration = 3.0
    hydro_stack = Path(sys.executable).parent / "hydro-stack"
    cmd = [str(hydro_stack)] if hydro_stack.exists() else [PYTHON, "-m", "hydro_bringup.stack"]
    attacker = subprocess.Popen([PYTHON, "-c", ATTACKER], env=env, start_new_session=True,
                                stderr=subprocess.PIPE, text=True)
    try:
        proc = run([*cmd, "--config", str(CONFIG), "--mode", "realtime", "--in-process", "--duration",
                    str(duration), "--quiet", "--out", str(tmp_path)], env, 600.0)
        assert attacker.poll() is None, attacker.communicate()[1][-3000:]
    finally:
        attacker.kill()
        attacker.wait()
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    info = json.loads((tmp_path / "run.json").read_text())
    plant, controller = info["diagnostics"]["plant"], info["diagnostics"]["controller"]
    assert plant["loop_handoff"] == "True" and controller["loop_handoff"] == "True", (plant, controller)
    steps = round(duration * 1000)
    # the loop ran on the in-process controller's commands alone (a loaded machine may miss ticks)
    assert int(plant["commands"]) >= 0.3 * steps and plant["command_publishers"] == "1", plant
    assert plant["dropped_commands"] == "0" and plant["foreign_publishers"] == "", plant
    assert plant["safety_state"] == "running" and int(plant["overload_trips"]) == 0, plant
    for topic in ("joint_states", "actuator_pressures"):
        assert controller[f"dropped_{topic}"] == "0", controller  # the stray's never reached it
    # the stray attacked through the run (the monitor takes the reference through the middleware and
    # refused its points), and no sample of it reached the monitor either
    assert info["foreign_messages"]["reference"]["/stray"] > 0, info["foreign_messages"]
    assert "joint_states" not in info["foreign_messages"], info["foreign_messages"]
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    for joint in metrics["joints"]:
        assert joint["max_abs"] < 0.1, joint
