"""Actuator kinds, and their kinematics: joint angle to actuator displacement, eqs. (9)-(13).

A joint is driven either directly, by a rotary motor (``x_s = y``, ``S = 1``; areas in m^3/rad),
or through the pivot linkage of eqs. (9)-(13), by a cylinder pushing the link (areas in m^2, ``S``
in m). :data:`KINDS` is the one table of what the equations need to know of each kind; the
kernels take its ``linkage`` column per joint.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hydro_model.kernels import actuator_kinematics


@dataclass(frozen=True)
class ActuatorKind:
    """What the equations and the checks need to know of one kind of actuator."""

    name: str
    #: driven through the pivot linkage of eqs. (9)-(13) (needs ``l1``, ``l2`` > 0); else ``x_s = y``
    linkage: bool
    #: how chamber 2's effective area relates to chamber 1's: ``"any"``, ``"at_most"`` (a rod
    #: takes part of chamber 2) or ``"equal"`` (a rod through both chambers, or a motor's ports)
    area_2: str
    #: the unit of the force, and of its rate per second
    force_unit: str


#: Every kind a joint's ``actuator.kind`` may name.
KINDS: dict[str, ActuatorKind] = {k.name: k for k in (
    ActuatorKind("motor", linkage=False, area_2="any", force_unit="N·m"),
    ActuatorKind("cylinder", linkage=True, area_2="at_most", force_unit="N"),  # single-rod
    ActuatorKind("double_rod_cylinder", linkage=True, area_2="equal", force_unit="N"),
)}
ACTUATOR_KINDS = tuple(KINDS)


def cylinder_length(y: np.ndarray, l1: np.ndarray, l2: np.ndarray, y0: np.ndarray) -> np.ndarray:
    """Eq. (9): pivot-to-pivot length of the cylinder [m] at joint angle ``y`` [rad]."""
    length: np.ndarray = np.sqrt(l1 * l1 + l2 * l2 - 2.0 * l1 * l2 * np.cos(y0 + y))
    return length


class Linkage:
    """Per-joint actuator geometry; vectorised over joints.

    ``l1``, ``l2`` [m], ``y0`` [rad] and ``l0`` [m] as in eqs. (9)-(11); ignored for a joint
    driven directly (a motor). ``is_cylinder``: the joints driven through the linkage (the kernels'
    per-joint flag, from :data:`KINDS`).
    """

    def __init__(self, kinds: list[str], l1: np.ndarray, l2: np.ndarray, y0: np.ndarray,
                 l0: np.ndarray) -> None:
        self.kinds = list(kinds)
        self.is_cylinder = np.array([KINDS[k].linkage for k in kinds])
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
