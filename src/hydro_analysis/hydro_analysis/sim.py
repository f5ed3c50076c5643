"""``hydro-sim``: plant, trajectory and controller in one process, without ROS.

The loop, per control period ``k`` (the ROS lockstep mode runs the same order):
measure at ``t_k = k / rate``, sample the reference at ``t_k``, ``u = controller.update(...)``,
then ``plant.step(u)``: ``u`` acts from ``t_k + actuation.delay`` (the plant's truth) for one period.

The series ``position``, ``velocity``, ``effort``, ``pressure_1``, ``pressure_2`` are the plant's
true state, which the metrics score; with non-ideal sensors (``sensors.*``) what the controller saw
is recorded too, as ``measured_position``, ``measured_velocity``, ``measured_pressure_1``,
``measured_pressure_2``. ``spool`` is the valves' spool position, ``command`` the controller's output.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hydro_analysis.fastsim import run_compiled, unsupported
from hydro_analysis.metrics import format_table, tracking_metrics, write_metrics
from hydro_common.cli import console
from hydro_common.errors import HydroError
from hydro_common.params_file import add_override_argument, node_params, read_params_file, read_with_overrides
from hydro_common.signals import ValveState
from hydro_controller.base import Controller
from hydro_controller.factory import make_controller
from hydro_controller.params import CONTROLLER_TYPES
from hydro_controller.setup_check import setup_warnings
from hydro_model.common import joint_count
from hydro_model.jit import aot_status
from hydro_model.trajectories import Trajectory, trajectory_from_params
from hydro_plant.plant import HydraulicManipulatorPlant, measure, truth


def valve_state(plant: HydraulicManipulatorPlant) -> ValveState:
    """What the plant's ``valve_states`` carries at the current sample (no safety layer: nothing locked)."""
    return ValveState(plant.spool, plant.applied_command, np.zeros(plant.n))


@dataclass
class RunResult:
    """Time series of one run; arrays are ``(N, n)`` unless noted."""

    controller: str
    joint_names: list[str]
    t: np.ndarray  # (N,) s
    series: dict[str, np.ndarray] = field(default_factory=dict)
    engine: str = "reference"  # which engine ran (and why not the compiled one)

    def metrics(self) -> dict[str, Any]:
        return tracking_metrics(self.controller, self.t, self.series["position"], self.series["reference"],
                                self.joint_names)

    def save(self, out: Path) -> None:
        out.mkdir(parents=True, exist_ok=True)
        arrays: dict[str, Any] = {"t": self.t, "joint_names": np.array(self.joint_names), **self.series}
        # uncompressed: deflating a 40 s run's 24 MB took longer than the compiled run itself
        np.savez(out / "timeseries.npz", **arrays)
        write_metrics(out / "metrics.json", self.metrics())


ENGINES = ("auto", "compiled", "reference")


def simulate(config: str | Path | dict[str, dict[str, Any]], controller_type: str | None, duration: float,
             progress: bool = False, overrides: dict[str, dict[str, Any]] | None = None, engine: str = "reference"
             ) -> RunResult:
    """Run the closed loop for ``duration`` [s] and return every signal sampled at each period.

    ``engine``: ``reference`` steps plant and controller from Python (pinocchio for the rigid
    body); ``compiled`` runs the same loop in one compiled call (:mod:`hydro_analysis.fastsim`) and
    raises :class:`HydroError` for a run it does not support; ``auto`` is ``compiled`` where
    supported, else ``reference``. ``RunResult.engine`` says which ran, and why. The default is
    ``reference``, the lockstep ROS stack's equal to the last bit; the compiled engine agrees with it
    to rounding (``hydro-sim``, ``hydro-compare`` and ``hydro-campaign`` use ``auto``).

    ``config`` is a params file or its sections (``{node: {dotted.name: value}}``, as
    :func:`~hydro_common.params_file.read_params_file` returns). ``overrides`` maps a node name
    (``plant``, ``controller``, ``/**``) to parameters that replace the file's.
    """
    if isinstance(config, dict):
        sections = {node: dict(values) for node, values in config.items()}
    else:
        sections = read_params_file(config)
    for node, values in (overrides or {}).items():
        sections.setdefault(node, {}).update(values)
    plant_values = node_params(sections, "plant")
    ctrl_values = node_params(sections, "controller")
    plant = HydraulicManipulatorPlant(plant_values)
    n = joint_count(plant_values)
    trajectory = trajectory_from_params(node_params(sections, "trajectory"), n)
    controller = make_controller(ctrl_values, controller_type)
    dt = plant.control_period
    steps = round(duration / dt)
    if engine not in ENGINES:
        raise HydroError(f"unknown engine {engine!r}; one of {', '.join(ENGINES)}")
    reason = None if engine == "reference" else unsupported(plant, controller, plant_values, ctrl_values)
    if engine == "compiled" and reason is not None:
        raise HydroError(f"the compiled engine does not support {reason}; use the reference engine")
    if engine != "reference" and reason is None:
        return _simulate_compiled(plant, controller, trajectory, steps, progress)
    note = "reference" if reason is None else f"reference (the compiled engine does not support {reason})"
    series: dict[str, np.ndarray] = {
        name: np.empty((steps, n))
        for name in ("position", "velocity", "effort", "pressure_1", "pressure_2", "reference",
                     "reference_velocity", "reference_acceleration", "command", "spool")
    }
    measured = not plant.sensors.ideal
    uses_valves = controller.uses_valve_states
    if measured:
        for name in ("position", "velocity", "pressure_1", "pressure_2"):
            series[f"measured_{name}"] = np.empty((steps, n))
    signals: dict[str, np.ndarray] = {}
    # controllers with a packed signal array are recorded without building a dict per update
    packed = controller.signal_array is not None
    names = list(controller.signals) if packed else []
    signal_table = np.zeros((steps, len(names), n)) if names else None
    t = np.arange(steps) * dt
    wall0 = time.perf_counter()
    next_report = 0.1
    for k in range(steps):
        tk = k * dt
        meas = measure(plant)
        ref = trajectory.sample(tk)
        valves = valve_state(plant) if uses_valves else None
        u = controller.update(tk, meas, ref, valves)
        true = truth(plant) if measured else meas
        series["position"][k] = true.position
        series["velocity"][k] = true.velocity
        series["effort"][k] = true.effort
        series["pressure_1"][k] = true.pressure_1
        series["pressure_2"][k] = true.pressure_2
        series["spool"][k] = plant.x[4 * n:5 * n]
        if measured:
            series["measured_position"][k] = meas.position
            series["measured_velocity"][k] = meas.velocity
            series["measured_pressure_1"][k] = meas.pressure_1
            series["measured_pressure_2"][k] = meas.pressure_2
        series["reference"][k] = ref.position
        series["reference_velocity"][k] = ref.velocity
        series["reference_acceleration"][k] = ref.acceleration
        series["command"][k] = u
        if signal_table is not None and (array := controller.signal_array) is not None:
            signal_table[k] = array
        else:
            for name, value in controller.signals.items():
                signals.setdefault(name, np.zeros((steps, n)))[k] = value
        if not np.all(np.isfinite(plant.x)):
            raise HydroError(f"the simulation diverged at t = {tk:.3f} s (non-finite state)")
        plant.step(u)
        if progress and (k + 1) / steps >= next_report:
            wall = time.perf_counter() - wall0
            print(f"  {controller.name}: {100 * (k + 1) / steps:3.0f} %  t = {(k + 1) * dt:6.2f} s  "
                  f"({(k + 1) * dt / wall:5.1f}x real time)", file=sys.stderr, flush=True)
            next_report += 0.1
    if signal_table is not None:
        signals = {name: signal_table[:, i, :] for i, name in enumerate(names)}
    for name, value in signals.items():
        series[f"signal.{name}"] = value
    return RunResult(controller.name, list(plant.joint_names), t, series, engine=note)


def _simulate_compiled(plant: HydraulicManipulatorPlant, controller: Controller, trajectory: Trajectory, steps: int,
                       progress: bool) -> RunResult:
    wall0 = time.perf_counter()
    values, signal_table, failed = run_compiled(plant, controller, trajectory, steps)
    dt = plant.control_period
    if failed >= 0:
        raise HydroError(f"the simulation diverged at t = {failed * dt:.3f} s (non-finite state)")
    series = dict(values)
    names = list(controller.signals)
    for i, name in enumerate(names):
        series[f"signal.{name}"] = signal_table[i]
    if progress:
        wall = time.perf_counter() - wall0
        print(f"  {controller.name}: 100 %  t = {steps * dt:6.2f} s in {wall:.2f} s ({steps * dt / wall:5.1f}x real "
              "time, compiled engine)", file=sys.stderr, flush=True)
    return RunResult(controller.name, list(plant.joint_names), np.arange(steps) * dt, series, engine="compiled")


@console
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="hydro-sim", description=__doc__.splitlines()[0])
    parser.add_argument("--config", required=True, help="ROS 2 params file (e.g. config/wrist_3dof.yaml)")
    parser.add_argument("--controller", choices=CONTROLLER_TYPES, default=None,
                        help="overrides the params file's controller_type")
    parser.add_argument("--duration", type=float, default=40.0, help="simulated seconds (default 40)")
    parser.add_argument("--out", required=True, type=Path, help="output folder: metrics.json, timeseries.npz")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")
    parser.add_argument("--engine", choices=ENGINES, default="auto",
                        help="compiled: the whole loop in machine code; reference: Python with pinocchio; "
                        "auto (default): compiled where it supports the run")
    add_override_argument(parser)
    args = parser.parse_args(argv)
    if not args.duration > 0.0:
        parser.error("--duration must be positive")
    try:
        config = read_with_overrides(args.config, args.set) if args.set else args.config
        sections = config if isinstance(config, dict) else read_params_file(config)
        for line in setup_warnings(node_params(sections, "controller"), node_params(sections, "plant")):
            print(f"hydro-sim: warning: {line}", file=sys.stderr)
        result = simulate(config, args.controller, args.duration, progress=not args.quiet, engine=args.engine)
    except HydroError as exc:
        print(f"hydro-sim: {exc}", file=sys.stderr)
        return 2
    result.save(args.out)
    print(format_table([result.metrics()]))
    print(f"engine: {result.engine}" + (f", kernels: {aot_status()}" if result.engine == "compiled" else ""))
    print(f"wrote {args.out / 'metrics.json'} and {args.out / 'timeseries.npz'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
