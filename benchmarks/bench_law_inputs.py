"""``law.control()`` with its packed inputs against the 46 positional arguments it took before.

Run: ``.venv/bin/python benchmarks/bench_law_inputs.py [--updates 4000]`` (needs git: the old code is
read from the repository's history).

The old law (``hydro_controller/law.py`` at commit ``LEGACY_COMMIT``, the last with the positional
signature) is written to a temporary directory with ``git show`` and imported from there. One closed
loop (3-joint wrist, C1) runs with the current controller; at every period the inputs its update
hands to ``law.control`` are taken, and both kernels are called on them, each on its own copy of the
integrals and weights (equal at the start, so they stay equal), alternately first, timed from the
call site: the new one with its tuple built as ``BacksteppingController.update`` builds it, together
with ``law.tau_ref_rate`` (the product of the RNEA derivatives the old call did inside), the old one
with its 46 arguments. What the rest of the update costs is the same for both and is
left out (it has changed since, for issue 11). Printed: the median time of each call [us], their
ratio, whether the two commands agree bit for bit over the run, and the median whole update [us]
against the same with the old call's time in place of the new one's (target: within 10 %).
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
from hydro_controller import backstepping, law
from hydro_controller.factory import make_controller
from hydro_model.trajectories import trajectory_from_params
from hydro_plant.plant import HydraulicManipulatorPlant, measure

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "wrist_3dof.yaml"
#: The last commit whose ``law.control()`` took 46 positional arguments.
LEGACY_COMMIT = "56ebb2d"


def import_legacy_law(tmp: Path) -> Any:
    """The old ``law`` module, from ``LEGACY_COMMIT``."""
    path = "src/hydro_controller/hydro_controller/law.py"
    text = subprocess.run(["git", "-C", str(ROOT), "show", f"{LEGACY_COMMIT}:{path}"], check=True,
                          capture_output=True, text=True).stdout
    (tmp / "legacy_law.py").write_text(text)
    sys.path.insert(0, str(tmp))
    return importlib.import_module("legacy_law")


def run(updates: int, legacy: Any) -> tuple[float, float, float, bool]:
    sections = read_params_file(CONFIG)
    plant = HydraulicManipulatorPlant(node_params(sections, "plant"))
    # without the anti-windup: the legacy law this benchmark compares against has none
    controller: Any = make_controller({**node_params(sections, "controller"), "anti_windup": False}, "mrbfnn_rise")
    trajectory = trajectory_from_params(node_params(sections, "trajectory"), plant.n)
    captured: list[tuple[Any, ...]] = []
    rates: list[tuple[Any, ...]] = []
    real, real_rate = backstepping.control, backstepping.tau_ref_rate

    def spy(*args: Any) -> Any:
        captured.append(args)
        return real(*args)

    def spy_rate(*args: Any) -> Any:
        rates.append(args)
        return real_rate(*args)

    backstepping.control = spy  # the update looks the kernels up in its module
    backstepping.tau_ref_rate = spy_rate
    w1, w2 = controller.w1, controller.w2
    new_state = [controller.integrals.copy(), w1.W.copy(), w2.W.copy(), controller.signal_array.copy()]
    old_state = [a.copy() for a in new_state]
    dt = plant.control_period
    t_update: list[int] = []
    t_new: list[int] = []
    t_old: list[int] = []
    same = True
    try:
        for k in range(updates):
            t = k * dt
            meas, ref = measure(plant), trajectory.sample(t)
            t0 = time.perf_counter_ns()
            u = controller.update(t, meas, ref)
            t_update.append(time.perf_counter_ns() - t0)
            vectors, g, hyd, scal, net1, net2, use_nn, use_rise, _, _ = captured.pop()
            q, v, p1, p2, xs, S, dS, y_ddot, z1, z2, z2_dot, tau, _ = vectors
            rate_args = rates.pop()
            dq, dv, M = rate_args[:3]
            x1d_ddot, x1d_jerk = ref.acceleration, ref.jerk
            z1_dot = v - ref.velocity  # as law.errors
            A1, A2, V01, V02, kt, Ct = hyd
            ps, pr, beta, step, inv1, inv2 = (float(x) for x in scal[:6])  # (7th: anti_windup, off here)
            n1 = (net1[0], net1[1], new_state[1], net1[3])
            n2 = (net2[0], net2[1], new_state[2], net2[3])
            outputs = {}
            for which in ((0, 1) if k % 2 == 0 else (1, 0)):
                if which == 0:
                    i_new, s_new = new_state[0], new_state[3]
                    t0 = time.perf_counter_ns()
                    tau_dot = law.tau_ref_rate(*rate_args)
                    un, _ = law.control((q, v, p1, p2, xs, S, dS, y_ddot, z1, z2, z2_dot, tau, tau_dot), g,
                                        hyd, scal, n1, n2, use_nn, use_rise, i_new, s_new)
                    t_new.append(time.perf_counter_ns() - t0)
                    outputs["new"] = un
                else:
                    W1o, W2o, i_old, s_old = old_state[1], old_state[2], old_state[0], old_state[3]
                    t0 = time.perf_counter_ns()
                    uo, _ = legacy.control(q, v, p1, p2, xs, S, dS, y_ddot, z1, z1_dot, z2, x1d_ddot, x1d_jerk, tau,
                                           dq, dv, M, g, A1, A2, V01, V02, kt, ps, pr, beta, Ct, use_nn, use_rise,
                                           step, net1[0], net1[1], inv1, W1o, w1.gamma, w1.bound, w1.rate_bound,
                                           net2[0], net2[1], inv2, W2o, w2.gamma, w2.bound, w2.rate_bound,
                                           i_old, s_old)
                    t_old.append(time.perf_counter_ns() - t0)
                    outputs["old"] = uo
            same = same and bool(np.array_equal(outputs["new"], outputs["old"]))
            plant.step(u)
    finally:
        backstepping.control, backstepping.tau_ref_rate = real, real_rate
    skip = min(200, updates // 10)
    return (statistics.median(t_update[skip:]) / 1e3, statistics.median(t_new[skip:]) / 1e3,
            statistics.median(t_old[skip:]) / 1e3, same)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--updates", type=int, default=4000, help="control periods (default 4000)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        legacy = import_legacy_law(Path(tmp))
        update_us, new_us, old_us, same = run(args.updates, legacy)
    print("== law.control() in the C1 update (3 joints), median per call: packed inputs against the 46 "
          "positional arguments")
    print(f"  packed inputs       {new_us:7.2f} us")
    print(f"  positional (before) {old_us:7.2f} us   (law.py at {LEGACY_COMMIT})")
    print(f"  ratio {new_us / old_us:5.3f}; commands equal bit for bit: {same}")
    before = update_us - new_us + old_us
    print(f"  whole C1 update {update_us:7.2f} us; with the old call it takes {before:7.2f} us: "
          f"{update_us / before:5.3f} (target <= 1.10)")


if __name__ == "__main__":
    main()
