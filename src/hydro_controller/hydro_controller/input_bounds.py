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

from dataclasses import dataclass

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


@dataclass(frozen=True)
class InputBounds:
    """Per-joint bounds [rad, rad/s, rad/s^2, rad/s^3, Pa]; see the module docstring."""

    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    reference_velocity: np.ndarray
    reference_acceleration: np.ndarray
    reference_jerk: np.ndarray
    supply_pressure: float

    @classmethod
    def from_limits(cls, lower: np.ndarray, upper: np.ndarray, velocity: np.ndarray, supply_pressure: float,
                    params: dict[str, np.ndarray]) -> InputBounds:
        """From the URDF limits and the parsed :data:`LIMIT_SPECS` values."""
        ref_velocity = np.where(params["limits.reference_velocity"] > 0.0, params["limits.reference_velocity"],
                                velocity)
        return cls(np.asarray(lower, float), np.asarray(upper, float), np.asarray(velocity, float), ref_velocity,
                   params["limits.reference_acceleration"], params["limits.reference_jerk"], float(supply_pressure))

    def check_reference(self, x: np.ndarray, xd: np.ndarray, xdd: np.ndarray, xddd: np.ndarray) -> None:
        """Raise :class:`MessageError` (``bounds``) for a point the arm cannot follow."""
        _within("reference position", x, self.lower, self.upper, "rad")
        _within("reference velocity", np.abs(xd), None, self.reference_velocity, "rad/s")
        _within("reference acceleration", np.abs(xdd), None, self.reference_acceleration, "rad/s^2")
        _within("reference jerk", np.abs(xddd), None, self.reference_jerk, "rad/s^3")

    def check_state(self, q: np.ndarray, v: np.ndarray) -> None:
        """Raise :class:`MessageError` (``bounds``) for a joint state no sensor of this arm gives."""
        margin = POSITION_MARGIN * (self.upper - self.lower)
        _within("measured position", q, self.lower - margin, self.upper + margin, "rad")
        _within("measured velocity", np.abs(v), None, VELOCITY_FACTOR * self.velocity, "rad/s")

    def check_pressures(self, p1: np.ndarray, p2: np.ndarray) -> None:
        """Raise :class:`MessageError` (``bounds``) for a chamber pressure no circuit of this supply gives."""
        lo, hi = -self.supply_pressure, PRESSURE_FACTOR * self.supply_pressure
        _within("measured pressure_1", p1, lo, hi, "Pa")
        _within("measured pressure_2", p2, lo, hi, "Pa")


def _within(what: str, values: np.ndarray, low: np.ndarray | float | None, high: np.ndarray | float,
            unit: str) -> None:
    bad = values > high
    if low is not None:
        bad |= values < low
    if np.any(bad):
        j = int(np.argmax(bad))
        lo = "" if low is None else f"{np.broadcast_to(low, values.shape)[j]:g} .. "
        raise MessageError("bounds", f"{what} of joint {j + 1} is {values[j]:g} {unit}, outside "
                           f"{lo}{np.broadcast_to(high, values.shape)[j]:g} {unit}")
