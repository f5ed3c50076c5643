"""The plant's control period as one compiled function, for the fast simulation path.

:meth:`HydraulicManipulatorPlant.advance <hydro_plant.plant.HydraulicManipulatorPlant.advance>` is
the reference: it calls pinocchio's ABA from Python at every RK4 stage.
:func:`~hydro_model.period.advance_period` runs the same substeps with the same kernels
(:func:`~hydro_model.kernels.stage_rates_into`, :func:`~hydro_model.kernels.rk4_combine`) and the
compiled rigid body of :mod:`hydro_model.chain` in place of pinocchio, without leaving machine code. It covers what
:func:`unsupported` does not name: an actuation delay on the grid of RK4 substeps (commands then
act from a substep's start, :func:`delay_on_grid`). It integrates the truth: the caller reads the sensors
(the compiled engine, :mod:`hydro_analysis.fastsim`, from :meth:`~hydro_plant.sensors.Sensors.draw_run`).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from hydro_model import jit
from hydro_model.chain import SerialChain, chain_of
from hydro_model.period import advance_period, advance_period_into, advance_pieces_into, period_workspace
from hydro_plant.actuation import SNAP, split_switches
from hydro_plant.plant import HydraulicManipulatorPlant


def unsupported(plant: HydraulicManipulatorPlant) -> str | None:
    """Why :func:`advance_period` cannot stand in for ``plant.step``, or ``None`` when it can."""
    if delay_on_grid(plant) is None:
        return "an actuation.delay that is not a whole number of RK4 substeps (integration.substeps)"
    if chain_of(plant.rigid_body) is None:
        return "the URDF is not a serial chain of revolute joints"
    return None


def delay_on_grid(plant: HydraulicManipulatorPlant) -> tuple[int, int] | None:
    """The actuation delay as whole control periods and the substep a command starts acting at, or
    ``None`` when it would switch inside a substep (as
    :meth:`~hydro_plant.plant.HydraulicManipulatorPlant.advance` places a switch, within ``SNAP``)."""
    periods, offset = plant.schedule.normalise(0, plant.actuation_delay)
    if offset == 0.0:
        return periods, 0
    h = plant.control_period / plant.substeps
    i = min(int(offset // h), plant.substeps - 1)
    r = offset - i * h
    if r <= SNAP * h:
        return periods, i
    if r >= (1.0 - SNAP) * h:
        return periods, i + 1
    return None


class CompiledPlant:
    """The arguments :func:`advance_period` takes for one plant, packed once."""

    def __init__(self, plant: HydraulicManipulatorPlant) -> None:
        reason = unsupported(plant)
        if reason is not None:
            raise ValueError(f"the compiled plant does not support {reason}")
        h = plant.hydraulics
        self.chain = SerialChain(plant.rigid_body)
        self.no_lag = plant.valves.no_lag.astype(np.float64)
        self.step = plant.control_period / plant.substeps
        self.args = (plant._table, h.linkage.is_cylinder, h.ps, h.pr, h.beta, plant.joint_friction.smoothing_velocity)
        self.half_steps = plant._half_steps
        #: the command handed over at period k acts from substep ``delay_substep`` of period k + delay
        #: (null before the first)
        self.delay, self.delay_substep = delay_on_grid(plant) or (0, 0)


def compiled_period(plant: HydraulicManipulatorPlant) -> Callable[..., np.ndarray] | None:
    """A period's integration of ``plant`` as one compiled call, a drop-in for its :attr:`integrate
    <hydro_plant.plant.HydraulicManipulatorPlant.integrate>`; ``None`` where the URDF is not a serial chain.

    The realtime plant node uses it: there a period is split at each command's measured arrival,
    which :func:`advance_period` (a command held over whole periods) does not do. The split is the
    reference's (:func:`~hydro_plant.actuation.split_switches`, the same stage times), the plant's own
    :meth:`~hydro_plant.plant.HydraulicManipulatorPlant.advance` keeps the schedule, the sensors and
    the safety layer, and the period's RK4 steps leave Python in one call. It reads the plant's
    parameter table at each call (the safety layer edits it in place).
    """
    if chain_of(plant.rigid_body) is None:
        return None
    n, substeps = plant.n, plant.substeps
    chain = SerialChain(plant.rigid_body).arrays()
    hyd = plant.hydraulics
    is_cylinder, ps, pr, beta = hyd.linkage.is_cylinder, hyd.ps, hyd.pr, hyd.beta
    v_smooth = plant.joint_friction.smoothing_velocity
    ws = period_workspace(n)
    no_lag = plant.valves.no_lag.astype(np.float64)
    h = plant.control_period / substeps
    grid = plant._half_steps * h  # the stage times of the substeps, after the period's start [s]
    # each kernel bound at its first call: the arguments' types are the same at every call
    bound: dict[str, Callable[..., None]] = {}

    def integrate(x: np.ndarray, u: np.ndarray, switches: list[tuple[float, np.ndarray]]) -> np.ndarray:
        x = x.copy()
        t0 = plant.t
        if not switches:
            d1, d2 = plant.disturbance.over(t0 + grid)
            whole = (x, u, no_lag, h, substeps, d1, d2, plant._table, is_cylinder, ps, pr, beta, v_smooth, chain, ws)
            if "whole" not in bound:
                bound["whole"] = jit.bind(advance_period_into, *whole)
            bound["whole"](*whole)
            return x
        on_grid, inside = split_switches(switches, h, substeps)
        us: list[np.ndarray] = []
        hs: list[float] = []
        rows: list[int] = []
        times = [t0 + grid]
        row = grid.size  # the pieces' stage times follow the substeps'
        for k in range(substeps):
            u = on_grid.get(k, u)
            if k not in inside:
                us.append(u)
                hs.append(h)
                rows.append(2 * k)
                continue
            start = 0.0
            for r, nxt in [*inside[k], (h, None)]:
                piece = r - start
                if piece > 0.0:
                    us.append(u)
                    hs.append(piece)
                    rows.append(row)
                    times.append(t0 + k * h + start + np.array([0.0, 0.5 * piece, piece]))
                    row += 3
                if nxt is not None:
                    start, u = r, nxt
        d1, d2 = plant.disturbance.over(np.concatenate(times))
        split = (x, np.array(us), np.array(hs), np.array(rows, dtype=np.int64), no_lag, d1, d2, plant._table,
                 is_cylinder, ps, pr, beta, v_smooth, chain, ws)
        if "split" not in bound:
            bound["split"] = jit.bind(advance_pieces_into, *split)
        bound["split"](*split)
        return x

    return integrate


__all__ = ["CompiledPlant", "advance_period", "advance_period_into", "compiled_period", "delay_on_grid",
           "period_workspace", "unsupported"]
