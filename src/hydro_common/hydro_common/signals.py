"""Data passed between plant, trajectory and controller, independent of ROS messages."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Measurement:
    """What the sensors of a joint give the controller; one entry per joint.

    ``position`` [rad], ``velocity`` [rad/s], ``effort`` [N*m] (actuator torque, eq. 14),
    chamber pressures ``pressure_1``, ``pressure_2`` [Pa].
    """

    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray
    pressure_1: np.ndarray
    pressure_2: np.ndarray
