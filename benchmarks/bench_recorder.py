"""Recorder benchmarks (printed, not asserted).

Run: ``.venv/bin/python benchmarks/bench_recorder.py [--size-mb 100] [--duration 10] [--skip-stack]``.

1. Writing: a bag of ``--size-mb`` MB of the stack's messages (one lockstep step: joint_states,
   actuator_pressures, reference, valve_command, controller/signals, /clock), serialized once and
   written through :class:`~hydro_bag.recorder.BagRecorder` (MCAP and sqlite3, flushing every
   0.5 s as the recorder node does): messages/s and MB/s, then reading it back with
   :func:`~hydro_bag.bagio.open_bag`.
2. Recorder overhead: ``hydro-stack`` in lockstep (C1, the paper scenario) for ``--duration``
   simulated seconds without and with ``--bag``: steps per wall second (``run.json``), their ratio
   (target >= 0.9), and whether the bag holds every message of the run (counts against the steps).
   Skipped if ``hydro-stack`` is not installed.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from hydro_analysis.sim import simulate
from hydro_bag.bagio import open_bag
from hydro_bag.recorder import BagRecorder, default_typestore

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "wrist_3dof.yaml"
MB = 1e6


def step_messages(steps: int = 50) -> list[tuple[str, str, bytes]]:
    """Serialized messages of ``steps`` lockstep steps of a real C1 run, in publication order."""
    sys.path.insert(0, str(ROOT / "test"))
    from bag_helpers import contract_messages  # the same messages the report tests write

    result = simulate(CONFIG, "mrbfnn_rise", steps * 1e-3)
    store = default_typestore()
    return [(topic, msgtype, bytes(store.serialize_cdr(msg, msgtype)))
            for _, topic, msgtype, msg in contract_messages(result, 1_000_000, None)]


def bench_write(size_mb: float, storage: str, folder: Path, reorder: bool = False) -> Path:
    """Write ``size_mb`` of lockstep messages; ``reorder``: as the recorder node does, held and
    released in bag-time order after every lockstep cycle (one pass over the queues)."""
    cycle = step_messages()
    per_cycle = sum(len(d) for _, _, d in cycle)
    cycles = int(np.ceil(size_mb * MB / per_cycle))
    bag = folder / f"bench_{storage}{'_reorder' if reorder else ''}"
    t0 = time.perf_counter()
    with BagRecorder(bag, storage=storage, flush_interval=0.5, reorder=reorder) as rec:
        for topic, msgtype, _ in cycle:
            if not rec.has_topic(topic):
                rec.add_topic(topic, msgtype)
        ns = 0
        for _ in range(cycles):
            for topic, _, data in cycle:
                rec.write(topic, ns, data)
                ns += 166_667  # ~6 messages per simulated ms
            if reorder:
                rec.release(ns)
    wall = time.perf_counter() - t0
    count = cycles * len(cycle)
    payload = cycles * per_cycle / MB
    files = sum(f.stat().st_size for f in bag.iterdir()) / MB
    label = storage + ("+reorder" if reorder else "")
    print(f"  write {label:15s}: {count} messages, {payload:.1f} MB payload ({files:.1f} MB on disk) in "
          f"{wall:.2f} s: {count / wall:,.0f} msgs/s, {payload / wall:.1f} MB/s")
    return bag


def bench_read(bag: Path) -> None:
    t0 = time.perf_counter()
    with open_bag(bag) as b:
        count = 0
        size = 0
        for msg in b.messages():
            count += 1
            size += len(msg.data)
    wall = time.perf_counter() - t0
    print(f"  read  {bag.name.removeprefix('bench_'):15s}: {count} messages in {wall:.2f} s: {count / wall:,.0f} "
          f"msgs/s, {size / MB / wall:.1f} MB/s")


def run_stack(duration: float, out: Path, bag: Path | None) -> dict | None:
    exe = shutil.which("hydro-stack") or str(Path(sys.executable).with_name("hydro-stack"))
    cmd = [exe, "--config", str(CONFIG), "--controller", "mrbfnn_rise", "--mode", "lockstep",
           "--duration", str(duration), "--out", str(out), "--quiet"]
    if bag is not None:
        cmd += ["--bag", str(bag)]
    env = dict(os.environ)
    env.setdefault("ROS_DOMAIN_ID", str(60 + os.getpid() % 30))
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        print(f"  hydro-stack {'with' if bag else 'without'} --bag failed ({proc.returncode}), run left out: "
              f"{proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else ''}")
        return None
    return json.loads((out / "run.json").read_text())


def bench_stack(duration: float, folder: Path, repeats: int) -> None:
    exe = shutil.which("hydro-stack") or Path(sys.executable).with_name("hydro-stack")
    if not Path(exe).exists():
        print("  skipped: hydro-stack is not installed")
        return
    rates: dict[str, list[float]] = {"without": [], "with": []}
    for i in range(repeats):  # interleaved, so that a change of machine load hits both
        for label in ("without", "with"):
            bag = folder / f"stack_bag_{i}" if label == "with" else None
            run = run_stack(duration, folder / f"stack_{label}_{i}", bag)
            if run is None:
                continue
            rates[label].append(float(run["steps_per_wall_second"]))
            if bag is not None:
                with open_bag(bag, warn=False) as b:
                    counts = {t: info.count for t, info in b.topics.items()}
                steps = int(run["steps"])
                full = all(counts.get(t, 0) >= steps for t in ("/joint_states", "/actuator_pressures",
                                                                "/valve_command", "/controller/signals", "/clock"))
                print(f"  run {i + 1} with --bag: {steps} steps; bag counts {counts}; "
                      f"{'every step recorded' if full else 'MESSAGES MISSING'}")
    if not rates["without"] or not rates["with"]:
        print("  no ratio: a configuration has no successful run")
        return
    without, with_bag = float(np.median(rates["without"])), float(np.median(rates["with"]))
    print(f"  lockstep steps/s without recording: {without:.0f} (median of {rates['without']})")
    print(f"  lockstep steps/s with recording:    {with_bag:.0f} (median of {rates['with']})")
    print(f"  ratio: {with_bag / without:.3f} (target >= 0.9)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size-mb", type=float, default=100.0, help="bag size to write (default 100 MB)")
    parser.add_argument("--duration", type=float, default=10.0, help="simulated seconds per stack run")
    parser.add_argument("--repeats", type=int, default=2, help="stack runs with and without recording")
    parser.add_argument("--skip-stack", action="store_true", help="only the write and read benchmark")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-recorder-") as tmp:
        folder = Path(tmp)
        print(f"== recorder core: writing a {args.size_mb:g} MB bag of lockstep messages")
        for storage in ("mcap", "sqlite3"):
            bench_read(bench_write(args.size_mb, storage, folder))
        bench_read(bench_write(args.size_mb, "mcap", folder, reorder=True))
        print(f"== recorder overhead: hydro-stack lockstep, {args.duration:g} s simulated, with and without --bag")
        if args.skip_stack:
            print("  skipped (--skip-stack)")
        else:
            bench_stack(args.duration, folder, args.repeats)


if __name__ == "__main__":
    main()
