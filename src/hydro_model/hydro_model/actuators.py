"""Actuator kinematics: joint angle to actuator displacement, eqs. (9)-(13).

A joint is driven either by a rotary motor (``x_s = y``, ``S = 1``; areas in m^3/rad) or by a
single-rod cylinder pushing the link about its pivot (areas in m^2, ``S`` in m).
"""

from __future__ import annotations

import numpy as np

from hydro_model.kernels import actuator_kinematics

MOTOR = "motor"
CYLINDER = "cylinder"
ACTUATOR_KINDS = (MOTOR, CYLINDER)


def cylinder_length(y: np.ndarray, l1: np.ndarray, l2: np.ndarray, y0: np.ndarray) -> np.ndarray:
    """Eq. (9): pivot-to-pivot length of the cylinder [m] at joint angle ``y`` [rad]."""
    length: np.ndarray = np.sqrt(l1 * l1 + l2 * l2 - 2.0 * l1 * l2 * np.cos(y0 + y))
    return length


class Linkage:
    """Per-joint actuator geometry; vectorised over joints.

    ``l1``, ``l2`` [m], ``y0`` [rad] and ``l0`` [m] as in eqs. (9)-(11); ignored for motors.
    """

    def __init__(self, kinds: list[str], l1: np.ndarray, l2: np.ndarray, y0: np.ndarray,
                 l0: np.ndarray) -> None:
        self.kinds = list(kinds)
        self.is_cylinder = np.array([k == CYLINDER for k in kinds])
        self.l1, self.l2, self.y0, self.l0 = (np.asarray(a, dtype=float) for a in (l1, l2, y0, l0))

    def kinematics(self, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Eqs. (11)-(13): ``x_s`` [m, rad for a motor], ``S(y)`` [m, 1 for a motor], ``dS/dy``."""
        return actuator_kinematics(self.is_cylinder, np.asarray(y, dtype=float), self.l1, self.l2, self.y0,
                                   self.l0)

    def displacement(self, y: np.ndarray) -> np.ndarray:
        """Eq. (11): ``x_s`` [m for a cylinder, rad for a motor]."""
        return self.kinematics(y)[0]

    def displacement_and_lever(self, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Eqs. (11) and (13): ``x_s`` and ``S(y) = dx_s/dy``."""
        xs, S, _ = self.kinematics(y)
        return xs, S
