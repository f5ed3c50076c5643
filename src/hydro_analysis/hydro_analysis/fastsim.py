"""The compiled engine of ``hydro-sim``: the whole closed loop of a run in one machine-code call.

:func:`hydro_analysis.sim.simulate` with ``engine="reference"`` steps the plant and the controller
from Python (pinocchio for the rigid body); :func:`run_compiled` does the same loop, in the same
order (measure at ``t_k``, reference at ``t_k``, update, step), with the compiled plant period of
:mod:`hydro_plant.fast` and the compiled law of :mod:`hydro_controller.fast`. The reference and
the disturbances of eq. (43) are sampled up front by the same kernels the reference path calls
(vectorised over the run). The metrics agree with the reference path to rounding (tests).

The backstepping laws run compensated too (:mod:`hydro_controller.fast_compensation`).
:func:`unsupported` names the first feature of a run the compiled engine does not cover (the
reference path then runs it): a controller other than the backstepping family, the state filter, an
actuation delay that is not a whole number of periods, sensor noise, a URDF that is not a serial
revolute chain, and any parameter this engine does not know set away from its default (a feature
added after it).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hydro_common.params import ParamSpec, check_value
from hydro_controller.backstepping import BacksteppingController
from hydro_controller.base import Controller
from hydro_controller.compensation import CompensatedController
from hydro_controller.fast import CompiledBackstepping, update
from hydro_controller.fast import unsupported as law_unsupported
from hydro_controller.fast_compensation import CompiledCompensation, compensated_update, placeholder_args
from hydro_controller.fast_compensation import unsupported as compensation_unsupported
from hydro_controller.params import controller_specs
from hydro_model.jit import compiled
from hydro_model.kernels import joint_kinematics
from hydro_model.trajectories import Trajectory
from hydro_plant.fast import CompiledPlant, advance_period_into, period_workspace
from hydro_plant.fast import unsupported as plant_unsupported
from hydro_plant.plant import HydraulicManipulatorPlant, plant_specs

#: Series the compiled loop records, in its output order (the reference path's names).
SERIES = ("position", "velocity", "effort", "pressure_1", "pressure_2", "spool", "reference", "reference_velocity",
          "reference_acceleration", "command")

#: Parameters the compiled engine implements (a name, or a prefix ending in "."); any other one set
#: away from its default is a feature it does not know, and the reference path runs. ``load_holding.``
#: acts only when the plant node's safety layer locks the valves, which a simulation never does.
PLANT_KNOWN = ("joint_names", "control_rate_hz", "robot_description_file", "reference.", "actuator.", "valve.",
               "hydraulics.", "payload.", "friction.", "actuation.delay", "integration.", "initial.", "sensors.",
               "disturbance.", "load_holding.", "end_stops")
CONTROLLER_KNOWN = ("joint_names", "control_rate_hz", "robot_description_file", "reference.", "actuator.",
                    "valve.flow_gain", "hydraulics.", "payload.", "gains.", "nn1.", "nn2.", "acceleration.",
                    "controller_type", "pid.", "timing.", "valve.time_constant", "valve.compensation_time_constant",
                    "valve_states.use")


def _unknown_feature(specs: tuple[ParamSpec, ...], values: dict[str, Any], known: tuple[str, ...], n: int,
                     node: str) -> str | None:
    for spec in specs:
        if spec.name in values and not any(spec.name == k or (k.endswith(".") and spec.name.startswith(k))
                                           for k in known):
            default = spec.default
            if isinstance(default, (int, float)) and spec.is_array:
                default = [default] * n
            try:
                same = np.array_equal(np.asarray(check_value(spec, values[spec.name], n)),
                                      np.asarray(check_value(spec, default, n)))
            except (ValueError, TypeError):
                same = False
            if not same:
                return f"{node}.{spec.name}"
    return None


def unsupported(plant: HydraulicManipulatorPlant, controller: Controller, plant_values: dict[str, Any],
                controller_values: dict[str, Any]) -> str | None:
    """Why the compiled engine cannot run this loop, or ``None`` when it can."""
    law_reason = (compensation_unsupported(controller) if isinstance(controller, CompensatedController)
                  else law_unsupported(controller))
    reason = (law_reason or plant_unsupported(plant)
              or _unknown_feature(plant_specs(), plant_values, PLANT_KNOWN, plant.n, "plant")
              or _unknown_feature(controller_specs(), controller_values, CONTROLLER_KNOWN, plant.n, "controller"))
    return reason


@compiled
def _loop(steps: int, delay: int, x: np.ndarray, no_lag: np.ndarray, h: float, substeps: int, d1: np.ndarray,
          d2: np.ndarray, ref: np.ndarray, series: np.ndarray, signal_table: np.ndarray, signals: np.ndarray,
          pargs: tuple[Any, ...], cargs: tuple[Any, ...], dt: float, compensated: bool, use_valves: bool,
          comp: tuple[Any, ...]) -> tuple[np.ndarray, int]:  # pragma: no cover - compiled
    """``steps`` control periods, the command of period ``k`` acting over period ``k + delay``; returns
    the final state and the first period whose state is not finite (``-1`` if none), where it stops.
    ``compensated``: the law is :func:`~hydro_controller.fast_compensation.compensated_update` with
    ``comp`` (``use_valves``: on the plant's spool and held valves, as ``valve_states``), else
    :func:`~hydro_controller.fast.update`.
    ``series`` is ``(len(SERIES), steps, n)``, ``signal_table`` ``(signals, steps, n)``: each series
    one contiguous block, as the files take it. Nothing is allocated per period but what the law's
    update allocates."""
    n = no_lag.size
    ws = period_workspace(n)
    table, is_cylinder = pargs[0], pargs[1]
    y, v, p1, p2, acting = np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.zeros(n)
    spool, held = np.empty(n if use_valves else 0), np.zeros(n)
    rows = signals.shape[0]
    x = x.copy()
    for k in range(steps):
        for i in range(n):
            y[i] = x[i]
            v[i] = x[n + i]
            p1[i] = x[2 * n + i]
            p2[i] = x[3 * n + i]
        if compensated:
            if use_valves:  # valve_states: the spool, and held where the command acting is 0 (ValveState.held)
                for i in range(n):
                    spool[i] = x[4 * n + i]
                    held[i] = 1.0 if acting[i] == 0.0 else 0.0
            u = compensated_update(k * dt, y, v, p1, p2, ref[0, k], ref[1, k], ref[2, k], ref[3, k], spool, held,
                                   comp, cargs)
        else:
            u = update(y, v, p1, p2, ref[0, k], ref[1, k], ref[2, k], ref[3, k], *cargs)
        for i in range(n):
            _, S, _ = joint_kinematics(is_cylinder[i], y[i], table[0, i], table[1, i], table[2, i], table[3, i])
            series[0, k, i] = y[i]
            series[1, k, i] = v[i]
            series[2, k, i] = S * (table[4, i] * p1[i] - table[5, i] * p2[i])  # eq. (14), the plant's actuator_torque
            series[3, k, i] = p1[i]
            series[4, k, i] = p2[i]
            series[5, k, i] = x[4 * n + i]
            series[6, k, i] = ref[0, k, i]
            series[7, k, i] = ref[1, k, i]
            series[8, k, i] = ref[2, k, i]
            series[9, k, i] = u[i]
            for r in range(rows):
                signal_table[r, k, i] = signals[r, i]
        for i in range(x.size):
            if not np.isfinite(x[i]):
                return x, k
        if k >= delay:
            for i in range(n):
                acting[i] = series[9, k - delay, i]
        advance_period_into(x, acting, no_lag, h, substeps, d1[k], d2[k], table, is_cylinder, pargs[2], pargs[3],
                            pargs[4], pargs[5], pargs[6], ws)
    return x, -1


def run_compiled(plant: HydraulicManipulatorPlant, controller: Controller, trajectory: Trajectory, steps: int
                 ) -> tuple[dict[str, np.ndarray], np.ndarray, int]:
    """Run ``steps`` periods from the plant's and controller's current state; returns the series
    (:data:`SERIES`, each ``(steps, n)``), the signal table ``(signals, steps, n)`` and the first
    non-finite period (``-1`` if none). The plant and the controller end in the run's final state."""
    cp = CompiledPlant(plant)
    compensation: CompiledCompensation | None = None
    if isinstance(controller, CompensatedController):
        compensation = CompiledCompensation(controller)  # raises ValueError for what it does not cover
        law = compensation.law
    elif isinstance(controller, BacksteppingController):
        law = CompiledBackstepping(controller)
    else:
        raise ValueError(f"the compiled engine does not support the {controller.name} controller")
    n, dt = plant.n, plant.control_period
    t = np.arange(steps) * dt
    ref = np.ascontiguousarray(trajectory.samples(t))
    # Delta_t1, Delta_t2 at every stage time t_k + j h / 2 of every period, as plant.advance asks them
    stage_times = (np.arange(plant.steps, plant.steps + steps) * dt)[:, None] + cp.half_steps * cp.step
    d1, d2 = plant.disturbance.over(stage_times.ravel())
    d1 = np.ascontiguousarray(d1.reshape(steps, -1, n))
    d2 = np.ascontiguousarray(d2.reshape(steps, -1, n))
    series = np.zeros((len(SERIES), steps, n))
    signals = law.args[9]
    signal_table = np.zeros((signals.shape[0], steps, n))
    pargs = (*cp.args, cp.chain.arrays())
    if plant.steps != 0 or plant.schedule.in_flight:
        raise ValueError("the compiled engine runs a plant from its reset state")
    comp = (compensation.args if compensation is not None
            else placeholder_args(n, cp.args[0], cp.args[1], pargs[-1], period_workspace(n)))
    use_valves = compensation is not None and bool(getattr(controller, "uses_valve_states", False))
    x, failed = _loop(steps, cp.delay, plant.x.copy(), cp.no_lag, cp.step, plant.substeps, d1, d2, ref, series,
                      signal_table, signals, pargs, law.args, dt, compensation is not None, use_valves, comp)
    done = steps if failed < 0 else failed
    plant.x = x
    plant.steps += done
    plant.t = plant.steps * plant.control_period
    if compensation is not None:
        compensation.store()
    else:
        law.store()
    inner = controller.inner if isinstance(controller, CompensatedController) else controller
    clock = getattr(inner, "clock", None)
    if clock is not None and done > 0:
        # the last sample the compiled run answered (the compensated law answers it at t + D)
        clock.previous = (done - 1) * dt + (compensation.controller.predictor.delay if compensation is not None
                                            else 0.0)
    return {name: series[i] for i, name in enumerate(SERIES)}, signal_table, failed
