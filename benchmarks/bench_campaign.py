"""Campaign benchmarks (printed, not asserted): the compiled engine and campaign throughput.

Run: ``.venv/bin/python benchmarks/bench_campaign.py [--duration 40] [--runs 8] [--run-duration 20]``.

1. The paper scenario in-process, **process start included**: ``hydro-sim`` as a new process, C1,
   ``--duration`` simulated seconds, with ``--engine compiled`` against ``--engine reference`` (the
   Python loop with pinocchio: today's code before the compiled engine), measured in the same run;
   real-time factors and their ratio (target: >= 50x real time on one core), from the wall time
   and from the CPU time the process used (what one core of an idle machine would take: on a
   shared machine the wall time also holds the waits for a core). A first compiled run fills
   numba's cache (compile time printed) and is not counted.
2. The same run inside one process after a warm-up (the loop alone), both engines.
3. Campaign throughput: ``hydro-campaign`` on a local cluster of ``--workers`` processes, C1 and C2
   over ``--runs`` runs of ``--run-duration`` s: simulated seconds per wall second (process start,
   cluster start and report included), against serial ``hydro-sim`` (both engines) from part 1.

The machine's load average is printed: timings on a shared machine vary with it.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CONFIG = Path(__file__).resolve().parents[1] / "config" / "wrist_3dof.yaml"
BIN = Path(sys.executable).parent


def _load() -> str:
    return " ".join(Path("/proc/loadavg").read_text().split()[:3]) if Path("/proc/loadavg").exists() else "n/a"


def _run_timed(args: list[str]) -> tuple[float, float]:
    """Wall time and CPU time (user + system, the process and its children) [s] of one command."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    wall = time.perf_counter()
    proc = subprocess.run(args, capture_output=True, text=True)
    wall = time.perf_counter() - wall
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(args)} failed:\n{proc.stderr}")
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def _run(args: list[str]) -> float:
    """Wall time [s] of one command, which must succeed."""
    return _run_timed(args)[0]


def bench_hydro_sim(duration: float, tmp: Path, repeats: int) -> dict[str, float]:
    """Real-time factor of each engine, the best of ``repeats`` runs."""
    sim = [str(BIN / "hydro-sim"), "--config", str(CONFIG), "--controller", "mrbfnn_rise", "--quiet"]
    first = _run([*sim, "--duration", "0.01", "--engine", "compiled", "--out", str(tmp / "warm")])
    print(f"== hydro-sim, paper scenario, C1, {duration:g} s at 1 kHz, new process each (target: >= 50x real time)")
    print(f"   first compiled run of 0.01 s (loads or fills numba's cache): {first:.2f} s")
    start_only = min(_run([*sim, "--duration", "0.001", "--engine", "compiled", "--out", str(tmp / "s")])
                     for _ in range(repeats))
    factors = {}
    for engine in ("reference", "compiled"):
        times = [_run_timed([*sim, "--duration", str(duration), "--engine", engine, "--out", str(tmp / engine)])
                 for _ in range(repeats)]
        wall = min(t[0] for t in times)
        cpu = min(t[1] for t in times)
        factors[engine] = duration / wall
        print(f"   --engine {engine:9s}: {wall:6.2f} s wall -> {duration / wall:6.1f}x real time; "
              f"{cpu:6.2f} s of CPU -> {duration / cpu:6.1f}x real time per core")
    print(f"   process start and set-up alone (a 1 ms run): {start_only:.2f} s")
    print(f"   compiled / reference: {factors['compiled'] / factors['reference']:.1f}x faster  (load {_load()})")
    return factors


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


def bench_campaign(runs: int, run_duration: float, workers: int, tmp: Path, serial: dict[str, float]) -> None:
    draws = max(1, runs // 2)
    spec = tmp / "spec.yaml"
    spec.write_text(f"controllers: [mrbfnn_rise, feedback_linearization]\nduration: {run_duration}\n"
                    f"samples: {draws}\nseed: 1\nparameters:\n"
                    "  plant.payload.mass: {uniform: [5.0, 20.0]}\n"
                    "  plant.hydraulics.bulk_modulus: {normal: [600.0e+6, 30.0e+6]}\n")
    out = tmp / "campaign"
    wall = _run([str(BIN / "hydro-campaign"), "--config", str(CONFIG), "--spec", str(spec), "--out", str(out),
                 "--workers", str(workers), "--quiet"])
    simulated = 2 * draws * run_duration
    rate = simulated / wall
    print(f"== hydro-campaign, {2 * draws} runs of {run_duration:g} s (C1 and C2), local cluster of {workers} "
          f"workers, everything included")
    print(f"   {simulated:g} simulated s in {wall:.1f} s wall: {rate:.1f} simulated s per wall s")
    for engine, factor in serial.items():
        print(f"   against serial hydro-sim --engine {engine}: {rate / factor:.1f}x")
    print(f"   (load {_load()}, {os.cpu_count()} cores)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=40.0, help="hydro-sim run [s] (default 40)")
    parser.add_argument("--repeats", type=int, default=2, help="best of this many hydro-sim runs (default 2)")
    parser.add_argument("--runs", type=int, default=8, help="campaign runs (default 8)")
    parser.add_argument("--run-duration", type=float, default=20.0, help="campaign run [s] (default 20)")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        serial = bench_hydro_sim(args.duration, tmp, args.repeats)
        bench_in_process(args.duration)
        bench_campaign(args.runs, args.run_duration, args.workers, tmp, serial)


if __name__ == "__main__":
    main()
