"""The hydraulic manipulator plant: coupled rigid-body and hydraulic dynamics, integrated at a
fixed step with internal substeps, the valve commands acting after the actuation delay.

State per joint: angle ``y`` [rad], velocity ``y_dot`` [rad/s], chamber pressures ``p1``, ``p2``
[Pa], spool position ``xv`` [-1, 1] and spool velocity ``xv_dot`` [1/s] (the valve states; a
proportional valve's ``xv`` is the acting command, a first-order valve's ``xv_dot`` stays 0).
The plant alone knows friction, the true payload, the true oil properties, the injected
disturbances, its actuation delay, its valves' dynamics and its sensors' errors; the controllers
get a nominal model and the sensors' readings.

The command handed to :meth:`HydraulicManipulatorPlant.step` at ``t_k`` acts from ``t_k +
actuation.delay`` (:mod:`hydro_plant.actuation`); a switch inside an RK4 substep splits it there.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from hydro_common.errors import ConfigError
from hydro_common.params import PER_JOINT, ParamSpec, parse_params
from hydro_common.signals import Measurement
from hydro_model.chain import chain_of, gravity_torque, mass_matrix
from hydro_model.common import COMMON_SPECS, joint_count
from hydro_model.disturbances import DISTURBANCE_SPECS, Disturbance
from hydro_model.hydraulics import MODEL_SPECS, HydraulicModel
from hydro_model.kernels import NO_STOPS, SAFETY_RELEASED, TABLE_ROWS, joint_stops, rk4_combine, stage_rates
from hydro_model.rigid_body import RigidBodyModel, pin, resolve_urdf
from hydro_model.trajectories import REFERENCE_SPECS
from hydro_plant.actuation import CommandSchedule, split_switches
from hydro_plant.friction import Friction
from hydro_plant.load_holding import LoadHolding
from hydro_plant.sensors import SENSOR_SPECS, Sensors
from hydro_plant.valves import ValveDynamics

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
    ParamSpec("valve.natural_frequency", float, "second-order servo valve: natural frequency of the spool; "
              "0 for none (valve.time_constant then applies)", "rad/s", length=PER_JOINT, low=0.0, default=0.0),
    ParamSpec("valve.damping", float, "second-order servo valve: damping ratio of the spool", "1",
              length=PER_JOINT, low=0.0, low_open=True, high=100.0, default=0.7),
    ParamSpec("actuation.delay", float, "actuation delay: the command computed from the sample at t_k acts "
              "from t_k + delay (in realtime, from its arrival + delay)", "s", low=0.0, high=1.0, default=0.0),
    ParamSpec("load_holding.enabled", bool, "model the load-holding valves of the safety layer: lock() closes "
              "both ports of every actuator (and engages the motors' holding brakes)", default=False),
    ParamSpec("load_holding.internal_leakage_share", float, "share of hydraulics.leakage_coefficient inside the "
              "actuator, left when its ports are closed (the rest passes between the ports outside it, through the "
              "servo valve, and the closed valves cut it off)", "1", length=PER_JOINT, low=0.0, high=1.0,
              default=0.0),
    ParamSpec("load_holding.brake_torque", float, "capacity of the spring-applied holding brake engaged with the "
              "load-holding valves (motors); 0: no brake", "N*m", length=PER_JOINT, low=0.0, default=0.0),
    ParamSpec("load_holding.rod_clamp_force", float, "holding force of the spring-applied, hydraulically released "
              "rod clamp on a cylinder's piston rod, engaged with the load-holding valves (cylinders only); 0: none",
              "N", length=PER_JOINT, low=0.0, default=0.0),
    ParamSpec("load_holding.engage_time", float, "time a holding brake or rod clamp takes from the lock to its full "
              "capacity (its release pressure vents); the capacity rises linearly over it, 0: at once", "s",
              length=PER_JOINT, low=0.0, high=1.0, default=0.0),
    ParamSpec("end_stops", bool, "the URDF's joint position limits are the arm's mechanical end stops (the "
              "cylinders' stroke ends): a joint reaching one stops dead there; false: no stops", default=True),
    ParamSpec("integration.substeps", int, "RK4 substeps per control period", low=1, high=1000, default=2),
    ParamSpec("initial.position", float, "initial joint angles", "rad", length=PER_JOINT, default=0.0),
    ParamSpec("initial.pressure_2", float, "initial chamber-2 pressure; p1 is set for static equilibrium",
              "Pa", length=PER_JOINT, low=0.0, default=5.0e6),
)


def plant_specs() -> tuple[ParamSpec, ...]:
    """Every parameter the plant reads, shared ones included."""
    return COMMON_SPECS + PLANT_SPECS + SENSOR_SPECS + MODEL_SPECS + DISTURBANCE_SPECS + REFERENCE_SPECS


@dataclass
class PlantState:
    """Full plant state; arrays have one entry per joint."""

    position: np.ndarray  # rad
    velocity: np.ndarray  # rad/s
    pressure_1: np.ndarray  # Pa
    pressure_2: np.ndarray  # Pa
    spool: np.ndarray  # normalised spool position, -1..1
    spool_velocity: np.ndarray  # 1/s


@dataclass(frozen=True)
class PlantCheckpoint:
    """A plant's state, time, safety table, command queue and sensor noise
    (:meth:`HydraulicManipulatorPlant.checkpoint`)."""

    x: np.ndarray
    steps: int
    t: float
    table: np.ndarray
    locked: bool
    locked_at: int
    brake_full: np.ndarray
    schedule: Any
    sensors: Any


class HydraulicManipulatorPlant:
    """Fixed-step simulator of an n-joint valve-controlled hydraulic arm.

    ``step(u)`` hands over the valve command ``u`` (normalised, saturated to [-1, 1]) computed
    from the current sample and advances one control period by ``integration.substeps`` classical
    RK4 substeps (split at command switches), clipping the chamber pressures to ``[p_r, p_s]``
    after each (relief valve and cavitation) and the spool to its travel. With no actuation delay
    ``u`` acts over the whole period (zero-order hold).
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
        self.joint_friction = Friction(p["friction.viscous"], p["friction.coulomb"], p["friction.smoothing_velocity"])
        self.valves = ValveDynamics.from_params(p, self.control_period, self.substeps, section)
        self.actuation_delay: float = p["actuation.delay"]
        self.schedule = CommandSchedule(n, self.control_period, self.actuation_delay)
        self.sensors = Sensors(values, n, section)
        h, f, va = self.hydraulics, self.joint_friction, self.valves
        lk = h.linkage
        columns = {"l1": lk.l1, "l2": lk.l2, "y0": lk.y0, "l0": lk.l0, "A1": h.A1, "A2": h.A2, "V01": h.V01,
                   "V02": h.V02, "kt": h.kt, "Ct": h.Ct, "viscous": f.viscous, "coulomb": f.coulomb,
                   "inv_tau": va.inv_tau, "lag": va.model, "omega": va.natural_frequency,
                   "zeta": va.damping, **{row: np.full(n, v) for row, v in SAFETY_RELEASED.items()},
                   **({"stop_lower": self.rigid_body.lower_limit, "stop_upper": self.rigid_body.upper_limit}
                      if p["end_stops"] else {row: np.full(n, v) for row, v in NO_STOPS.items()})}
        self._table = np.ascontiguousarray([columns[r] for r in TABLE_ROWS], dtype=float)
        self._rows = {name: TABLE_ROWS.index(name) for name in TABLE_ROWS}
        self.locked = False
        # the brakes' spring-damper acts on each joint's effective inertia 1 / (M^-1)_ii at the start pose
        inertia = 1.0 / np.diag(np.linalg.inv(self._mass_matrix(p["initial.position"])))
        self.holding = LoadHolding(p, self.hydraulics, self.control_period, inertia, section)
        self._initial_position = p["initial.position"]
        self._initial_p2 = p["initial.pressure_2"]
        #: a period's integration, ``_integrate``'s signature: the realtime node swaps in the compiled
        #: one (:func:`hydro_plant.fast.compiled_period`); lockstep and hydro-sim's reference path keep this
        self.integrate: Callable[..., np.ndarray] = self._integrate
        self.reset()

    def lock(self) -> None:
        """Close the load-holding valves (no-op unless ``load_holding.enabled``).

        Both ports of every actuator close: neither valve flow nor the flow disturbance of eq. (43)
        reaches the chambers, and of the leakage only the actuator's own internal part
        (``load_holding.internal_leakage_share``) is left. Motor joints with a holding brake and
        cylinders with a rod clamp have it engaged where they are, its capacity rising to the full
        over ``load_holding.engage_time``. docs/safety.md derives what then holds the arm.
        """
        hold = self.holding
        if not hold.enabled or self.locked:
            return
        t, r, n = self._table, self._rows, self.n
        t[r["ports_open"]] = 0.0
        t[r["Ct"]] = hold.locked_leakage
        t[r["brake_k"]] = hold.brake_k
        t[r["brake_b"]] = hold.brake_b
        _, lever = self.hydraulics.linkage.displacement_and_lever(self.x[:n])
        hold.brake_full = hold.brake_torque + hold.clamp_force * np.abs(lever)
        hold.locked_at = self.steps
        t[r["brake_cap"]] = hold.capacity(self.steps)
        t[r["brake_anchor"]] = self.x[:n]
        self.locked = True

    def unlock(self) -> None:
        """Open the load-holding valves and release the brakes and clamps."""
        if not self.locked:
            return
        t, r = self._table, self._rows
        t[r["Ct"]] = self.hydraulics.Ct
        for name, value in SAFETY_RELEASED.items():
            t[r[name]] = value
        self.locked = False

    def _brake_slip(self) -> None:
        """A brake whose spring would pass its capacity has slipped: its anchor follows the joint.
        Then the capacity of the coming period."""
        t, r, n = self._table, self._rows, self.n
        k, anchor = t[r["brake_k"]], t[r["brake_anchor"]]
        braked = k > 0.0
        limit = np.where(braked, t[r["brake_cap"]] / np.where(braked, k, 1.0), 0.0)
        y = self.x[:n]
        anchor[braked] = (y - np.clip(y - anchor, -limit, limit))[braked]
        t[r["brake_cap"]] = self.holding.capacity(self.steps)

    def _gravity(self, q: np.ndarray) -> np.ndarray:
        """``G(q)`` for the initial equilibrium: by the compiled chain where the URDF is one (tested
        against pinocchio to 1e-12; a compiled run then never loads pinocchio), else pinocchio."""
        chain = chain_of(self.rigid_body)
        return self.rigid_body.gravity(q) if chain is None else gravity_torque(chain, q)

    def _mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """``M(q)`` for the brakes' inertia, as :meth:`_gravity` computes it."""
        chain = chain_of(self.rigid_body)
        return self.rigid_body.mass_matrix(q) if chain is None else mass_matrix(chain, q)

    # -- state -----------------------------------------------------------------------------
    def reset(self) -> None:
        """Rest at ``initial.position``, pressures in static equilibrium with the true load."""
        y = self._initial_position.copy()
        if np.any(y < self.rigid_body.lower_limit) or np.any(y > self.rigid_body.upper_limit):
            raise ConfigError("initial.position", "outside the URDF joint limits")
        v = np.zeros(self.n)
        h = self.hydraulics
        torque = self._gravity(y) - self.disturbance.torque(0.0)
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
        self.x = np.concatenate([y, v, p1, p2, np.zeros(self.n), np.zeros(self.n)])
        self.schedule.reset()
        self.sensors.reset()
        self.unlock()

    def checkpoint(self) -> PlantCheckpoint:
        """Everything :meth:`advance` changes, to go back with :meth:`restore`.

        The realtime node integrates a period as soon as its command is in (the sample is then
        ready when the period ends) and goes back if anything else arrives before the period ends.
        """
        return PlantCheckpoint(self.x.copy(), self.steps, self.t, self._table.copy(), self.locked,
                               self.holding.locked_at, self.holding.brake_full.copy(),
                               self.schedule.snapshot(), self.sensors.snapshot())

    def restore(self, saved: PlantCheckpoint) -> None:
        """The plant exactly as at :meth:`checkpoint` (the same arithmetic follows from there)."""
        self.x = saved.x.copy()
        self.steps, self.t, self.locked = saved.steps, saved.t, saved.locked
        self.holding.locked_at, self.holding.brake_full = saved.locked_at, saved.brake_full.copy()
        self._table[...] = saved.table  # in place: a compiled step reads this array
        self.schedule.restore(saved.schedule)
        self.sensors.restore(saved.sensors)

    @property
    def state(self) -> PlantState:
        """A copy of the current state."""
        n = self.n
        x = self.x.copy()
        return PlantState(x[:n], x[n:2 * n], x[2 * n:3 * n], x[3 * n:4 * n], x[4 * n:5 * n], x[5 * n:])

    @property
    def spool(self) -> np.ndarray:
        """Spool position of every valve, -1 to 1 (a copy)."""
        return self.x[4 * self.n:5 * self.n].copy()

    @property
    def applied_command(self) -> np.ndarray:
        """The command acting on the valves at the current instant, after saturation (a copy)."""
        return self.schedule.acting.copy()

    def actuator_torque(self) -> np.ndarray:
        """Eq. (14) at the current state [N*m] (published as ``JointState.effort``)."""
        n = self.n
        torque: np.ndarray = self.hydraulics.joint_torque(self.x[:n], self.x[2 * n:3 * n], self.x[3 * n:4 * n])
        return torque

    def friction(self, v: np.ndarray) -> np.ndarray:
        """Viscous plus smooth Coulomb friction torque [N*m], opposing ``v`` [rad/s]."""
        return self.joint_friction.torque(v)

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
                            self.joint_friction.smoothing_velocity, dt1, dt2)
        dx[n:2 * n] = pin.aba(self.rigid_body.model, self.rigid_body.data, x[:n], x[n:2 * n], dx[n:2 * n])
        return dx

    def clip(self, x: np.ndarray) -> np.ndarray:
        """Keep pressures within ``[p_r, p_s]`` (relief valve, cavitation), in place."""
        n = self.n
        np.clip(x[2 * n:4 * n], self.hydraulics.pr, self.hydraulics.ps, out=x[2 * n:4 * n])
        return x

    def step(self, u: np.ndarray) -> None:
        """Hand over ``u``, computed from the current sample, and advance one control period.

        ``u`` acts from ``t + actuation.delay`` (with no delay: over this whole period, a
        zero-order hold); until then the commands handed over before act.
        """
        self.command(u)
        self.advance()

    def command(self, u: np.ndarray, after: float = 0.0) -> None:
        """Schedule ``u`` (saturated to [-1, 1]), issued ``after`` [s] from the current instant: it
        acts from ``t + after + actuation.delay`` (the realtime node passes its arrival time)."""
        u = np.clip(np.asarray(u, dtype=float), -1.0, 1.0)
        self.schedule.push(u, self.steps, after)

    def override(self, u: np.ndarray) -> None:
        """Drop every command in flight and act with ``u`` from the current instant (safety layer)."""
        self.schedule.replace(np.clip(np.asarray(u, dtype=float), -1.0, 1.0))

    def advance(self) -> None:
        """Advance one control period with the commands scheduled for it, by RK4 substeps."""
        u, switches = self.schedule.take(self.steps)
        self.x = self.integrate(self.x, u, switches)
        self.steps += 1
        if self.locked:
            self._brake_slip()
        self.t = self.steps * self.control_period  # no accumulated round-off in the clock
        self.sensors.draw()

    def _integrate(self, x: np.ndarray, u: np.ndarray, switches: list[tuple[float, np.ndarray]]) -> np.ndarray:
        """The state after the current period from ``x``, with ``u`` acting at its start and ``switches``
        (:meth:`~hydro_plant.actuation.CommandSchedule.take`) inside it: pinocchio's ABA at every stage."""
        h = self.control_period / self.substeps
        t0 = self.t
        # Delta_t1, Delta_t2 at every stage time t0 + j h / 2, j = 0 .. 2 substeps
        d1, d2 = self.disturbance.over(t0 + self._half_steps * h)
        on_grid, inside = split_switches(switches, h, self.substeps)
        no_lag = self.valves.no_lag
        x[4 * self.n:5 * self.n][no_lag] = u[no_lag]  # a proportional valve follows at once
        for k in range(self.substeps):
            if k in on_grid:
                u = on_grid[k]
                x[4 * self.n:5 * self.n][no_lag] = u[no_lag]
            j = 2 * k
            if k not in inside:
                x = self._rk4(x, u, h, d1[j], d2[j], d1[j + 1], d2[j + 1], d1[j + 2], d2[j + 2])
                continue
            start = 0.0
            ends = [r for r, _ in inside[k]] + [h]
            news: list[np.ndarray | None] = [v for _, v in inside[k]] + [None]
            for r, nxt in zip(ends, news, strict=True):
                piece = r - start
                if piece > 0.0:
                    e1, e2 = self.disturbance.over(t0 + k * h + start + np.array([0.0, 0.5 * piece, piece]))
                    x = self._rk4(x, u, piece, e1[0], e2[0], e1[1], e2[1], e1[2], e2[2])
                if nxt is not None:
                    start, u = r, nxt
                    x[4 * self.n:5 * self.n][no_lag] = u[no_lag]
        return x

    def _rk4(self, x: np.ndarray, u: np.ndarray, h: float, a1: np.ndarray, a2: np.ndarray, b1: np.ndarray,
             b2: np.ndarray, c1: np.ndarray, c2: np.ndarray) -> np.ndarray:
        """One classical RK4 step of length ``h`` [s] with ``u`` held; ``a``, ``b``, ``c`` are
        ``Delta_t1``, ``Delta_t2`` at the step's start, middle and end."""
        stage = self._stage
        k1 = stage(x, x, 0.0, u, a1, a2)
        k2 = stage(x, k1, 0.5 * h, u, b1, b2)
        k3 = stage(x, k2, 0.5 * h, u, b1, b2)
        k4 = stage(x, k3, h, u, c1, c2)
        x = rk4_combine(x, k1, k2, k3, k4, h, self.hydraulics.pr, self.hydraulics.ps)
        joint_stops(x, self._table)
        return x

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
    """What the plant's sensors read now: angles, velocities, chamber pressures (with the sensors'
    noise and quantisation, :mod:`hydro_plant.sensors`) and the actuator torque of eq. (14)
    computed from those readings. With ideal sensors (the defaults) this is :func:`truth`."""
    if plant.sensors.ideal:
        return truth(plant)
    n = plant.n
    x = plant.x
    y, v, p1, p2 = plant.sensors.read(x[:n], x[n:2 * n], x[2 * n:3 * n], x[3 * n:4 * n])
    return Measurement(y, v, plant.hydraulics.joint_torque(y, p1, p2), p1, p2)


def truth(plant: HydraulicManipulatorPlant) -> Measurement:
    """The true angles, velocities, actuator torque and chamber pressures (copies)."""
    n = plant.n
    x = plant.x
    return Measurement(x[:n].copy(), x[n:2 * n].copy(), plant.actuator_torque(), x[2 * n:3 * n].copy(),
                       x[3 * n:4 * n].copy())
