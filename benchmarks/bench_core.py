"""Core benchmarks (printed, not asserted): in-process speed and one controller update.

Run: ``make bench`` or ``.venv/bin/python benchmarks/bench_core.py [--duration 10]``.

1. The paper scenario in-process (plant + trajectory + controller, 1 kHz): simulated seconds per
   wall second, against the target of 20x real time; and the scipy reference solve (Radau,
   rtol 1e-10) of the same run's command sequence, as a ratio measured in the same process.
2. One controller update (C1): median over many updates, for 3 joints (the wrist) and 6 and 12
   joints (generated chains), against the 100 us target.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

from hydro_analysis.sim import simulate
from hydro_common.params_file import node_params, read_params_file
from hydro_controller.factory import make_controller
from hydro_model.examples import serial_chain_sections, serial_chain_urdf
from hydro_model.trajectories import trajectory_from_params
from hydro_plant.plant import HydraulicManipulatorPlant, measure

CONFIG = Path(__file__).resolve().parents[1] / "config" / "wrist_3dof.yaml"


def bench_in_process(duration: float, reference_seconds: float) -> None:
    sections = read_params_file(CONFIG)
    simulate(sections, "mrbfnn_rise", 0.05)  # compile and warm up
    print(f"== paper scenario in-process, {duration:g} s simulated at 1 kHz (target: >= 20x real time)")
    runs = {}
    for kind in ("mrbfnn_rise", "feedback_linearization", "pid"):
        wall = time.perf_counter()
        runs[kind] = simulate(sections, kind, duration)
        wall = time.perf_counter() - wall
        print(f"  {kind:24s} {duration / wall:6.2f}x real time  ({wall:.2f} s wall)")
    plant = HydraulicManipulatorPlant(node_params(sections, "plant"))
    dt = plant.control_period
    steps = round(reference_seconds / dt)
    commands = runs["mrbfnn_rise"].series["command"][:steps]
    x = plant.x.copy()
    wall = time.perf_counter()
    for k, u in enumerate(commands):
        sol = solve_ivp(lambda t, x, u=u: plant.derivative(t, x, u), (k * dt, (k + 1) * dt), x, method="Radau",
                        rtol=1e-10, atol=1e-10)
        x = sol.y[:, -1]
    ref_wall = time.perf_counter() - wall
    fixed_wall = time.perf_counter()
    plant.reset()
    for u in commands:
        plant.step(u)
    fixed_wall = time.perf_counter() - fixed_wall
    print(f"  plant alone, same {reference_seconds:g} s of commands: fixed-step RK4 "
          f"{reference_seconds / fixed_wall:7.2f}x real time, scipy Radau rtol 1e-10 "
          f"{reference_seconds / ref_wall:7.3f}x real time; fixed step is {ref_wall / fixed_wall:.0f}x faster")


def bench_update(n: int, sections: dict, updates: int = 3000) -> float:
    plant = HydraulicManipulatorPlant(node_params(sections, "plant"))
    controller = make_controller(node_params(sections, "controller"), "mrbfnn_rise")
    trajectory = trajectory_from_params(node_params(sections, "trajectory"), n)
    dt = plant.control_period
    samples = []
    for k in range(updates):
        t = k * dt
        meas, ref = measure(plant), trajectory.sample(t)
        t0 = time.perf_counter_ns()
        u = controller.update(t, meas, ref)
        samples.append(time.perf_counter_ns() - t0)
        plant.step(u)
    if not np.all(np.isfinite(plant.x)):
        raise RuntimeError(f"the {n}-joint closed loop diverged: the timing would be meaningless")
    return statistics.median(samples[100:]) / 1e3


def bench_updates() -> None:
    print("== one C1 controller update, median (target: <= 100 us for 3 joints)")
    sections = read_params_file(CONFIG)
    print(f"  {3:2d} joints (wrist)   {bench_update(3, sections):7.1f} us")
    with tempfile.TemporaryDirectory() as tmp:
        for n in (6, 12):
            urdf = Path(tmp) / f"chain{n}.urdf"
            urdf.write_text(serial_chain_urdf(n))
            chain = serial_chain_sections(n, urdf, sections, displacement_scale=n / 6)
            chain["plant"]["disturbance.enabled"] = False
            print(f"  {n:2d} joints (chain)   {bench_update(n, chain):7.1f} us")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=10.0, help="simulated seconds per run (default 10)")
    parser.add_argument("--reference-seconds", type=float, default=0.5,
                        help="seconds of the run solved with scipy for the ratio (default 0.5)")
    args = parser.parse_args()
    print(f"(load {_load()})")
    bench_in_process(args.duration, args.reference_seconds)
    bench_updates()
    print(f"(load {_load()})")


def _load() -> str:
    """The machine's load average (1, 5, 15 min): timings on a shared machine grow with it."""
    path = Path("/proc/loadavg")
    return " ".join(path.read_text().split()[:3]) if path.exists() else "n/a"


if __name__ == "__main__":
    main()
