"""Robustness benchmark (issue 11): every robustness row with the compensation on and off, the valve
command's content above 50 Hz with and without sensor noise, and what the compensation costs per update.

    .venv/bin/python benchmarks/bench_robustness.py --duration 10 [--realtime]

Prints; asserts nothing. The rows are ``hydro-robustness``'s (hydro_analysis.robustness).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from hydro_analysis import robustness
from hydro_common.params_file import node_params, read_params_file
from hydro_controller.factory import make_controller
from hydro_model.trajectories import trajectory_from_params
from hydro_plant.plant import HydraulicManipulatorPlant, measure

CONFIG = Path(__file__).resolve().parents[1] / "config" / "wrist_3dof.yaml"


def update_cost(controller: dict[str, object], updates: int) -> float:
    """Median wall time of one C1 update [us] on the paper scenario's first ``updates`` samples."""
    sections = read_params_file(CONFIG)
    plant = HydraulicManipulatorPlant(node_params(sections, "plant"))
    traj = trajectory_from_params(node_params(sections, "trajectory"), plant.n)
    law = make_controller({**node_params(sections, "controller"), **controller}, "mrbfnn_rise")
    times = []
    for k in range(updates):
        t = k * plant.control_period
        meas, ref = measure(plant), traj.sample(t)
        t0 = time.perf_counter()
        u = law.update(t, meas, ref)
        times.append(time.perf_counter() - t0)
        plant.step(u)
    return float(np.median(times[updates // 10:])) * 1e6


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=10.0, help="simulated seconds per run (default 10)")
    parser.add_argument("--updates", type=int, default=2000, help="updates timed per variant (default 2000)")
    parser.add_argument("--realtime", action="store_true", help="include the realtime row (hydro-stack)")
    parser.add_argument("--out", type=Path, default=Path("out/bench_robustness"))
    args = parser.parse_args()
    with open("/proc/loadavg") as f:
        print(f"load average: {f.read().split()[:3]}")
    base = update_cost({}, args.updates)
    print("C1 update cost, median [us] (ratio to no compensation, same run):")
    print(f"  no compensation            {base:8.1f}")
    for label, ctrl in (("delay 1 ms", {"timing.actuation_delay": 0.001}),
                        ("delay 2 ms", {"timing.actuation_delay": 0.002}),
                        ("valve 5 ms", robustness.valve_compensation(0.0065, 3))):
        cost = update_cost(ctrl, args.updates)
        print(f"  {label:26s} {cost:8.1f}  ({cost / base:.2f}x)")
    argv = ["--config", str(CONFIG), "--duration", str(args.duration), "--out", str(args.out), "--uncompensated"]
    if not args.realtime:
        argv.append("--no-realtime")
    return robustness.main(argv)


if __name__ == "__main__":
    sys.exit(main())
