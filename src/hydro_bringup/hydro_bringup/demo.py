"""``hydro-demo``: the main job. The paper's comparison end to end through the ROS 2 node stack.

For each controller (C1, C2, PID by default): ``hydro-stack`` in lockstep on the scenario,
recording one bag; then ``hydro-report`` on all the bags. Bags, per-run metrics, figures and the
metrics table end up in one output folder::

    OUT/bags/<controller>/      rosbag2 bags (MCAP)
    OUT/runs/<controller>/      metrics.json of each run, from the messages the nodes exchanged
    OUT/report/                 metrics.json, metrics.md, figures (PNG)
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

from hydro_common.cli import console

DEFAULT_CONTROLLERS = ("mrbfnn_rise", "feedback_linearization", "pid")


def _tool(name: str) -> list[str]:
    """The console script next to this interpreter (the venv's), else ``python -m``."""
    exe = Path(sys.executable).with_name(name)
    if exe.exists():
        return [str(exe)]
    module = {"hydro-stack": "hydro_bringup.stack", "hydro-report": "hydro_analysis.report"}[name]
    return [sys.executable, "-m", module]


def _run(cmd: list[str]) -> None:
    print("+ " + " ".join(cmd), file=sys.stderr, flush=True)
    proc = subprocess.run(cmd, env=os.environ.copy(), check=False)
    if proc.returncode != 0:
        raise SystemExit(f"hydro-demo: {Path(cmd[0]).name} failed with exit code {proc.returncode}")


@console
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="hydro-demo", description=__doc__.splitlines()[0])
    parser.add_argument("--config", required=True, help="ROS 2 params file (config/wrist_3dof.yaml)")
    parser.add_argument("--out", required=True, type=Path, help="output folder")
    parser.add_argument("--duration", type=float, default=40.0, help="simulated seconds per run (default 40)")
    parser.add_argument("--controllers", nargs="+", default=list(DEFAULT_CONTROLLERS))
    parser.add_argument("--force", action="store_true", help="replace this tool's previous output in --out")
    args = parser.parse_args(argv)
    out: Path = args.out
    parts = [out / "bags", out / "runs", out / "report"]
    if any(p.exists() for p in parts):
        if not args.force:
            print(f"hydro-demo: {out} already holds a demo's output; pass --force to replace it", file=sys.stderr)
            return 2
        for p in parts:
            shutil.rmtree(p, ignore_errors=True)
    out.mkdir(parents=True, exist_ok=True)
    wall0 = time.perf_counter()
    for i, kind in enumerate(args.controllers, 1):
        print(f"[{i}/{len(args.controllers)}] {kind}: {args.duration:g} s in lockstep, recording", file=sys.stderr,
              flush=True)
        _run([*_tool("hydro-stack"), "--config", args.config, "--controller", kind, "--mode", "lockstep",
              "--duration", str(args.duration), "--out", str(out / "runs" / kind), "--bag", str(out / "bags" / kind)])
    print("report", file=sys.stderr, flush=True)
    _run([*_tool("hydro-report"), *[str(out / "bags" / k) for k in args.controllers], "--out", str(out / "report"),
          "--config", args.config])
    print(f"hydro-demo: done in {time.perf_counter() - wall0:.0f} s; bags in {out / 'bags'}, figures and table in "
          f"{out / 'report'}", file=sys.stderr)
    table = out / "report" / "metrics.md"
    if table.exists():
        print(table.read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
