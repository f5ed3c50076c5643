"""Injected disturbances of eq. (43), per joint and switchable off.

``Delta_t1`` [N*m] acts on the joint torque side as eq. (15) writes it
(``M y_ddot = S x3 - G - C y_dot + Delta_t1``); ``Delta_t2`` [N/s, N*m/s for a motor] acts on
``x3_dot``. The plant realises ``Delta_t2`` through the ``d1``, ``d2`` terms of eq. (2), split so
that ``A1 d1 + A2 d2 = Delta_t2``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hydro_common.params import PER_JOINT, ParamSpec, parse_params
from hydro_model.trajectories import Trajectory, trajectory_from_params

DISTURBANCE_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("disturbance.enabled", bool, "inject the disturbances of eq. (43)", default=True),
    ParamSpec("disturbance.torque_offset", float, "constant part of Delta_t1", "N*m", length=PER_JOINT,
              default=0.0),
    ParamSpec("disturbance.torque_amplitude", float, "sinusoidal part of Delta_t1", "N*m",
              length=PER_JOINT, default=0.0),
    ParamSpec("disturbance.torque_frequency", float, "frequency of the sinusoidal part of Delta_t1",
              "rad/s", length=PER_JOINT, low=0.0, default=0.0),
    ParamSpec("disturbance.torque_reference_velocity_gain", float,
              "gain of the x1d_dot term of Delta_t1 (1 in eq. 43)", "N*m*s/rad", length=PER_JOINT,
              default=0.0),
    ParamSpec("disturbance.force_rate_offset", float, "constant part of Delta_t2",
              "N/s (N*m/s for a motor)", length=PER_JOINT, default=0.0),
    ParamSpec("disturbance.force_rate_amplitude", float, "amplitude of Delta_t2",
              "N/s (N*m/s for a motor)", length=PER_JOINT, default=0.0),
    ParamSpec("disturbance.force_rate_frequency", float, "frequency of Delta_t2", "rad/s",
              length=PER_JOINT, low=0.0, default=0.0),
)


class Disturbance:
    """``Delta_t1(t)`` and ``Delta_t2(t)`` of eq. (43)."""

    def __init__(self, values: dict[str, Any], n_joints: int, section: str = "") -> None:
        keys = {k: v for k, v in values.items() if k.startswith("disturbance.")}
        p = parse_params(DISTURBANCE_SPECS, keys, n_joints, section)
        self.enabled: bool = p["disturbance.enabled"]
        self.t_offset: np.ndarray = p["disturbance.torque_offset"]
        self.t_amp: np.ndarray = p["disturbance.torque_amplitude"]
        self.t_freq: np.ndarray = p["disturbance.torque_frequency"]
        self.t_ref_gain: np.ndarray = p["disturbance.torque_reference_velocity_gain"]
        self.f_offset: np.ndarray = p["disturbance.force_rate_offset"]
        self.f_amp: np.ndarray = p["disturbance.force_rate_amplitude"]
        self.f_freq: np.ndarray = p["disturbance.force_rate_frequency"]
        self.reference: Trajectory | None = None
        if np.any(self.t_ref_gain != 0.0):
            self.reference = trajectory_from_params(values, n_joints)
        self._zero = np.zeros(n_joints)
        self._zero_tables: dict[tuple[int, int], np.ndarray] = {}
        self._t_sine = bool(np.any(self.t_amp != 0.0))
        self._f_sine = bool(np.any(self.f_amp != 0.0))

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """``(Delta_t1(t), Delta_t2(t))``."""
        return self.torque(t), self.force_rate(t)

    def over(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``Delta_t1`` and ``Delta_t2`` at several times at once, each ``(len(times), n)``.

        The same values as :meth:`torque` and :meth:`force_rate` (used by the integrator, which
        needs them at every RK4 stage time of a control period).
        """
        times = np.asarray(times, dtype=float)
        shape = (times.size, self._zero.size)
        if not self.enabled:
            zero = np.zeros(shape)
            return zero, zero
        col = times[:, None]
        d1 = self.t_offset + self.t_amp * np.sin(self.t_freq * col) if self._t_sine else self.t_offset
        if self.reference is not None:
            d1 = d1 + self.t_ref_gain * self.reference.velocities(times)
        d2 = self.f_offset + self.f_amp * np.sin(self.f_freq * col) if self._f_sine else self.f_offset
        table = self._zero_tables.get(shape)
        zero = self._zero_tables.setdefault(shape, np.zeros(shape)) if table is None else table
        # adding zeros is the cheapest broadcast for these tiny tables (np.broadcast_to is slower)
        return (d1 if np.shape(d1) == shape else d1 + zero), (d2 if np.shape(d2) == shape else d2 + zero)

    def torque(self, t: float) -> np.ndarray:
        """``Delta_t1(t)`` [N*m]."""
        if not self.enabled:
            return self._zero
        d = self.t_offset + self.t_amp * np.sin(self.t_freq * t) if self._t_sine else self.t_offset
        if self.reference is not None:
            d = d + self.t_ref_gain * self.reference.velocities(np.array([t]))[0]
        return d

    def force_rate(self, t: float) -> np.ndarray:
        """``Delta_t2(t)`` [N/s, N*m/s for a motor]."""
        if not self.enabled:
            return self._zero
        if not self._f_sine:
            return self.f_offset
        d: np.ndarray = self.f_offset + self.f_amp * np.sin(self.f_freq * t)
        return d
