"""The plant's sensors: what ``joint_states`` and ``actuator_pressures`` carry, as against the truth.

Each sample the sensors read the true angle, velocity and both chamber pressures of every joint,
add white Gaussian noise of a standard deviation per joint and quantity, and quantise the angle to
the encoder resolution (noise first: the quantiser sees the noisy reading). The noise comes from
one seeded generator (``sensors.seed``), drawn once per sample in a fixed order (angles, velocities,
chamber-1 pressures, chamber-2 pressures), so a noisy run repeats exactly, and ``hydro-sim`` and the
lockstep ROS stack, which sample the plant at the same instants, see the same noise. All
defaults are ideal sensors: the measurement is the truth, bit for bit.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hydro_common.params import PER_JOINT, ParamSpec, parse_params

SENSOR_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("sensors.position_resolution", float, "angle quantisation step of each joint's encoder; 0 for none",
              "rad", length=PER_JOINT, low=0.0, default=0.0),
    ParamSpec("sensors.position_noise", float, "standard deviation of the white noise on each measured angle",
              "rad", length=PER_JOINT, low=0.0, default=0.0),
    ParamSpec("sensors.velocity_noise", float, "standard deviation of the white noise on each measured velocity",
              "rad/s", length=PER_JOINT, low=0.0, default=0.0),
    ParamSpec("sensors.pressure_noise", float,
              "standard deviation of the white noise on each measured chamber pressure (both chambers)",
              "Pa", length=PER_JOINT, low=0.0, default=0.0),
    ParamSpec("sensors.seed", int, "seed of the sensor noise: the same seed gives the same noise", low=0,
              high=2**63 - 1, default=0),
)


def sensors_ideal(values: dict[str, Any], n: int, section: str = "") -> bool:
    """True if the ``sensors.*`` values of a plant section give ideal sensors (the measurement is
    the truth, and the plant publishes no separate truth topic); raises :class:`ConfigError`."""
    return Sensors(values, n, section).ideal


class Sensors:
    """Angle, velocity and pressure sensors of ``n`` joints (see the module docstring)."""

    def __init__(self, values: dict[str, Any], n: int, section: str = "") -> None:
        p = parse_params(SENSOR_SPECS, {k: v for k, v in values.items() if k.startswith("sensors.")}, n, section)
        self.n = n
        self.resolution: np.ndarray = p["sensors.position_resolution"]
        self.std = np.concatenate([p["sensors.position_noise"], p["sensors.velocity_noise"],
                                   p["sensors.pressure_noise"], p["sensors.pressure_noise"]])
        self.seed: int = p["sensors.seed"]
        self.noisy = bool(np.any(self.std > 0.0))
        self.quantised = bool(np.any(self.resolution > 0.0))
        self._quantise = self.resolution > 0.0
        self._step = np.where(self._quantise, self.resolution, 1.0)
        self.reset()

    @property
    def ideal(self) -> bool:
        """True when the measurement is the truth (no noise, no quantisation)."""
        return not (self.noisy or self.quantised)

    def reset(self) -> None:
        """Restart the noise sequence from the seed and draw the first sample's noise."""
        self._rng = np.random.Generator(np.random.PCG64(self.seed))
        self._noise = np.zeros(4 * self.n)
        self.draw()

    def snapshot(self) -> tuple[Any, np.ndarray] | None:
        """The noise generator's state and the current sample's noise (``None`` without noise)."""
        return (self._rng.bit_generator.state, self._noise) if self.noisy else None

    def restore(self, saved: tuple[Any, np.ndarray] | None) -> None:
        """The noise as it was at :meth:`snapshot`."""
        if saved is not None:
            self._rng.bit_generator.state, self._noise = saved

    def draw(self) -> None:
        """Draw the noise of the next sample (the plant calls it once per sample)."""
        if self.noisy:
            self._noise = self.std * self._rng.standard_normal(4 * self.n)

    def draw_run(self, samples: int) -> np.ndarray:
        """The noise of the next ``samples`` samples, ``(samples, 4 n)``, from the current one on, as
        :meth:`draw` gives it sample by sample; the sensors are left as after ``samples`` draws."""
        noise = np.zeros((samples, 4 * self.n))
        if self.noisy and samples > 0:
            ahead = self.std * self._rng.standard_normal((samples, 4 * self.n))  # as one draw() per row
            noise[0] = self._noise
            noise[1:] = ahead[:-1]
            self._noise = ahead[-1]
        return noise

    def read(self, position: np.ndarray, velocity: np.ndarray, pressure_1: np.ndarray, pressure_2: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The measured angle [rad], velocity [rad/s] and chamber pressures [Pa] of the true ones,
        with the current sample's noise (the same on every call until :meth:`draw`)."""
        n = self.n
        e = self._noise
        y = position + e[:n]
        if self.quantised:
            y = np.where(self._quantise, np.round(y / self._step) * self._step, y)
        return y, velocity + e[n:2 * n], pressure_1 + e[2 * n:3 * n], pressure_2 + e[3 * n:]
