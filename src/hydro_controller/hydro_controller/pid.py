"""Per-joint PID position controller with velocity feedforward: the industrial baseline.

``u = kp e + ki int(e) + kd e_dot + kv x1d_dot`` with ``e = x1d - y`` [rad]; the integral is
clamped (anti-windup) so that its contribution stays within ``integral_limit``. The velocity
feedforward is what a hydraulics engineer adds first: valve flow is roughly proportional to
actuator speed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from hydro_common.errors import ConfigError
from hydro_common.params import check_value
from hydro_common.signals import Measurement, ValveState
from hydro_controller.base import Controller, RejectedUpdateError, SampleClock, finite, held_joints, sane
from hydro_controller.params import PID_SPECS
from hydro_model.trajectories import ReferenceSample

#: The run-time gains, by their name after ``pid.`` (:meth:`PidController.gain`).
GAIN_NAMES = ("kp", "ki", "kd", "velocity_feedforward", "integral_limit")


@dataclass(frozen=True)
class PidArrays:
    """The PID law as the compiled engine's loop takes it (``hydro_analysis.fastsim``): copies, handed
    back by :meth:`PidController.unpack` after the run."""

    law: PidController
    #: ``(5, n)``: kp [1/rad], ki [1/(rad*s)], kd [s/rad], the velocity feedforward [s/rad] and the
    #: integral's anti-windup bound [rad*s]
    gains: np.ndarray
    #: ``(n,)``: the integral of the error [rad*s]
    integral: np.ndarray
    kernel: Literal["pid"] = "pid"


class PidController(Controller):
    """Independent-joint PID, a :class:`~hydro_controller.base.Controller`."""

    name = "pid"
    uses_valve_states = False
    takes_sample_age = False  # the law answers for the instant it is given
    paced_by_host = False
    has_lumped_estimates = False  # it estimates none
    compiled_updates = False  # no compiled update of its own (hydro-sim's compiled engine has one)
    #: The gains (kp, ki, kd, kv) before a run-time change, until the next update hands over from them.
    _retuned_from: tuple[np.ndarray, ...] | None = None

    def __init__(self, params: dict[str, Any], n: int, dt: float) -> None:
        self.n = n
        self.dt = float(dt)
        self.clock = SampleClock(self.dt, params["timing.max_step"])
        self._apply(params)
        self.reset()

    def _apply(self, p: dict[str, Any]) -> None:
        self.kp, self.ki, self.kd = p["pid.kp"], p["pid.ki"], p["pid.kd"]
        self.kv, self.integral_limit = p["pid.velocity_feedforward"], p["pid.integral_limit"]

    def reset(self) -> None:
        """Zero the integral."""
        self.integral = np.zeros(self.n)
        self._retuned_from = None
        self.clock.reset()
        self._signals: dict[str, np.ndarray] = {"z1": np.zeros(self.n), "integral": np.zeros(self.n)}

    @property
    def signals(self) -> dict[str, np.ndarray]:
        """``z1`` (the tracking error y - x1d [rad]) and ``integral`` [rad*s] of the last update."""
        return self._signals

    @property
    def signal_array(self) -> None:
        """None: the signals are kept by name only."""
        return None

    def pace(self, interval: float) -> tuple[float, float]:
        """A no-op: the PID gains act as set at any update interval."""
        return (interval, 1.0)

    def unpace(self, before: tuple[float, float]) -> None:
        """A no-op."""

    @property
    def gain_scale(self) -> float:
        """1.0: the PID gains act as set at any update interval."""
        return 1.0

    def gain(self, name: str) -> np.ndarray:
        """Current value of gain ``name`` (:data:`GAIN_NAMES`; ValueError for another)."""
        values = (self.kp, self.ki, self.kd, self.kv, self.integral_limit)
        return np.array(values[GAIN_NAMES.index(name)], dtype=float)

    def set_gains(self, values: dict[str, Any]) -> None:
        """Change PID gains at run time; all are validated before any is applied."""
        specs = {s.name: s for s in PID_SPECS}
        current = {"pid.kp": self.kp, "pid.ki": self.ki, "pid.kd": self.kd, "pid.velocity_feedforward": self.kv,
                   "pid.integral_limit": self.integral_limit}
        for key, value in values.items():
            if key not in specs:
                raise ConfigError(key, f"not a run-time gain of pid; one of {', '.join(sorted(specs))}")
            current[key] = check_value(specs[key], value, self.n)
        if self.clock.previous is not None and self._retuned_from is None:
            self._retuned_from = (self.kp, self.ki, self.kd, self.kv)  # the next update hands over from these
        self._apply(current)

    def update(self, t: float, state: Measurement, reference: ReferenceSample,
               valves: ValveState | None = None) -> np.ndarray:
        """Valve command for the sample at ``t`` [s]; the integral advances by the time since the
        previous sample, except on joints ``valves`` reports held at null."""
        e = reference.position - state.position
        e_dot = reference.velocity - state.velocity
        before = (self.integral, self.clock.previous, self.clock.gap)  # put back if the update is rejected
        dt = self.clock.step(t)
        integral = self.integral + np.where(held_joints(valves, self.n), 0.0, dt) * e
        kp, ki, kd, kv = self._retuned_from or (self.kp, self.ki, self.kd, self.kv)
        limit = self._clamp(ki)
        integral = np.clip(integral, -limit, limit)
        u = kp * e + ki * integral + kd * e_dot + kv * reference.velocity
        if not (sane(integral) and finite(u)):
            self.integral, self.clock.previous, self.clock.gap = before
            raise RejectedUpdateError(f"update at t = {t:.4f} s rejected, state kept: integral {integral.tolist()}, "
                                 f"command {u.tolist()}")
        if self._retuned_from is not None:  # a run-time change: the new gains command u on this sample
            self._retuned_from = None
            has_ki = self.ki > 0.0
            rest = u - self.kp * e - self.kd * e_dot - self.kv * reference.velocity
            limit = self._clamp(self.ki)
            integral = np.clip(np.where(has_ki, rest / np.where(has_ki, self.ki, 1.0), 0.0), -limit, limit)
        self.integral = integral
        self._signals = {"z1": -e, "integral": self.integral.copy()}
        command: np.ndarray = np.clip(u, -1.0, 1.0)
        return command

    def _clamp(self, ki: np.ndarray) -> np.ndarray:
        """The integral's anti-windup bound [rad*s] for integral gains ``ki``: ``ki * bound <= integral_limit``."""
        bound: np.ndarray = np.where(ki > 0.0, self.integral_limit / np.where(ki > 0.0, ki, 1.0), 0.0)
        return bound

    def start_bumpless(self, t: float, state: Measurement, reference: ReferenceSample,
                       valves: ValveState | None, command: np.ndarray) -> None:
        """Set the integral so that the next ``update`` (at ``t``, on ``state`` and ``reference``)
        commands ``command`` (within the anti-windup clamp; a joint without ``ki`` keeps 0)."""
        self.clock.reset()
        e = reference.position - state.position
        e_dot = reference.velocity - state.velocity
        rest = np.asarray(command, dtype=float) - self.kp * e - self.kd * e_dot - self.kv * reference.velocity
        has_ki = self.ki > 0.0
        wanted = np.where(has_ki, rest / np.where(has_ki, self.ki, 1.0), 0.0) - self.dt * e  # update adds dt e
        limit = self._clamp(self.ki)
        self.integral = np.clip(wanted, -limit, limit)

    def set_sample_age(self, age: float) -> None:
        """A no-op: the law does not measure its delay."""

    def lumped_estimates(self) -> tuple[np.ndarray, np.ndarray]:
        """Zeros: the law estimates no uncertainty (:attr:`has_lumped_estimates` is False)."""
        return np.zeros(self.n), np.zeros(self.n)

    def state_arrays(self) -> PidArrays:
        """The gains and the integral as the compiled engine's loop takes them (copies: :class:`PidArrays`)."""
        gains = np.ascontiguousarray([self.kp, self.ki, self.kd, self.kv, self._clamp(self.ki)], dtype=float)
        return PidArrays(self, gains, np.array(self.integral, dtype=float))

    def unpack(self, integral: np.ndarray, z1: np.ndarray) -> None:
        """The state a compiled run ended in: the integral [rad*s] and the last update's ``z1`` [rad]."""
        self.integral = integral
        self._signals = {"z1": z1, "integral": integral.copy()}
