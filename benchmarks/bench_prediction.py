"""The controller's update with the delay prediction (printed, not asserted).

Run: ``.venv/bin/python benchmarks/bench_prediction.py [--updates 3000] [--age 0.0008] [--rounds 3]``.

C1 from ``config/wrist_3dof.yaml`` on the paper trajectory, one update per 1 ms sample, in this
process: without prediction (the nominal default, ``timing.actuation_delay`` 0), and with
``timing.delay_source: measured`` at a sample age of ``--age`` seconds, its nominal model
integrated by the compiled period (:mod:`hydro_model.period`, what the controller node runs) and
by the pinocchio stages from Python (the fallback for a URDF that is not a serial chain). The three
alternate in each round; the median per update [us] of the rounds and the ratios measured in the
same run are printed, with the largest difference between the two predictions' commands.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np

from hydro_common.params_file import node_params, read_params_file
from hydro_common.signals import Measurement
from hydro_controller.factory import make_controller
from hydro_model.trajectories import trajectory_from_params

CONFIG = Path(__file__).resolve().parents[1] / "config" / "wrist_3dof.yaml"


def _law(variant: str) -> Any:
    values = node_params(read_params_file(CONFIG), "controller")
    if variant != "nominal":  # as the node on the wall clock has it, with the same y_ddot estimate
        values["timing.delay_source"] = "measured"
        values["acceleration.realtime_source"] = values.get("acceleration.source", "differentiated")
    law = make_controller(values, wall_time=variant != "nominal")
    if variant == "python":
        law.predictor._compiled = None
    return law


def _run(variant: str, updates: int, age: float) -> tuple[float, np.ndarray]:
    """Microseconds per update over ``updates`` (after 200 not timed), and the commands."""
    cfg = read_params_file(CONFIG)
    trajectory = trajectory_from_params(node_params(cfg, "trajectory"), 3)
    law = _law(variant)
    n = 3
    samples = []
    for k in range(200 + updates):
        r = trajectory.sample(k * 1e-3)
        samples.append((k * 1e-3, Measurement(r.position.copy(), r.velocity.copy(), np.zeros(n),
                                              np.full(n, 8e6), np.full(n, 5e6), None), r))
    commands = np.empty((updates, n))
    start = 0.0
    for i, (t, state, ref) in enumerate(samples):
        if i == 200:
            start = time.perf_counter()
        if variant != "nominal":
            law.set_sample_age(age)
        u = law.update(t, state, ref)
        if i >= 200:
            commands[i - 200] = u
    return (time.perf_counter() - start) / updates * 1e6, commands


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--updates", type=int, default=3000)
    parser.add_argument("--age", type=float, default=0.0008, help="sample age when the command goes out [s]")
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f}")
    times: dict[str, list[float]] = {"nominal": [], "compiled": [], "python": []}
    commands: dict[str, np.ndarray] = {}
    for _ in range(args.rounds):
        for variant in times:
            us, commands[variant] = _run(variant, args.updates, args.age)
            times[variant].append(us)
    med = {v: statistics.median(t) for v, t in times.items()}
    for variant, us in med.items():
        print(f"{variant:9s} {us:7.1f} us per update (rounds: {', '.join(f'{t:.1f}' for t in times[variant])})")
    print(f"prediction, python / compiled: {med['python'] / med['compiled']:.2f}x; "
          f"compiled / no prediction: {med['compiled'] / med['nominal']:.2f}x")
    gap = np.max(np.abs(commands["compiled"] - commands["python"]))
    print(f"commands, compiled against python: max |difference| {gap:.3g}")


if __name__ == "__main__":
    main()
