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

from hydro_model.chain import SerialChain, chain_of
from hydro_model.period import advance_period, advance_period_into, period_workspace
from hydro_plant.actuation import SNAP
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
        self.no_lag = plant._no_lag.astype(np.float64)
        self.step = plant.control_period / plant.substeps
        self.args = (plant._table, h.linkage.is_cylinder, h.ps, h.pr, h.beta, plant.smoothing_velocity)
        self.half_steps = plant._half_steps
        #: the command handed over at period k acts from substep ``delay_substep`` of period k + delay
        #: (null before the first)
        self.delay, self.delay_substep = delay_on_grid(plant) or (0, 0)


def compiled_rk4(plant: HydraulicManipulatorPlant) -> Callable[..., np.ndarray] | None:
    """One RK4 step of ``plant`` as one compiled call, a drop-in for its :attr:`rk4
    <hydro_plant.plant.HydraulicManipulatorPlant.rk4>`; ``None`` where the URDF is not a serial chain.

    The realtime plant node uses it: there a period is split at each command's measured arrival,
    which :func:`advance_period` (a command held over whole periods) does not do, so the plant's own
    :meth:`~hydro_plant.plant.HydraulicManipulatorPlant.advance` keeps the schedule, the switches,
    the sensors and the safety layer, and only the step's four stages leave Python. The step reads
    the plant's parameter table at each call (the safety layer edits it in place).
    """
    if chain_of(plant.rigid_body) is None:
        return None
    n = plant.n
    chain = SerialChain(plant.rigid_body).arrays()
    hyd = plant.hydraulics
    is_cylinder, ps, pr, beta, v_smooth = hyd.linkage.is_cylinder, hyd.ps, hyd.pr, hyd.beta, plant.smoothing_velocity
    ws = period_workspace(n)
    no_lag = np.zeros(n)  # advance() sets the proportional valves' spools itself, at each switch
    d1 = np.empty((3, n))
    d2 = np.empty((3, n))

    def rk4(x: np.ndarray, u: np.ndarray, h: float, a1: np.ndarray, a2: np.ndarray, b1: np.ndarray,
            b2: np.ndarray, c1: np.ndarray, c2: np.ndarray) -> np.ndarray:
        d1[0], d1[1], d1[2] = a1, b1, c1
        d2[0], d2[1], d2[2] = a2, b2, c2
        return advance_period(x, u, no_lag, h, 1, d1, d2, plant._table, is_cylinder, ps, pr, beta, v_smooth, chain,
                              ws)

    return rk4


__all__ = ["CompiledPlant", "advance_period", "advance_period_into", "compiled_rk4", "delay_on_grid",
           "period_workspace", "unsupported"]
