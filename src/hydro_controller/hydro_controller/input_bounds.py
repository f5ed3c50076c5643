"""What a controller accepts as input: reference points the arm can follow, measurements a machine can give.

The laws integrate (RISE integrals, network weights, the acceleration filter), so one absurd value
(1e308, a point off the joint's travel) would poison their state for the rest of the run. The
controller node checks every reference point and every measurement against these bounds before
it is stored for an update; what fails is dropped and counted (reason ``bounds``), so the state
is never touched by it.

- Reference: position within the URDF joint limits, |velocity| within ``limits.reference_velocity``
  (default: the URDF velocity limit), |acceleration| within ``limits.reference_acceleration``,
  |jerk| within ``limits.reference_jerk``.
- Measurement: position within the URDF limits widened by :data:`POSITION_MARGIN` of the travel
  (a sensor may read a little past an end stop), |velocity| within :data:`VELOCITY_FACTOR` times
  the URDF limit, pressures within [-supply, :data:`PRESSURE_FACTOR` * supply] (relief valves cap
  a real circuit well below that).
"""

from __future__ import annotations

import numpy as np

from hydro_common.errors import MessageError
from hydro_common.params import PER_JOINT, ParamSpec

POSITION_MARGIN = 0.1
VELOCITY_FACTOR = 10.0
PRESSURE_FACTOR = 3.0

LIMIT_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("limits.reference_velocity", float, "largest |velocity| of a reference point; 0: the URDF velocity "
              "limit", "rad/s", length=PER_JOINT, low=0.0, default=0.0),
    ParamSpec("limits.reference_acceleration", float, "largest |acceleration| of a reference point", "rad/s^2",
              length=PER_JOINT, low=0.0, low_open=True, default=20.0),
    ParamSpec("limits.reference_jerk", float, "largest |jerk| of a reference point", "rad/s^3",
              length=PER_JOINT, low=0.0, low_open=True, default=1000.0),
)


class InputBounds:
    """Per-joint bounds [rad, rad/s, rad/s^2, rad/s^3, Pa]; see the module docstring.

    Each check is one comparison of the stacked values against stacked bounds (a few us: it runs
    for every message of the loop); only a failing one spends time on naming what failed.
    """

    def __init__(self, lower: np.ndarray, upper: np.ndarray, velocity: np.ndarray, reference_velocity: np.ndarray,
                 reference_acceleration: np.ndarray, reference_jerk: np.ndarray, supply_pressure: float) -> None:
        n = len(lower)
        inf = np.full(n, np.inf)
        margin = POSITION_MARGIN * (upper - lower)
        ps = float(supply_pressure)
        self.n = n
        self._ref = (np.concatenate([lower, -inf, -inf, -inf]),
                     np.concatenate([upper, reference_velocity, reference_acceleration, reference_jerk]),
                     ("reference position", "reference |velocity|", "reference |acceleration|", "reference |jerk|"),
                     ("rad", "rad/s", "rad/s^2", "rad/s^3"))
        self._state = (np.concatenate([lower - margin, -inf]),
                       np.concatenate([upper + margin, VELOCITY_FACTOR * velocity]),
                       ("measured position", "measured |velocity|"), ("rad", "rad/s"))
        self._pressures = (np.full(2 * n, -ps), np.full(2 * n, PRESSURE_FACTOR * ps),
                           ("measured pressure_1", "measured pressure_2"), ("Pa", "Pa"))

    @classmethod
    def from_limits(cls, lower: np.ndarray, upper: np.ndarray, velocity: np.ndarray, supply_pressure: float,
                    params: dict[str, np.ndarray]) -> InputBounds:
        """From the URDF limits and the parsed :data:`LIMIT_SPECS` values."""
        velocity = np.asarray(velocity, float)
        ref_velocity = np.where(params["limits.reference_velocity"] > 0.0, params["limits.reference_velocity"],
                                velocity)
        return cls(np.asarray(lower, float), np.asarray(upper, float), velocity, ref_velocity,
                   np.asarray(params["limits.reference_acceleration"], float),
                   np.asarray(params["limits.reference_jerk"], float), supply_pressure)

    def check_reference(self, x: np.ndarray, xd: np.ndarray, xdd: np.ndarray, xddd: np.ndarray) -> None:
        """Raise :class:`MessageError` (``bounds``) for a point the arm cannot follow."""
        _check(np.concatenate([x, np.abs(xd), np.abs(xdd), np.abs(xddd)]), self.n, *self._ref)

    def check_state(self, q: np.ndarray, v: np.ndarray) -> None:
        """Raise :class:`MessageError` (``bounds``) for a joint state no sensor of this arm gives."""
        _check(np.concatenate([q, np.abs(v)]), self.n, *self._state)

    def check_pressures(self, p1: np.ndarray, p2: np.ndarray) -> None:
        """Raise :class:`MessageError` (``bounds``) for a chamber pressure no circuit of this supply gives."""
        _check(np.concatenate([p1, p2]), self.n, *self._pressures)


def _check(values: np.ndarray, n: int, low: np.ndarray, high: np.ndarray, what: tuple[str, ...],
           units: tuple[str, ...]) -> None:
    bad = (values < low) | (values > high)
    if not bad.any():
        return
    i = int(np.argmax(bad))
    field, joint = divmod(i, n)
    lo = "" if np.isinf(low[i]) else f"{low[i]:g} .. "
    raise MessageError("bounds", f"{what[field]} of joint {joint + 1} is {values[i]:g} {units[field]}, outside "
                       f"{lo}{high[i]:g} {units[field]}")
