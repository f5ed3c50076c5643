"""Joint reference trajectories with analytic derivatives up to the third (Assumption 3).

Every trajectory returns a :class:`ReferenceSample`: position [rad], velocity [rad/s],
acceleration [rad/s^2] and jerk [rad/s^3], one entry per joint. The controllers need the jerk for
``alpha2_dot`` (eq. 33), which is why it is analytic here and not differentiated numerically.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from hydro_common.errors import ConfigError
from hydro_common.params import PER_JOINT, ParamSpec, parse_params
from hydro_model.jit import compiled

KINDS = ("paper_sine", "min_jerk", "hold")

#: Parameters of the reference, under ``reference.`` in the ``/**`` section of a params file (the
#: plant reads them too, for the ``x1d_dot`` term of the disturbance of eq. 43).
REFERENCE_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("reference.kind", str, "trajectory shape", choices=KINDS),
    ParamSpec("reference.amplitude", float, "paper_sine: amplitude A_i of eq. (44)", "rad",
              length=PER_JOINT, default=0.0),
    ParamSpec("reference.frequency", float, "paper_sine: angular frequency of eq. (44)", "rad/s",
              low=0.0, default=0.5),
    ParamSpec("reference.ramp_rate", float, "paper_sine: c in the start-up ramp 1 - exp(-c t^3)",
              "1/s^3", low=0.0, default=0.01),
    ParamSpec("reference.offset", float, "constant added to paper_sine; position of hold", "rad",
              length=PER_JOINT, default=0.0),
    ParamSpec("reference.goal", float, "min_jerk: end position", "rad", length=PER_JOINT, default=0.0),
    ParamSpec("reference.start_time", float, "min_jerk: time the move starts", "s", low=0.0,
              default=0.0),
    ParamSpec("reference.move_time", float, "min_jerk: duration of the move", "s", low=0.0,
              low_open=True, default=1.0),
)


@dataclass(frozen=True)
class ReferenceSample:
    """Desired joint motion at one instant: ``x1d`` and its first three time derivatives."""

    position: np.ndarray  # rad
    velocity: np.ndarray  # rad/s
    acceleration: np.ndarray  # rad/s^2
    jerk: np.ndarray  # rad/s^3


class Trajectory(Protocol):
    """Anything that gives a :class:`ReferenceSample` at a time in seconds."""

    n_joints: int

    def sample(self, t: float) -> ReferenceSample: ...

    def velocity(self, t: float) -> np.ndarray: ...

    def velocities(self, times: np.ndarray) -> np.ndarray: ...

    def samples(self, times: np.ndarray) -> np.ndarray: ...


@compiled
def paper_sine_shape(t: float, w: float, c: float) -> tuple[float, float, float, float]:  # pragma: no cover
    """Eq. (44) per unit amplitude, ``sin(w t) (1 - exp(-c t^3))``, and its first three time
    derivatives at ``t`` [s] (``w`` [rad/s], ``c`` [1/s^3])."""
    e = math.exp(-c * t**3)
    g = 1.0 - e
    g1 = 3.0 * c * t**2 * e
    g2 = (6.0 * c * t - 9.0 * c**2 * t**4) * e
    g3 = (6.0 * c - 54.0 * c**2 * t**3 + 27.0 * c**3 * t**6) * e
    s, co = math.sin(w * t), math.cos(w * t)
    s1, s2, s3 = w * co, -(w**2) * s, -(w**3) * co
    return (
        s * g,
        s1 * g + s * g1,
        s2 * g + 2.0 * s1 * g1 + s * g2,
        s3 * g + 3.0 * s2 * g1 + 3.0 * s1 * g2 + s * g3,
    )


@compiled
def paper_sine_shapes(times: np.ndarray, w: float, c: float) -> np.ndarray:  # pragma: no cover - compiled
    """:func:`paper_sine_shape` at each time: ``(len(times), 4)``."""
    out = np.empty((times.size, 4))
    for k in range(times.size):
        out[k, 0], out[k, 1], out[k, 2], out[k, 3] = paper_sine_shape(times[k], w, c)
    return out


@compiled
def paper_sine_rate(times: np.ndarray, w: float, c: float) -> np.ndarray:  # pragma: no cover - compiled
    """``d/dt [sin(w t) (1 - exp(-c t^3))]`` at each time (eq. 44 per unit amplitude) [1/s]."""
    out = np.empty(times.size)
    for k in range(times.size):
        out[k] = paper_sine_shape(times[k], w, c)[1]
    return out


class PaperSine:
    """Eq. (44): ``x1d_i = A_i sin(w t) (1 - exp(-c t^3)) + offset_i``."""

    def __init__(self, amplitude: np.ndarray, frequency: float = 0.5, ramp_rate: float = 0.01,
                 offset: np.ndarray | None = None) -> None:
        self.amplitude = np.asarray(amplitude, dtype=float)
        self.n_joints = self.amplitude.size
        self.frequency = float(frequency)
        self.ramp_rate = float(ramp_rate)
        self.offset = np.zeros(self.n_joints) if offset is None else np.asarray(offset, dtype=float)

    def shape(self, t: float) -> tuple[float, float, float, float]:
        """The scalar ``sin(w t) g(t)`` and its first three derivatives (per unit amplitude)."""
        return paper_sine_shape(float(t), self.frequency, self.ramp_rate)

    def velocity(self, t: float) -> np.ndarray:
        """``x1d_dot`` alone [rad/s] (the plant's disturbance needs only this)."""
        rates: np.ndarray = self.velocities(np.array([t], dtype=float))[0]
        return rates

    def velocities(self, times: np.ndarray) -> np.ndarray:
        """``x1d_dot`` [rad/s] at several times, ``(len(times), n)``."""
        rate = paper_sine_rate(np.ascontiguousarray(times, dtype=float), self.frequency, self.ramp_rate)
        velocities: np.ndarray = self.amplitude * rate[:, None]
        return velocities

    def sample(self, t: float) -> ReferenceSample:
        f0, f1, f2, f3 = self.shape(t)
        a = self.amplitude
        return ReferenceSample(a * f0 + self.offset, a * f1, a * f2, a * f3)

    def samples(self, times: np.ndarray) -> np.ndarray:
        """:meth:`sample` at each time, stacked: ``(4, len(times), n)`` (position, velocity, acceleration,
        jerk), equal to it bit for bit."""
        f = paper_sine_shapes(np.ascontiguousarray(times, dtype=float), self.frequency, self.ramp_rate)
        a = self.amplitude
        out = np.empty((4, f.shape[0], self.n_joints))
        out[0] = a * f[:, 0:1] + self.offset
        for i in range(1, 4):
            out[i] = a * f[:, i:i + 1]
        return out


def stacked_samples(trajectory: Trajectory, times: np.ndarray) -> np.ndarray:
    """``trajectory.sample`` at each time, ``(4, len(times), n)`` (position, velocity, acceleration, jerk)."""
    out = np.empty((4, len(times), trajectory.n_joints))
    for k, t in enumerate(np.asarray(times, dtype=float).tolist()):
        s = trajectory.sample(t)
        out[0, k], out[1, k], out[2, k], out[3, k] = s.position, s.velocity, s.acceleration, s.jerk
    return out


class MinimumJerk:
    """Smooth point-to-point move (quintic, zero velocity and acceleration at both ends)."""

    def __init__(self, start: np.ndarray, goal: np.ndarray, start_time: float, move_time: float) -> None:
        self.start = np.asarray(start, dtype=float)
        self.goal = np.asarray(goal, dtype=float)
        self.n_joints = self.start.size
        self.start_time = float(start_time)
        self.move_time = float(move_time)

    def sample(self, t: float) -> ReferenceSample:
        tau = min(max((t - self.start_time) / self.move_time, 0.0), 1.0)
        inside = 0.0 < tau < 1.0
        T = self.move_time
        s = tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)
        s1 = (30.0 * tau**2 - 60.0 * tau**3 + 30.0 * tau**4) / T if inside else 0.0
        s2 = (60.0 * tau - 180.0 * tau**2 + 120.0 * tau**3) / T**2 if inside else 0.0
        s3 = (60.0 - 360.0 * tau + 360.0 * tau**2) / T**3 if inside else 0.0
        d = self.goal - self.start
        return ReferenceSample(self.start + d * s, d * s1, d * s2, d * s3)

    def velocity(self, t: float) -> np.ndarray:
        """``x1d_dot`` alone [rad/s]."""
        return self.sample(t).velocity

    def samples(self, times: np.ndarray) -> np.ndarray:
        """:meth:`sample` at each time, ``(4, len(times), n)``."""
        return stacked_samples(self, times)

    def velocities(self, times: np.ndarray) -> np.ndarray:
        """``x1d_dot`` [rad/s] at several times, ``(len(times), n)``."""
        return np.array([self.sample(float(t)).velocity for t in np.asarray(times, dtype=float)])


class Hold:
    """Constant position."""

    def __init__(self, position: np.ndarray) -> None:
        self.position = np.asarray(position, dtype=float)
        self.n_joints = self.position.size
        self._zero = np.zeros(self.n_joints)

    def sample(self, t: float) -> ReferenceSample:
        return ReferenceSample(self.position.copy(), self._zero.copy(), self._zero.copy(), self._zero.copy())

    def velocity(self, t: float) -> np.ndarray:
        """``x1d_dot`` alone [rad/s]."""
        return self._zero.copy()

    def samples(self, times: np.ndarray) -> np.ndarray:
        """:meth:`sample` at each time, ``(4, len(times), n)``."""
        return stacked_samples(self, times)

    def velocities(self, times: np.ndarray) -> np.ndarray:
        """``x1d_dot`` [rad/s] at several times, ``(len(times), n)``."""
        return np.zeros((len(times), self.n_joints))


def trajectory_from_params(values: dict[str, Any], n_joints: int) -> Trajectory:
    """Build the trajectory a params file describes (``reference.*`` keys; others are ignored).

    Raises :class:`ConfigError` naming the key at fault.
    """
    ref = {k: v for k, v in values.items() if k.startswith("reference.")}
    p = parse_params(REFERENCE_SPECS, ref, n_joints)
    kind = p["reference.kind"]
    if kind == "paper_sine":
        return PaperSine(p["reference.amplitude"], p["reference.frequency"], p["reference.ramp_rate"],
                         p["reference.offset"])
    if kind == "min_jerk":
        return MinimumJerk(p["reference.offset"], p["reference.goal"], p["reference.start_time"],
                           p["reference.move_time"])
    if kind == "hold":
        return Hold(p["reference.offset"])
    raise ConfigError("reference.kind", f"unknown trajectory kind {kind!r}")  # unreachable: choices
