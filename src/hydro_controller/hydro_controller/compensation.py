"""Actuation-delay and valve-dynamics compensation around any controller (ROS-free).

A command computed from the sample at ``t_k`` acts from ``t_k + D`` (``timing.actuation_delay``,
the nominal delay), and a servo valve does not follow its command at once
(``valve.time_constant``, the nominal first-order spool lag). :class:`NominalPredictor`
integrates the controller's nominal model -- the same kernels the plant integrates, with the
nominal parameters, the URDF's end stops, no friction, and optionally the controller's current estimate of the lumped
uncertainties -- from the measured state at ``t_k`` to ``t_k + D``, applying the commands already
in flight at the instants they act. :class:`CompensatedController` then asks the wrapped law for
its command at ``t_k + D`` from that predicted state and the reference extrapolated to
``t_k + D``, and turns the desired spool position into a valve command through the nominal spool
lag (docs/robustness.md explains the choice and its numbers). With noisy sensors
(``state_filter.*_noise``) the predictor starts from a Kalman estimate instead of the readings: its
own one-period prediction corrected by the innovation, with a gain designed for the readings' noise.
"""

from __future__ import annotations

import importlib
import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from hydro_common.signals import Measurement, ValveState
from hydro_controller.backstepping import STATE_ROWS
from hydro_controller.base import Controller, RejectedUpdateError, finite, sane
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
from hydro_model.trajectories import ReferenceSample

#: Largest RK4 step of the prediction [s] (the plant's default: two substeps at 1 kHz).
MAX_STEP_S = 5e-4


def extrapolate_reference(ref: ReferenceSample, horizon: float) -> ReferenceSample:
    """The reference ``horizon`` [s] later, by its Taylor series to the jerk (Assumption 3).

    For the paper's reference and a horizon of a few ms the truncation error is below 1e-12 rad.
    """
    h = float(horizon)
    if h == 0.0:
        return ref
    x, v, a, j = ref.position, ref.velocity, ref.acceleration, ref.jerk
    return ReferenceSample(x + h * (v + h * (a / 2.0 + h * j / 6.0)), v + h * (a + h * j / 2.0), a + h * j, j)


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


class CompensatedController:
    """Wraps a law so that its command is computed for the instant it acts, through the valve's lag.

    ``update(t, state, reference)`` predicts the state at ``t + D`` (:class:`NominalPredictor`),
    calls the wrapped law for ``t + D`` with the reference extrapolated there, and inverts the
    nominal first-order spool lag over one period so that the nominal spool moves toward the
    law's spool position with ``valve.compensation_time_constant`` (0: reach it in one period).
    """

    def __init__(self, inner: Controller, predictor: NominalPredictor, valve_tau: np.ndarray,
                 compensation_tau: float, use_estimates: bool) -> None:
        self._inner = inner
        self.name = inner.name
        self._predictor = predictor
        self.use_estimates = use_estimates
        n = predictor.n
        tau = np.asarray(valve_tau, dtype=float) * np.ones(n)
        dt = predictor.period
        # one period of the nominal lag: xv+ = u + (xv - u) e; wanted xv+ = xv + (u_d - xv) g
        decay = np.where(tau > 0.0, np.exp(-dt / np.where(tau > 0.0, tau, 1.0)), 0.0)
        target = 1.0 if compensation_tau <= 0.0 else 1.0 - math.exp(-dt / compensation_tau)
        self._spool_gain = np.where(tau > 0.0, target / (1.0 - decay), 1.0)
        self.spool_hat = np.zeros(n)
        #: ``timing.actuation_delay`` [s]: the whole delay (nominal source), or what follows the
        #: command's departure (measured source, :meth:`set_sample_age`)
        self.nominal_delay = predictor.delay
        self._next_age: float | None = None
        #: ``timing.delay_source`` measured, on the wall clock: the caller gives each update its
        #: sample's age (:meth:`set_sample_age`); set by :func:`~hydro_controller.factory.make_controller`
        self.measures_delay = False
        #: the wall-clock node's updates by the compiled law (hydro_controller.fast_compensation) where it
        #: covers the set-up; lockstep and hydro-sim keep this path, the one they equal bit for bit
        self.compiled_updates = False
        self._fast: Any = None  # the CompiledCompensation, made at the first compiled update
        self._fast_live = False  # its arrays hold the state (the Python objects are behind)

    @property
    def signals(self) -> dict[str, np.ndarray]:
        """The wrapped law's signals."""
        return self._inner.signals

    @property
    def inner(self) -> Controller:
        """The wrapped law (its state handed back from the compiled law first)."""
        self._leave_compiled()
        return self._inner

    @property
    def predictor(self) -> NominalPredictor:
        """The delay prediction (its state handed back from the compiled law first)."""
        self._leave_compiled()
        return self._predictor

    def __getattr__(self, name: str) -> Any:
        # everything else (signal_array, gains, integrals, ...) is the wrapped law's
        if name.startswith("_"):  # not found on this object (e.g. while it is being built)
            raise AttributeError(name)
        return getattr(self.inner, name)

    def _leave_compiled(self) -> None:
        """Hand the compiled law's state back to the Python objects before they are used."""
        if self._fast_live:
            self._fast.store()
            self._fast_live = False

    def reset(self) -> None:
        """Reset the wrapped law and forget the commands in flight (and any measured delay)."""
        self._leave_compiled()
        self._fast = None  # the law's arrays are new
        self._inner.reset()
        self._predictor.reset()
        self._predictor.delay = self.nominal_delay
        self._next_age = None

    def set_gains(self, values: dict[str, Any]) -> None:
        """The wrapped law's run-time gains."""
        self._leave_compiled()
        self._inner.set_gains(values)

    def start_bumpless(self, t: float, state: Measurement, reference: ReferenceSample,
                       valves: ValveState | None, command: np.ndarray) -> None:
        """Forget the commands in flight and start the wrapped law bumpless at ``t + D`` on the measured
        state (the prediction from a fresh predictor is close to it; the command is matched to
        within what the prediction and the spool-lag inversion add)."""
        self._leave_compiled()
        self._predictor.reset()
        start = getattr(self._inner, "start_bumpless", None)
        if start is not None:
            start(t + self._predictor.delay, state, extrapolate_reference(reference, self._predictor.delay), valves,
                  command)

    def set_sample_age(self, age: float) -> None:
        """The next update's sample will be ``age`` [s] old when its command goes out (measured by the
        caller on the stamps' clock): that command acts ``age + timing.actuation_delay`` after its
        sample, instead of the nominal delay. For the next update only.

        In realtime the delay varies from period to period (the executor's wake-up, the load, a sample
        of a missed tick never sent): one measured in-process ran from 0.6 to 2.8 ms, and no single
        nominal value kept C1 out of the full-travel chatter of an uncompensated delay, while the
        same timing with each command's own delay tracked as in the ideal loop (docs/robustness.md).
        """
        self._next_age = float(age)

    def update(self, t: float, state: Measurement, reference: ReferenceSample,
               valves: ValveState | None = None) -> np.ndarray:
        """Valve command for the sample at ``t`` [s], computed for the instant ``t + D`` it acts.

        ``valves`` (the plant's ``valve_states``), when given, supplies the measured spool
        position, and its held joints have their commands in flight nulled, as the plant does.
        """
        if self.compiled_updates and (fast := self._compiled_update(t, state, reference, valves)) is not None:
            return fast
        self._leave_compiled()
        pred = self._predictor
        n = pred.n
        if self._next_age is not None:
            # commands act in the order they go out: never before the one sent last
            pred.delay = max(self._next_age + self.nominal_delay, pred.commands[-1][0] - t)
            self._next_age = None
        if valves is not None:
            held = valves.held()
            if held.any():
                pred.null(held)
        if self.use_estimates and hasattr(self._inner, "lumped_estimates"):
            torque, force_rate = self._inner.lumped_estimates()
        else:
            torque, force_rate = np.zeros(n), np.zeros(n)
        measured = None if valves is None else np.asarray(valves.spool, dtype=float)
        predicted, spool = pred.predict(t, state, torque, force_rate, measured)
        t_act = t + pred.delay
        u_d = self._inner.update(t_act, predicted, extrapolate_reference(reference, pred.delay), valves)
        u: np.ndarray = np.clip(spool + self._spool_gain * (u_d - spool), -1.0, 1.0)
        self.spool_hat = spool
        pred.push(t_act, u)
        return u

    def _compiled_update(self, t: float, state: Measurement, reference: ReferenceSample,
                         valves: ValveState | None) -> np.ndarray | None:
        """:meth:`update` by the compiled law, or None where it does not apply (the law is not the
        backstepping family, a state filter, a gain change to hand over, a stall: this path then)."""
        fc = _fast_compensation()
        inner: Any = self._inner
        if state.acceleration is not None or getattr(inner, "_retuned_from", None) is not None:
            return None
        if self._predictor.kalman_design is not None and self._predictor.kalman_gain is None:
            return None  # the state filter's gain is designed at the first sample, on this path
        if self._fast is None:
            if fc.unsupported(self, measured_delay=True) is not None:
                self.compiled_updates = False
                return None
            self._fast = fc.CompiledCompensation(self, measured_delay=True)
            self._fast_live = True
        elif not self._fast_live:
            self._fast.load()
            self._fast_live = True
        fast = self._fast
        delay = float(fast.state[fc.STATE_DELAY])
        if self._next_age is not None:  # as update(): never before the command sent last
            last = float(fast.cmd_t[int(fast.state[fc.STATE_COMMANDS]) - 1])
            delay = max(self._next_age + self.nominal_delay, last - t)
            self._next_age = None
        clock = inner.clock
        before = (clock.previous, clock.gap)
        dt = clock.step(t + delay)  # the wrapped law's step, as its update takes it
        fast.state[fc.STATE_DELAY] = delay
        if clock.gap:  # a stall: the reference path restarts the differentiator
            clock.previous, clock.gap = before
            self._leave_compiled()
            return None
        inner._scalars[3] = dt
        alpha = inner._alpha if dt == inner.dt else dt / (inner._filter_tau + dt)
        held = np.zeros(self._predictor.n) if valves is None else valves.held().astype(float)
        spool = _NO_SPOOL if valves is None else _f(valves.spool)
        saved = fast.snapshot()
        # looked up at each call: once numba is active the module's global names its dispatcher (hydro_model.jit)
        u: np.ndarray = fc.compensated_update(float(t), _f(state.position), _f(state.velocity), _f(state.pressure_1),
                                           _f(state.pressure_2), _f(reference.position), _f(reference.velocity),
                                           _f(reference.acceleration), _f(reference.jerk), spool, held, fast.args,
                                           fast.law_args(alpha))
        memory, flag = fast.law.memory, fast.law.flag
        if not (sane(inner.signal_array[STATE_ROWS]) and finite(u) and (flag[0] == 0.0 or sane(memory[0]))):
            fast.restore(saved)
            clock.previous, clock.gap = before
            raise RejectedUpdateError(f"update at t = {t:.4f} s rejected, state kept: non-finite or absurd signals "
                                      f"or command {u.tolist()}")
        return u


_NO_SPOOL = np.empty(0)


_FAST_MODULE: list[Any] = []


def _fast_compensation() -> Any:
    """:mod:`hydro_controller.fast_compensation`, imported at the first compiled update (it imports this
    module); the module, not its names, is kept."""
    if not _FAST_MODULE:
        _FAST_MODULE.append(importlib.import_module("hydro_controller.fast_compensation"))
    return _FAST_MODULE[0]


def _f(values: Any) -> np.ndarray:
    """A C-contiguous, writeable float array: the compiled law's one argument type (a message's
    decoded arrays are read-only views, which numba would compile for anew)."""
    return np.require(values, dtype=float, requirements=("C", "W"))

