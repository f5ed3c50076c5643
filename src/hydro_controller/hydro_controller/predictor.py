"""The controller's nominal model run ahead over the actuation delay, and the state filter (ROS-free).

:class:`NominalPredictor` integrates the controller's nominal model (the plant's kernels with the
nominal parameters, the URDF's end stops, no friction, optionally the law's estimate of the lumped
uncertainties) from the measured state at ``t_k`` to ``t_k + D``, applying the commands in flight at
the instants they act; with noisy sensors it starts from a Kalman estimate (:class:`KalmanDesign`)
instead of the readings. :class:`~hydro_controller.compensation.CompensatedController` asks the law
for its command at ``t_k + D`` from that prediction.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from hydro_common.signals import Measurement
from hydro_controller.riccati import solve_dare
from hydro_model.chain import SerialChain, chain_of
from hydro_model.hydraulics import HydraulicModel
from hydro_model.kernels import (
    SAFETY_RELEASED,
    TABLE_ROWS,
    VALVE_FIRST_ORDER,
    VALVE_PROPORTIONAL,
    joint_stops,
    rk4_combine,
    stage_rates,
)
from hydro_model.period import advance_period_into, period_workspace
from hydro_model.rigid_body import RigidBodyModel, pin

#: Largest RK4 step of the prediction [s] (the plant's default: two substeps at 1 kHz).
MAX_STEP_S = 5e-4


@dataclass(frozen=True)
class KalmanDesign:
    """What the state filter is designed for: ``reading_noise`` ``(4, n)`` std of the readings (angle rad,
    velocity rad/s, p1 and p2 Pa), ``state_noise`` ``(4, n)`` the model's error on the same states per
    sqrt(s), ``drift`` ``(2, n)`` how fast the residual torque [N*m/sqrt(s)] and force rate
    [N/s/sqrt(s)] wander."""

    reading_noise: np.ndarray
    state_noise: np.ndarray
    drift: np.ndarray


class NominalPredictor:
    """The nominal model's state at ``t + D`` given the measured state at ``t`` and the commands in flight.

    State per joint as in the plant: ``[y, y_dot, p1, p2, xv, xv_dot]`` (angle rad, velocity
    rad/s, pressures Pa, spool position -1..1 and its rate 1/s). ``lumped_torque`` [N*m] and ``lumped_force_rate``
    [N/s, N*m/s for a motor] enter where the plant's ``Delta_t1`` and ``Delta_t2`` enter.
    """

    def __init__(self, rigid_body: RigidBodyModel, hydraulics: HydraulicModel, delay: float, valve_tau: np.ndarray,
                 period: float, observer_time_constant: float = 0.0, kalman: KalmanDesign | None = None) -> None:
        self.rb = rigid_body
        self.kalman_design = kalman
        self.observer_gain = 0.0 if observer_time_constant <= 0.0 else min(1.0, period / observer_time_constant)
        self.hyd = hydraulics
        self.n = n = rigid_body.n
        self.delay = float(delay)
        self.period = float(period)
        self.valve_tau = np.asarray(valve_tau, dtype=float) * np.ones(n)
        self.lag = self.valve_tau > 0.0
        inv_tau = np.where(self.lag, 1.0 / np.where(self.lag, self.valve_tau, 1.0), 0.0)
        lk, h = hydraulics.linkage, hydraulics
        zero = np.zeros(n)
        # the plant's table with the nominal values: no friction, the nominal spool lag
        columns = {"l1": lk.l1, "l2": lk.l2, "y0": lk.y0, "l0": lk.l0, "A1": h.A1, "A2": h.A2, "V01": h.V01,
                   "V02": h.V02, "kt": h.kt, "Ct": h.Ct, "viscous": zero, "coulomb": zero, "inv_tau": inv_tau,
                   "lag": np.where(self.lag, VALVE_FIRST_ORDER, VALVE_PROPORTIONAL), "omega": zero,
                   "zeta": np.ones(n), **{row: np.full(n, v) for row, v in SAFETY_RELEASED.items()},
                   "stop_lower": rigid_body.lower_limit, "stop_upper": rigid_body.upper_limit}
        self._table = np.ascontiguousarray([columns[r] for r in TABLE_ROWS], dtype=float)
        # a serial chain integrates in one compiled call per span (hydro_model.period: the plant's fast
        # engine, here with the nominal table), 4-6x cheaper than the stages from Python; else pinocchio
        self._compiled = ((SerialChain(rigid_body).arrays(), period_workspace(n)) if chain_of(rigid_body) is not None
                          else None)
        self._no_lag = np.zeros(n)  # the proportional spool is not stepped to u (the stage rates read u)
        self._stage_rows: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.reset()

    def reset(self) -> None:
        """Forget the commands in flight and the spool estimate (valves at null)."""
        # (time the command starts acting [s], command); the first entry is the one acting now
        self.commands: deque[tuple[float, np.ndarray]] = deque([(-math.inf, np.zeros(self.n))])
        self.spool = np.zeros(self.n)  # nominal spool estimate at self.spool_time
        self.spool_time = -math.inf
        self.ahead: np.ndarray | None = None  # the model's state one period after the last sample
        # (state at the prediction's instant, that instant, the next sample's, d1, d2) until push()
        self._unfinished: tuple[np.ndarray, float, float, np.ndarray, np.ndarray] | None = None
        # what the model misses, learnt from its one-period prediction error [N*m], [N/s]
        self.residual_torque = np.zeros(self.n)
        self.residual_force_rate = np.zeros(self.n)
        self.kalman_gain: np.ndarray | None = None  # (6n, 4n), designed at the first sample
        self.estimate = np.zeros(4 * self.n)  # the state the last prediction started from

    def _design_kalman(self, state: Measurement, spool: np.ndarray) -> np.ndarray:
        """The steady-state Kalman gain of the one-period model linearised at ``state`` (valves still).

        States ``[y, y_dot, p1, p2, d1, d2]`` (the last two the residual torque and force rate, random
        walks), readings ``[y, y_dot, p1, p2]``; the linear model is the finite-difference Jacobian of
        :meth:`_integrate` over one period, so the filter and the prediction share one model.
        """
        assert self.kalman_design is not None
        n, dt = self.n, self.period
        design = self.kalman_design
        x0 = np.concatenate([state.position, state.velocity, state.pressure_1, state.pressure_2, spool, np.zeros(n)])
        u, zero = np.clip(spool, -1.0, 1.0), np.zeros(n)
        # coordinates scaled to the readings' noise, so the Riccati equation is well conditioned
        scale = np.concatenate([design.reading_noise.ravel(), design.drift[0] * math.sqrt(dt),
                                design.drift[1] * math.sqrt(dt)])
        base = self._integrate(x0, u, dt, zero, zero)[:4 * n]
        F = np.eye(6 * n)
        for j in range(6 * n):
            x, d1, d2 = x0.copy(), zero.copy(), zero.copy()
            h = 1e-3 * scale[j]
            if j < 4 * n:
                x[j] += h
            elif j < 5 * n:
                d1[j - 4 * n] = h
            else:
                d2[j - 5 * n] = h
            F[:4 * n, j] = (self._integrate(x, u, dt, d1, d2)[:4 * n] - base) / h
        Fs = F * scale[None, :] / scale[:, None]
        H = np.hstack([np.eye(4 * n), np.zeros((4 * n, 2 * n))])
        Q = np.diag(np.concatenate([(design.state_noise.ravel() * math.sqrt(dt) / scale[:4 * n]) ** 2,
                                    np.ones(2 * n)]))
        R = np.eye(4 * n)
        P = solve_dare(Fs.T, H.T, Q, R)
        Ks = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
        gain: np.ndarray = Ks * scale[:, None] / scale[None, :4 * n]
        return gain

    def _filter(self, t: float, state: Measurement, x: np.ndarray, spool: np.ndarray) -> None:
        """Replace the readings in ``x`` by the Kalman estimate (prior: the model's one-period prediction
        from the last estimate), and the residuals by theirs."""
        n, ahead = self.n, self.ahead
        if self.kalman_gain is None:
            self.kalman_gain = self._design_kalman(state, spool)
        if ahead is None or abs(t - self.spool_time) > 1e-6 * self.period:
            return  # the first sample, or after a gap: start from the readings
        prior = np.concatenate([ahead[:4 * n], self.residual_torque, self.residual_force_rate])
        post = prior + self.kalman_gain @ (x[:4 * n] - ahead[:4 * n])
        x[:4 * n] = post[:4 * n]
        self.residual_torque, self.residual_force_rate = post[4 * n:5 * n], post[5 * n:]

    def _learn(self, t: float, state: Measurement) -> None:
        """Correct the residual estimates by the error of the last one-period prediction, if it was for ``t``."""
        n, ahead = self.n, self.ahead
        if self.observer_gain <= 0.0 or ahead is None or abs(t - self.spool_time) > 1e-6 * self.period:
            return
        g, dt, h = self.observer_gain, self.period, self.hyd
        # a torque error d over one period shows as a velocity error M^-1 d dt, a force-rate error
        # as an actuator-force error d dt
        e_v = state.velocity - ahead[n:2 * n]
        e_x3 = h.actuator_force(state.pressure_1, state.pressure_2) - h.actuator_force(ahead[2 * n:3 * n],
                                                                                         ahead[3 * n:4 * n])
        self.residual_torque += g * (self.rb.mass_matrix(state.position) @ e_v) / dt
        self.residual_force_rate += g * e_x3 / dt

    def push(self, t_act: float, u: np.ndarray) -> None:
        """Record the command ``u`` (saturated, as the plant applies it) acting from ``t_act`` [s].

        When the last prediction's horizon ended before the next sample (a delay shorter than a
        period), the model runs on from there to the next sample with ``u``, for the observer and
        the spool estimate.
        """
        u = np.clip(np.asarray(u, dtype=float), -1.0, 1.0)
        self.commands.append((float(t_act), u))
        if self._unfinished is not None:
            x, t_from, t_next, d1, d2 = self._unfinished
            self._unfinished = None
            x = self._integrate(x, u, t_next - t_from, d1, d2)
            self.spool, self.spool_time, self.ahead = x[4 * self.n:5 * self.n].copy(), t_next, x

    def null(self, joints: np.ndarray) -> None:
        """The plant holds these joints' valves at null (``joints`` a boolean mask): so does the model."""
        for _, u in self.commands:
            u[joints] = 0.0
        self.spool[joints] = 0.0

    def _rates(self, x: np.ndarray, k: np.ndarray, c: float, u: np.ndarray, d1: np.ndarray, d2: np.ndarray
               ) -> np.ndarray:
        n, h = self.n, self.hyd
        xs, dx = stage_rates(x, k, c, u, self._table, h.linkage.is_cylinder, h.ps, h.pr, h.beta, 1.0, d1, d2)
        dx[n:2 * n] = pin.aba(self.rb.model, self.rb.data, xs[:n], xs[n:2 * n], dx[n:2 * n])
        return dx

    def _integrate(self, x: np.ndarray, u: np.ndarray, span: float, d1: np.ndarray, d2: np.ndarray) -> np.ndarray:
        if span <= 0.0:
            return x
        steps = max(1, math.ceil(span / MAX_STEP_S - 1e-9))
        h = span / steps
        pr, ps = self.hyd.pr, self.hyd.ps
        if self._compiled is not None:
            chain, ws = self._compiled
            rows = self._stage_rows.get(steps)
            if rows is None:
                rows = self._stage_rows[steps] = (np.empty((2 * steps + 1, self.n)), np.empty((2 * steps + 1, self.n)))
            rows[0][:], rows[1][:] = d1, d2  # held over the span, at every stage time
            hyd = self.hyd
            x = np.array(x, dtype=float)  # a copy, advanced in place
            advance_period_into(x, np.ascontiguousarray(u, dtype=float), self._no_lag, h, steps, rows[0], rows[1],
                                self._table, hyd.linkage.is_cylinder, ps, pr, hyd.beta, 1.0, chain, ws)
            return x
        for _ in range(steps):
            k1 = self._rates(x, x, 0.0, u, d1, d2)
            k2 = self._rates(x, k1, 0.5 * h, u, d1, d2)
            k3 = self._rates(x, k2, 0.5 * h, u, d1, d2)
            k4 = self._rates(x, k3, h, u, d1, d2)
            x = rk4_combine(x, k1, k2, k3, k4, h, pr, ps)
            joint_stops(x, self._table)
        return x

    def _acting(self, t: float) -> np.ndarray:
        """Drop commands superseded before ``t``; return the one acting at ``t``."""
        cmds = self.commands
        while len(cmds) > 1 and cmds[1][0] <= t:
            cmds.popleft()
        return cmds[0][1]

    def _acting_at(self, t: float) -> np.ndarray:
        """The command acting at ``t`` (those in flight kept: the next sample may come before ``t``)."""
        acting = self.commands[0][1]
        for ta, u in list(self.commands)[1:]:
            if ta <= t:
                acting = u
        return acting

    def predict(self, t: float, state: Measurement, lumped_torque: np.ndarray, lumped_force_rate: np.ndarray,
                spool: np.ndarray | None = None) -> tuple[Measurement, np.ndarray]:
        """The predicted measurement and spool position at ``t + delay`` from the measured ``state`` at ``t``.

        ``spool``, when the plant reports it (``valve_states``), replaces the nominal estimate.
        Also advances the spool estimate to ``t + period`` for the next call.
        """
        n = self.n
        if self.kalman_design is None:
            self._learn(t, state)
        if spool is None:
            spool = self.spool if self.spool_time > -math.inf else np.zeros(n)
        x = np.concatenate([state.position, state.velocity, state.pressure_1, state.pressure_2, spool, np.zeros(n)])
        if self.kalman_design is not None:
            self._filter(t, state, x, spool)
        self.estimate = x[:4 * n].copy()
        d1 = np.ascontiguousarray(lumped_torque, dtype=float) + self.residual_torque
        d2 = np.ascontiguousarray(lumped_force_rate, dtype=float) + self.residual_force_rate
        u = self._acting(t)
        t_pred, t_next = t + self.delay, t + self.period
        # up to the next sample when it comes first; else push() finishes with the new command
        end = t_pred
        # the timeline to ``end``: each in-flight command from the instant it acts
        switches = [(ta, c) for ta, c in list(self.commands)[1:] if ta < end]
        points = sorted({ta for ta, _ in switches} | {t_pred} | ({t_next} if t_next <= t_pred else set()))
        now, predicted = t, None
        for tp in points:
            x = self._integrate(x, u, tp - now, d1, d2)
            now = tp
            if tp == t_pred:
                predicted = x.copy()
            if tp == t_next:
                self.spool, self.spool_time, self.ahead = x[4 * n:5 * n].copy(), tp, x.copy()
            for ta, c in switches:
                if ta == tp:
                    u = c
        assert predicted is not None
        if t_next > t_pred:
            self._unfinished = (predicted.copy(), t_pred, t_next, d1, d2)
        p = predicted
        effort = self.hyd.joint_torque(p[:n], p[2 * n:3 * n], p[3 * n:4 * n])
        acceleration = None
        if self.kalman_design is not None:
            # the model's acceleration at the estimate: y_ddot without differentiating a noisy velocity
            acceleration = self._rates(p, np.zeros_like(p), 0.0, self._acting_at(t_pred), d1, d2)[n:2 * n].copy()
        return (Measurement(p[:n], p[n:2 * n], effort, p[2 * n:3 * n], p[3 * n:4 * n], acceleration),
                p[4 * n:5 * n].copy())
