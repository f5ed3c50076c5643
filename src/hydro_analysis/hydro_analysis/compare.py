"""``hydro-compare``: several controllers on one scenario, in-process, and the Markdown table.

The README's comparison table comes from
``hydro-compare --config config/wrist_3dof.yaml --duration 40 --out out/compare``; ``--set
controller.nn1.gamma=[25.0,25.0,25.0] --set controller.nn1.width=1.0`` gives C1 with the paper's
``Gamma_1``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from hydro_analysis.metrics import format_table
from hydro_analysis.sim import simulate
from hydro_common.cli import console
from hydro_common.errors import HydroError
from hydro_common.params_file import add_override_argument, node_params, read_with_overrides
from hydro_controller.params import CONTROLLER_TYPES
from hydro_controller.setup_check import setup_warnings

DEFAULT_CONTROLLERS = ("mrbfnn_rise", "feedback_linearization", "pid", "rise_only", "nn_only")


@console
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="hydro-compare", description=__doc__.splitlines()[0])
    parser.add_argument("--config", required=True, help="ROS 2 params file")
    parser.add_argument("--controllers", nargs="+", choices=CONTROLLER_TYPES, default=list(DEFAULT_CONTROLLERS))
    parser.add_argument("--duration", type=float, default=40.0, help="simulated seconds per run (default 40)")
    parser.add_argument("--out", required=True, type=Path, help="folder: one sub-folder per run, table.md, all.json")
    add_override_argument(parser)
    args = parser.parse_args(argv)
    runs = []
    try:
        sections = read_with_overrides(args.config, args.set)
        for line in setup_warnings(node_params(sections, "controller"), node_params(sections, "plant")):
            print(f"hydro-compare: warning: {line}", file=sys.stderr)
        for kind in args.controllers:
            wall = time.perf_counter()
            result = simulate(sections, kind, args.duration, progress=True, engine="auto")
            wall = time.perf_counter() - wall
            result.save(args.out / kind)
            metrics = result.metrics()
            metrics["wall_time_s"] = wall
            runs.append(metrics)
            print(f"{kind}: {args.duration:g} s simulated in {wall:.1f} s", file=sys.stderr)
    except HydroError as exc:
        print(f"hydro-compare: {exc}", file=sys.stderr)
        return 2
    table = format_table(runs)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "table.md").write_text(table + "\n")
    (args.out / "all.json").write_text(json.dumps(runs, indent=2) + "\n")
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
