"""The plant's load-holding valves of the safety layer: the holding brakes and rod clamps they engage."""

from __future__ import annotations

from typing import Any

import numpy as np

from hydro_common.errors import ConfigError
from hydro_model.hydraulics import HydraulicModel

#: Natural frequency of an engaged holding brake on the joint's inertia [rad/s] (2 pi 100 Hz: brake
#: discs and shaft), critically damped; far below what the RK4 substeps resolve (0.3 / substep at 2 kHz).
BRAKE_OMEGA = 2.0 * np.pi * 100.0


class LoadHolding:
    """The ``load_holding.*`` parameters, the brakes' spring-damper and the state of the current lock.

    Args:
        p: the parsed plant parameters.
        hydraulics: the true hydraulics (their leakage, the linkage's kind of each joint).
        control_period: [s].
        inertia: each joint's effective inertia ``1 / (M^-1)_ii`` at the start pose [kg*m^2].
        section: the params-file section, for errors.
    """

    def __init__(self, p: dict[str, Any], hydraulics: HydraulicModel, control_period: float, inertia: np.ndarray,
                 section: str) -> None:
        self.enabled: bool = p["load_holding.enabled"]
        self.locked_leakage = p["load_holding.internal_leakage_share"] * hydraulics.Ct  # Ct left when locked
        self.brake_torque = p["load_holding.brake_torque"]  # [N*m]
        self.clamp_force = p["load_holding.rod_clamp_force"]  # [N]
        for i in np.flatnonzero((self.clamp_force > 0.0) & ~hydraulics.linkage.is_cylinder).tolist():
            raise ConfigError(f"{section}.load_holding.rod_clamp_force[{i}]",
                              "a rod clamp needs a cylinder's piston rod; a motor takes load_holding.brake_torque")
        self.engage_periods = p["load_holding.engage_time"] / control_period
        #: the brakes' and clamps' capacity [N*m] at the joint, set at the lock (a clamp's force times
        #: the lever S(y) of eq. (13) where it clamps), and the period the lock began
        self.brake_full = np.zeros(len(inertia))
        self.locked_at = 0
        # the spring-damper of an engaged brake or clamp acts on the joint's effective inertia
        braked = (self.brake_torque > 0.0) | (self.clamp_force > 0.0)
        self.brake_k = np.where(braked, inertia * BRAKE_OMEGA**2, 0.0)  # [N*m/rad]
        self.brake_b = np.where(braked, 2.0 * inertia * BRAKE_OMEGA, 0.0)  # [N*m*s/rad]

    def capacity(self, steps: int) -> np.ndarray:
        """Each brake's and clamp's capacity [N*m] over the period after ``steps``: full once its engage
        time has passed since the lock, before that a linear share of it (the spring's force grows as
        the release pressure vents), taken at the period's middle and held over the period."""
        elapsed = steps + 0.5 - self.locked_at  # periods since the lock, mid-way through the coming one
        engage = self.engage_periods
        share = np.where(engage > elapsed, elapsed / np.where(engage > 0.0, engage, 1.0), 1.0)
        capacity: np.ndarray = self.brake_full * share
        return capacity
