"""The paper's figures from recorded runs, as PNG files (matplotlib, no display needed).

* ``fig4_joint_angles.png``: desired and actual angle of each joint, every run (paper figure 4);
* ``fig5_tracking_error_<joint>.png`` ... one per joint, numbered on (paper figures 5-7): tracking
  error of every run, start-up shaded;
* ``valve_commands.png``, ``chamber_pressures.png``;
* ``disturbance_estimates.png``: the networks' estimates ``delta_t1_hat``, ``delta_t2_hat``
  (``controller/signals``) of the runs that have them, against the injected disturbances of eq. (43)
  when a :class:`InjectedDisturbance` is given (recomputed from the params file), alone otherwise.

One subplot row per joint: any number of joints. Legends name each run by its controller.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from hydro_analysis.bagseries import BagRun, TimedSeries
from hydro_analysis.metrics import STARTUP_END_S
from hydro_analysis.runmetrics import velocity_reversals
from hydro_model.actuators import KINDS

#: Legend names of the controller types (the paper's C1, C2).
DISPLAY_NAMES = {
    "mrbfnn_rise": "C1: mRBFNN-RISE",
    "feedback_linearization": "C2: feedback linearization",
    "rise_only": "RISE only",
    "nn_only": "mRBFNN only",
    "pid": "PID",
}
ESTIMATES = ("delta_t1_hat", "delta_t2_hat")
_DPI = 120
_ROW_HEIGHT = 2.3
_WIDTH = 11.0


@dataclass(frozen=True)
class InjectedDisturbance:
    """``Delta_t1``, ``Delta_t2`` of eq. (43) sampled on ``t`` [s]: ``(N, n)`` each; joint kinds for units."""

    t: np.ndarray
    torque: np.ndarray
    force_rate: np.ndarray
    kinds: tuple[str, ...]


def run_labels(runs: Sequence[BagRun]) -> list[str]:
    """Legend name per run: the controller's display name, plus the bag's name where two would clash."""
    names = [DISPLAY_NAMES.get(r.controller, r.controller) for r in runs]
    return [f"{n} ({r.name})" if names.count(n) > 1 else n for n, r in zip(names, runs, strict=True)]


def _colors(count: int) -> list[str]:
    cycle = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    return [cycle[i % len(cycle)] for i in range(count)]


def _rows(n: int, cols: int = 1, row_height: float = _ROW_HEIGHT) -> tuple[Figure, np.ndarray]:
    fig, axes = plt.subplots(n, cols, figsize=(_WIDTH, 0.8 + row_height * n), sharex=True, squeeze=False)
    for ax in axes.flat:
        ax.grid(True, alpha=0.3)
    return fig, axes


def _finish(fig: Figure, axes: np.ndarray, title: str, path: Path) -> Path:
    """Axis labels, the title with the legend under it (above the plots), saved as PNG."""
    for ax in axes[-1]:
        ax.set_xlabel("time t [s]")
    seen: dict[str, Any] = {}
    for ax in axes.flat:
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            seen.setdefault(label, handle)
    height = fig.get_figheight()
    fig.suptitle(title, fontsize=12, y=1.0 - 0.08 / height)
    ncol = min(len(seen), 4)
    legend_rows = -(-len(seen) // ncol) if seen else 0
    if seen:
        fig.legend(list(seen.values()), list(seen), loc="upper center", ncol=ncol, fontsize=9, frameon=False,
                   bbox_to_anchor=(0.5, 1.0 - 0.42 / height))
    fig.tight_layout(rect=(0, 0, 1, 1.0 - (0.42 + 0.2 * legend_rows) / height))
    fig.savefig(path, dpi=_DPI)
    plt.close(fig)
    return path


def _shade_startup(ax: Axes, runs: Sequence[BagRun], startup_end: float) -> None:
    t0 = min(float(r.t[0]) for r in runs)
    end = min(startup_end, max(float(r.t[-1]) for r in runs))
    if end > t0:
        ax.axvspan(t0, end, color="0.92", zorder=0, label=f"start-up (t < {startup_end:g} s)")


def plot_angles(runs: Sequence[BagRun], labels: Sequence[str], path: Path) -> Path:
    """Figure 4: desired and actual angle [rad] of each joint, one row per joint."""
    joints = runs[0].joint_names
    fig, axes = _rows(len(joints))
    same_reference = all(r.reference.shape == runs[0].reference.shape and np.allclose(r.reference, runs[0].reference)
                         for r in runs[1:])
    for j, joint in enumerate(joints):
        ax = axes[j, 0]
        if same_reference:
            ax.plot(runs[0].t, runs[0].reference[:, j], "k--", lw=1.4, label="desired $x_{1d}$", zorder=5)
        for run, label, color in zip(runs, labels, _colors(len(runs)), strict=True):
            if not same_reference:
                ax.plot(run.t, run.reference[:, j], "--", color=color, lw=1.2, label=f"desired ({label})")
            ax.plot(run.t, run.position[:, j], color=color, lw=1.0, label=f"actual, {label}")
        ax.set_ylabel(f"{joint} angle [rad]")
    return _finish(fig, axes, "Figure 4: desired and actual joint angles", path)


def plot_errors(runs: Sequence[BagRun], labels: Sequence[str], out: Path, first_number: int = 5,
                startup_end: float = STARTUP_END_S) -> list[Path]:
    """Figures 5, 6, ...: tracking error [mrad] of one joint per figure, every run, start-up shaded."""
    paths = []
    for j, joint in enumerate(runs[0].joint_names):
        fig, axes = _rows(1, row_height=3.6)
        ax = axes[0, 0]
        _shade_startup(ax, runs, startup_end)
        reversals = velocity_reversals(runs[0].t, runs[0].reference_velocity[:, j])
        for k, tr in enumerate(reversals):
            ax.axvline(tr, color="0.45", ls=":", lw=1.0, label="velocity reversal" if k == 0 else None)
        for run, label, color in zip(runs, labels, _colors(len(runs)), strict=True):
            ax.plot(run.t, 1e3 * (run.position[:, j] - run.reference[:, j]), color=color, lw=0.9, label=label)
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_ylabel("tracking error $x_1 - x_{1d}$ [mrad]")
        number = first_number + j
        paths.append(_finish(fig, axes, f"Figure {number}: tracking error of {joint}",
                             out / f"fig{number}_tracking_error_{joint}.png"))
    return paths


def _timed_rows(runs: Sequence[BagRun], labels: Sequence[str], series: Sequence[TimedSeries | None],
                axes: np.ndarray, col: int, scale: float, ylabel: str, style: str = "-") -> bool:
    drawn = False
    for run, label, color, s in zip(runs, labels, _colors(len(runs)), series, strict=True):
        if s is None:
            continue
        drawn = True
        for j in range(len(run.joint_names)):
            axes[j, col].plot(s.t, scale * s.values[:, j], style, color=color, lw=0.9, label=label)
    for j, joint in enumerate(runs[0].joint_names):
        axes[j, col].set_ylabel(f"{joint} {ylabel}")
    return drawn


def plot_commands(runs: Sequence[BagRun], labels: Sequence[str], path: Path) -> Path | None:
    """Valve commands u [-] of each joint (``valve_command``); ``None`` if no run recorded them."""
    fig, axes = _rows(len(runs[0].joint_names))
    if not _timed_rows(runs, labels, [r.command for r in runs], axes, 0, 1.0, "valve command u [-]"):
        plt.close(fig)
        return None
    return _finish(fig, axes, "Valve commands (normalised spool position, -1..1)", path)


def plot_pressures(runs: Sequence[BagRun], labels: Sequence[str], path: Path) -> Path | None:
    """Chamber pressures p1, p2 [MPa] of each joint (``actuator_pressures``); ``None`` if absent."""
    fig, axes = _rows(len(runs[0].joint_names), 2)
    drawn = _timed_rows(runs, labels, [r.pressure_1 for r in runs], axes, 0, 1e-6, "$p_1$ [MPa]")
    drawn = _timed_rows(runs, labels, [r.pressure_2 for r in runs], axes, 1, 1e-6, "$p_2$ [MPa]") or drawn
    if not drawn:
        plt.close(fig)
        return None
    return _finish(fig, axes, "Chamber pressures (left: chamber 1, right: chamber 2)", path)


def plot_estimates(runs: Sequence[BagRun], labels: Sequence[str], path: Path,
                   injected: InjectedDisturbance | None) -> Path | None:
    """Estimates delta_t1_hat [N*m], delta_t2_hat [N/s or N*m/s] against the injected ones, if known.

    Runs whose estimates are all zero (controllers without the networks) are left out; ``None`` if
    no run has estimates (e.g. only PID and feedback linearization runs).
    """
    having = [(r, lab) for r, lab in zip(runs, labels, strict=True)
              if all(e in r.signals for e in ESTIMATES) and any(np.any(r.signals[e].values != 0.0) for e in ESTIMATES)]
    if not having:
        return None
    joints = runs[0].joint_names
    fig, axes = _rows(len(joints), 2)
    if injected is not None:
        for j in range(len(joints)):
            axes[j, 0].plot(injected.t, injected.torque[:, j], "k--", lw=1.4, zorder=5,
                            label="injected $\\Delta_{t1}$, $\\Delta_{t2}$ (eq. 43)")
            axes[j, 1].plot(injected.t, injected.force_rate[:, j], "k--", lw=1.4, zorder=5)
    colors = dict(zip(labels, _colors(len(runs)), strict=True))
    for run, label in having:
        for col, name in enumerate(ESTIMATES):
            s = run.signals[name]
            for j in range(len(joints)):
                axes[j, col].plot(s.t, s.values[:, j], color=colors[label], lw=0.9,
                                  label=f"estimate, {label}" if col == 0 else None)
    kinds = injected.kinds if injected is not None else ("",) * len(joints)
    for j, joint in enumerate(joints):
        axes[j, 0].set_ylabel(f"{joint} $\\Delta_{{t1}}$ [N·m]")
        unit = f"{KINDS[kinds[j]].force_unit}/s" if kinds[j] in KINDS else "N/s | N·m/s"
        axes[j, 1].set_ylabel(f"{joint} $\\Delta_{{t2}}$ [{unit}]")
    what = "against the injected disturbances of eq. (43)" if injected is not None else \
        "(injected disturbances not shown: pass --config)"
    return _finish(fig, axes, f"Disturbance estimates of the networks {what}", path)


def write_figures(runs: Sequence[BagRun], out: Path, injected: InjectedDisturbance | None = None,
                  startup_end: float = STARTUP_END_S) -> list[Path]:
    """Every figure above for ``runs`` (same joints) into folder ``out``; return the files written."""
    labels = run_labels(runs)
    paths = [plot_angles(runs, labels, out / "fig4_joint_angles.png")]
    paths += plot_errors(runs, labels, out, startup_end=startup_end)
    for made in (plot_commands(runs, labels, out / "valve_commands.png"),
                 plot_pressures(runs, labels, out / "chamber_pressures.png"),
                 plot_estimates(runs, labels, out / "disturbance_estimates.png", injected)):
        if made is not None:
            paths.append(made)
    return paths
