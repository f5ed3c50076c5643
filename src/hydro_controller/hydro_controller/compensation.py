"""Actuation-delay and valve-dynamics compensation around any controller (ROS-free).

A command computed from the sample at ``t_k`` acts from ``t_k + D`` (``timing.actuation_delay``,
the nominal delay), and a servo valve does not follow its command at once
(``valve.time_constant``, the nominal first-order spool lag). :class:`CompensatedController` asks
the wrapped law for its command at ``t_k + D`` from the state the nominal model predicts there
(:class:`~hydro_controller.predictor.NominalPredictor`, with the state filter for noisy sensors)
and the reference extrapolated to ``t_k + D``, and turns the desired spool position into a valve
command through the nominal spool lag (docs/robustness.md explains the choice and its numbers).
"""

from __future__ import annotations

import importlib
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from hydro_common.signals import Measurement, ValveState
from hydro_controller.backstepping import STATE_ROWS
from hydro_controller.base import Controller, RejectedUpdateError, finite, sane
from hydro_controller.predictor import NominalPredictor
from hydro_model import jit
from hydro_model.trajectories import ReferenceSample

if TYPE_CHECKING:
    from hydro_controller.base import LawArrays
    from hydro_controller.fast_compensation import CompiledCompensation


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
class CompensatedArrays:
    """What the compiled compensation (:class:`~hydro_controller.fast_compensation.CompiledCompensation`)
    runs on: the wrapper, its predictor (as it is: the compiled compensation loads and stores its
    state), the spool-lag inversion's gain and the wrapped law's arrays (None: it has no compiled kernel)."""

    controller: CompensatedController
    predictor: NominalPredictor
    #: ``(n,)``: the share of the way to the law's spool position the nominal spool moves in one period
    spool_gain: np.ndarray
    inner: LawArrays | None
    kernel: Literal["compensated"] = "compensated"


class CompensatedController(Controller):
    """Wraps a law so that its command is computed for the instant it acts, through the valve's lag.

    ``update(t, state, reference)`` predicts the state at ``t + D`` (:class:`NominalPredictor`),
    calls the wrapped law for ``t + D`` with the reference extrapolated there, and inverts the
    nominal first-order spool lag over one period so that the nominal spool moves toward the
    law's spool position with ``valve.compensation_time_constant`` (0: reach it in one period).

    It implements the whole :class:`~hydro_controller.base.Controller` interface, each member on
    purpose: the wrapped law's own (gains, signals, estimates) are forwarded to it, what the wrapper
    adds (the delay, the commands in flight) it answers itself; anything else of the wrapped law is
    :attr:`inner`'s.
    """

    def __init__(self, inner: Controller, predictor: NominalPredictor, valve_tau: np.ndarray,
                 compensation_tau: float, use_estimates: bool) -> None:
        self._inner = inner
        self.name = inner.name
        self.uses_valve_states = inner.uses_valve_states  # the factory sets it from valve_states.use
        self.has_lumped_estimates = inner.has_lumped_estimates  # lumped_estimates is the wrapped law's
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
        self.takes_sample_age = False
        #: the wall-clock node's updates by the compiled law (hydro_controller.fast_compensation) where it
        #: covers the set-up; lockstep and hydro-sim keep this path, the one they equal bit for bit
        self.compiled_updates = False
        self._fast: CompiledCompensation | None = None  # made at the first compiled update
        self._fast_live = False  # its arrays hold the state (the Python objects are behind)
        # the law is paced by the time between the samples it answers, not between the instants its
        # commands act (those move with each command's delay)
        inner.paced_by_host = True
        self.paced_by_host = False
        self._last_sample: float | None = None

    @property
    def signals(self) -> dict[str, np.ndarray]:
        """The wrapped law's signals (current: the compiled law shares their array)."""
        return self._inner.signals

    @property
    def signal_array(self) -> np.ndarray | None:
        """The wrapped law's signal array (current: the compiled law shares it)."""
        return self._inner.signal_array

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

    def _leave_compiled(self) -> None:
        """Hand the compiled law's state back to the Python objects before they are used."""
        if self._fast_live:
            assert self._fast is not None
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
        self._last_sample = None

    def gain(self, name: str) -> np.ndarray:
        """The wrapped law's gain ``name`` (current: the compiled law shares the gains)."""
        return self._inner.gain(name)

    @property
    def gain_scale(self) -> float:
        """The wrapped law's (current: the compiled law paces the law itself)."""
        return self._inner.gain_scale

    def pace(self, interval: float) -> tuple[float, float]:
        """The wrapped law's (this wrapper paces it at each update by the samples' times)."""
        return self._inner.pace(interval)

    def unpace(self, before: tuple[float, float]) -> None:
        """The wrapped law's."""
        self._inner.unpace(before)

    def _pace(self, t: float) -> tuple[tuple[float, float], float | None]:
        """Pace the wrapped law for the sample at ``t`` [s]; what to put back should the update be rejected."""
        last, self._last_sample = self._last_sample, t
        return self._inner.pace(self._predictor.period if last is None else t - last), last

    def _unpace(self, paced: tuple[tuple[float, float], float | None]) -> None:
        self._inner.unpace(paced[0])
        self._last_sample = paced[1]

    def set_gains(self, values: dict[str, Any]) -> None:
        """The wrapped law's run-time gains."""
        self._leave_compiled()
        self._inner.set_gains(values)

    def lumped_estimates(self) -> tuple[np.ndarray, np.ndarray]:
        """The wrapped law's estimates (handed back from the compiled law first)."""
        return self.inner.lumped_estimates()

    def state_arrays(self) -> CompensatedArrays:
        """The wrapper and the wrapped law's arrays for the compiled compensation (:class:`CompensatedArrays`)."""
        return CompensatedArrays(self, self._predictor, self._spool_gain, self._inner.state_arrays())

    def start_bumpless(self, t: float, state: Measurement, reference: ReferenceSample,
                       valves: ValveState | None, command: np.ndarray) -> None:
        """Forget the commands in flight and start the wrapped law bumpless at ``t + D`` on the measured
        state (the prediction from a fresh predictor is close to it; the command is matched to
        within what the prediction and the spool-lag inversion add)."""
        self._leave_compiled()
        self._predictor.reset()
        self._last_sample = None
        self._inner.start_bumpless(t + self._predictor.delay, state,
                                   extrapolate_reference(reference, self._predictor.delay), valves, command)

    def set_sample_age(self, age: float) -> None:
        """The next update's sample will be ``age`` [s] old when its command goes out (measured by the
        caller on the stamps' clock): that command acts ``age + timing.actuation_delay`` after its
        sample, instead of the nominal delay. For the next update only (whatever
        :attr:`takes_sample_age` says: the flag tells the host whether to give it).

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
        if self.use_estimates and self._inner.has_lumped_estimates:
            torque, force_rate = self._inner.lumped_estimates()
        else:
            torque, force_rate = np.zeros(n), np.zeros(n)
        measured = None if valves is None else np.asarray(valves.spool, dtype=float)
        predicted, spool = pred.predict(t, state, torque, force_rate, measured)
        t_act = t + pred.delay
        paced = self._pace(t)
        try:
            u_d = self._inner.update(t_act, predicted, extrapolate_reference(reference, pred.delay), valves)
        except RejectedUpdateError:
            self._unpace(paced)
            raise
        u: np.ndarray = np.clip(spool + self._spool_gain * (u_d - spool), -1.0, 1.0)
        self.spool_hat = spool
        pred.push(t_act, u)
        return u

    def _compiled_update(self, t: float, state: Measurement, reference: ReferenceSample,
                         valves: ValveState | None) -> np.ndarray | None:
        """:meth:`update` by the compiled law, or None where it does not apply (the law is not the
        backstepping family, a state filter, a gain change to hand over, a stall: this path then)."""
        fc = _fast_compensation()
        if state.acceleration is not None:
            return None
        if self._predictor.kalman_design is not None and self._predictor.kalman_gain is None:
            return None  # the state filter's gain is designed at the first sample, on this path
        if self._fast is None:
            if fc.unsupported(self, measured_delay=True) is not None:
                self.compiled_updates = False
                return None
            self._fast = fc.CompiledCompensation(self, measured_delay=True)
            self._fast_live = True
        fast = self._fast
        law = fast.law.controller  # the wrapped backstepping law (the compiled compensation covers no other)
        if law.retune_pending:  # the hand-over of a gain change is the reference path's
            return None
        if not self._fast_live:
            fast.load()
            self._fast_live = True
        delay = float(fast.state[fc.STATE_DELAY])
        if self._next_age is not None:  # as update(): never before the command sent last
            last = float(fast.cmd_t[int(fast.state[fc.STATE_COMMANDS]) - 1])
            delay = max(self._next_age + self.nominal_delay, last - t)
            self._next_age = None
        clock = law.clock
        before = (clock.previous, clock.gap)
        dt = clock.step(t + delay)  # the wrapped law's step, as its update takes it
        fast.state[fc.STATE_DELAY] = delay
        if clock.gap:  # a stall: the reference path restarts the differentiator
            clock.previous, clock.gap = before
            self._leave_compiled()
            return None
        paced = self._pace(t)  # k2 in force (the kernel shares the law's gains)
        fast.law.arrays.scalars[3] = dt  # the step the integrals and weights advance by
        held = np.zeros(self._predictor.n) if valves is None else valves.held().astype(float)
        spool = _NO_SPOOL if valves is None else _f(valves.spool)
        saved = fast.snapshot()
        args = (float(t), _f(state.position), _f(state.velocity), _f(state.pressure_1), _f(state.pressure_2),
                _f(reference.position), _f(reference.velocity), _f(reference.acceleration), _f(reference.jerk), spool,
                held, fast.args, fast.law_args(law.filter_gain(dt)))
        if fast.update is None:  # bound once: the arguments' types are the same at every update (hydro_model.jit)
            fast.update = jit.bind(fc.compensated_update, *args)
        u: np.ndarray = fast.update(*args)
        memory, flag = fast.law.memory, fast.law.flag
        if not (sane(law.signal_array[STATE_ROWS]) and finite(u) and (flag[0] == 0.0 or sane(memory[0]))):
            fast.restore(saved)
            clock.previous, clock.gap = before
            self._unpace(paced)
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

