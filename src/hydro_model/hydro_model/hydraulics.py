"""Valve-controlled actuator hydraulics: eqs. (2)-(8) and (14)-(15), as corrected in docs/model.md.

One function per equation; the plant integrates them with its true parameters and the controllers
evaluate ``f1``, ``f2``, ``f3`` with the nominal ones, through the same :class:`HydraulicModel`.
Units: pressures Pa, areas m^2 (m^3/rad for a motor), volumes m^3, flows m^3/s, bulk modulus Pa,
leakage coefficient m^3/(s*Pa), valve flow gain ``kt`` m^3/(s*sqrt(Pa)) per unit command; the
valve command ``u`` is the normalised spool position, -1 to 1.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hydro_common.errors import ConfigError
from hydro_common.params import PER_JOINT, ParamSpec, parse_params
from hydro_model.actuators import ACTUATOR_KINDS, KINDS, Linkage, cylinder_length
from hydro_model.kernels import chamber_volumes, force_dynamics_terms, pressure_rates

#: Actuator geometry and valve sizing: known exactly to plant and controller (``/**`` section).
GEOMETRY_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("actuator.kind", str, "actuator of each joint", length=PER_JOINT, choices=ACTUATOR_KINDS),
    ParamSpec("actuator.area_1", float, "effective area of chamber 1 (rodless side), A1",
              "m^2 (m^3/rad for a motor)", length=PER_JOINT, low=0.0, low_open=True),
    ParamSpec("actuator.area_2", float, "effective area of chamber 2 (rod side), A2",
              "m^2 (m^3/rad for a motor)", length=PER_JOINT, low=0.0, low_open=True),
    ParamSpec("actuator.volume_1", float, "initial volume of chamber 1 at x_s = 0, V01 (eq. 3)", "m^3",
              length=PER_JOINT, low=0.0, low_open=True),
    ParamSpec("actuator.volume_2", float, "initial volume of chamber 2 at x_s = 0, V02 (eq. 3)", "m^3",
              length=PER_JOINT, low=0.0, low_open=True),
    ParamSpec("actuator.l1", float, "cylinder: fixed pivot to joint axis, l1 (eq. 9)", "m",
              length=PER_JOINT, low=0.0, default=0.0),
    ParamSpec("actuator.l2", float, "cylinder: moving pivot to joint axis, l2 (eq. 9)", "m",
              length=PER_JOINT, low=0.0, default=0.0),
    ParamSpec("actuator.y0", float, "cylinder: angle between the pivots at y = 0, y0 (eq. 9)", "rad",
              length=PER_JOINT, default=0.0),
    ParamSpec("actuator.l0", float, "cylinder: length at x_s = 0, l0 (eq. 11)", "m",
              length=PER_JOINT, low=0.0, default=0.0),
    ParamSpec("valve.flow_gain", float, "servo-valve flow gain k_t = k_q k_u (eqs. 5, 7)",
              "m^3/(s*sqrt(Pa)) at u = 1", length=PER_JOINT, low=0.0, low_open=True),
    ParamSpec("hydraulics.supply_pressure", float, "supply pressure p_s", "Pa", low=0.0, low_open=True),
    ParamSpec("hydraulics.return_pressure", float, "return pressure p_r", "Pa", low=0.0),
)

#: Oil properties: the plant's truth and the controller's nominal values differ (node sections).
OIL_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("hydraulics.bulk_modulus", float, "effective bulk modulus beta_e (eq. 2)", "Pa",
              low=0.0, low_open=True),
    ParamSpec("hydraulics.leakage_coefficient", float, "internal leakage coefficient C_t (eq. 2)",
              "m^3/(s*Pa)", length=PER_JOINT, low=0.0),
)

MODEL_SPECS = GEOMETRY_SPECS + OIL_SPECS


class HydraulicModel:
    """The hydraulic side of every joint, with one set of parameters (plant truth or nominal)."""

    def __init__(self, values: dict[str, Any], n_joints: int, section: str = "") -> None:
        p = parse_params(MODEL_SPECS, {k: values[k] for k in values if _is_model_key(k)}, n_joints, section)
        self.n = n_joints
        self.kinds: list[str] = p["actuator.kind"]
        self.A1: np.ndarray = p["actuator.area_1"]
        self.A2: np.ndarray = p["actuator.area_2"]
        self.V01: np.ndarray = p["actuator.volume_1"]
        self.V02: np.ndarray = p["actuator.volume_2"]
        self.kt: np.ndarray = p["valve.flow_gain"]
        self.ps: float = p["hydraulics.supply_pressure"]
        self.pr: float = p["hydraulics.return_pressure"]
        self.beta: float = p["hydraulics.bulk_modulus"]
        self.Ct: np.ndarray = p["hydraulics.leakage_coefficient"]
        if self.pr >= self.ps:
            raise ConfigError(_key(section, "hydraulics.return_pressure"),
                              f"must be below the supply pressure {self.ps} Pa, got {self.pr}")
        self.linkage = Linkage(self.kinds, p["actuator.l1"], p["actuator.l2"], p["actuator.y0"], p["actuator.l0"])
        for i, name in enumerate(self.kinds):
            kind = KINDS[name]
            if kind.linkage:
                for length in ("l1", "l2"):
                    if p[f"actuator.{length}"][i] <= 0.0:
                        raise ConfigError(_key(section, f"actuator.{length}[{i}]"),
                                          f"a {name} joint needs a positive linkage length")
            if kind.area_2 == "at_most" and self.A2[i] > self.A1[i]:
                raise ConfigError(_key(section, f"actuator.area_2[{i}]"),
                                  f"rod-side area must not exceed the rodless area of a {name}")
            if kind.area_2 == "equal" and self.A2[i] != self.A1[i]:
                raise ConfigError(_key(section, f"actuator.area_2[{i}]"),
                                  f"a {name} has one area on both sides: set it to area_1 ({self.A1[i]:g})")

    def check_workspace(self, lower: np.ndarray, upper: np.ndarray, section: str = "") -> None:
        """Raise :class:`ConfigError` unless both chambers keep a positive volume and every
        cylinder a positive lever arm over the joint range ``[lower, upper]`` [rad]."""
        for y in (np.asarray(lower, float), np.asarray(upper, float)):
            V1, V2 = self.volumes(self.linkage.displacement(y))
            for i in range(self.n):
                if V1[i] <= 0.0:
                    raise ConfigError(_key(section, f"actuator.volume_1[{i}]"),
                                      f"chamber 1 volume {V1[i]:.3g} m^3 <= 0 at joint angle {y[i]:.3g} rad")
                if V2[i] <= 0.0:
                    raise ConfigError(_key(section, f"actuator.volume_2[{i}]"),
                                      f"chamber 2 volume {V2[i]:.3g} m^3 <= 0 at joint angle {y[i]:.3g} rad")
        for i in np.flatnonzero(self.linkage.is_cylinder).tolist():
            grid = np.linspace(lower[i], upper[i], 51) + self.linkage.y0[i]
            if np.any(np.sin(grid) <= 0.0):
                raise ConfigError(_key(section, f"actuator.y0[{i}]"),
                                  "the cylinder passes a dead centre (S(y) = 0) inside the joint range")
            if np.any(cylinder_length(grid - self.linkage.y0[i], self.linkage.l1[i], self.linkage.l2[i],
                                      self.linkage.y0[i]) <= 0.0):
                raise ConfigError(_key(section, f"actuator.l0[{i}]"), "degenerate cylinder geometry")

    def volumes(self, xs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Eq. (3): chamber volumes ``V1 = V01 + A1 x_s``, ``V2 = V02 - A2 x_s`` [m^3]."""
        return chamber_volumes(np.asarray(xs, dtype=float), self.A1, self.A2, self.V01, self.V02)

    def pressure_derivatives(self, u: np.ndarray, p1: np.ndarray, p2: np.ndarray, xs: np.ndarray,
                             xs_dot: np.ndarray, d1: np.ndarray | None = None, d2: np.ndarray | None = None
                             ) -> tuple[np.ndarray, np.ndarray]:
        """Eq. (2) as corrected in docs/model.md: ``p1_dot``, ``p2_dot`` [Pa/s].

        ``u`` is the spool position actually reached (after saturation and valve lag);
        ``d1``, ``d2`` [Pa/s] are the unmodelled terms of eq. (2).
        """
        zero = np.zeros(self.n)
        return pressure_rates(_f(u), _f(p1), _f(p2), _f(xs), _f(xs_dot), self.A1, self.A2, self.V01, self.V02,
                              self.kt, self.ps, self.pr, self.beta, self.Ct,
                              zero if d1 is None else _f(d1), zero if d2 is None else _f(d2))

    def actuator_force(self, p1: np.ndarray, p2: np.ndarray) -> np.ndarray:
        """``x3 = A1 p1 - A2 p2`` [N, or N*m for a motor] (section 2.3)."""
        x3: np.ndarray = self.A1 * p1 - self.A2 * p2
        return x3

    def joint_torque(self, y: np.ndarray, p1: np.ndarray, p2: np.ndarray) -> np.ndarray:
        """Eq. (14): ``T = S(y) (A1 p1 - A2 p2)`` [N*m]."""
        _, S = self.linkage.displacement_and_lever(y)
        torque: np.ndarray = S * self.actuator_force(p1, p2)
        return torque

    def force_dynamics_terms(self, u_sign: np.ndarray, y: np.ndarray, y_dot: np.ndarray, p1: np.ndarray,
                             p2: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``f1``, ``f2``, ``f3`` of eq. (15), derived in docs/model.md §4.

        ``x3_dot = f1 u - f2 - f3 + Delta_t2``. ``u_sign`` selects ``R1``, ``R2`` (eq. 8); pass the
        sum ``u_a + u_s1 + u_s2``, whose sign is that of ``u`` because ``f1 > 0``.
        """
        xs, S = self.linkage.displacement_and_lever(y)
        return force_dynamics_terms(_f(u_sign), xs, S, _f(y_dot), _f(p1), _f(p2), self.A1, self.A2, self.V01,
                                    self.V02, self.kt, self.ps, self.pr, self.beta, self.Ct)

    def oil_energy(self, p1: np.ndarray, p2: np.ndarray, xs: np.ndarray) -> float:
        """Elastic energy stored in the oil of every chamber [J], zero at 0 Pa.

        For ``dp = -beta dV / V`` (the law of eq. 2) a trapped oil volume ``V`` at pressure ``p``
        stores ``V (beta (exp(p / beta) - 1) - p)`` (about ``p^2 V / (2 beta)``).
        """
        V1, V2 = self.volumes(xs)
        b = self.beta
        e1 = V1 * (b * np.expm1(p1 / b) - p1)
        e2 = V2 * (b * np.expm1(p2 / b) - p2)
        return float(np.sum(e1 + e2))


def _f(a: np.ndarray) -> np.ndarray:
    return np.asarray(a, dtype=float)


def _is_model_key(key: str) -> bool:
    return key.startswith(("actuator.", "hydraulics.")) or key == "valve.flow_gain"


def _key(section: str, name: str) -> str:
    return f"{section}.{name}" if section else name
