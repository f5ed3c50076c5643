"""Recovery after a restart: the minimum-jerk join back onto the trajectory (docs/safety.md, "Recovery").

When the loop resumes after a fault (a restarted controller, trajectory or plant, a lifecycle
re-activate, a long gap in the samples), the arm is wherever the plant's safe hold left it while
the trajectory has moved on. Following the trajectory at once would command a step of the
tracking error. Instead the controller follows

    x1d(t) = r(t) + d(t - t0),   0 <= t - t0 <= T,

where ``r`` is the trajectory and ``d`` the quintic (the minimum-jerk polynomial) that starts at
the measured offset, ``d(0) = q0 - r(t0)``, ``d'(0) = v0 - r'(t0)``, ``d''(0) = -r''(t0)`` (the arm's
acceleration is taken as 0: it is not measured), and ends at rest, ``d = d' = d'' = 0`` at ``T``. So
the reference starts at the measured pose and velocity and joins the trajectory with matching
position, velocity and acceleration; its jerk (which the laws need, eq. 33) is analytic (it steps
at the two ends, as a minimum-jerk move's does).

``T`` is at least ``recovery.join_time`` and long enough that the join's own velocity and
acceleration ``|d'|``, ``|d''|`` stay within ``recovery.max_velocity`` and
``recovery.max_acceleration`` (or within their values at the start, when those are larger: the
join never goes faster than it started). An arm that is moving away from the trajectory fast when
the join starts may need more than any join: ``T`` is then at most :data:`MAX_JOIN_FACTOR` times
``recovery.join_time``, the one of those tried whose peaks exceed the bounds least.
"""

from __future__ import annotations

import numpy as np

from hydro_common.params import ParamSpec
from hydro_model.trajectories import ReferenceSample

RECOVERY_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("recovery.gap", float, "a longer gap between two answered samples (a fault: the plant holds "
              "meanwhile) makes the controller rejoin the trajectory, bumpless", "s", low=0.0, low_open=True,
              default=0.1),
    ParamSpec("recovery.join_time", float, "shortest minimum-jerk join from the measured pose back onto the "
              "trajectory", "s", low=0.0, low_open=True, default=0.5),
    ParamSpec("recovery.max_velocity", float, "bound of the join's own velocity (added to the trajectory's)",
              "rad/s", low=0.0, low_open=True, default=0.5),
    ParamSpec("recovery.max_acceleration", float, "bound of the join's own acceleration", "rad/s^2",
              low=0.0, low_open=True, default=2.0),
)

#: samples of the join per bound check, and the growth of ``T`` per refused try
_CHECK_POINTS = 201
_GROWTH = 1.2
#: the longest join, in units of ``recovery.join_time``
MAX_JOIN_FACTOR = 10.0


def quintic_to_rest(d0: np.ndarray, v0: np.ndarray, a0: np.ndarray, T: float) -> np.ndarray:
    """Coefficients ``c[0..5]`` (rows, one column per joint) of ``d(s) = sum c_i s^i`` from
    ``(d0, v0, a0)`` at ``s = 0`` to rest at ``s = T`` [s]: the minimum-jerk polynomial."""
    c = np.zeros((6, np.size(d0)))
    c[0], c[1], c[2] = d0, v0, 0.5 * a0
    c[3] = -(20.0 * d0 + 12.0 * v0 * T + 3.0 * a0 * T**2) / (2.0 * T**3)
    c[4] = (30.0 * d0 + 16.0 * v0 * T + 3.0 * a0 * T**2) / (2.0 * T**4)
    c[5] = -(12.0 * d0 + 6.0 * v0 * T + a0 * T**2) / (2.0 * T**5)
    return c


def _derivatives(c: np.ndarray, s: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``d``, ``d'``, ``d''``, ``d'''`` of the polynomial ``c`` at ``s`` (broadcast over joints)."""
    s = np.asarray(s, dtype=float)[..., None] if np.ndim(s) else np.asarray(s, dtype=float)
    d = ((((c[5] * s + c[4]) * s + c[3]) * s + c[2]) * s + c[1]) * s + c[0]
    v = (((5.0 * c[5] * s + 4.0 * c[4]) * s + 3.0 * c[3]) * s + 2.0 * c[2]) * s + c[1]
    a = ((20.0 * c[5] * s + 12.0 * c[4]) * s + 6.0 * c[3]) * s + 2.0 * c[2]
    j = (60.0 * c[5] * s + 24.0 * c[4]) * s + 6.0 * c[3]
    return d, v, a, j


class MinJerkJoin:
    """The join of the module docstring, from the measured state at ``t0`` [s]."""

    def __init__(self, t0: float, position: np.ndarray, velocity: np.ndarray, reference: ReferenceSample,
                 join_time: float, max_velocity: float, max_acceleration: float) -> None:
        self.t0 = float(t0)
        d0 = np.asarray(position, dtype=float) - reference.position
        v0 = np.asarray(velocity, dtype=float) - reference.velocity
        a0 = -np.asarray(reference.acceleration, dtype=float)
        v_bound = np.maximum(max_velocity, np.abs(v0)) * (1.0 + 1e-9)
        a_bound = np.maximum(max_acceleration, np.abs(a0)) * (1.0 + 1e-9)
        span = float(join_time)
        best: tuple[float, float, np.ndarray, np.ndarray, np.ndarray] | None = None
        longest = MAX_JOIN_FACTOR * join_time
        while True:
            c = quintic_to_rest(d0, v0, a0, span)
            _, v, a, _ = _derivatives(c, np.linspace(0.0, span, _CHECK_POINTS))
            peak_v, peak_a = np.abs(v).max(axis=0), np.abs(a).max(axis=0)
            excess = float(max(np.max(peak_v / v_bound), np.max(peak_a / a_bound)))
            if best is None or excess < best[0]:
                best = (excess, span, c, peak_v, peak_a)
            if excess <= 1.0 or span >= longest:
                break
            span = min(span * _GROWTH, longest)
        assert best is not None
        _, self.duration, self.coefficients, self.peak_velocity, self.peak_acceleration = best

    def done(self, t: float) -> bool:
        """True from the end of the join on (the reference is the trajectory again)."""
        return t - self.t0 >= self.duration

    def apply(self, t: float, reference: ReferenceSample) -> ReferenceSample:
        """The joined reference at ``t`` [s]: ``reference`` plus the offset that decays to rest."""
        s = max(t - self.t0, 0.0)
        if s >= self.duration:  # joined; a quintic's jerk does not end at 0 (it steps there)
            return reference
        d, v, a, j = _derivatives(self.coefficients, s)
        return ReferenceSample(reference.position + d, reference.velocity + v, reference.acceleration + a,
                               reference.jerk + j)
