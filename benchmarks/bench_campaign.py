"""Campaign benchmarks (printed, not asserted): the compiled engine and campaign throughput.

Run: ``.venv/bin/python benchmarks/bench_campaign.py [--duration 40] [--repeats 3] [--runs 8] [--run-duration 20]``.

1. The paper scenario in-process, **process start and writing its files included**: ``hydro-sim`` as
   a new process, C1, ``--duration`` simulated seconds, ``--engine compiled``, against the same
   command of the code this work started from (``--baseline``, default 429b4f8: "today's code" of
   issue 10's speed target, extracted with ``git archive`` into ``.venv/bench-baseline-COMMIT``,
   kept for later runs, and run with this venv's Python; a baseline that has the ahead-of-time build
   gets it built there once, as its ``make setup`` would), the two alternating in the same run;
   then the reference engine (the Python loop with pinocchio). Real-time factors per core from the
   CPU time each process used (user + system: what one core takes; on a shared machine the wall
   time also holds the waits for a core), the best and the median of ``--repeats``; target: >= 100x
   real time on one core. A first run of each fills numba's cache (not counted). The byte-code of
   both trees is written first (``compileall``, as ``make setup`` does), so neither compiles its
   sources at each start.
1b. The compensated rows, the same way (new process each, files included; ``--compensated-only``
   runs just this): 1 ms of actuation delay compensated; the delay with 5 ms first-order valves
   inverted on the measured spool (``valve_states.use``); and hydro-robustness's "all together"
   row (those with the noisy sensors and the state filter; target >= 50x), compiled against the
   reference engine.
2. The same run inside one process after a warm-up (the loop alone), both engines; then each
   kernel of a compiled period alone (``--kernels-only`` runs just that): where a period goes.
3. Campaign throughput: ``hydro-campaign`` on a local cluster of ``--workers`` processes, C1 and C2
   over ``--runs`` runs of ``--run-duration`` s (process start, cluster start and report included),
   like with like against serial ``hydro-sim`` from part 1 (new process each, its files included):
   simulated seconds per wall second against serial hydro-sim's per wall second (what the cluster
   gains in elapsed time), and per CPU second (the campaign's workers included) against serial
   hydro-sim's per CPU second (what running on the cluster costs per run).

The machine's load average is printed: timings on a shared machine vary with it.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "config" / "wrist_3dof.yaml"
BIN = Path(sys.executable).parent
#: The commit issue 10's speed target is measured against ("today's code" when the work began).
BASELINE = "429b4f8"


def _load() -> str:
    return " ".join(Path("/proc/loadavg").read_text().split()[:3]) if Path("/proc/loadavg").exists() else "n/a"


def _run_timed(args: list[str], env: dict[str, str] | None = None) -> tuple[float, float, str]:
    """Wall time and CPU time (user + system, the process and its children) [s] of one command, and
    its standard output."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    wall = time.perf_counter()
    proc = subprocess.run(args, capture_output=True, text=True, env=env)
    wall = time.perf_counter() - wall
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(args)} failed:\n{proc.stderr}")
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime), proc.stdout


class Tree:
    """A checkout whose ``hydro-sim`` the benchmark runs: this one, or ``commit``'s sources in ``tmp``."""

    def __init__(self, tmp: Path, commit: str | None = None) -> None:
        self.name = "this tree" if commit is None else commit
        if commit is None:
            self.root, self.env = REPO, dict(os.environ)
            self.command = [str(BIN / "hydro-sim")]
        else:
            # kept in the venv between runs: the baseline's numba cache (its first compile) with it
            self.root = BIN.parent / f"bench-baseline-{commit}"
            if not (self.root / "src").exists():
                self.root.mkdir(parents=True, exist_ok=True)
                archive = subprocess.run(["git", "-C", str(REPO), "archive", commit, "src", "config"],
                                         capture_output=True, check=True).stdout
                subprocess.run(["tar", "-x", "-C", str(self.root)], input=archive, check=True)
            paths = sorted(str(p) for p in (self.root / "src").iterdir() if p.is_dir())
            self.env = dict(os.environ, PYTHONPATH=os.pathsep.join(paths))
            self.command = [sys.executable, "-c", "import sys; from hydro_analysis.sim import main; sys.exit(main())"]
            aot = self.root / "src" / "hydro_analysis" / "hydro_analysis" / "aot.py"
            if aot.exists() and not (self.root / "src" / "hydro_model" / "hydro_model" / "__pycache__" /
                                     "hydro_aot.json").exists():
                # a tree with the ahead-of-time build gets it, as its make setup would build it (kept)
                subprocess.run([sys.executable, "-m", "hydro_analysis.aot", "--config",
                                str(self.root / "config" / "wrist_3dof.yaml")], env=self.env, check=True,
                               capture_output=True)
        subprocess.run([sys.executable, "-m", "compileall", "-q", str(self.root / "src")], check=True)

    def sim(self, duration: float, engine: str, out: Path) -> tuple[float, float, str]:
        """Wall and CPU time [s] and the output of one ``hydro-sim`` run of the paper scenario, C1."""
        return _run_timed([*self.command, "--config", str(self.root / "config" / "wrist_3dof.yaml"), "--controller",
                           "mrbfnn_rise", "--quiet", "--duration", str(duration), "--engine", engine, "--out",
                           str(out)], self.env)


def _factors(duration: float, cpus: list[float]) -> str:
    best, median = min(cpus), statistics.median(cpus)
    return (f"CPU best {best:5.2f} s -> {duration / best:5.1f}x real time per core, median {median:5.2f} s -> "
            f"{duration / median:5.1f}x")


def bench_hydro_sim(duration: float, tmp: Path, repeats: int, baseline: str) -> dict[str, tuple[float, float]]:
    """Real-time factors per core (best of ``repeats``) of this tree's engines and ``baseline``'s compiled one;
    returns this tree's simulated seconds per wall second and per CPU second (best of each), by engine."""
    print(f"== hydro-sim, paper scenario, C1, {duration:g} s at 1 kHz, new process each, process start and writing "
          f"its files included (target: >= 100x real time per core)  (load {_load()})")
    new, old = Tree(tmp), Tree(tmp, baseline)
    for tree in (new, old):
        wall, _, out = tree.sim(0.01, "compiled", tmp / "warm")
        kernels = next((line.split("kernels: ", 1)[1] for line in out.splitlines() if "kernels: " in line),
                       "numba JIT")
        print(f"   {tree.name}: first compiled run of 0.01 s {wall:.1f} s wall (kernels: {kernels})")
    cpu: dict[str, list[float]] = {"new": [], "old": [], "new_start": [], "old_start": [], "reference": []}
    wall: dict[str, list[float]] = {"new": [], "reference": []}
    for _ in range(repeats):
        for key, tree in (("new", new), ("old", old)):
            w, c, _ = tree.sim(duration, "compiled", tmp / key)
            cpu[key].append(c)
            if key == "new":
                wall[key].append(w)
            cpu[f"{key}_start"].append(tree.sim(0.001, "compiled", tmp / "s")[1])
    for _ in range(max(1, repeats // 2)):
        w, c, _ = new.sim(duration, "reference", tmp / "reference")
        cpu["reference"].append(c)
        wall["reference"].append(w)
    print(f"   {'compiled, this tree':30s}: {_factors(duration, cpu['new'])}")
    print(f"   {'compiled, ' + baseline + ' (start)':30s}: {_factors(duration, cpu['old'])}")
    print(f"   {'reference, this tree':30s}: {_factors(duration, cpu['reference'])}")
    print(f"   process start and set-up alone (a 1 ms run), CPU best: this tree {min(cpu['new_start']):.2f} s, "
          f"{baseline} {min(cpu['old_start']):.2f} s")
    print(f"   compiled, this tree / {baseline}: {min(cpu['old']) / min(cpu['new']):.1f}x faster (best CPU); "
          f"{duration / min(cpu['new']):.1f}x real time per core against the 100x target  (load {_load()})")
    return {"compiled": (duration / min(wall["new"]), duration / min(cpu["new"])),
            "reference": (duration / min(wall["reference"]), duration / min(cpu["reference"]))}


#: ``hydro-sim --set`` of the compensated rows: name -> settings.
COMPENSATED = {
    "delay 1 ms": ("plant.actuation.delay=0.001", "controller.timing.actuation_delay=0.001"),
    "delay 1 ms, valves 5 ms": ("plant.actuation.delay=0.001", "controller.timing.actuation_delay=0.001",
                                "plant.valve.time_constant=[0.005,0.005,0.005]",
                                "controller.valve.time_constant=[0.005,0.005,0.005]",
                                "controller.valve_states.use=true"),
}


def _all_together() -> tuple[str, ...]:
    """``hydro-sim --set`` of hydro-robustness's "all together" row (1 ms delay, 5 ms valves, the
    sensors, every compensation and the state filter)."""
    import json

    from hydro_analysis.robustness import rows

    plant, controller = rows(3)["all together"]
    return tuple(f"{node}.{k}={json.dumps(v.tolist() if hasattr(v, 'tolist') else v)}"
                 for node, values in (("plant", plant), ("controller", controller)) for k, v in values.items())


COMPENSATED["all together"] = _all_together()


def bench_compensated(duration: float, tmp: Path, repeats: int) -> None:
    """Real-time factors per core of the compensated rows, compiled (best of ``repeats``) and reference."""
    print(f"== hydro-sim, compensated rows, C1, {duration:g} s, new process each, files included (target: all "
          f"together >= 50x real time per core)  (load {_load()})")
    tree = Tree(tmp)
    for name, settings in COMPENSATED.items():
        extra = [arg for setting in settings for arg in ("--set", setting)]
        cpus: dict[str, list[float]] = {"compiled": [], "reference": []}
        for engine, runs in (("compiled", repeats), ("reference", 1)):
            if engine == "compiled":
                _run_timed([*tree.command, "--config", str(CONFIG), "--quiet", "--duration", "0.01", "--engine",
                            engine, "--out", str(tmp / "warm"), *extra], tree.env)
            for _ in range(runs):
                _, cpu, _ = _run_timed([*tree.command, "--config", str(CONFIG), "--controller", "mrbfnn_rise",
                                          "--quiet", "--duration", str(duration), "--engine", engine, "--out",
                                          str(tmp / "comp"), *extra], tree.env)
                cpus[engine].append(cpu)
        ratio = min(cpus["reference"]) / min(cpus["compiled"])
        print(f"   {name:24s} compiled: {_factors(duration, cpus['compiled'])}; reference: "
              f"{duration / min(cpus['reference']):5.1f}x; compiled / reference {ratio:.1f}x faster")
    print(f"   (load {_load()})")


def bench_in_process(duration: float) -> None:
    """The same run inside this process after a warm-up: the loop's speed without the process start."""
    from hydro_analysis.sim import simulate

    simulate(CONFIG, "mrbfnn_rise", 0.01, engine="compiled")
    print(f"== simulate() in this process after a warm-up, C1, {duration:g} s (no process start, no file written)")
    for engine in ("reference", "compiled"):
        wall, cpu = time.perf_counter(), time.process_time()
        simulate(CONFIG, "mrbfnn_rise", duration, engine=engine)
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
        print(f"   engine {engine:9s}: {duration / wall:6.1f}x real time ({wall:.2f} s wall); "
              f"{duration / cpu:6.1f}x per core from the CPU time ({cpu:.2f} s), "
              f"{1e6 * cpu / round(duration * 1000):.1f} us per period")
    print(f"   (load {_load()})")


def bench_kernels(periods: int = 20000) -> None:
    """Where a compiled period goes: each kernel of the loop timed alone, in a compiled loop of
    ``periods`` calls at one state of the paper scenario (CPU time per call)."""
    import numpy as np
    from numba import njit

    from hydro_common.params_file import node_params, read_params_file
    from hydro_controller.factory import make_controller
    from hydro_controller.fast import CompiledBackstepping, update_into
    from hydro_controller.law import control, errors
    from hydro_model.chain import (
        ROW_A,
        ROW_DA,
        ROW_DQ,
        ROW_DTAU,
        ROW_DV,
        ROW_Q,
        ROW_TAU,
        ROW_TORQUE,
        ROW_V,
        ROWS,
        chain_workspace,
        crba_into,
        forward_dynamics_into,
        rnea_into,
    )
    from hydro_model.kernels import actuator_kinematics, stage_rates_into
    from hydro_plant.fast import CompiledPlant, advance_period, period_workspace
    from hydro_plant.plant import HydraulicManipulatorPlant

    sections = read_params_file(CONFIG)
    plant = HydraulicManipulatorPlant(node_params(sections, "plant"))
    law = CompiledBackstepping.of(make_controller(node_params(sections, "controller"), "mrbfnn_rise"))
    cp = CompiledPlant(plant)
    n, body = plant.n, cp.chain.body
    x = plant.x.copy()
    x[:n], x[n:2 * n] = [0.1, 0.05, -0.1], [0.01, 0.02, 0.03]
    ref = np.full((4, n), 0.01)
    d = np.zeros((2 * plant.substeps + 1, n))
    u = np.array([0.1, -0.1, 0.2])
    pargs = (*cp.args, cp.chain.arrays())
    rows = np.zeros((ROWS, n))
    rows[ROW_Q], rows[ROW_V], rows[ROW_A], rows[ROW_TORQUE] = x[:n], x[n:2 * n], 1.0, 1.0
    rows[ROW_DQ], rows[ROW_DV], rows[ROW_DA] = 0.3, 0.2, 0.1

    @njit
    def law_update(N, x, ref, cargs):  # type: ignore[no-untyped-def]
        s = 0.0
        for _ in range(N):
            update_into(x[:3], x[3:6], x[6:9], x[9:12], ref[0], ref[1], ref[2], ref[3], *cargs)
            s += cargs[-1][0, 0]  # the command row
        return s

    @njit
    def law_control(N, x, ref, rows, cargs):  # type: ignore[no-untyped-def]
        linkage, gains, hyd, scalars, net1, net2, use_nn, use_rise, integrals, signals = cargs[:10]
        q, v, p1, p2 = x[:3].copy(), x[3:6].copy(), x[6:9].copy(), x[9:12].copy()
        xs, S, dS = actuator_kinematics(linkage[0], q, linkage[1], linkage[2], linkage[3], linkage[4])
        y_ddot = np.zeros(3)
        z1, z2, _, z2_dot, _ = errors(q, v, ref[0], ref[1], ref[2], ref[3], y_ddot, gains[0], gains[1])
        tau, tau_dot = rows[ROW_TAU].copy(), rows[ROW_DTAU].copy()
        s = 0.0
        for _ in range(N):
            s += control((q, v, p1, p2, xs, S, dS, y_ddot, z1, z2, z2_dot, tau, tau_dot), gains, hyd, scalars,
                         net1, net2, use_nn, use_rise, integrals, signals)[0][0]
        return s

    @njit
    def directional(N, rows, body):  # type: ignore[no-untyped-def]
        work = chain_workspace(3)
        for _ in range(N):
            rnea_into(rows, body, work, True)
        return rows[ROW_DTAU, 0]

    @njit
    def plant_period(N, x, u, no_lag, h, substeps, d, pargs):  # type: ignore[no-untyped-def]
        ws = period_workspace(3)
        s = 0.0
        for _ in range(N):
            s += advance_period(x.copy(), u, no_lag, h, substeps, d, d, *pargs[:6], pargs[6], ws)[0]
        return s

    @njit
    def dynamics(N, rows, body):  # type: ignore[no-untyped-def]
        work = chain_workspace(3)
        for _ in range(N):
            forward_dynamics_into(rows, body, work)
        return rows[ROW_A, 0]

    @njit
    def bias(N, rows, body):  # type: ignore[no-untyped-def]
        work = chain_workspace(3)
        for _ in range(N):
            rnea_into(rows, body, work, False)
        return rows[ROW_TAU, 0]

    @njit
    def crba(N, rows, body):  # type: ignore[no-untyped-def]
        work = chain_workspace(3)
        rnea_into(rows, body, work, False)
        for _ in range(N):
            crba_into(body, work)
        return work[0, -1]

    @njit
    def hydraulics(N, x, u, table, cyl, ps, pr, beta, vs, d):  # type: ignore[no-untyped-def]
        xx, dx = np.empty(x.size), np.empty(x.size)
        for _ in range(N):
            stage_rates_into(x, x, 0.0, u, table, cyl, ps, pr, beta, vs, d[0], d[0], xx, dx)
        return dx[0]

    cases = [("law: the whole C1 update", law_update, (x, ref, law.args)),
             ("law: law.control alone", law_control, (x, ref, rows.copy(), law.args)),
             ("law: RNEA with one tangent (tau_ref, its rate)", directional, (rows.copy(), body)),
             ("plant: one period (2 RK4 substeps, 8 stages)", plant_period,
              (x, u, cp.no_lag, cp.step, plant.substeps, d, pargs)),
             ("plant: one forward dynamics (each stage)", dynamics, (rows.copy(), body)),
             ("plant: its RNEA pass for C v + G", bias, (rows.copy(), body)),
             ("plant: its CRBA for M", crba, (rows.copy(), body)),
             ("plant: the hydraulics of one stage", hydraulics, (x, u, *cp.args, d))]
    print(f"== each kernel of a compiled period alone, CPU time per call, {periods} calls in a compiled loop")
    for name, fn, args in cases:
        fn(10, *args)  # compile
        cpu = time.process_time()
        fn(periods, *args)
        cpu = time.process_time() - cpu
        print(f"   {name:50s} {1e6 * cpu / periods:6.2f} us")
    print(f"   (load {_load()})")


def bench_campaign(runs: int, run_duration: float, workers: int, tmp: Path,
                   serial: dict[str, tuple[float, float]]) -> None:
    draws = max(1, runs // 2)
    spec = tmp / "spec.yaml"
    spec.write_text(f"controllers: [mrbfnn_rise, feedback_linearization]\nduration: {run_duration}\n"
                    f"samples: {draws}\nseed: 1\nparameters:\n"
                    "  plant.payload.mass: {uniform: [5.0, 20.0]}\n"
                    "  plant.hydraulics.bulk_modulus: {normal: [600.0e+6, 30.0e+6]}\n")
    out = tmp / "campaign"
    wall, cpu, _ = _run_timed([str(BIN / "hydro-campaign"), "--config", str(CONFIG), "--spec", str(spec), "--out",
                               str(out), "--workers", str(workers), "--quiet"])
    simulated = 2 * draws * run_duration
    rate_wall, rate_cpu = simulated / wall, simulated / cpu
    print(f"== hydro-campaign, {2 * draws} runs of {run_duration:g} s (C1 and C2), local cluster of {workers} "
          f"workers, everything included")
    print(f"   {simulated:g} simulated s in {wall:.1f} s wall, {cpu:.1f} s CPU (workers included): "
          f"{rate_wall:.1f} simulated s per wall s, {rate_cpu:.1f} per CPU s")
    for engine, (serial_wall, serial_cpu) in serial.items():
        print(f"   against serial hydro-sim --engine {engine} ({serial_wall:.1f} simulated s per wall s, "
              f"{serial_cpu:.1f} per CPU s): {rate_wall / serial_wall:.2f}x per wall s, "
              f"{rate_cpu / serial_cpu:.2f}x per CPU s")
    print(f"   (load {_load()}, {os.cpu_count()} cores)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=40.0, help="hydro-sim run [s] (default 40)")
    parser.add_argument("--repeats", type=int, default=3, help="hydro-sim runs of each tree (default 3)")
    parser.add_argument("--baseline", default=BASELINE, help=f"commit to compare with (default {BASELINE})")
    parser.add_argument("--runs", type=int, default=8, help="campaign runs (default 8)")
    parser.add_argument("--run-duration", type=float, default=20.0, help="campaign run [s] (default 20)")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--kernels-only", action="store_true", help="only the per-kernel part (part 2's breakdown)")
    parser.add_argument("--compensated-only", action="store_true", help="only the compensated rows (part 1b)")
    args = parser.parse_args()
    if args.kernels_only:
        bench_kernels()
        return
    if args.compensated_only:
        with tempfile.TemporaryDirectory() as d:
            bench_compensated(args.duration, Path(d), args.repeats)
        return
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        serial = bench_hydro_sim(args.duration, tmp, args.repeats, args.baseline)
        bench_compensated(args.duration, tmp, args.repeats)
        bench_in_process(args.duration)
        bench_kernels()
        bench_campaign(args.runs, args.run_duration, args.workers, tmp, serial)


if __name__ == "__main__":
    main()
