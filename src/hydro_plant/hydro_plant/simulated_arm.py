"""The simulator behind the hardware boundary: :class:`~hydro_common.arm.ArmInterface` over the plant model."""

from __future__ import annotations

from typing import Any

import numpy as np

from hydro_common.signals import Measurement, ValveState
from hydro_plant.fast import compiled_period
from hydro_plant.plant import HydraulicManipulatorPlant, PlantCheckpoint, measure, truth

ENGINES = ("compiled", "reference")


class SimulatedArm:
    """:class:`~hydro_plant.plant.HydraulicManipulatorPlant` as an arm the arm node drives.

    Args:
        values: the plant's parameters (:func:`~hydro_plant.plant.plant_specs`).
        section: the params-file section, for error messages.
        engine: ``compiled`` (each period one compiled call, :mod:`hydro_plant.fast`; falls
            back to ``reference`` for a URDF that is no serial chain) or ``reference`` (pinocchio's
            ABA from Python, as lockstep and ``hydro-sim``'s reference path).
        eager: integrate the current period as soon as its command is written, so that
            :meth:`advance` at the period's end only commits it (the sample-to-command chain then
            holds no integration); a later write or a hold in the same period takes it back.
        rest_until_commanded: the physics holds still (valves closed, the arm at rest) until the
            first :meth:`write`, as a machine rests while its controller starts (realtime).

    Raises:
        ConfigError: a parameter the plant refuses.
    """

    def __init__(self, values: dict[str, Any], section: str = "plant", *, engine: str = "reference",
                 eager: bool = False, rest_until_commanded: bool = False) -> None:
        self.plant = HydraulicManipulatorPlant(values, section)
        self.joint_names = list(self.plant.joint_names)
        self.control_rate_hz = float(values["control_rate_hz"])
        self.areas = (self.plant.hydraulics.A1, self.plant.hydraulics.A2)
        self.engine = "reference"
        if engine == "compiled":
            integrate = compiled_period(self.plant)
            if integrate is not None:
                self.plant.integrate, self.engine = integrate, "compiled"
        # every path of the integrator before the first sample (a first compile mid-run stalls the loop
        # 20-45 ms): a period without a switch and one split inside a substep, twice, since a call the
        # ahead-of-time build lacks makes numba run every kernel from then on (hydro_model.jit)
        zero = np.zeros(self.plant.n)
        for _ in range(2):
            self.plant.step(zero)
            self.plant.command(zero, 0.3 * self.plant.control_period / self.plant.substeps)
            self.plant.advance()
        self.plant.reset()
        self._eager = eager
        self._rest = rest_until_commanded
        self._reset_counters()

    def _reset_counters(self) -> None:
        self._moving = not self._rest
        self._early: PlantCheckpoint | None = None  # the plant before the current period's early integration
        self.early_steps = 0
        self.early_undone = 0
        self.max_in_flight = 0

    @property
    def has_truth(self) -> bool:
        """True where the sensors are not ideal (the true state is then published too)."""
        return not self.plant.sensors.ideal

    # -- ArmInterface ----------------------------------------------------------------------------
    def read(self) -> Measurement:
        return measure(self.plant)

    def valves(self) -> ValveState:
        plant = self.plant
        locked = np.full(plant.n, 1.0 if plant.locked else 0.0)  # every joint's valves lock together
        return ValveState(plant.spool, plant.applied_command, locked)

    def truth(self) -> Measurement | None:
        return truth(self.plant) if self.has_truth else None

    def write(self, u: np.ndarray, after: float) -> None:
        self._undo_early()  # a second command in this period: the period is integrated again
        self._moving = True
        self.plant.command(u, after)
        self.max_in_flight = max(self.max_in_flight, self.plant.schedule.in_flight)
        if self._eager:
            self._early = self.plant.checkpoint()
            self.plant.advance()
            self.early_steps += 1

    def advance(self) -> None:
        if self._early is not None:  # integrated when its command came in
            self._early = None
        elif self._moving:
            self.plant.advance()

    def hold(self) -> None:
        self._undo_early()
        self.plant.override(np.zeros(self.plant.n))  # commands still in flight do not act either
        self.plant.lock()

    def release(self) -> None:
        self._undo_early()
        self.plant.unlock()

    def reset(self) -> None:
        self.plant.reset()
        self._reset_counters()

    def fault(self) -> str | None:
        if not np.all(np.isfinite(self.plant.x)):
            return f"the simulation diverged at t = {self.plant.t:.4f} s (non-finite state)"
        return None

    def stats(self) -> dict[str, Any]:
        return {"engine": self.engine, "early_steps": self.early_steps, "early_steps_undone": self.early_undone,
                "max_commands_in_flight": self.max_in_flight}

    def _undo_early(self) -> None:
        """Take back the early integration of the current period (its inputs changed)."""
        if self._early is not None:
            self.plant.restore(self._early)
            self._early = None
            self.early_undone += 1
