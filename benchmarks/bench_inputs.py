"""What the input defences cost the loop (issue 8, items 4 and 5): printed, not asserted.

``hydro-stack --mode lockstep`` (three node processes) steps per wall second, interleaved A, B, B,
A... rounds so the load falls on both alike, and the B/A ratio of the rounds' medians:

- ``profiles``: A = rmw_fastrtps's reader memory (``PREALLOCATED_WITH_REALLOC``, the buffers
  kept), B = the hydro profiles (``DYNAMIC``: a buffer per received sample, freed once taken;
  hydro_ros.middleware).

- ``keep_all``: A = the lockstep nodes' writers keep-last as in realtime (``lockstep_keep_all:=false``),
  B = keep-all, lockstep's backpressure (hydro_ros.node.keep_all; the monitor reads keep-all either way).

And ``guard``: what the law's state guard (hydro_controller.base.RejectedUpdateError: copies of the
state before each update, one check of the state and the command after it) costs an update of C1,
both timed in the same run (median of 3000 updates near rest, us), and their ratio.

Usage: ``python benchmarks/bench_inputs.py [--rounds 4] [--duration 5] [--ab profiles] [--ab keep_all] [--ab guard]``.
``ROS_DOMAIN_ID`` is taken from the environment (default 42).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from hydro_bringup.stack import StackOptions, run_stack
from hydro_common.params_file import node_params, read_params_file
from hydro_common.signals import Measurement
from hydro_controller.backstepping import _STATE_ROWS
from hydro_controller.base import finite, sane
from hydro_controller.factory import make_controller
from hydro_model.trajectories import ReferenceSample
from hydro_ros.middleware import PROFILES_FILE, PROFILES_VARIABLE, USE_XML_VARIABLE

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "config" / "wrist_3dof.yaml"


def load() -> str:
    one, five, _ = os.getloadavg()
    return f"load average {one:.2f} (1 min), {five:.2f} (5 min)"


def rmw_default_profiles(folder: Path) -> Path:
    """The hydro profiles file with the readers' memory as rmw_fastrtps sets it."""
    path = folder / "rmw_default_readers.xml"
    text = PROFILES_FILE.read_text()
    path.write_text(text.replace("<historyMemoryPolicy>DYNAMIC<", "<historyMemoryPolicy>PREALLOCATED_WITH_REALLOC<"))
    return path


def lockstep(duration: float, out: Path, env: dict[str, str | None], **opts: Any) -> float:
    """One lockstep run with ``env`` set for it (None: unset); its steps per wall second."""
    saved = {k: os.environ.get(k) for k in env}
    for k, v in env.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v
    try:
        result = run_stack(StackOptions(config=CONFIG, mode="lockstep", duration=duration, out=out, progress=False,
                                        **opts))
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    if not result.ok:
        print(f"  warning: the run reported {result.run.get('error') or result.exit_codes}", file=sys.stderr)
    return float(result.run["steps_per_wall_second"])


def ab(name: str, what: str, a: Callable[[Path], float], b: Callable[[Path], float], rounds: int,
       out: Path) -> dict[str, Any]:
    """Interleaved rounds of two lockstep variants; the medians and B/A."""
    print(f"\n## {name}: {what}", flush=True)
    runs: dict[str, list[float]] = {"A": [], "B": []}
    for r in range(rounds):
        order = (("A", a), ("B", b)) if r % 2 == 0 else (("B", b), ("A", a))
        for side, run in order:
            runs[side].append(run(out / f"{name}_{side}{r}"))
            print(f"  round {r + 1} {side}: {runs[side][-1]:7.0f} steps/s ({load()})", flush=True)
    med = {side: statistics.median(v) for side, v in runs.items()}
    print(f"  median A {med['A']:.0f} steps/s, B {med['B']:.0f} steps/s: B/A = {med['B'] / med['A']:.3f}")
    return {"runs": runs, "median": med, "ratio_b_over_a": med["B"] / med["A"]}


def guard_cost(updates: int = 3000) -> dict[str, float]:
    """Median us of a C1 update and of its guard's work (the copies and the checks), same run."""
    values = node_params(read_params_file(CONFIG), "controller")
    c: Any = make_controller({**values, "timing.actuation_delay": 0.0, "valve.time_constant": [0.0, 0.0, 0.0]},
                             "mrbfnn_rise")
    n = c.n
    m = Measurement(np.full(n, 0.01), np.full(n, 0.02), np.zeros(n), np.full(n, 9e6), np.full(n, 8e6))
    ref = ReferenceSample(np.full(n, 0.011), np.zeros(n), np.zeros(n), np.zeros(n))
    update, guard = [], []
    for k in range(updates):
        t0 = time.perf_counter()
        u = c.update(k * 1e-3, m, ref)
        t1 = time.perf_counter()
        kept = c._kept
        np.copyto(kept[0], c.integrals)
        np.copyto(kept[1], c.w1.W)
        np.copyto(kept[2], c.w2.W)
        np.copyto(kept[3], c._signals)
        ok = sane(c._signals[_STATE_ROWS]) and finite(u)
        t2 = time.perf_counter()
        assert ok
        update.append(t1 - t0)
        guard.append(t2 - t1)
    out = {"update_us": 1e6 * statistics.median(update), "guard_us": 1e6 * statistics.median(guard)}
    print(f"\n## guard: C1 update {out['update_us']:.1f} us (guard included), the guard's copies and checks "
          f"{out['guard_us']:.1f} us: {100 * out['guard_us'] / out['update_us']:.1f} % of an update ({load()})")
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=4, help="rounds of each A/B (A and B once each)")
    parser.add_argument("--duration", type=float, default=5.0, help="simulated seconds of each lockstep run")
    parser.add_argument("--ab", choices=("profiles", "keep_all", "guard"), action="append", default=None)
    args = parser.parse_args(argv)
    os.environ.setdefault("ROS_DOMAIN_ID", "42")
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    out = Path(tempfile.mkdtemp(prefix="bench-inputs-"))
    print(f"# input defences: lockstep cost ({os.cpu_count()} CPUs, {load()})")
    for name in args.ab or ["profiles", "keep_all", "guard"]:
        if name == "guard":
            guard_cost()
        if name == "keep_all":
            params = {node: {"lockstep_keep_all": False} for node in ("plant", "controller", "trajectory")}
            ab(name, "A = keep-last writers (lockstep_keep_all:=false), B = keep-all writers (backpressure)",
               lambda o, params=params: lockstep(args.duration, o, {}, params=params),
               lambda o: lockstep(args.duration, o, {}), args.rounds, out)
        if name == "profiles":
            rmw = str(rmw_default_profiles(out))
            ab(name, "A = rmw_fastrtps reader memory, B = hydro profiles (DYNAMIC readers)",
               lambda o, rmw=rmw: lockstep(args.duration, o, {PROFILES_VARIABLE: rmw, USE_XML_VARIABLE: "1"}),
               lambda o: lockstep(args.duration, o, {PROFILES_VARIABLE: None, USE_XML_VARIABLE: None}),
               args.rounds, out)
    print(f"\n{load()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
