"""The plant's joint friction: viscous plus smooth (tanh) Coulomb."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Friction:
    """Viscous plus tanh-smoothed Coulomb friction of each joint (``friction.*``)."""

    viscous: np.ndarray  # [N*m*s/rad]
    coulomb: np.ndarray  # [N*m]
    smoothing_velocity: float  # velocity scale of the tanh [rad/s]

    def torque(self, v: np.ndarray) -> np.ndarray:
        """The friction torque [N*m] opposing ``v`` [rad/s]."""
        torque: np.ndarray = self.viscous * v + self.coulomb * np.tanh(v / self.smoothing_velocity)
        return torque
