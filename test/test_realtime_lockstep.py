"""Issue 11, realtime against lockstep: the paper scenario with the three nodes as separate
processes and the default scheduler (``hydro-stack --mode realtime``). C1's RMS error after start-up
on joints 2 and 3 is within 3x of a lockstep run whose ``actuation.delay`` is the realtime run's
measured median latency (the plant's ``command_arrival_p50_us``: from a sample to its command
acting at the plant). The lockstep run is ``hydro-sim`` with that delay, which equals
``hydro-stack --mode lockstep`` to the last bit (test_ros_stack.py).

It runs in every suite with a margin of 5x, which a quiet CI machine holds and the failure it
guards against does not (the loop oscillating between the valve stops: 50-100x). The 3x of the
criterion applies with ``HYDRO_REALTIME_CRITERIA=1``: on the 2-core VM this was written on, quiet,
joint 2 is at 2.0-2.7x and joint 3 at 1.05x (docs/realtime.md, Status). A plant that tripped its
overload hold fails the test: a quiet machine never trips it.

The realtime run has the paper config's own settings: on the wall clock the controller measures
each command's delay and estimates ``y_ddot`` from its nominal model (``timing.delay_source``,
``acceleration.realtime_source``); the lockstep run compensates its delay as a nominal one
(``timing.actuation_delay`` = the latency). The plant's short safe holds (a command timeout) are
part of the loop a machine has and stay in; only a run whose plant tripped its overload hold (the
arm held for good) fails. Joint 1 is left out, as the issue asks.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import numpy as np

from hydro_analysis.metrics import STARTUP_END_S
from hydro_analysis.robustness import median_arrival
from hydro_analysis.sim import simulate
from ros_helpers import CONFIG, PYTHON, ros_domain, ros_env, run

HYDRO_STACK = Path(sys.executable).parent / "hydro-stack"
#: 3 s after the start-up ramp (over by 7 s), with the velocity reversal at 3 pi s
DURATION = STARTUP_END_S + 3.0


#: RMS after start-up, realtime over lockstep at its median latency, on joints 2 and 3: the criterion
#: (``HYDRO_REALTIME_CRITERIA=1``), and the margin of every suite.
CRITERION, MARGIN = 3.0, 5.0


def test_realtime_tracks_close_to_lockstep_at_its_median_latency(tmp_path: Path) -> None:
    bound = CRITERION if os.environ.get("HYDRO_REALTIME_CRITERIA") == "1" else MARGIN
    path = CONFIG
    out = tmp_path / "realtime"
    cmd = [str(HYDRO_STACK)] if HYDRO_STACK.exists() else [PYTHON, "-m", "hydro_bringup.stack"]
    proc = run([*cmd, "--config", str(path), "--controller", "mrbfnn_rise", "--mode", "realtime", "--duration",
                str(DURATION), "--out", str(out), "--quiet"], ros_env(ros_domain()), 240.0)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    info = json.loads((out / "run.json").read_text())
    plant = info["diagnostics"]["plant"]
    assert plant["mode"] == "realtime" and plant["state"] == "finished", plant
    assert "overload" not in str(plant.get("safe_holds", "")), plant  # the arm held for good: no tracking
    latency = median_arrival(info)
    assert 0.0 < latency < 0.01, latency  # a command per sample, answered within a few periods
    realtime = np.array([j["rms_after_startup"] for j in json.loads((out / "metrics.json").read_text())["joints"]])
    lockstep = simulate(path, "mrbfnn_rise", DURATION, overrides={"plant": {"actuation.delay": latency},
                                                                  "controller": {"timing.actuation_delay": latency}})
    reference = np.array([j["rms_after_startup"] for j in lockstep.metrics()["joints"]])
    assert np.all(np.isfinite(realtime)), realtime
    print(f"realtime {realtime * 1e3} mrad, lockstep at {latency * 1e6:.0f} us {reference * 1e3} mrad, "
          f"{plant['timeouts']} command timeouts, on time {plant['on_time_share']}")
    assert np.all(realtime[1:] <= bound * reference[1:]), (realtime, reference, latency, plant["on_time_share"])
