"""A control period of the plant's equations as one compiled call: RK4 substeps of the stage rates
(:func:`~hydro_model.kernels.stage_rates_into`) with the compiled rigid body
(:func:`~hydro_model.chain.forward_dynamics_into`) in place of pinocchio's ABA.

The plant's fast engine (:mod:`hydro_plant.fast`) integrates the machine with it; the
controller's delay prediction (:mod:`hydro_controller.compensation`) its nominal model, with the
nominal parameter table.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hydro_model.chain import ROW_A, ROW_Q, ROW_TORQUE, ROW_V, ROWS, chain_workspace, forward_dynamics_into
from hydro_model.jit import compiled, uncounted
from hydro_model.kernels import joint_stops, rk4_combine_into, stage_rates_into


@compiled
def period_workspace(n: int) -> tuple[Any, ...]:  # pragma: no cover - compiled
    """Scratch arrays of :func:`advance_period` for ``n`` joints (make once per run): the stage
    state, the four RK4 slopes, the rigid body's vectors array and its workspace."""
    return (np.empty(6 * n), np.empty(6 * n), np.empty(6 * n), np.empty(6 * n), np.empty(6 * n), np.zeros((ROWS, n)),
            chain_workspace(n))


@compiled
def advance_period(x: np.ndarray, u: np.ndarray, no_lag: np.ndarray, h: float, substeps: int, d1: np.ndarray,
                   d2: np.ndarray, table: np.ndarray, is_cylinder: np.ndarray, ps: float, pr: float, beta: float,
                   v_smooth: float, chain: tuple[np.ndarray], ws: tuple[Any, ...]
                   ) -> np.ndarray:  # pragma: no cover - compiled
    """One control period with the saturated command ``u`` held: ``substeps`` RK4 steps of ``h`` [s].

    ``d1``, ``d2`` are ``Delta_t1``, ``Delta_t2`` at the stage times ``t0 + j h / 2``,
    ``j = 0 .. 2 substeps`` (rows); ``no_lag`` is 1.0 for a proportional valve (its spool follows
    ``u`` at once); ``chain`` is :meth:`~hydro_model.chain.SerialChain.arrays`, ``ws``
    :func:`period_workspace`. Returns the new state (``x``'s spool entries of proportional valves
    are set; :func:`advance_period_into` advances ``x`` itself). Each stage is
    :func:`stage_rates_into` with the rigid-body solve compiled
    (:func:`~hydro_model.chain.forward_dynamics_into`), written out here rather than called: every
    array a compiled call takes costs it reference counting, eight times a period.
    """
    n = u.size
    for i in range(n):
        if no_lag[i] > 0.0:
            x[4 * n + i] = u[i]
    x = x.copy()
    advance_period_into(x, u, no_lag, h, substeps, d1, d2, table, is_cylinder, ps, pr, beta, v_smooth, chain, ws)
    return x


@uncounted
def advance_period_into(x: np.ndarray, u: np.ndarray, no_lag: np.ndarray, h: float, substeps: int, d1: np.ndarray,
                        d2: np.ndarray, table: np.ndarray, is_cylinder: np.ndarray, ps: float, pr: float, beta: float,
                        v_smooth: float, chain: tuple[np.ndarray], ws: tuple[Any, ...]
                        ) -> None:  # pragma: no cover - compiled
    """:func:`advance_period` in place on ``x``."""
    n = u.size
    for i in range(n):
        if no_lag[i] > 0.0:
            x[4 * n + i] = u[i]
    xs, k1, k2, k3, k4, rows, work = ws
    body = chain[0]
    for step in range(substeps):
        j = 2 * step
        for stage in range(4):
            # slope k_stage at x + c k_(stage - 1), at the stage's time
            if stage == 0:
                c, k, row, out = 0.0, x, j, k1
            elif stage == 1:
                c, k, row, out = 0.5 * h, k1, j + 1, k2
            elif stage == 2:
                c, k, row, out = 0.5 * h, k2, j + 1, k3
            else:
                c, k, row, out = h, k3, j + 2, k4
            stage_rates_into(x, k, c, u, table, is_cylinder, ps, pr, beta, v_smooth, d1[row], d2[row], xs, out)
            for i in range(n):
                rows[ROW_Q, i] = xs[i]
                rows[ROW_V, i] = xs[n + i]
                rows[ROW_TORQUE, i] = out[n + i]
            forward_dynamics_into(rows, body, work)
            for i in range(n):
                out[n + i] = rows[ROW_A, i]
        rk4_combine_into(x, k1, k2, k3, k4, h, pr, ps, x)
        joint_stops(x, table)


@compiled
def advance_pieces_into(x: np.ndarray, us: np.ndarray, hs: np.ndarray, rows: np.ndarray, no_lag: np.ndarray,
                        d1: np.ndarray, d2: np.ndarray, table: np.ndarray, is_cylinder: np.ndarray, ps: float,
                        pr: float, beta: float, v_smooth: float, chain: tuple[np.ndarray], ws: tuple[Any, ...]
                        ) -> None:  # pragma: no cover - compiled
    """Consecutive RK4 steps in place on ``x``, a control period split at its command switches: step
    ``p`` lasts ``hs[p]`` [s] with the command ``us[p]`` held (a proportional valve's spool set to it
    at the step's start), its stage disturbances at rows ``rows[p]``, ``+ 1``, ``+ 2`` of ``d1``,
    ``d2`` (start, middle, end). Each step is :func:`advance_period_into`'s single substep."""
    for p in range(hs.size):
        r = rows[p]
        advance_period_into(x, us[p], no_lag, hs[p], 1, d1[r:r + 3], d2[r:r + 3], table, is_cylinder, ps, pr, beta,
                            v_smooth, chain, ws)
