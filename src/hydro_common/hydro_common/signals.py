"""Data passed between plant, trajectory and controller, independent of ROS messages."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Measurement:
    """What the sensors of a joint give the controller; one entry per joint.

    ``position`` [rad], ``velocity`` [rad/s], ``effort`` [N*m] (actuator torque, eq. 14),
    chamber pressures ``pressure_1``, ``pressure_2`` [Pa]. ``acceleration`` [rad/s^2] is not
    measured: a state estimate (``hydro_controller.compensation``'s filter) may supply its model's
    acceleration there, which a law then uses for ``y_ddot``; sensors leave it ``None``.
    """

    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray
    pressure_1: np.ndarray
    pressure_2: np.ndarray
    acceleration: np.ndarray | None = None


@dataclass(frozen=True)
class ValveState:
    """What the plant reports of its valves at a sample (the ``valve_states`` topic); one entry per joint.

    ``spool`` the spool position x_v [-1, 1], ``applied`` the command the plant applied over the
    period that ended at this sample [-1, 1] (exactly 0.0 while the plant holds the valve at
    null), ``locked`` 1.0 where the joint's load-holding valve is locked, else 0.0.
    """

    spool: np.ndarray
    applied: np.ndarray
    locked: np.ndarray

    def held(self) -> np.ndarray:
        """Joints whose valve the plant holds at null or whose load-holding valve is locked (bool mask)."""
        held: np.ndarray = (np.asarray(self.locked) > 0.5) | (np.asarray(self.applied) == 0.0)
        return held
