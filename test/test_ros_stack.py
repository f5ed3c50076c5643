"""``hydro-stack``: the three nodes as processes. Lockstep equals ``hydro-sim`` to the last bit, two
lockstep runs give identical ``joint_states``, realtime holds the loop, a failing node fails the run.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from domains import taint
from hydro_analysis.bagseries import load_run
from hydro_analysis.sim import simulate
from hydro_bringup import plan as launch_plan
from hydro_bringup import stack
from hydro_common.errors import StackError
from ros_helpers import CONFIG, PYTHON, ros_domain, ros_env, run

DURATION = 2.0
HYDRO_STACK = Path(sys.executable).parent / "hydro-stack"


def hydro_stack(out: Path, *args: str, timeout: float = 180.0) -> Any:
    """Run ``hydro-stack`` (the console script) on a private domain; returns the completed process."""
    cmd = [str(HYDRO_STACK)] if HYDRO_STACK.exists() else [PYTHON, "-m", "hydro_bringup.stack"]
    return run([*cmd, "--out", str(out), *args], ros_env(ros_domain()), timeout)


@pytest.fixture(scope="module")
def lockstep_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """C1 twice and C2 once through hydro-stack in lockstep."""
    runs = {}
    for name, controller in (("c1", "mrbfnn_rise"), ("c1_again", "mrbfnn_rise"), ("c2", "feedback_linearization")):
        out = tmp_path_factory.mktemp(name)
        proc = hydro_stack(out, "--config", str(CONFIG), "--controller", controller, "--mode", "lockstep",
                           "--duration", str(DURATION), "--quiet")
        assert proc.returncode == 0, proc.stdout + proc.stderr
        runs[name] = out
    return runs


@pytest.mark.parametrize(("run_name", "controller"), [("c1", "mrbfnn_rise"), ("c2", "feedback_linearization")])
def test_lockstep_equals_hydro_sim(lockstep_runs: dict[str, Path], run_name: str, controller: str) -> None:
    out = lockstep_runs[run_name]
    sim = simulate(CONFIG, controller, DURATION)
    stack_metrics = json.loads((out / "metrics.json").read_text())
    assert stack_metrics["controller"] == controller
    # the same schema and the same numbers, to the last bit (text comparison: NaN == NaN)
    assert json.dumps(stack_metrics, sort_keys=True) == json.dumps(sim.metrics(), sort_keys=True)
    series = np.load(out / "timeseries.npz")
    assert series["valid"].all() and np.array_equal(series["t"], sim.t)
    for key in ("position", "velocity", "effort", "reference", "reference_velocity", "reference_acceleration"):
        assert np.array_equal(series[key], sim.series[key]), key
    info = json.loads((out / "run.json").read_text())
    assert info["exit_codes"] == {"plant": 0, "trajectory": 0, "controller": 0}
    assert info["duplicate_samples"] == 0 and info["malformed_messages"] == 0
    assert info["diagnostics"]["controller"]["controller_type"] == controller
    assert info["diagnostics"]["plant"]["state"] == "finished"
    assert info["samples_published"] == info["samples_received"]  # lockstep: the monitor takes every sample
    assert info["reference_off_trajectory_rad"] == 0.0  # the reference is the trajectory at the plant's time


def test_two_lockstep_runs_give_identical_joint_states(lockstep_runs: dict[str, Path]) -> None:
    a, b = (np.load(lockstep_runs[name] / "timeseries.npz") for name in ("c1", "c1_again"))
    for key in ("position", "velocity", "effort"):
        assert a[key].tobytes() == b[key].tobytes(), key
    c2 = np.load(lockstep_runs["c2"] / "timeseries.npz")
    assert not np.array_equal(a["position"], c2["position"])  # and a different controller differs


#: a publish that took longer than the plant's command timeout (20 periods) [us]
STALL_US = 20_000.0


def _stalled_together(plant: dict[str, str], controller: dict[str, str]) -> bool:
    """Both loop nodes blocked in a publish for longer than the command timeout: a stall of the host
    (seen once in a fresh-clone CI run: 335 ms in both at the same moment), which no loop rides out."""
    return float(plant["tick_publish_max_us"]) > STALL_US and float(controller["answer_publish_max_us"]) > STALL_US


def test_realtime_holds_the_loop_and_tracks(tmp_path: Path) -> None:
    duration = 3.0
    for attempt in (1, 2):  # once more only after a stall of both nodes at once that cost a hold
        out = tmp_path / f"run{attempt}"
        proc = hydro_stack(out, "--config", str(CONFIG), "--controller", "mrbfnn_rise", "--mode", "realtime",
                           "--duration", str(duration), "--quiet")
        assert proc.returncode == 0, proc.stdout + proc.stderr
        info = json.loads((out / "run.json").read_text())
        plant, controller = info["diagnostics"]["plant"], info["diagnostics"]["controller"]
        if int(plant["timeouts"]) <= 1 or not _stalled_together(plant, controller):
            break
        print(f"run {attempt}: {plant['timeouts']} command timeouts after both loop nodes stalled in a publish "
              f"({plant['tick_publish_max_us']} / {controller['answer_publish_max_us']} us): the host's stall")
    tmp_path = out
    steps = round(duration * 1000)
    assert plant["mode"] == "realtime" and plant["state"] == "finished"
    # a 1 kHz wall-clock grid, answered. Much looser bounds than the benchmark's targets: the test
    # suite may share this machine's 2 cores with other work, and realtime is what suffers from it
    # (ticks the plant could not keep are stepped but not published); an overloaded machine trips the
    # plant to its safe hold, where the commands still come but are timed, not applied
    refused = dict(kv.split("=") for kv in plant["dropped_by_reason"].split(",") if kv)
    answered = int(plant["commands"]) + int(refused.get("overload", 0))
    assert info["samples_received"] >= 0.5 * steps and answered >= 0.3 * steps, plant
    # commands come (late is not lost); how many within their own period is a timing figure, the
    # benchmark's (bench_ros.py: 3-20 % on this VM since a period counts only its own sample's answer)
    assert int(plant["late"]) <= 0.5 * steps, plant
    # the arm ends running: no overload trip on a machine that keeps up, and late commands are not lost
    assert int(plant["overload_trips"]) == 0 and plant["safety_state"] == "running", plant
    assert int(plant["timeouts"]) <= 1, plant
    assert info["scheduler"]["plant"] and info["scheduler"]["controller"], info["scheduler"]
    for node in (plant, controller):  # the busiest status period's share of a core: the loop ran
        assert 0.0 < float(node["loop_thread_cpu_share_max"]) <= 1.05, node
    assert float(controller["latency_p50_us"]) < 10000.0, controller
    assert info["reference_off_trajectory_rad"] == 0.0  # the trajectory on the plant's run, to the bit
    # the per-period instrumentation (hydro_ros.looptime): one profile sample per published tick and
    # per command sent, each phase no longer than its period's total, the collector's pauses counted
    ticks = int(plant["tick_lateness_count"])
    assert int(plant["tick_total_count"]) == int(plant["tick_step_count"]) == int(plant["tick_publish_count"]) == ticks
    assert int(controller["answer_total_count"]) == int(controller["latency_count"]) == int(controller["updates"])
    assert int(controller["arrival_joint_states_count"]) >= int(controller["updates"]) > 0
    for node, prefix, phases in ((plant, "tick", ("step", "publish")),
                                 (controller, "answer", ("take", "update", "publish", "signals"))):
        for phase in phases:
            assert float(node[f"{prefix}_{phase}_max_us"]) <= float(node[f"{prefix}_total_max_us"]) + 1.0, node
        assert int(node["gc_pause_count"]) == sum(int(node[f"gc_collections_gen{g}"]) for g in range(3)), node
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["samples"] == info["samples_valid"] >= 0.5 * steps
    # no runaway: how well realtime tracks depends on the machine's load (benchmarks/bench_ros.py and
    # hydro-robustness measure it); a fresh-clone CI run saw joint 1 at 0.19 rad max for one moment,
    # the runaways of the faults issue reach 1-4 rad
    for joint in metrics["joints"]:
        assert np.isfinite(joint["rms"]) and joint["max_abs"] < 0.1, joint


def test_realtime_under_two_cpu_hogs_does_not_run_away(tmp_path: Path) -> None:
    """Two CPU-bound processes at the loop's niceness share the two cores with the realtime stack (its
    default set-up): late periods, but not lost ones. The overload rule does not trip (only a starved
    loop does), the arm ends running, and it does not run away (the runaways of the faults issue reached
    1-4 rad; an arm held while the reference moves on is 0.1 rad off within a second)."""
    import subprocess

    hogs = []
    try:
        for _ in range(2):
            hogs.append(subprocess.Popen(["nice", "-n", "-5", PYTHON, "-c", "while True: pass"],
                                         start_new_session=True, stderr=subprocess.DEVNULL))
        proc = hydro_stack(tmp_path, "--config", str(CONFIG), "--controller", "mrbfnn_rise", "--mode", "realtime",
                           "--duration", "6", "--quiet")
    finally:
        for hog in hogs:
            hog.kill()
        for hog in hogs:
            hog.wait()
    assert proc.returncode == 0, proc.stdout + proc.stderr
    info = json.loads((tmp_path / "run.json").read_text())
    plant = info["diagnostics"]["plant"]
    assert int(plant["periods"]) > 1000, plant  # the loop ran
    assert int(plant["overload_trips"]) == 0 and plant["safety_state"] == "running", plant
    # late is not lost: a command timeout needs 20 periods without a command, which two hogs at the loop's
    # niceness do cause: 0 in four of five 6 s runs, 11 in one (2026-12-24, load 2.7-4.2); a timeout
    # after 3 periods, the rule before, gave 16-99 in 20-30 s on a quiet machine
    assert int(plant["timeouts"]) <= 20, plant
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    for joint in metrics["joints"]:
        assert np.isfinite(joint["rms"]) and joint["max_abs"] < 0.1, joint


def test_a_failing_node_fails_the_run_with_its_message(tmp_path: Path) -> None:
    config = yaml.safe_load(CONFIG.read_text())
    config["plant"]["ros__parameters"]["hydraulics"]["bulk_modulus"] = -1.0
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(config))
    proc = hydro_stack(tmp_path / "out", "--config", str(bad), "--mode", "lockstep", "--duration", "1.0", "--quiet",
                       timeout=120.0)
    assert proc.returncode != 0
    assert "plant" in proc.stderr and "hydraulics.bulk_modulus" in proc.stderr, proc.stderr


def test_node_parameters_are_qualified_and_the_barriers_sized(tmp_path: Path) -> None:
    opts = stack.StackOptions(config=CONFIG, controller="pid", mode="realtime", duration=1.5)
    launches = {launch.name: launch for launch in stack.plan(opts)}
    assert list(launches) == ["plant", "trajectory", "controller"]
    cmd = launches["controller"].command(CONFIG)
    assert cmd[:3] == [sys.executable, "-m", "hydro_controller.controller_node"]
    assert cmd[3:6] == ["--ros-args", "--params-file", str(CONFIG)]
    assert "controller:controller_type:=\"pid\"" in cmd and "controller:use_sim_time:=false" in cmd
    plant = launches["plant"].params
    assert plant["start.joint_states_subscribers"] == 3  # controller, monitor, trajectory (realtime origin)
    assert plant["duration"] == 1.5 and plant["mode"] == "realtime"


def test_bag_adds_the_recorder_process(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    opts = stack.StackOptions(config=CONFIG, mode="lockstep", duration=1.0, bag=tmp_path / "bag")
    monkeypatch.setattr(launch_plan, "recorder_available", lambda: True)
    launches = {launch.name: launch for launch in stack.plan(opts)}
    recorder = launches["recorder"]
    assert recorder.module == "hydro_bag.recorder_node" and not recorder.params_file
    cmd = recorder.command(CONFIG)
    assert f"recorder:bag:={json.dumps(str(tmp_path / 'bag'))}" in cmd
    assert any(arg.startswith("recorder:topics:=[") and "joint_states" in arg for arg in cmd)
    assert launches["plant"].params["start.joint_states_subscribers"] == 3  # + the recorder
    assert launches["plant"].params["start.clock_subscribers"] == 3
    assert launches["trajectory"].params["start.reference_subscribers"] == 3
    assert launches["controller"].params["start.command_subscribers"] == 2  # the plant, the recorder
    monkeypatch.setattr(launch_plan, "recorder_available", lambda: False)
    with pytest.raises(StackError, match="--bag needs the recorder node"):
        stack.plan(opts)


@pytest.mark.skipif(not stack.recorder_available(), reason="hydro_bag.recorder_node is not installed")
def test_bag_records_every_message_of_a_lockstep_run(tmp_path: Path) -> None:
    proc = hydro_stack(tmp_path / "out", "--config", str(CONFIG), "--mode", "lockstep", "--duration", "0.5",
                       "--bag", str(tmp_path / "bag"), "--quiet")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    info = yaml.safe_load((tmp_path / "bag" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]}
    for topic in ("/joint_states", "/actuator_pressures", "/valve_command", "/controller/signals", "/clock"):
        assert counts[topic] == 500, counts  # the start barriers waited for the recorder: none missed
    # the reference: a top-up's points a message, a point for every sample
    assert counts["/reference"] < 500
    run = load_run(tmp_path / "bag")
    assert run.unpaired == 0 and np.array_equal(np.round(run.t * 1000.0), np.arange(500))


def test_lockstep_equals_hydro_sim_with_delay_servo_valves_and_noisy_sensors(tmp_path: Path) -> None:
    """The plant's truth beyond the ideal loop, all on: a delay of 1.7 periods (queued, switching
    inside a substep), second-order servo valves, noisy and quantised sensors. Lockstep equals
    hydro-sim to the last bit, measurement and truth; both score the truth. The controller
    compensates the delay and filters the readings (hydro_controller.compensation)."""
    config = yaml.safe_load(CONFIG.read_text())
    ctrl = config["controller"]["ros__parameters"]
    ctrl["timing"] = {"actuation_delay": 0.0017}
    ctrl["state_filter"] = {"position_noise": [1e-5] * 3, "velocity_noise": [1e-3] * 3, "pressure_noise": [5e4] * 3}
    plant = config["plant"]["ros__parameters"]
    plant["actuation"] = {"delay": 0.0017}
    plant["valve"] = {"time_constant": [0.0, 0.0, 0.0], "natural_frequency": [600.0, 400.0, 400.0],
                      "damping": [0.7, 0.5, 0.9]}
    plant["sensors"] = {"position_resolution": [2 * np.pi / 2**20] * 3, "position_noise": [1e-5] * 3,
                        "velocity_noise": [1e-3] * 3, "pressure_noise": [5e4] * 3, "seed": 11}
    path = tmp_path / "loop.yaml"
    path.write_text(yaml.safe_dump(config))
    duration = 1.5
    proc = hydro_stack(tmp_path / "out", "--config", str(path), "--mode", "lockstep", "--duration", str(duration),
                       "--quiet")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    sim = simulate(path, None, duration)
    series = np.load(tmp_path / "out" / "timeseries.npz")
    assert series["valid"].all()
    for key in ("position", "velocity", "effort", "measured_position", "measured_velocity", "reference"):
        assert np.array_equal(series[key], sim.series[key]), key
    assert not np.array_equal(series["position"], series["measured_position"])  # the truth, not the sensors
    ideal = simulate(CONFIG, None, duration)
    assert not np.array_equal(ideal.series["position"], sim.series["position"])  # the features act
    stack_metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert json.dumps(stack_metrics, sort_keys=True) == json.dumps(sim.metrics(), sort_keys=True)


@pytest.mark.skipif(not stack.recorder_available(), reason="hydro_bag.recorder_node is not installed")
def test_a_bag_of_a_noisy_run_is_scored_on_the_truth(tmp_path: Path) -> None:
    from hydro_analysis.bagseries import load_run

    config = yaml.safe_load(CONFIG.read_text())
    config["plant"]["ros__parameters"]["sensors"] = {"position_noise": [2e-5] * 3, "velocity_noise": [1e-3] * 3,
                                                     "seed": 3}
    path = tmp_path / "noisy.yaml"
    path.write_text(yaml.safe_dump(config))
    proc = hydro_stack(tmp_path / "out", "--config", str(path), "--mode", "lockstep", "--duration", "0.5",
                       "--bag", str(tmp_path / "bag"), "--quiet")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    info = yaml.safe_load((tmp_path / "bag" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]}
    assert counts["/valve_states"] == 500 and counts["/plant/true_joint_states"] == 500, counts
    run = load_run(tmp_path / "bag")
    sim = simulate(path, None, 0.5)
    assert np.array_equal(run.position, sim.series["position"])  # the truth is what is scored
    assert run.measured_position is not None
    assert np.array_equal(run.measured_position, sim.series["measured_position"])
    assert any("truth" in note for note in run.notes)


def test_lockstep_equals_hydro_sim_with_the_controller_on_valve_states(tmp_path: Path) -> None:
    """A controller that reads valve_states (valve compensation on the measured spool, integrals held
    on null valves) with 1 ms of delay and 5 ms valves: lockstep still equals hydro-sim to the bit."""
    config = yaml.safe_load(CONFIG.read_text())
    config["plant"]["ros__parameters"].update({"actuation": {"delay": 0.001},
                                               "valve": {"time_constant": [0.005, 0.005, 0.005]}})
    ctrl = config["controller"]["ros__parameters"]
    ctrl.update({"timing": {"actuation_delay": 0.001}, "valve_states": {"use": True},
                 "valve": {"time_constant": [0.0065, 0.0065, 0.0065]}})
    ctrl["acceleration"]["filter_time_constant"] = 0.001
    path = tmp_path / "loop.yaml"
    path.write_text(yaml.safe_dump(config))
    duration = 1.0
    proc = hydro_stack(tmp_path / "out", "--config", str(path), "--mode", "lockstep", "--duration", str(duration),
                       "--quiet")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    sim = simulate(path, None, duration)
    series = np.load(tmp_path / "out" / "timeseries.npz")
    assert series["valid"].all()
    for key in ("position", "velocity", "reference"):
        assert np.array_equal(series[key], sim.series[key]), key
    blind = simulate(path, None, duration, overrides={"controller": {"valve_states.use": False}})
    assert not np.array_equal(blind.series["position"], sim.series["position"])  # the valve states are used


def test_in_process_realtime_runs_the_loop_first_and_restores_the_scheduling(tmp_path: Path,
                                                                            monkeypatch: pytest.MonkeyPatch) -> None:
    """In one process the loop gets the loop's niceness (and its session group's, where allowed)
    for the run; afterwards both are as before, and the run's own counters are consistent."""
    domain = ros_domain()
    taint(domain)  # the nodes run in this process
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
    niceness, group = os.getpriority(os.PRIO_PROCESS, 0), stack.autogroup_niceness()
    seen: list[int] = []
    make_nodes = stack.StackRun._make_nodes

    def spy(self: Any, context: Any) -> Any:
        seen.append(os.getpriority(os.PRIO_PROCESS, 0))
        return make_nodes(self, context)

    monkeypatch.setattr(stack.StackRun, "_make_nodes", spy)
    result = stack.run_stack(stack.StackOptions(config=CONFIG, controller="pid", mode="realtime", duration=1.0,
                                                in_process=True, progress=False))
    assert os.getpriority(os.PRIO_PROCESS, 0) == niceness and stack.autogroup_niceness() == group
    if os.geteuid() == 0:  # allowed to lower its niceness (an unprivileged run keeps its own)
        assert seen == [stack.REALTIME_NICE["plant"]]
    plant = result.run["diagnostics"]["plant"]
    assert plant["state"] == "finished" and int(plant["tick_total_count"]) == int(plant["tick_lateness_count"]) > 0


def test_a_monitor_that_fell_behind_is_reported() -> None:
    """Under two CPU hogs a monitor at niceness +5 once took 10,700 of the 13,404 samples the plant
    published; the run said so only in run.json's samples_received."""
    run = {"measured": True, "samples_received": 10700, "samples_published": 13404}
    warning = stack.monitor_loss_warning(run)
    assert warning is not None and "10700 of the 13404" in warning
    assert stack.monitor_loss_warning({**run, "samples_received": 13404}) is None
    assert stack.monitor_loss_warning({**run, "samples_published": None}) is None  # the plant's status missed
    assert stack.monitor_loss_warning({**run, "measured": False}) is None  # the plant's host measures


def test_a_shifted_reference_is_scored_against_the_plants_trajectory(capsys: pytest.CaptureFixture[str]) -> None:
    """A reference that followed another time origin (here 5 s ahead) is what the arm tracked; the run
    scores it against the trajectory at the plant's time instead, says by how much it was off, and
    keeps what was received. One on the trajectory changes nothing."""
    run = stack.StackRun(stack.StackOptions(config=CONFIG, mode="lockstep", duration=1.0, progress=False))
    t = np.arange(1000) * 1e-3
    own = run.trajectory.samples(t)
    have = np.ones(1000, dtype=bool)
    series = {"reference": own[0].copy(), "reference_velocity": own[1].copy(), "reference_acceleration": own[2].copy()}
    assert run._score_on_the_trajectory(t, series, have) == 0.0
    assert np.array_equal(series["reference"], own[0]) and "received_reference" not in series
    ahead = run.trajectory.samples(t + 5.0)
    shifted = {"reference": ahead[0].copy(), "reference_velocity": ahead[1].copy(),
               "reference_acceleration": ahead[2].copy()}
    off = run._score_on_the_trajectory(t, shifted, have)
    assert off == pytest.approx(np.abs(ahead[0] - own[0]).max()) and off > 0.1
    assert np.array_equal(shifted["reference"], own[0]) and np.array_equal(shifted["received_reference"], ahead[0])
    assert "off the trajectory at the plant's time" in capsys.readouterr().err


@pytest.mark.parametrize(("mode", "bag", "expected"), [
    # joint_states, actuator_pressures, clock, reference, valve_command, signals
    ("lockstep", False, (2, 1, 2, 2, 1, 0)),
    ("lockstep", True, (3, 2, 3, 3, 2, 1)),
    ("realtime", False, (3, 1, 0, 0, 1, 0)),
    ("realtime", True, (4, 2, 0, 3, 2, 1)),
])
def test_start_barriers_come_from_the_declared_readers(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, mode: str,
                                                       bag: bool, expected: tuple[int, ...]) -> None:
    """Each barrier counts the subscriptions hydro_ros.topics.STACK_READERS declares for the run: the
    monitor and the controller always, the trajectory on joint_states in realtime (its time origin),
    /clock only in lockstep, reference in realtime only for a volatile recorder, the recorder on all."""
    monkeypatch.setattr(launch_plan, "recorder_available", lambda: True)
    opts = stack.StackOptions(config=CONFIG, mode=mode, duration=1.0, bag=tmp_path / "bag" if bag else None)
    launches = {launch.name: launch.params for launch in stack.plan(opts)}
    plant, trajectory, controller = launches["plant"], launches["trajectory"], launches["controller"]
    got = (plant["start.joint_states_subscribers"], plant["start.actuator_pressures_subscribers"],
           plant["start.clock_subscribers"], trajectory["start.reference_subscribers"],
           controller["start.command_subscribers"], controller["start.signals_subscribers"])
    assert got == expected, (mode, bag, got)
