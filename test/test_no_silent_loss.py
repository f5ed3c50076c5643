"""No silent loss (issue 8, item 5): a loaded lockstep bag holds every message, a bag with gaps is warned
about, a recorder that lost messages fails the run."""

from __future__ import annotations

import io
import json
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import yaml

from bag_helpers import contract_messages
from conftest import PAPER_CONFIG
from hydro_analysis.bagseries import load_run
from hydro_analysis.report import report, sample_gaps
from hydro_analysis.sim import simulate
from hydro_bag.recorder import BagRecorder, default_typestore
from hydro_bringup import stack
from hydro_bringup.monitor_intake import NodeStatuses
from hydro_common.errors import StackError
from ros_helpers import PYTHON, ros_domain, ros_env, run


def test_sample_gaps() -> None:
    t = np.arange(100) * 1e-3
    assert sample_gaps(t) is None
    holes = np.delete(t, [10, 11, 12, 50])
    text = sample_gaps(holes)
    assert text is not None and text.startswith("4 samples missing in 2 gaps (of 100; the largest 0.004 s")


def test_report_warns_on_a_bag_with_gaps(tmp_path: Path) -> None:
    run = simulate(PAPER_CONFIG, "pid", 0.3)
    lost = {stamp * 1_000_000 for stamp in (40, 41, 42, 200)}  # joint_states samples a recorder lost
    store = default_typestore()
    with BagRecorder(tmp_path / "bag", flush_interval=None) as rec:
        for ns, topic, msgtype, msg in contract_messages(run, 1_000_000, "pid", slice(None)):
            if topic == "/joint_states" and ns in lost:
                continue
            if not rec.has_topic(topic):
                rec.add_topic(topic, msgtype)
            rec.write(topic, ns, store.serialize_cdr(msg, msgtype))
    log = io.StringIO()
    report([tmp_path / "bag"], tmp_path / "out", figures=False, log=log)
    assert "warning" in log.getvalue() and "4 samples missing in 2 gaps (of 300" in log.getvalue(), log.getvalue()


def test_a_recorder_that_stops_short_fails_the_run_naming_the_loss(tmp_path: Path) -> None:
    run = stack.StackRun(stack.StackOptions(config=PAPER_CONFIG, duration=1.0, bag=tmp_path / "bag",
                                            stall_timeout=0.3))
    monitor = SimpleNamespace(lockstep=True, have_state=np.ones(1000, dtype=bool),
                              statuses=NodeStatuses(values={"plant": {"samples": "1000"}}),
                              recorded={"/joint_states": 1000, "/actuator_pressures": 990, "/clock": 1000})
    with pytest.raises(StackError, match=r"recorder lost messages: 10 of 1000 actuator_pressures are not in the bag"):
        run._wait_for_recorder(lambda _t: None, monitor, [], [])  # type: ignore[arg-type]
    monitor.recorded["/actuator_pressures"] = 1000
    run._wait_for_recorder(lambda _t: None, monitor, [], [])  # type: ignore[arg-type]  # all there: returns


def test_a_lockstep_bag_under_two_cpu_hogs_holds_every_sample(tmp_path: Path) -> None:
    """Lockstep's backpressure (reliable keep-all writers, hydro_ros.node.keep_all): a 5 s run with two
    CPU-bound processes running loses nothing, in the bag nor in hydro-stack's monitor (before it, on
    main: the recorder got 4,737 of 5,000 samples, or the monitor 2,555 and the run stalled)."""
    hydro_stack = Path(sys.executable).parent / "hydro-stack"
    cmd = [str(hydro_stack)] if hydro_stack.exists() else [PYTHON, "-m", "hydro_bringup.stack"]
    hogs = [subprocess.Popen([PYTHON, "-c", "while True: pass"], start_new_session=True) for _ in range(2)]
    try:
        proc = run([*cmd, "--config", str(PAPER_CONFIG), "--mode", "lockstep", "--duration", "5", "--quiet",
                    "--out", str(tmp_path / "out"), "--bag", str(tmp_path / "bag")], ros_env(ros_domain()), 900.0)
    finally:
        for hog in hogs:
            hog.kill()
        for hog in hogs:
            hog.wait()
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    info = yaml.safe_load((tmp_path / "bag" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]}
    for topic in ("/joint_states", "/actuator_pressures", "/valve_states", "/valve_command", "/controller/signals",
                  "/clock"):
        assert counts[topic] == 5000, counts
    run_in_bag = load_run(tmp_path / "bag")  # the reference: several points a message, one for every sample
    assert run_in_bag.unpaired == 0 and run_in_bag.t.size == 5000, (run_in_bag.unpaired, run_in_bag.t.size)
    run_info = json.loads((tmp_path / "out" / "run.json").read_text())
    assert run_info["samples_received"] == 5000 and run_info["references_received"] == 5000, run_info
