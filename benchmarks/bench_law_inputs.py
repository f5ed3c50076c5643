"""C1 update with ``law.control()``'s structured inputs against the 46 positional arguments it took before.

Run: ``.venv/bin/python benchmarks/bench_law_inputs.py [--updates 4000]`` (needs git: the old code is
read from the repository's history).

The old law (``hydro_controller/law.py`` and ``backstepping.py`` at commit ``LEGACY_COMMIT``, the last
with the positional signature) is written to a temporary directory with ``git show`` and imported from
there. Both controllers are built from the same parameters and, at every period of one closed loop
(3-joint wrist, C1), update on the same measurement and reference, alternately first; the plant is
driven by the current controller. Printed: the median update time of each [us], their ratio (target:
within 10 %), and whether the two commands agree bit for bit over the run.
"""

from __future__ import annotations

import argparse
import importlib
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from hydro_common.params_file import node_params, read_params_file
from hydro_controller.factory import BACKSTEPPING_VARIANTS, make_controller
from hydro_model.trajectories import trajectory_from_params
from hydro_plant.plant import HydraulicManipulatorPlant, measure

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "wrist_3dof.yaml"
#: The last commit whose ``law.control()`` took 46 positional arguments.
LEGACY_COMMIT = "56ebb2d"
LEGACY_FILES = {"legacy_law": "src/hydro_controller/hydro_controller/law.py",
                "legacy_backstepping": "src/hydro_controller/hydro_controller/backstepping.py"}


def import_legacy(tmp: Path) -> Any:
    """The old ``backstepping`` module, importing the old ``law`` (both from ``LEGACY_COMMIT``)."""
    for name, path in LEGACY_FILES.items():
        text = subprocess.run(["git", "-C", str(ROOT), "show", f"{LEGACY_COMMIT}:{path}"], check=True,
                              capture_output=True, text=True).stdout
        text = text.replace("from hydro_controller.law import", "from legacy_law import")
        (tmp / f"{name}.py").write_text(text)
    sys.path.insert(0, str(tmp))
    return importlib.import_module("legacy_backstepping")


def run(updates: int, legacy_module: Any) -> tuple[float, float, bool]:
    sections = read_params_file(CONFIG)
    plant = HydraulicManipulatorPlant(node_params(sections, "plant"))
    values = node_params(sections, "controller")
    current = make_controller(values, "mrbfnn_rise")
    use_nn, use_rise = BACKSTEPPING_VARIANTS["mrbfnn_rise"]
    c: Any = current
    legacy = legacy_module.BacksteppingController("mrbfnn_rise", c._nn_params, c.rb, c.hyd, c.dt, use_nn, use_rise)
    trajectory = trajectory_from_params(node_params(sections, "trajectory"), plant.n)
    dt = plant.control_period
    t_new: list[int] = []
    t_old: list[int] = []
    same = True
    for k in range(updates):
        t = k * dt
        meas, ref = measure(plant), trajectory.sample(t)
        order = [(current, t_new), (legacy, t_old)]
        if k % 2:
            order.reverse()
        out = {}
        for ctrl, samples in order:
            t0 = time.perf_counter_ns()
            out[id(ctrl)] = ctrl.update(t, meas, ref)
            samples.append(time.perf_counter_ns() - t0)
        u = out[id(current)]
        same = same and bool(np.array_equal(u, out[id(legacy)]))
        plant.step(u)
    skip = min(200, updates // 10)
    return statistics.median(t_new[skip:]) / 1e3, statistics.median(t_old[skip:]) / 1e3, same


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--updates", type=int, default=4000, help="control periods (default 4000)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        legacy = import_legacy(Path(tmp))
        new_us, old_us, same = run(args.updates, legacy)
    print("== one C1 update (3 joints), median: structured law.control() against the 46 positional arguments")
    print(f"  structured inputs   {new_us:7.2f} us")
    print(f"  positional (before) {old_us:7.2f} us   (hydro_controller at {LEGACY_COMMIT})")
    print(f"  ratio {new_us / old_us:5.3f} (target <= 1.10); commands equal bit for bit: {same}")


if __name__ == "__main__":
    main()
