"""The compensated law's update as one compiled function, for the compiled engine.

:meth:`CompensatedController.update <hydro_controller.compensation.CompensatedController.update>`
is the reference: the delay prediction (:class:`~hydro_controller.predictor.NominalPredictor`,
the commands in flight applied at the instants they act, the observer of what the nominal model
misses), the wrapped backstepping law at ``t + D`` on the extrapolated reference, and the inversion
of the nominal spool lag. :func:`compensated_update` does the same steps with the same kernels
(:func:`~hydro_model.period.advance_period_into` for the nominal model, :func:`hydro_controller.fast.update_into`
for the law), the mass matrix of the observer by the compiled CRBA instead of pinocchio's.
:class:`CompiledCompensation` packs one controller: the predictor's state as arrays, loaded from
and stored back into the Python objects around a compiled run.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

from hydro_controller.base import Controller
from hydro_controller.compensation import CompensatedArrays
from hydro_controller.fast import CompiledBackstepping, chain_unsupported, update_into
from hydro_controller.law import SIGNAL_NAMES
from hydro_controller.predictor import MAX_STEP_S
from hydro_model.chain import (
    ROW_A,
    ROW_Q,
    ROW_TORQUE,
    ROW_V,
    WORK_MASS_MATRIX,
    crba_into,
    forward_dynamics_into,
    frames_into,
)
from hydro_model.jit import compiled, inlined, uncounted
from hydro_model.kernels import stage_rates_into
from hydro_model.period import advance_period_into

#: Commands in flight the compiled predictor keeps (a delay of this many periods at most).
MAX_IN_FLIGHT = 64
#: ``state`` entries of :class:`CompiledCompensation` (scalars of the predictor).
STATE_SPOOL_TIME, STATE_HAS_AHEAD, STATE_HAS_UNFINISHED, STATE_FROM, STATE_NEXT, STATE_COMMANDS, STATE_DELAY = range(7)
_DELTA_T2_HAT = SIGNAL_NAMES.index("delta_t2_hat")
#: Rows of the scratch ``(SCRATCH_ROWS, n)`` of :func:`compensated_update_into`: the held lumped terms,
#: the command acting, the extrapolated reference, the command out, the kept integrals (two rows).
_D1, _D2, _U, _R0, _R1, _R2, OUT_ROW, _KEPT_I = range(8)
SCRATCH_ROWS = 9
#: RK4 steps of the nominal model's stage-disturbance rows in the scratch (a longer span runs in pieces).
SPAN_STEPS = 8


def unsupported(controller: Controller, measured_delay: bool = False) -> str | None:
    """Why :func:`compensated_update` cannot stand in for ``controller.update``, or ``None`` when it can
    (``measured_delay``: the caller sets each update's delay, as the wall-clock node does)."""
    arrays = controller.state_arrays()
    if arrays is None or arrays.kernel != "compensated":
        return f"the {controller.name} controller"
    return _compensated_unsupported(arrays, measured_delay)


def _compensated_unsupported(arrays: CompensatedArrays, measured_delay: bool) -> str | None:
    inner = arrays.inner
    if inner is None or inner.kernel != "backstepping":
        return f"the compensated {arrays.controller.name} controller"
    if (reason := chain_unsupported(inner)) is not None:
        return reason
    if arrays.controller.takes_sample_age and not measured_delay:
        return "a measured delay (timing.delay_source measured, on the wall clock)"
    return None


@uncounted
def integrate_span_into(x: np.ndarray, u: np.ndarray, span: float, d1: np.ndarray, d2: np.ndarray,
                        rows: np.ndarray, no_lag: np.ndarray, table: np.ndarray, is_cylinder: np.ndarray, ps: float,
                        pr: float, beta: float, chain: tuple[np.ndarray], ws: tuple[Any, ...]
                        ) -> None:  # pragma: no cover - compiled
    """The nominal model in place on ``x`` over ``span`` [s] with ``u`` held, as
    ``NominalPredictor._integrate``: RK4 steps of at most :data:`MAX_STEP_S`, the lumped terms held.
    ``rows`` ``(2, 2 c + 1, n)`` takes the stage disturbances of ``c`` steps; a longer span runs in
    pieces of ``c`` steps (the same steps: the disturbances are held)."""
    if span <= 0.0:
        return
    steps = max(1, math.ceil(span / MAX_STEP_S - 1e-9))
    h = span / steps
    n = u.size
    capacity = (rows.shape[1] - 1) // 2
    filled = 2 * min(steps, capacity) + 1
    for r in range(filled):
        for i in range(n):
            rows[0, r, i] = d1[i]
            rows[1, r, i] = d2[i]
    done = 0
    while done < steps:
        piece = min(capacity, steps - done)
        advance_period_into(x, u, no_lag, h, piece, rows[0, :2 * piece + 1], rows[1, :2 * piece + 1], table,
                            is_cylinder, ps, pr, beta, 1.0, chain, ws)
        done += piece


@compiled
def compensated_update(t: float, q: np.ndarray, v: np.ndarray, p1: np.ndarray, p2: np.ndarray, x1d: np.ndarray,
                       x1d_dot: np.ndarray, x1d_ddot: np.ndarray, x1d_jerk: np.ndarray, spool_measured: np.ndarray,
                       held: np.ndarray, comp: tuple[Any, ...], law: tuple[Any, ...]
                       ) -> np.ndarray:  # pragma: no cover - compiled
    """The valve command for the sample at ``t`` [s], as ``CompensatedController.update``, in a new
    array (:func:`compensated_update_into`)."""
    compensated_update_into(t, q, v, p1, p2, x1d, x1d_dot, x1d_ddot, x1d_jerk, spool_measured, held, comp, law)
    return comp[-1][0][OUT_ROW].copy()


@uncounted
def compensated_update_into(t: float, q: np.ndarray, v: np.ndarray, p1: np.ndarray, p2: np.ndarray,
                            x1d: np.ndarray, x1d_dot: np.ndarray, x1d_ddot: np.ndarray, x1d_jerk: np.ndarray,
                            spool_measured: np.ndarray, held: np.ndarray, comp: tuple[Any, ...], law: tuple[Any, ...]
                            ) -> None:  # pragma: no cover - compiled
    """The valve command for the sample at ``t`` [s], as ``CompensatedController.update``, into
    ``comp[-1][0][OUT_ROW]`` (allocates nothing and counts no references: the compiled loop's law).

    ``spool_measured``: the plant's spool positions (``valve_states.use``), or an empty array for the
    nominal estimate; ``held``: 1.0 where the plant holds the valve (``ValveState.held``), all 0.0
    without valve states. ``comp`` is :attr:`CompiledCompensation.args`, ``law`` the wrapped law's
    :attr:`~hydro_controller.fast.CompiledBackstepping.args`.
    """
    (period, observer_gain, use_estimates, spool_gain, spool_hat, table, is_cylinder, ps, pr, beta, chain,
     ws, no_lag, areas, state, cmd_t, cmd_u, spool, ahead, unf_x, unf_d1, unf_d2, residual_torque,
     residual_force_rate, mass_rows, mass_work, filtered, gain, estimate, scratch) = comp
    vec, wide, points, rows, kept_w1, kept_w2 = scratch
    d1, d2, u, r0, r1, r2, out = vec[_D1], vec[_D2], vec[_U], vec[_R0], vec[_R1], vec[_R2], vec[OUT_ROW]
    kept_i = vec[_KEPT_I:_KEPT_I + 2]
    x, post, predicted, zero, later = wide[0], wide[1], wide[2], wide[3], wide[4]
    n = q.size
    integrals, signals, memory = law[8], law[9], law[12]
    net1, net2 = law[4], law[5]
    count = int(state[STATE_COMMANDS])
    delay = state[STATE_DELAY]
    any_held = False
    for i in range(n):
        if held[i] > 0.0:
            any_held = True
    if any_held:  # the plant holds these valves at null: so does the model (NominalPredictor.null)
        for c in range(count):
            for i in range(n):
                if held[i] > 0.0:
                    cmd_u[c, i] = 0.0
        for i in range(n):
            if held[i] > 0.0:
                spool[i] = 0.0
    for i in range(n):
        d1[i] = 0.0
        d2[i] = 0.0
    if use_estimates:  # BacksteppingController.lumped_estimates
        for i in range(n):
            d1[i] = memory[2, i] - integrals[0, i]
            d2[i] = signals[_DELTA_T2_HAT, i] - integrals[1, i]
    # the last one-period prediction is for t (else the first sample, or after a gap)
    follows = state[STATE_HAS_AHEAD] > 0.0 and abs(t - state[STATE_SPOOL_TIME]) <= 1e-6 * period
    # NominalPredictor._learn: that prediction's error (the state filter estimates the residuals instead)
    if not filtered and observer_gain > 0.0 and follows:
        for i in range(n):
            mass_rows[ROW_Q, i] = q[i]
        frames_into(mass_rows, chain[0], mass_work)
        crba_into(chain[0], mass_work)
        for i in range(n):
            acc = 0.0
            for j in range(n):
                acc += mass_work[i, WORK_MASS_MATRIX + j] * (v[j] - ahead[n + j])
            residual_torque[i] += observer_gain * acc / period
            e_x3 = ((areas[0, i] * p1[i] - areas[1, i] * p2[i])
                    - (areas[0, i] * ahead[2 * n + i] - areas[1, i] * ahead[3 * n + i]))
            residual_force_rate[i] += observer_gain * e_x3 / period
    for r in range(6 * n):
        x[r] = 0.0
    for i in range(n):
        x[i], x[n + i], x[2 * n + i], x[3 * n + i] = q[i], v[i], p1[i], p2[i]
        if spool_measured.size:
            x[4 * n + i] = spool_measured[i]
        elif state[STATE_SPOOL_TIME] > -np.inf:
            x[4 * n + i] = spool[i]
    if filtered and follows:  # NominalPredictor._filter: prior, the one-period prediction and the residuals
        m = 4 * n
        for r in range(6 * n):
            acc = ahead[r] if r < m else (residual_torque[r - m] if r < 5 * n else residual_force_rate[r - 5 * n])
            for c in range(m):
                acc += gain[r, c] * (x[c] - ahead[c])
            post[r] = acc
        for r in range(m):
            x[r] = post[r]
        for i in range(n):
            residual_torque[i] = post[m + i]
            residual_force_rate[i] = post[5 * n + i]
    for r in range(4 * n):
        estimate[r] = x[r]
    for i in range(n):
        d1[i] += residual_torque[i]
        d2[i] += residual_force_rate[i]
    # the command acting at t (NominalPredictor._acting): drop those superseded before t
    drop = 0
    while count - drop > 1 and cmd_t[drop + 1] <= t:
        drop += 1
    if drop:
        for c in range(count - drop):
            cmd_t[c] = cmd_t[c + drop]
            for i in range(n):
                cmd_u[c, i] = cmd_u[c + drop, i]
        count -= drop
    for i in range(n):
        u[i] = cmd_u[0, i]
    t_pred, t_next = t + delay, t + period
    # the timeline to t_pred: each command in flight from the instant it acts, and the next sample,
    # sorted without repeats (as np.unique)
    m = 0
    for c in range(1, count):
        if cmd_t[c] < t_pred:
            points[m] = cmd_t[c]
            m += 1
    points[m] = t_pred
    m += 1
    if t_next <= t_pred:
        points[m] = t_next
        m += 1
    m = _sort_unique(points, m)
    now = t
    for p in range(m):
        tp = points[p]
        integrate_span_into(x, u, tp - now, d1, d2, rows, no_lag, table, is_cylinder, ps, pr, beta, chain, ws)
        now = tp
        if tp == t_pred:
            for r in range(6 * n):
                predicted[r] = x[r]
        if tp == t_next:
            for i in range(n):
                spool[i] = x[4 * n + i]
            state[STATE_SPOOL_TIME] = tp
            for r in range(6 * n):
                ahead[r] = x[r]
            state[STATE_HAS_AHEAD] = 1.0
        for c in range(1, count):
            if cmd_t[c] < t_pred and cmd_t[c] == tp:
                for i in range(n):
                    u[i] = cmd_u[c, i]
    if filtered:  # the model's acceleration at the prediction, under the command acting then (NominalPredictor.predict)
        acting = 0
        for c in range(1, count):
            if cmd_t[c] <= t_pred:
                acting = c
        xs, dx, body_rows, work = ws[0], ws[1], ws[5], ws[6]
        stage_rates_into(predicted, zero, 0.0, cmd_u[acting], table, is_cylinder, ps, pr, beta, 1.0, d1, d2, xs, dx)
        for i in range(n):
            body_rows[ROW_Q, i] = xs[i]
            body_rows[ROW_V, i] = xs[n + i]
            body_rows[ROW_TORQUE, i] = dx[n + i]
        forward_dynamics_into(body_rows, chain[0], work)
        for i in range(n):
            memory[3, i] = body_rows[ROW_A, i]
        law[13][1] = 1.0  # the law takes it, through its low-pass (BacksteppingController._acceleration)
    if t_next > t_pred:
        for r in range(6 * n):
            unf_x[r] = predicted[r]
        for i in range(n):
            unf_d1[i] = d1[i]
            unf_d2[i] = d2[i]
        state[STATE_FROM], state[STATE_NEXT], state[STATE_HAS_UNFINISHED] = t_pred, t_next, 1.0
    # the wrapped law at t + D on the reference extrapolated there (extrapolate_reference); frozen where held
    hd = delay
    for i in range(n):
        if hd == 0.0:
            r0[i], r1[i], r2[i] = x1d[i], x1d_dot[i], x1d_ddot[i]
        else:
            r0[i] = x1d[i] + hd * (x1d_dot[i] + hd * (x1d_ddot[i] / 2.0 + hd * x1d_jerk[i] / 6.0))
            r1[i] = x1d_dot[i] + hd * (x1d_ddot[i] + hd * x1d_jerk[i] / 2.0)
            r2[i] = x1d_ddot[i] + hd * x1d_jerk[i]
    if any_held:
        for i in range(n):
            kept_i[0, i], kept_i[1, i] = integrals[0, i], integrals[1, i]
            for j in range(kept_w1.shape[1]):
                kept_w1[i, j] = net1[2][i, j]
            for j in range(kept_w2.shape[1]):
                kept_w2[i, j] = net2[2][i, j]
    update_into(predicted[:n], predicted[n:2 * n], predicted[2 * n:3 * n], predicted[3 * n:4 * n], r0, r1, r2,
                x1d_jerk, *law)
    u_d = law[-1][0]  # update_into's command row
    if any_held:
        for i in range(n):
            if held[i] > 0.0:
                integrals[0, i], integrals[1, i] = kept_i[0, i], kept_i[1, i]
                for j in range(kept_w1.shape[1]):
                    net1[2][i, j] = kept_w1[i, j]
                for j in range(kept_w2.shape[1]):
                    net2[2][i, j] = kept_w2[i, j]
    # the nominal spool lag inverted over one period, then the command recorded as in flight (push)
    for i in range(n):
        s = predicted[4 * n + i]
        spool_hat[i] = s
        out[i] = min(max(s + spool_gain[i] * (u_d[i] - s), -1.0), 1.0)
    if count >= cmd_t.size:  # the oldest in flight goes (a delay longer than MAX_IN_FLIGHT periods)
        for c in range(count - 1):
            cmd_t[c] = cmd_t[c + 1]
            for i in range(n):
                cmd_u[c, i] = cmd_u[c + 1, i]
        count -= 1
    cmd_t[count] = t_pred
    for i in range(n):
        cmd_u[count, i] = out[i]
    count += 1
    state[STATE_COMMANDS] = count
    if state[STATE_HAS_UNFINISHED] > 0.0:
        state[STATE_HAS_UNFINISHED] = 0.0
        for r in range(6 * n):
            later[r] = unf_x[r]
        integrate_span_into(later, out, state[STATE_NEXT] - state[STATE_FROM], unf_d1, unf_d2, rows, no_lag, table,
                            is_cylinder, ps, pr, beta, chain, ws)
        for i in range(n):
            spool[i] = later[4 * n + i]
        state[STATE_SPOOL_TIME] = state[STATE_NEXT]
        for r in range(6 * n):
            ahead[r] = later[r]
        state[STATE_HAS_AHEAD] = 1.0


@inlined
def _sort_unique(values: np.ndarray, m: int) -> int:  # pragma: no cover - compiled
    """Sort the first ``m`` of ``values`` in place and drop repeats (as ``np.unique``); returns how many
    are left."""
    for a in range(1, m):
        value = values[a]
        b = a - 1
        while b >= 0 and values[b] > value:
            values[b + 1] = values[b]
            b -= 1
        values[b + 1] = value
    kept = 0
    for a in range(m):
        if kept == 0 or values[a] != values[kept - 1]:
            values[kept] = values[a]
            kept += 1
    return kept


class CompiledCompensation:
    """``args``: what :func:`compensated_update` takes after the sample, for one
    :class:`~hydro_controller.compensation.CompensatedController` over a backstepping law."""

    def __init__(self, ctrl: Controller, measured_delay: bool = False) -> None:
        reason = unsupported(ctrl, measured_delay)
        if reason is not None:
            raise ValueError(f"the compiled law does not support {reason}")
        arrays = ctrl.state_arrays()
        # as unsupported() found: the compensation over a backstepping law
        assert arrays is not None and arrays.kernel == "compensated"
        assert arrays.inner is not None and arrays.inner.kernel == "backstepping"
        self.controller = arrays.controller
        self.law = CompiledBackstepping(arrays.inner)
        self.predictor = pred = arrays.predictor
        assert pred._compiled is not None
        chain, ws = pred._compiled
        n, hyd = pred.n, pred.hyd
        self.state = np.zeros(7)
        self.cmd_t = np.zeros(MAX_IN_FLIGHT)
        self.cmd_u = np.zeros((MAX_IN_FLIGHT, n))
        self.spool = np.zeros(n)
        self.ahead = np.zeros(6 * n)
        self.unfinished = (np.zeros(6 * n), np.zeros(n), np.zeros(n))
        self.residuals = (np.zeros(n), np.zeros(n))
        self.spool_hat = np.zeros(n)
        #: the state filter's gain (designed by the predictor at its first sample) and estimate
        self.gain = np.zeros((6 * n, 4 * n))
        self.estimate = np.zeros(4 * n)
        self.filtered = pred.kalman_design is not None
        areas = np.ascontiguousarray(np.vstack([hyd.A1 * np.ones(n), hyd.A2 * np.ones(n)]), dtype=float)
        self.args: tuple[Any, ...] = (
            float(pred.period), float(pred.observer_gain), bool(self.controller.use_estimates),
            np.ascontiguousarray(arrays.spool_gain, dtype=float), self.spool_hat, pred._table,
            hyd.linkage.is_cylinder, float(hyd.ps), float(hyd.pr), float(hyd.beta), chain, ws, pred._no_lag, areas,
            self.state, self.cmd_t, self.cmd_u, self.spool, self.ahead, *self.unfinished, *self.residuals,
            np.zeros((9, n)), np.zeros_like(ws[6]), self.filtered, self.gain, self.estimate,
            scratch(n, self.law.args[4][2], self.law.args[5][2]))
        #: :func:`compensated_update` bound to these arguments' types at the first update (hydro_model.jit.bind)
        self.update: Callable[..., np.ndarray] | None = None
        self.load()

    def load(self) -> None:
        """Take the predictor's state (and the law's, :meth:`CompiledBackstepping.load`) into the arrays."""
        pred = self.predictor
        commands = list(pred.commands)
        if len(commands) > MAX_IN_FLIGHT:
            raise ValueError(f"{len(commands)} commands in flight: the compiled law keeps {MAX_IN_FLIGHT}")
        for c, (t_act, u) in enumerate(commands):
            self.cmd_t[c], self.cmd_u[c] = t_act, u
        self.state[:] = (pred.spool_time, pred.ahead is not None, pred._unfinished is not None, 0.0, 0.0,
                         len(commands), pred.delay)
        self.spool[:] = pred.spool
        if pred.ahead is not None:
            self.ahead[:] = pred.ahead
        if pred._unfinished is not None:
            x, t_from, t_next, d1, d2 = pred._unfinished
            self.unfinished[0][:], self.unfinished[1][:], self.unfinished[2][:] = x, d1, d2
            self.state[STATE_FROM], self.state[STATE_NEXT] = t_from, t_next
        self.residuals[0][:], self.residuals[1][:] = pred.residual_torque, pred.residual_force_rate
        self.spool_hat[:] = self.controller.spool_hat
        if pred.kalman_design is not None:
            if pred.kalman_gain is None:
                raise ValueError("the state filter's gain is designed at the first sample, on the reference path")
            self.gain[:] = pred.kalman_gain
        self.estimate[:] = pred.estimate
        self.law.load()

    def law_args(self, alpha: float) -> tuple[Any, ...]:
        """The wrapped law's arguments with the differentiator's gain ``alpha`` of this update's step."""
        args = self.law.args
        return (*args[:11], alpha, *args[12:])

    def snapshot(self) -> list[np.ndarray]:
        """Copies of every array an update changes (the predictor's and the law's), for :meth:`restore`."""
        law = self.law.args
        return [a.copy() for a in self._changed(law)]

    def restore(self, copies: list[np.ndarray]) -> None:
        """Put back what :meth:`snapshot` copied (a rejected update leaves no trace)."""
        for target, saved in zip(self._changed(self.law.args), copies, strict=True):
            np.copyto(target, saved)

    def _changed(self, law: tuple[Any, ...]) -> list[np.ndarray]:
        return [self.state, self.cmd_t, self.cmd_u, self.spool, self.ahead, *self.unfinished, *self.residuals,
                self.spool_hat, self.estimate, law[8], law[9], law[4][2], law[5][2], law[12], law[13]]

    def store(self) -> None:
        """Hand the arrays back to the predictor and the law (after a compiled run)."""
        pred, count = self.predictor, int(self.state[STATE_COMMANDS])
        pred.commands = deque((float(self.cmd_t[c]), self.cmd_u[c].copy()) for c in range(count))
        pred.spool, pred.spool_time = self.spool.copy(), float(self.state[STATE_SPOOL_TIME])
        pred.delay = float(self.state[STATE_DELAY])
        pred.ahead = self.ahead.copy() if self.state[STATE_HAS_AHEAD] > 0.0 else None
        pred._unfinished = ((self.unfinished[0].copy(), float(self.state[STATE_FROM]), float(self.state[STATE_NEXT]),
                             self.unfinished[1].copy(), self.unfinished[2].copy())
                            if self.state[STATE_HAS_UNFINISHED] > 0.0 else None)
        pred.residual_torque, pred.residual_force_rate = self.residuals[0].copy(), self.residuals[1].copy()
        pred.estimate = self.estimate.copy()
        self.controller.spool_hat = self.spool_hat.copy()
        self.law.store()


def placeholder_args(n: int, table: np.ndarray, is_cylinder: np.ndarray, chain: tuple[np.ndarray],
                     ws: tuple[Any, ...]) -> tuple[Any, ...]:
    """Arguments of :func:`compensated_update`'s types for a loop that does not call it (one compiled
    loop serves both laws)."""
    z, zz = np.zeros(n), np.zeros((2, n))
    return (0.0, 0.0, False, z, z.copy(), table, is_cylinder, 0.0, 0.0, 0.0, chain, ws, z.copy(), zz,
            np.zeros(7), np.zeros(1), np.zeros((1, n)), z.copy(), np.zeros(6 * n), np.zeros(6 * n), z.copy(), z.copy(),
            z.copy(), z.copy(), np.zeros((9, n)), np.zeros_like(ws[6]), False, np.zeros((1, 1)), np.zeros(4 * n),
            scratch(n, np.zeros((n, 1)), np.zeros((n, 1))))


def scratch(n: int, w1: np.ndarray, w2: np.ndarray) -> tuple[np.ndarray, ...]:
    """The working arrays of :func:`compensated_update_into` for ``n`` joints and the networks' weights
    ``w1``, ``w2``: vectors, model states, the timeline, the stage disturbances, the kept weights."""
    return (np.zeros((SCRATCH_ROWS, n)), np.zeros((5, 6 * n)), np.zeros(MAX_IN_FLIGHT + 2),
            np.zeros((2, 2 * SPAN_STEPS + 1, n)), np.zeros_like(w1), np.zeros_like(w2))
