"""What the networks of C1 should learn, and a sweep of their adaptation (issue 11, "the networks").

Network 1 estimates ``hat Delta_t1`` [N*m], network 2 ``hat Delta_t2`` [N/s, N*m/s for a motor]
(eqs. 21-22). What they are meant to learn is the lumped uncertainty of eq. (15) on the
controller's nominal model, which the plant's truth gives after the fact:

* ``Delta_t1 = M(y) y_ddot + C(y, y_dot) y_dot + G(y) - S(y) x3`` with the nominal rigid body
  (no payload) and the true angle, velocity, acceleration and force ``x3 = A1 p1 - A2 p2``: the
  payload, friction and the injected torque of eq. (43), everything the nominal arm misses;
* ``Delta_t2 = x3_dot - (f1 u - f2 - f3)`` with the nominal oil, leakage and valve: the oil's
  stiffness, the leakage and the injected force rate.

``y_ddot`` and ``x3_dot`` are forward differences of the true series over one period, the
state between two samples their mean (the command is constant over the period).

    python -m hydro_analysis.networks --config config/wrist_3dof.yaml --duration 20 \\
        --figure docs/figures/networks.png --sweep

draws the estimates against those truths (C1, the params file's gains; ``--set
controller.nn1.gamma=[25.0,25.0,25.0] --set controller.nn1.width=1.0`` for the paper's) and, with
``--sweep``, runs C1 on the compiled engine over a grid of ``Gamma_1``, ``Gamma_2``, network 1's
width and centre span and network 2's width (every cell sets all five, whatever the file's
defaults), printing each cell's RMS error after start-up per joint against ``rise_only`` (the
same law without the networks).
"""

from __future__ import annotations

import argparse
import itertools
import sys
from pathlib import Path
from typing import Any

import numpy as np

from hydro_analysis.metrics import STARTUP_END_S
from hydro_analysis.sim import RunResult, simulate
from hydro_common.errors import HydroError
from hydro_common.params_file import add_override_argument, node_params, read_with_overrides
from hydro_model.common import joint_count
from hydro_model.hydraulics import HydraulicModel
from hydro_model.kernels import force_dynamics_terms
from hydro_model.rigid_body import RigidBodyModel, resolve_urdf

#: The sweep's axes: parameter -> values (per joint where the parameter is).
SWEEP: dict[str, tuple[float, ...]] = {
    "nn1.gamma": (25.0, 250.0, 2500.0),
    "nn2.gamma": (20.0, 2000.0),
    "nn1.width": (0.5, 1.0, 2.0),
    "nn1.position_range": (0.15, 0.3),
    "nn2.width": (0.2, 0.5),
}
PER_JOINT = ("nn1.gamma", "nn2.gamma", "nn1.position_range")


def lumped_truth(sections: dict[str, dict[str, Any]], run: RunResult) -> tuple[np.ndarray, np.ndarray]:
    """``Delta_t1`` [N*m] and ``Delta_t2`` [N/s] per period ``(N - 1, n)`` from the run's truth (module
    docstring), on the controller's nominal model in ``sections``."""
    values = node_params(sections, "controller")
    n = joint_count(values)
    rb = RigidBodyModel(resolve_urdf(values.get("robot_description_file", "")), values["joint_names"],
                        float(values.get("payload.mass", 0.0)), str(values.get("payload.frame", "tool_flange")))
    hyd = HydraulicModel(values, n, "controller")
    dt = float(run.t[1] - run.t[0])
    s = run.series
    q, v, p1, p2, u = s["position"], s["velocity"], s["pressure_1"], s["pressure_2"], s["command"]
    x3 = hyd.actuator_force(p1, p2)
    d1 = np.empty((len(run.t) - 1, n))
    d2 = np.empty_like(d1)
    for k in range(len(run.t) - 1):
        qm, vm = 0.5 * (q[k] + q[k + 1]), 0.5 * (v[k] + v[k + 1])
        p1m, p2m = 0.5 * (p1[k] + p1[k + 1]), 0.5 * (p2[k] + p2[k + 1])
        a = (v[k + 1] - v[k]) / dt
        xs, S, _ = hyd.linkage.kinematics(qm)
        d1[k] = rb.inverse_dynamics(qm, vm, a) - S * hyd.actuator_force(p1m, p2m)
        f1, f2, f3 = force_dynamics_terms(np.where(u[k] == 0.0, 1.0, u[k]), xs, S, vm, p1m, p2m, hyd.A1, hyd.A2,
                                          hyd.V01, hyd.V02, hyd.kt, hyd.ps, hyd.pr, hyd.beta, hyd.Ct)
        d2[k] = (x3[k + 1] - x3[k]) / dt - (f1 * u[k] - f2 - f3)
    return d1, d2


def figure(run: RunResult, truth: tuple[np.ndarray, np.ndarray], path: Path) -> Path:
    """Each network's estimate, the law's whole estimate (network minus RISE integral) and the truth."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s, t = run.series, run.t[:-1]
    n = truth[0].shape[1]
    fig, axes = plt.subplots(2, n, figsize=(4.2 * n, 6.0), sharex=True, squeeze=False)
    rows = (("delta_t1_hat", "alpha2s2", "N*m"), ("delta_t2_hat", "u_s2", "N/s"))
    for row, (name, integral, unit) in enumerate(rows):
        net = s[f"signal.{name}"][:-1]
        whole = net - s[f"signal.{integral}"][:-1]
        for j in range(n):
            ax = axes[row, j]
            ax.plot(t, truth[row][:, j], lw=0.6, color="0.5", label="lumped uncertainty (plant truth)")
            ax.plot(t, whole[:, j], lw=0.9, label=f"network minus {integral} (the law's estimate)")
            ax.plot(t, net[:, j], lw=0.9, label="network alone")
            ax.set_title(f"joint {j + 1}: Delta_t{row + 1} [{unit}]", fontsize=9)
    axes[0, 0].legend(fontsize=7, loc="best")
    for j in range(n):
        axes[1, j].set_xlabel("t [s]")
    fig.suptitle("C1: what the networks estimate against the lumped uncertainty they should learn")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _rms(config: str | dict[str, dict[str, Any]], kind: str, duration: float, controller: dict[str, Any]) -> np.ndarray:
    run = simulate(config, kind, duration, overrides={"controller": controller}, engine="compiled")
    return np.array([j["rms_after_startup"] for j in run.metrics()["joints"]])


def sweep(config: str | dict[str, dict[str, Any]], duration: float, n: int
          ) -> tuple[np.ndarray, list[tuple[dict[str, Any], np.ndarray]]]:
    """``rise_only``'s RMS after start-up per joint [rad] and C1's for every cell of :data:`SWEEP`."""
    base = _rms(config, "rise_only", duration, {})
    cells = []
    for combo in itertools.product(*SWEEP.values()):
        ctrl = {k: ([v] * n if k in PER_JOINT else v) for k, v in zip(SWEEP, combo, strict=True)}
        try:
            cells.append((ctrl, _rms(config, "mrbfnn_rise", duration, ctrl)))
        except HydroError:
            cells.append((ctrl, np.full(n, np.inf)))
    return base, cells


def _report(sections: dict[str, dict[str, Any]], duration: float, figure_path: Path | None, do_sweep: bool
            ) -> None:
    """Print (and with ``figure_path`` draw) the estimates against the truth; with ``do_sweep`` the sweep."""
    n = joint_count(node_params(sections, "controller"))
    if figure_path is not None:
        run = simulate(sections, "mrbfnn_rise", duration)
        truth = lumped_truth(sections, run)
        keep = run.t[:-1] >= STARTUP_END_S
        s = run.series
        for row, (name, integral) in enumerate((("delta_t1_hat", "alpha2s2"), ("delta_t2_hat", "u_s2"))):
            true = truth[row][keep]
            net = s[f"signal.{name}"][:-1][keep]
            whole = net - s[f"signal.{integral}"][:-1][keep]
            print(f"Delta_t{row + 1} after start-up, RMS per joint: truth "
                  + " / ".join(f"{x:.4g}" for x in np.sqrt(np.mean(true**2, 0)))
                  + "; network " + " / ".join(f"{x:.4g}" for x in np.sqrt(np.mean(net**2, 0)))
                  + "; truth minus the law's estimate "
                  + " / ".join(f"{x:.4g}" for x in np.sqrt(np.mean((true - whole) ** 2, 0))))
        print(f"wrote {figure(run, truth, figure_path)}")
    if do_sweep:
        base, cells = sweep(sections, duration, n)
        print("rise_only RMS after start-up [mrad]: " + " / ".join(f"{1e3 * x:.4g}" for x in base))
        print("| " + " | ".join(SWEEP) + " | C1 [mrad] | C1 / rise_only |")
        print("|---" * (len(SWEEP) + 2) + "|")
        for ctrl, rms in sorted(cells, key=lambda c: float(np.min(c[1] / base))):
            keys = [ctrl[k][0] if k in PER_JOINT else ctrl[k] for k in SWEEP]
            print("| " + " | ".join(f"{x:g}" for x in keys) + " | " + " / ".join(f"{1e3 * x:.4g}" for x in rms)
                  + " | " + " / ".join(f"{x:.3f}" for x in rms / base) + " |")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m hydro_analysis.networks", description=__doc__.splitlines()[0])
    parser.add_argument("--config", required=True, help="ROS 2 params file (the paper scenario)")
    parser.add_argument("--duration", type=float, default=20.0, help="simulated seconds per run (default 20)")
    parser.add_argument("--figure", type=Path, default=None, help="PNG of the estimates against the truth")
    parser.add_argument("--sweep", action="store_true", help="C1 over the grid of adaptation parameters")
    add_override_argument(parser)
    args = parser.parse_args(argv)
    if not args.duration > STARTUP_END_S:
        parser.error(f"--duration must exceed the start-up, {STARTUP_END_S:g} s")
    try:
        sections = read_with_overrides(args.config, args.set)
    except HydroError as exc:
        print(f"hydro_analysis.networks: {exc}", file=sys.stderr)
        return 2
    try:
        _report(sections, args.duration, args.figure, args.sweep)
    except HydroError as exc:  # a --set value the law refuses
        print(f"hydro_analysis.networks: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
