"""``hydro-report BAG [BAG ...] --out DIR``: metrics and the paper's figures from recorded runs.

Writes ``DIR/metrics.json`` (a list, one entry per bag, in the order given: the schema of
``hydro-sim``'s ``metrics.json`` plus the reversal and start-up errors of
:mod:`hydro_analysis.runmetrics`; undefined values are ``NaN`` as ``hydro-sim`` writes them),
``DIR/metrics.md`` (Markdown tables) and the PNG figures of :mod:`hydro_analysis.figures`. Runs with
different joints are drawn in separate sub-folders. ``--config`` (the params file of the runs) adds
the injected disturbances of eq. (43) to the estimates figure; without it the estimates are drawn
alone.

A bag that was cut short is reported up to where it was readable, with a warning (and its entry's
``cut_short`` says what is missing). Exit status 0, or 2 with a one-line message for a bag that
cannot be used (missing, not a bag, corrupt, without the needed topics) or an output folder that
is not empty (``--force`` writes into it anyway).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from hydro_analysis.bagseries import BagRun, load_run
from hydro_analysis.figures import InjectedDisturbance, run_labels, write_figures
from hydro_analysis.metrics import STARTUP_END_S, format_table
from hydro_analysis.runmetrics import REVERSAL_WINDOW_S, run_metrics
from hydro_common.cli import console
from hydro_common.errors import ConfigError, HydroError, OutputExistsError
from hydro_common.params_file import node_params, read_params_file


def check_output(out: Path, force: bool) -> None:
    """Raise :class:`OutputExistsError` if ``out`` exists and is not an empty folder, unless ``force``."""
    if out.exists() and not force and (not out.is_dir() or any(out.iterdir())):
        raise OutputExistsError(str(out), "pass --force to write into it")
    if out.exists() and not out.is_dir():
        raise OutputExistsError(str(out), "it is a file, not a folder")


def injected_disturbance(config: Path, run: BagRun) -> InjectedDisturbance:
    """Eq. (43)'s ``Delta_t1``, ``Delta_t2`` of the params file's plant, on ``run``'s time axis.

    Raises :class:`ConfigError` if the file's ``joint_names`` are not the run's.
    """
    from hydro_model.disturbances import Disturbance  # the plant package only when asked for

    values = node_params(read_params_file(config), "plant")
    names = list(values.get("joint_names", []))
    if names != run.joint_names:
        raise ConfigError(f"{config}: joint_names", f"{names} are not the bag's joints {run.joint_names}")
    model = Disturbance(values, len(names), "plant")
    torque = np.array([model.torque(float(t)) for t in run.t])
    force_rate = np.array([model.force_rate(float(t)) for t in run.t])
    kinds = values.get("actuator.kind", [""] * len(names))
    return InjectedDisturbance(run.t, torque, force_rate, tuple(str(k) for k in kinds))


def extra_table(entries: Sequence[dict[str, Any]]) -> str:
    """Markdown: per run and joint, |error| at velocity reversals and during start-up [mrad]."""
    names = [j["name"] for j in entries[0]["joints"]]
    head = "| controller | " + " | ".join(f"{n} max at reversal | {n} RMS at reversal | {n} start-up max"
                                          for n in names) + " |"
    rows = [head, "|---" * (1 + 3 * len(names)) + "|"]
    for e in entries:
        cells = []
        for j in e["joints"]:
            cells += [_mrad(j["max_abs_at_reversal"]), _mrad(j["rms_at_reversal"]), _mrad(j["max_abs_startup"])]
        rows.append(f"| {e['controller']} | " + " | ".join(cells) + " |")
    note = (f"(errors in mrad; at reversal: the error when the reference velocity changes sign; start-up: "
            f"t < {entries[0]['startup_end_s']:g} s; the peak within {REVERSAL_WINDOW_S:g} s after each reversal "
            "is in metrics.json)")
    return "\n".join(rows) + "\n\n" + note


def _mrad(value: float) -> str:
    return f"{1e3 * value:.3f}" if math.isfinite(value) else "-"


def markdown(groups: Sequence[tuple[list[dict[str, Any]], list[Path], Path]], out: Path) -> str:
    """``metrics.md``: a bag list, the metrics tables and links to the figures, per group of joints."""
    lines = ["# Tracking metrics", ""]
    for entries, figures, _ in groups:
        lines += ["| bag | controller | samples | duration [s] | note |", "|---|---|---|---|---|"]
        for e in entries:
            note = "cut short: " + e["cut_short"] if e["cut_short"] else ""
            if e["unpaired_samples"]:
                note += f"{'; ' if note else ''}{e['unpaired_samples']} joint_states samples without a reference"
            lines.append(f"| {e['bag_name']} | {e['controller']} | {e['samples']} | {e['duration_s']:.3f} | {note} |")
        lines += ["", format_table(entries), "", extra_table(entries), ""]
        for fig in figures:
            rel = fig.relative_to(out).as_posix()
            lines.append(f"![{fig.stem}]({rel})")
        lines.append("")
    return "\n".join(lines)


def sample_gaps(t: np.ndarray) -> str | None:
    """What is missing from a run's sample times ``t`` [s] (states paired with references), or None.

    The period is the median step; a step of more than 1.5 periods is a gap of ``round(step /
    period) - 1`` samples (the recorder lost them, or the loop skipped them).
    """
    if t.size < 3:
        return None
    steps = np.diff(t)
    period = float(np.median(steps))
    if not period > 0.0:
        return None
    big = steps > 1.5 * period
    if not big.any():
        return None
    missing = int(np.sum(np.rint(steps[big] / period) - 1))
    worst = int(np.argmax(steps))
    return (f"{missing} samples missing in {int(big.sum())} gaps (of {t.size + missing}; the largest "
            f"{steps[worst]:.4g} s after t = {t[worst]:.4f} s): the metrics cover only the samples present")


def report(bags: Sequence[Path], out: Path, config: Path | None = None, startup_end: float = STARTUP_END_S,
           figures: bool = True, force: bool = False, log: TextIO | None = None) -> list[dict[str, Any]]:
    """Read ``bags``, write ``out/metrics.json``, ``out/metrics.md`` and the figures; return the entries.

    Progress, warnings and notes go to ``log`` (default: stderr).
    """
    log = log or sys.stderr
    check_output(out, force)
    runs = []
    for bag in bags:
        print(f"hydro-report: reading {bag}", file=log, flush=True)
        run = load_run(bag)
        if run.truncation:
            print(f"hydro-report: warning: {bag}: {run.truncation}", file=log, flush=True)
        if gaps := sample_gaps(run.t):
            print(f"hydro-report: warning: {bag}: {gaps}", file=log, flush=True)
        for note in run.notes:
            print(f"hydro-report: note: {bag}: {note}", file=log, flush=True)
        runs.append(run)
    entries = [run_metrics(run, startup_end) for run in runs]
    by_joints: dict[tuple[str, ...], list[int]] = {}
    for i, run in enumerate(runs):
        by_joints.setdefault(tuple(run.joint_names), []).append(i)
    out.mkdir(parents=True, exist_ok=True)
    groups = []
    for g, members in enumerate(by_joints.values()):
        folder = out if len(by_joints) == 1 else out / f"joints{g + 1}_{len(runs[members[0]].joint_names)}dof"
        folder.mkdir(parents=True, exist_ok=True)
        made: list[Path] = []
        if figures:
            group = [runs[i] for i in members]
            injected = None
            if config is not None:
                try:
                    injected = injected_disturbance(config, group[0])
                except ConfigError as exc:
                    print(f"hydro-report: note: injected disturbances not drawn: {exc}", file=log, flush=True)
            print(f"hydro-report: drawing {', '.join(run_labels(group))}", file=log, flush=True)
            made = write_figures(group, folder, injected, startup_end)
        groups.append(([entries[i] for i in members], made, folder))
    (out / "metrics.json").write_text(json.dumps(entries, indent=2) + "\n")
    (out / "metrics.md").write_text(markdown(groups, out))
    return entries


@console
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="hydro-report", description=__doc__.splitlines()[0])
    parser.add_argument("bags", nargs="+", type=Path, metavar="BAG", help="rosbag2 bag folders (or .mcap/.db3 files)")
    parser.add_argument("--out", required=True, type=Path, help="output folder")
    parser.add_argument("--config", type=Path, default=None,
                        help="params file of the runs: draws the injected disturbances against the estimates")
    parser.add_argument("--startup-end", type=float, default=STARTUP_END_S,
                        help=f"end of the start-up phase [s] (default {STARTUP_END_S:g})")
    parser.add_argument("--no-figures", action="store_true", help="metrics only")
    parser.add_argument("--force", action="store_true", help="write into a non-empty output folder")
    args = parser.parse_args(argv)
    try:
        entries = report(args.bags, args.out, args.config, args.startup_end, not args.no_figures, args.force)
    except HydroError as exc:
        print(f"hydro-report: {exc}", file=sys.stderr)
        return 2
    print(format_table(entries) if len({tuple(j["name"] for j in e["joints"]) for e in entries}) == 1 else
          "\n\n".join(format_table([e]) for e in entries))
    figures = "" if args.no_figures else " and the figures"
    print(f"wrote {args.out / 'metrics.json'}, {args.out / 'metrics.md'}{figures}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
