"""The compiled engine of ``hydro-sim``: the whole closed loop of a run in one machine-code call.

:func:`hydro_analysis.sim.simulate` with ``engine="reference"`` steps the plant and the controller
from Python (pinocchio for the rigid body); :func:`run_compiled` does the same loop, in the same
order (measure at ``t_k``, reference at ``t_k``, update, step), with the compiled plant period of
:mod:`hydro_plant.fast` and the compiled law of :mod:`hydro_controller.fast` (PID's in
:func:`_pid_loop`). The reference is sampled up front by the same kernels the reference path calls
(vectorised over the run); the disturbances of eq. (43) in the loop, each period's stage times with
the operations of :meth:`~hydro_model.disturbances.Disturbance.over` (equal bit for bit; tables of
the run, about 10 MB at 40 s and several times that in numpy's temporaries, had cost 7 % of a run).
The metrics agree with the reference path to rounding (tests).

The backstepping laws run compensated too, with the state filter
(:mod:`hydro_controller.fast_compensation`), and the sensors' noise is drawn up front from their
seeded generator (:meth:`~hydro_plant.sensors.Sensors.draw_run`), so both engines see the same noise.
:func:`unsupported` names the first feature of a run the compiled engine does not cover (the
reference path then runs it): a compensated law other than the backstepping family, an actuation
delay inside an RK4 substep, a URDF that is not a serial revolute chain, and any parameter
this engine does not know set away from its default (a feature added after it).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from hydro_common.params import ParamSpec, check_value
from hydro_controller.base import Controller
from hydro_controller.compensation import CompensatedController
from hydro_controller.fast import CompiledBackstepping, update_into
from hydro_controller.fast import unsupported as law_unsupported
from hydro_controller.fast_compensation import OUT_ROW, CompiledCompensation, compensated_update_into, placeholder_args
from hydro_controller.fast_compensation import unsupported as compensation_unsupported
from hydro_controller.params import controller_specs
from hydro_controller.pid import PidArrays
from hydro_model.disturbances import Disturbance
from hydro_model.jit import compiled, inlined, uncounted
from hydro_model.kernels import joint_kinematics
from hydro_model.trajectories import PaperSine, Trajectory, paper_sine_shape
from hydro_plant.fast import CompiledPlant, advance_period_into, period_workspace
from hydro_plant.fast import unsupported as plant_unsupported
from hydro_plant.plant import HydraulicManipulatorPlant, measure, plant_specs

#: Series the compiled loop records, in its output order (the reference path's names).
SERIES = ("position", "velocity", "effort", "pressure_1", "pressure_2", "spool", "reference", "reference_velocity",
          "reference_acceleration", "command")
#: What the controller saw, recorded after :data:`SERIES` where the sensors are not ideal.
MEASURED = ("measured_position", "measured_velocity", "measured_pressure_1", "measured_pressure_2")

#: Parameters the compiled engine implements (a name, or a prefix ending in "."); any other one set
#: away from its default is a feature it does not know, and the reference path runs. ``load_holding.``
#: acts only when the plant node's safety layer locks the valves, which a simulation never does.
PLANT_KNOWN = ("joint_names", "control_rate_hz", "robot_description_file", "reference.", "actuator.", "valve.",
               "hydraulics.", "payload.", "friction.", "actuation.delay", "integration.", "initial.", "sensors.",
               "disturbance.", "load_holding.", "end_stops")
CONTROLLER_KNOWN = ("joint_names", "control_rate_hz", "robot_description_file", "reference.", "actuator.",
                    "valve.flow_gain", "hydraulics.", "payload.", "gains.", "nn1.", "nn2.", "acceleration.",
                    "controller_type", "pid.", "timing.", "valve.time_constant", "valve.compensation_time_constant",
                    "valve_states.use", "state_filter.")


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
    arrays = controller.state_arrays()
    kernel = None if arrays is None else arrays.kernel
    if kernel == "compensated":
        law_reason = compensation_unsupported(controller)
    else:
        law_reason = None if kernel == "pid" else law_unsupported(controller)
    reason = (law_reason or plant_unsupported(plant)
              or _unknown_feature(plant_specs(), plant_values, PLANT_KNOWN, plant.n, "plant")
              or _unknown_feature(controller_specs(), controller_values, CONTROLLER_KNOWN, plant.n, "controller"))
    return reason


def disturbance_arrays(disturbance: Disturbance) -> tuple[np.ndarray, np.ndarray] | None:
    """What :func:`_disturbances_into` takes for ``disturbance``: its ``(8, n)`` table (torque offset,
    amplitude, frequency, reference-velocity gain, force-rate offset, amplitude, frequency, then the
    reference's amplitude) and its switches ``(6,)`` (enabled, torque sine, force-rate sine, with the
    reference's velocity, the reference's frequency [rad/s] and ramp rate [1/s^3]); ``None`` where
    the reference of its ``x1d_dot`` term is not eq. (44)'s (the loop then takes tables up front)."""
    d = disturbance
    reference = d.reference
    if reference is not None and not isinstance(reference, PaperSine):
        return None
    zero = np.zeros_like(d.t_offset)
    table = np.ascontiguousarray(np.vstack([d.t_offset, d.t_amp, d.t_freq, d.t_ref_gain, d.f_offset, d.f_amp,
                                            d.f_freq, zero if reference is None else reference.amplitude]),
                                 dtype=float)
    switches = np.array([float(d.enabled), float(d._t_sine), float(d._f_sine), float(reference is not None),
                         0.0 if reference is None else reference.frequency,
                         0.0 if reference is None else reference.ramp_rate])
    return table, switches


@compiled
def _disturbances_into(t0: float, offsets: np.ndarray, table: np.ndarray, switches: np.ndarray, d1: np.ndarray,
                       d2: np.ndarray) -> None:  # pragma: no cover - compiled
    """``Delta_t1``, ``Delta_t2`` of eq. (43) at the times ``t0 + offsets[j]`` [s] into the rows of
    ``d1``, ``d2`` ``(offsets.size, n)``: :meth:`~hydro_model.disturbances.Disturbance.over` with the
    same operations in the same order (equal to it bit for bit), for the arrays of
    :func:`disturbance_arrays`, without its tables of the whole run."""
    n = d1.shape[1]
    if switches[0] == 0.0:
        d1[:] = 0.0
        d2[:] = 0.0
        return
    for j in range(offsets.size):
        t = t0 + offsets[j]
        rate = paper_sine_shape(t, switches[4], switches[5])[1] if switches[3] != 0.0 else 0.0
        for i in range(n):
            a = table[0, i] + table[1, i] * math.sin(table[2, i] * t) if switches[1] != 0.0 else table[0, i]
            if switches[3] != 0.0:
                a = a + table[3, i] * (table[7, i] * rate)
            d1[j, i] = a + 0.0
            b = table[4, i] + table[5, i] * math.sin(table[6, i] * t) if switches[2] != 0.0 else table[4, i]
            d2[j, i] = b + 0.0


@inlined
def _period_disturbances(k: int, dt: float, d1: np.ndarray, d2: np.ndarray, offsets: np.ndarray, table: np.ndarray,
                         switches: np.ndarray, rows1: np.ndarray, rows2: np.ndarray
                         ) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover - compiled
    """Period ``k``'s stage disturbances: the rows of the tables ``d1``, ``d2`` made up front, or,
    where those have no periods, :func:`_disturbances_into` into ``rows1``, ``rows2``."""
    if d1.shape[0] > 0:
        return d1[k], d2[k]
    _disturbances_into(k * dt, offsets, table, switches, rows1, rows2)
    return rows1, rows2


@inlined
def _read(k: int, x: np.ndarray, noise: np.ndarray, resolution: np.ndarray, truth: np.ndarray, measured: np.ndarray,
          series: np.ndarray) -> None:  # pragma: no cover - compiled
    """The true ``[y, y_dot, p1, p2]`` of period ``k`` into ``truth`` ``(4, n)`` and what the sensors read
    (:meth:`~hydro_plant.sensors.Sensors.read`: the noise, then the encoder's quantiser on the noisy
    angle) into ``measured`` and the :data:`MEASURED` rows of ``series``; ``noise`` with no rows: ideal."""
    n = truth.shape[1]
    for r in range(4):
        for i in range(n):
            truth[r, i] = x[r * n + i]
            measured[r, i] = truth[r, i]
    if noise.shape[0] == 0:
        return
    for r in range(4):
        for i in range(n):
            value = truth[r, i] + noise[k, r * n + i]
            if r == 0 and resolution[i] > 0.0:
                value = np.rint(value / resolution[i]) * resolution[i]
            measured[r, i] = value
            series[len(SERIES) + r, k, i] = value


@inlined
def _record_and_advance(k: int, x: np.ndarray, u: np.ndarray, truth: np.ndarray, acting: np.ndarray, delay: int,
                        switch: int, no_lag: np.ndarray, h: float, substeps: int, d1: np.ndarray, d2: np.ndarray,
                        ref: np.ndarray, series: np.ndarray, signal_table: np.ndarray, signals: np.ndarray,
                        pargs: tuple[Any, ...], ws: tuple[Any, ...]) -> bool:  # pragma: no cover - compiled
    """Record period ``k`` (:data:`SERIES` and the law's signals), then advance the plant over it, the
    command of period ``k - delay`` acting from substep ``switch`` (``acting`` until then, and after:
    the command acting at the period's end); False, without advancing, if the state is not finite.
    ``d1``, ``d2`` are the period's stage disturbances ``(2 substeps + 1, n)``."""
    n = u.size
    table, is_cylinder = pargs[0], pargs[1]
    for i in range(n):
        _, S, _ = joint_kinematics(is_cylinder[i], truth[0, i], table[0, i], table[1, i], table[2, i], table[3, i])
        series[0, k, i] = truth[0, i]
        series[1, k, i] = truth[1, i]
        series[2, k, i] = S * (table[4, i] * truth[2, i] - table[5, i] * truth[3, i])  # eq. (14), actuator_torque
        series[3, k, i] = truth[2, i]
        series[4, k, i] = truth[3, i]
        series[5, k, i] = x[4 * n + i]
        series[6, k, i] = ref[0, k, i]
        series[7, k, i] = ref[1, k, i]
        series[8, k, i] = ref[2, k, i]
        series[9, k, i] = u[i]
        for r in range(signals.shape[0]):
            signal_table[r, k, i] = signals[r, i]
    for i in range(x.size):
        if not np.isfinite(x[i]):
            return False
    if switch > 0:  # the substeps before the switch under the command acting until then
        advance_period_into(x, acting, no_lag, h, switch, d1[:2 * switch + 1], d2[:2 * switch + 1], table,
                            is_cylinder, pargs[2], pargs[3], pargs[4], pargs[5], pargs[6], ws)
    if k >= delay:
        for i in range(n):
            acting[i] = series[9, k - delay, i]
    advance_period_into(x, acting, no_lag, h, substeps - switch, d1[2 * switch:], d2[2 * switch:], table,
                        is_cylinder, pargs[2], pargs[3], pargs[4], pargs[5], pargs[6], ws)
    return True


@compiled
def _loop(steps: int, delay: int, switch: int, x: np.ndarray, no_lag: np.ndarray, h: float, substeps: int,
          dist: tuple[Any, ...], ref: np.ndarray, series: np.ndarray, signal_table: np.ndarray,
          signals: np.ndarray, pargs: tuple[Any, ...], cargs: tuple[Any, ...], dt: float, compensated: bool,
          use_valves: bool, comp: tuple[Any, ...], noise: np.ndarray, resolution: np.ndarray
          ) -> tuple[np.ndarray, int]:  # pragma: no cover - compiled
    """``steps`` control periods of a backstepping law, the command of period ``k`` acting from substep
    ``switch`` of period ``k + delay`` (the one before it until then); returns the final state and the
    first period whose state is not finite (``-1`` if none), where it stops.
    ``compensated``: the law is :func:`~hydro_controller.fast_compensation.compensated_update_into` with
    ``comp`` (``use_valves``: on the plant's spool and held valves, as ``valve_states``), else
    :func:`~hydro_controller.fast.update_into`.
    ``dist`` is the disturbances' :func:`_period_disturbances` takes (``d1``, ``d2``, then the rest).
    ``noise`` is the sensors' ``(steps, 4 n)`` (:meth:`~hydro_plant.sensors.Sensors.draw_run`; 0 rows for
    ideal sensors), ``resolution`` each encoder's step [rad] (0: none). ``series`` is
    ``(len(SERIES), steps, n)``, or ``(len(SERIES) + len(MEASURED), steps, n)`` with the readings;
    ``signal_table`` ``(signals, steps, n)``: each series one contiguous block, as the files take it.
    The periods run in :func:`_periods_into`, which allocates nothing."""
    n = no_lag.size
    work = (np.empty((4, n)), np.empty((4, n)), np.zeros(n), np.empty(n if use_valves else 0), np.zeros(n))
    x = x.copy()
    failed = _periods_into(steps, delay, switch, x, no_lag, h, substeps, dist, ref, series, signal_table, signals,
                           pargs, cargs, dt, compensated, use_valves, comp, noise, resolution, period_workspace(n),
                           work)
    return x, failed


@uncounted
def _periods_into(steps: int, delay: int, switch: int, x: np.ndarray, no_lag: np.ndarray, h: float, substeps: int,
                  dist: tuple[Any, ...], ref: np.ndarray, series: np.ndarray, signal_table: np.ndarray,
                  signals: np.ndarray, pargs: tuple[Any, ...], cargs: tuple[Any, ...], dt: float, compensated: bool,
                  use_valves: bool, comp: tuple[Any, ...], noise: np.ndarray, resolution: np.ndarray,
                  ws: tuple[Any, ...], work: tuple[np.ndarray, ...]) -> int:  # pragma: no cover - compiled
    """:func:`_loop`'s periods on ``x`` in place, in the plant's workspace ``ws`` and ``work`` (the true
    and measured state ``(4, n)``, the command acting, the spool and held valves as ``valve_states``);
    returns the first period whose state is not finite, or ``-1``. Allocates nothing and counts no
    references."""
    n = no_lag.size
    truth, measured, acting, spool, held = work
    d1, d2, offsets, dtable, switches, rows1, rows2 = dist
    for k in range(steps):
        _read(k, x, noise, resolution, truth, measured, series)
        dk1, dk2 = _period_disturbances(k, dt, d1, d2, offsets, dtable, switches, rows1, rows2)
        if compensated:
            if use_valves:  # valve_states: the spool, and held where the command acting is 0 (ValveState.held)
                for i in range(n):
                    spool[i] = x[4 * n + i]
                    held[i] = 1.0 if acting[i] == 0.0 else 0.0
            compensated_update_into(k * dt, measured[0], measured[1], measured[2], measured[3], ref[0, k], ref[1, k],
                                    ref[2, k], ref[3, k], spool, held, comp, cargs)
            u = comp[-1][0][OUT_ROW]  # the command out
        else:
            update_into(measured[0], measured[1], measured[2], measured[3], ref[0, k], ref[1, k], ref[2, k],
                        ref[3, k], *cargs)
            u = cargs[-1][0]  # the law's out rows: u, hat Delta_t1
        if not _record_and_advance(k, x, u, truth, acting, delay, switch, no_lag, h, substeps, dk1, dk2, ref, series,
                                   signal_table, signals, pargs, ws):
            return k
    return -1


@compiled
def _pid_loop(steps: int, delay: int, switch: int, x: np.ndarray, no_lag: np.ndarray, h: float, substeps: int,
              dist: tuple[Any, ...], ref: np.ndarray, series: np.ndarray, signal_table: np.ndarray,
              pargs: tuple[Any, ...], gains: np.ndarray, integral: np.ndarray, dt: float, use_valves: bool,
              noise: np.ndarray, resolution: np.ndarray) -> tuple[np.ndarray, int]:  # pragma: no cover - compiled
    """:func:`_loop` with :class:`~hydro_controller.pid.PidController`'s law: ``gains`` ``(5, n)`` are
    kp, ki, kd, the velocity feedforward and the integral's bound [rad*s], ``integral`` [rad*s] is
    advanced in place; the signals are ``z1`` and ``integral``."""
    n = no_lag.size
    ws = period_workspace(n)
    truth, measured, acting = np.empty((4, n)), np.empty((4, n)), np.zeros(n)
    signals = np.zeros((2, n))
    u = np.empty(n)
    x = x.copy()
    d1, d2, offsets, dtable, switches, rows1, rows2 = dist
    for k in range(steps):
        _read(k, x, noise, resolution, truth, measured, series)
        dk1, dk2 = _period_disturbances(k, dt, d1, d2, offsets, dtable, switches, rows1, rows2)
        for i in range(n):
            e = ref[0, k, i] - measured[0, i]
            held = use_valves and acting[i] == 0.0  # ValveState.held: nothing integrates
            value = integral[i] + (0.0 if held else dt) * e
            integral[i] = min(max(value, -gains[4, i]), gains[4, i])
            u[i] = (gains[0, i] * e + gains[1, i] * integral[i] + gains[2, i] * (ref[1, k, i] - measured[1, i])
                    + gains[3, i] * ref[1, k, i])
            u[i] = min(max(u[i], -1.0), 1.0)
            signals[0, i] = -e
            signals[1, i] = integral[i]
        if not _record_and_advance(k, x, u, truth, acting, delay, switch, no_lag, h, substeps, dk1, dk2, ref, series,
                                   signal_table, signals, pargs, ws):
            return x, k
    return x, -1


def run_compiled(plant: HydraulicManipulatorPlant, controller: Controller, trajectory: Trajectory, steps: int
                 ) -> tuple[dict[str, np.ndarray], np.ndarray, int]:
    """Run ``steps`` periods from the plant's and controller's current state; returns the series
    (:data:`SERIES`, and :data:`MEASURED` with non-ideal sensors, each ``(steps, n)``), the signal
    table ``(signals, steps, n)`` and the first non-finite period (``-1`` if none). The plant and the
    controller end in the run's final state."""
    cp = CompiledPlant(plant)
    if plant.steps != 0 or plant.schedule.in_flight:
        raise ValueError("the compiled engine runs a plant from its reset state")
    compensation: CompiledCompensation | None = None
    law: CompiledBackstepping | None = None
    pid: PidArrays | None = None
    use_valves = controller.uses_valve_states
    arrays = controller.state_arrays()  # the law's compiled kernel, by the arrays it hands out
    if arrays is not None and arrays.kernel == "compensated":
        _design_state_filter(plant, arrays.controller, use_valves)
        compensation = CompiledCompensation(controller)  # raises ValueError for what it does not cover
        law = compensation.law
    elif arrays is not None and arrays.kernel == "backstepping":
        law = CompiledBackstepping(arrays)
    elif arrays is not None and arrays.kernel == "pid":
        pid = arrays
    else:
        raise ValueError(f"the compiled engine does not support the {controller.name} controller")
    n, dt = plant.n, plant.control_period
    ref = np.ascontiguousarray(trajectory.samples(np.arange(steps) * dt))
    # Delta_t1, Delta_t2 at every stage time t_k + j h / 2 of every period, as plant.advance asks them:
    # made in the loop, or, for a reference of the x1d_dot term other than eq. (44)'s, tables up front
    offsets = cp.half_steps * cp.step
    stages = offsets.size
    arrays_of = disturbance_arrays(plant.disturbance)
    if arrays_of is None:
        stage_times = (np.arange(plant.steps, plant.steps + steps) * dt)[:, None] + offsets
        d1, d2 = plant.disturbance.over(stage_times.ravel())
        d1 = np.ascontiguousarray(d1.reshape(steps, -1, n))
        d2 = np.ascontiguousarray(d2.reshape(steps, -1, n))
        arrays_of = (np.zeros((8, n)), np.zeros(6))
    else:
        d1 = d2 = np.zeros((0, stages, n))
    dist = (d1, d2, offsets, *arrays_of, np.zeros((stages, n)), np.zeros((stages, n)))
    sensors = plant.sensors
    measured = not sensors.ideal
    series = np.zeros((len(SERIES) + (len(MEASURED) if measured else 0), steps, n))
    pargs = (*cp.args, cp.chain.arrays())
    noise = sensors.draw_run(steps) if measured else np.zeros((0, 4 * n))
    resolution = np.ascontiguousarray(sensors.resolution, dtype=float)
    grid = (steps, cp.delay, cp.delay_substep, plant.x.copy(), cp.no_lag, cp.step, plant.substeps, dist, ref,
            series)
    if law is None:
        assert pid is not None
        signal_table = np.zeros((2, steps, n))
        integral = pid.integral
        x, failed = _pid_loop(*grid, signal_table, pargs, pid.gains, integral, dt, use_valves, noise, resolution)
        pid.law.unpack(integral, signal_table[0, -1].copy())
    else:
        signals = law.args[9]
        signal_table = np.zeros((signals.shape[0], steps, n))
        comp = (compensation.args if compensation is not None
                else placeholder_args(n, cp.args[0], cp.args[1], pargs[-1], period_workspace(n)))
        x, failed = _loop(*grid, signal_table, signals, pargs, law.args, dt, compensation is not None,
                          use_valves and compensation is not None, comp, noise, resolution)
        if compensation is not None:
            compensation.store()
        else:
            law.store()
    done = steps if failed < 0 else failed
    plant.x = x
    plant.steps += done
    plant.t = plant.steps * plant.control_period
    clock = law.controller.clock if law is not None else pid.law.clock if pid is not None else None
    if clock is not None and done > 0:
        # the last sample the compiled run answered (the compensated law answers it at t + D)
        clock.previous = (done - 1) * dt + (compensation.controller.predictor.delay if compensation is not None
                                            else 0.0)
    names = SERIES + (MEASURED if measured else ())
    return {name: series[i] for i, name in enumerate(names)}, signal_table, failed


def _design_state_filter(plant: HydraulicManipulatorPlant, controller: CompensatedController, use_valves: bool
                         ) -> None:
    """The state filter's gain, as the predictor designs it at the first sample (from that sample's
    reading and spool), where the controller has a state filter."""
    predictor = controller.predictor
    if predictor.kalman_design is not None and predictor.kalman_gain is None:
        spool = np.array(plant.spool, dtype=float) if use_valves else np.zeros(plant.n)
        predictor.kalman_gain = predictor._design_kalman(measure(plant), spool)
