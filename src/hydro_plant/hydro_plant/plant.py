"""The hydraulic manipulator plant: coupled rigid-body and hydraulic dynamics, integrated at a
fixed step with internal substeps and a zero-order hold on the valve command.

State per joint: angle ``y`` [rad], velocity ``y_dot`` [rad/s], chamber pressures ``p1``, ``p2``
[Pa] and spool position ``xv`` [-1, 1] (the valve lag state; equal to the saturated command when
the lag is off). The plant alone knows friction, the true payload, the true oil properties and the
injected disturbances; the controllers get a nominal model.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

from hydro_common.errors import ConfigError
from hydro_common.params import PER_JOINT, ParamSpec, parse_params
from hydro_common.signals import Measurement
from hydro_model.common import COMMON_SPECS, joint_count
from hydro_model.disturbances import DISTURBANCE_SPECS, Disturbance
from hydro_model.hydraulics import MODEL_SPECS, HydraulicModel
from hydro_model.kernels import TABLE_ROWS, rk4_combine, stage_rates
from hydro_model.rigid_body import RigidBodyModel, resolve_urdf
from hydro_model.trajectories import REFERENCE_SPECS

PLANT_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("payload.mass", float, "point mass carried at payload.frame", "kg", low=0.0, default=0.0),
    ParamSpec("payload.frame", str, "URDF frame of the payload", default="tool_flange"),
    ParamSpec("friction.viscous", float, "viscous joint friction", "N*m*s/rad", length=PER_JOINT, low=0.0,
              default=0.0),
    ParamSpec("friction.coulomb", float, "Coulomb joint friction (smoothed by tanh)", "N*m",
              length=PER_JOINT, low=0.0, default=0.0),
    ParamSpec("friction.smoothing_velocity", float, "velocity scale of the tanh Coulomb model", "rad/s",
              low=0.0, low_open=True, default=0.01),
    ParamSpec("valve.time_constant", float, "first-order spool lag; 0 for a proportional valve", "s",
              length=PER_JOINT, low=0.0, default=0.0),
    ParamSpec("integration.substeps", int, "RK4 substeps per control period", low=1, high=1000, default=2),
    ParamSpec("initial.position", float, "initial joint angles", "rad", length=PER_JOINT, default=0.0),
    ParamSpec("initial.pressure_2", float, "initial chamber-2 pressure; p1 is set for static equilibrium",
              "Pa", length=PER_JOINT, low=0.0, default=5.0e6),
)


def plant_specs() -> tuple[ParamSpec, ...]:
    """Every parameter the plant reads, shared ones included."""
    return COMMON_SPECS + PLANT_SPECS + MODEL_SPECS + DISTURBANCE_SPECS + REFERENCE_SPECS


@dataclass
class PlantState:
    """Full plant state; arrays have one entry per joint."""

    position: np.ndarray  # rad
    velocity: np.ndarray  # rad/s
    pressure_1: np.ndarray  # Pa
    pressure_2: np.ndarray  # Pa
    spool: np.ndarray  # normalised spool position, -1..1


class HydraulicManipulatorPlant:
    """Fixed-step simulator of an n-joint valve-controlled hydraulic arm.

    ``step(u)`` holds the valve command ``u`` (normalised, saturated to [-1, 1]) for one control
    period and advances the state with ``integration.substeps`` classical RK4 substeps, clipping
    the chamber pressures to ``[p_r, p_s]`` after each (relief valve and cavitation).
    """

    def __init__(self, values: dict[str, Any], section: str = "plant") -> None:
        n = joint_count(values)
        parse_params(plant_specs(), values, n, section)  # rejects unknown and malformed keys
        p = parse_params(COMMON_SPECS + PLANT_SPECS, _subset(values, COMMON_SPECS + PLANT_SPECS), n, section)
        self.n = n
        self.joint_names: list[str] = list(p["joint_names"])
        self.control_period = 1.0 / p["control_rate_hz"]
        self.substeps: int = p["integration.substeps"]
        self._half_steps = 0.5 * np.arange(2 * self.substeps + 1)
        self.rigid_body = RigidBodyModel(resolve_urdf(p["robot_description_file"]), self.joint_names,
                                         p["payload.mass"], p["payload.frame"])
        self.hydraulics = HydraulicModel(values, n, section)
        self.hydraulics.check_workspace(self.rigid_body.lower_limit, self.rigid_body.upper_limit, section)
        self.disturbance = Disturbance(values, n, section)
        self.viscous = p["friction.viscous"]
        self.coulomb = p["friction.coulomb"]
        self.smoothing_velocity = p["friction.smoothing_velocity"]
        self.valve_tau = p["valve.time_constant"]
        self._lag = self.valve_tau > 0.0
        self._no_lag = ~self._lag
        self._inv_tau = np.where(self._lag, 1.0 / np.where(self._lag, self.valve_tau, 1.0), 0.0)
        h = self.hydraulics
        lk = h.linkage
        columns = {"l1": lk.l1, "l2": lk.l2, "y0": lk.y0, "l0": lk.l0, "A1": h.A1, "A2": h.A2, "V01": h.V01,
                   "V02": h.V02, "kt": h.kt, "Ct": h.Ct, "viscous": self.viscous, "coulomb": self.coulomb,
                   "inv_tau": self._inv_tau, "lag": self._lag.astype(float)}
        self._table = np.ascontiguousarray([columns[r] for r in TABLE_ROWS], dtype=float)
        self._initial_position = p["initial.position"]
        self._initial_p2 = p["initial.pressure_2"]
        self.reset()

    # -- state -----------------------------------------------------------------------------
    def reset(self) -> None:
        """Rest at ``initial.position``, pressures in static equilibrium with the true load."""
        y = self._initial_position.copy()
        if np.any(y < self.rigid_body.lower_limit) or np.any(y > self.rigid_body.upper_limit):
            raise ConfigError("initial.position", "outside the URDF joint limits")
        v = np.zeros(self.n)
        h = self.hydraulics
        torque = self.rigid_body.gravity(y) - self.disturbance.torque(0.0)
        _, S = h.linkage.displacement_and_lever(y)
        p2 = self._initial_p2.copy()
        p1 = (torque / S + h.A2 * p2) / h.A1
        for i in range(self.n):
            if not h.pr <= p1[i] <= h.ps or not h.pr <= p2[i] <= h.ps:
                raise ConfigError(f"initial.pressure_2[{i}]",
                                  f"holding the load needs p1 = {p1[i]:.4g} Pa with p2 = {p2[i]:.4g} Pa, "
                                  f"outside [{h.pr:.4g}, {h.ps:.4g}] Pa")
        self.steps = 0
        self.t = 0.0
        self.x = np.concatenate([y, v, p1, p2, np.zeros(self.n)])

    @property
    def state(self) -> PlantState:
        """A copy of the current state."""
        n = self.n
        x = self.x.copy()
        return PlantState(x[:n], x[n:2 * n], x[2 * n:3 * n], x[3 * n:4 * n], x[4 * n:])

    def actuator_torque(self) -> np.ndarray:
        """Eq. (14) at the current state [N*m] (published as ``JointState.effort``)."""
        n = self.n
        torque: np.ndarray = self.hydraulics.joint_torque(self.x[:n], self.x[2 * n:3 * n], self.x[3 * n:4 * n])
        return torque

    def friction(self, v: np.ndarray) -> np.ndarray:
        """Viscous plus smooth Coulomb friction torque [N*m], opposing ``v`` [rad/s]."""
        torque: np.ndarray = self.viscous * v + self.coulomb * np.tanh(v / self.smoothing_velocity)
        return torque

    # -- dynamics --------------------------------------------------------------------------
    def derivative(self, t: float, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """``dx/dt`` at time ``t`` [s] for the saturated valve command ``u`` held constant."""
        dt1, dt2 = self.disturbance.at(t)
        return self._stage(x, x, 0.0, u, dt1, dt2)

    def _stage(self, x0: np.ndarray, k: np.ndarray, c: float, u: np.ndarray, dt1: np.ndarray, dt2: np.ndarray
               ) -> np.ndarray:
        """``dx/dt`` at ``x0 + c k``."""
        n = self.n
        h = self.hydraulics
        x, dx = stage_rates(x0, k, c, u, self._table, h.linkage.is_cylinder, h.ps, h.pr, h.beta,
                            self.smoothing_velocity, dt1, dt2)
        dx[n:2 * n] = pin.aba(self.rigid_body.model, self.rigid_body.data, x[:n], x[n:2 * n], dx[n:2 * n])
        return dx

    def clip(self, x: np.ndarray) -> np.ndarray:
        """Keep pressures within ``[p_r, p_s]`` (relief valve, cavitation), in place."""
        n = self.n
        np.clip(x[2 * n:4 * n], self.hydraulics.pr, self.hydraulics.ps, out=x[2 * n:4 * n])
        return x

    def step(self, u: np.ndarray) -> None:
        """Advance one control period with ``u`` held (zero-order hold), by RK4 substeps."""
        u = np.clip(np.asarray(u, dtype=float), -1.0, 1.0)
        np.copyto(self.x[4 * self.n:], u, where=self._no_lag)  # a proportional valve follows at once
        h = self.control_period / self.substeps
        t0, x = self.t, self.x
        stage = self._stage
        dist = self.disturbance
        pr, ps = self.hydraulics.pr, self.hydraulics.ps
        # Delta_t1, Delta_t2 at every stage time t0 + j h / 2, j = 0 .. 2 substeps
        d1, d2 = dist.over(t0 + self._half_steps * h)
        for k in range(self.substeps):
            j = 2 * k
            k1 = stage(x, x, 0.0, u, d1[j], d2[j])
            k2 = stage(x, k1, 0.5 * h, u, d1[j + 1], d2[j + 1])
            k3 = stage(x, k2, 0.5 * h, u, d1[j + 1], d2[j + 1])
            k4 = stage(x, k3, h, u, d1[j + 2], d2[j + 2])
            x = rk4_combine(x, k1, k2, k3, k4, h, pr, ps)
        self.x = x
        self.steps += 1
        self.t = self.steps * self.control_period  # no accumulated round-off in the clock

    def total_energy(self) -> float:
        """Kinetic plus gravitational plus oil elastic energy [J]."""
        n = self.n
        y, v = self.x[:n], self.x[n:2 * n]
        xs = self.hydraulics.linkage.displacement(y)
        return (self.rigid_body.kinetic_energy(y, v) + self.rigid_body.potential_energy(y)
                + self.hydraulics.oil_energy(self.x[2 * n:3 * n], self.x[3 * n:4 * n], xs))


def _subset(values: dict[str, Any], specs: tuple[ParamSpec, ...]) -> dict[str, Any]:
    names = {s.name for s in specs}
    return {k: v for k, v in values.items() if k in names}


def measure(plant: HydraulicManipulatorPlant) -> Measurement:
    """The plant's sensor readings: angles, velocities, actuator torque and chamber pressures."""
    n = plant.n
    x = plant.x
    return Measurement(x[:n].copy(), x[n:2 * n].copy(), plant.actuator_torque(), x[2 * n:3 * n].copy(),
                       x[3 * n:4 * n].copy())
