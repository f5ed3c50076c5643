"""The plant's servo valves: each joint's spool dynamics, checked against the RK4 substep."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from hydro_common.errors import ConfigError
from hydro_model.kernels import VALVE_FIRST_ORDER, VALVE_PROPORTIONAL, VALVE_SECOND_ORDER

#: Largest |eigenvalue| * step of the valve dynamics the RK4 substep may see: RK4 is stable up to
#: about 2.8 on the real and imaginary axes; the margin keeps the spool from ringing numerically.
RK4_STABLE = 2.5


@dataclass(frozen=True)
class ValveDynamics:
    """Per joint: a proportional valve (the spool is the command), a first-order lag or a second-order servo valve."""

    time_constant: np.ndarray  # first-order lag [s]; 0: none (valve.time_constant)
    natural_frequency: np.ndarray  # second-order spool [rad/s]; 0: none (valve.natural_frequency)
    damping: np.ndarray  # second-order damping ratio [1] (valve.damping)
    model: np.ndarray  # VALVE_PROPORTIONAL, VALVE_FIRST_ORDER or VALVE_SECOND_ORDER per joint
    no_lag: np.ndarray  # proportional valves (bool): the spool follows the command at once
    inv_tau: np.ndarray  # 1 / time_constant [1/s] of the first-order valves, 0 elsewhere

    @classmethod
    def from_params(cls, p: dict[str, Any], control_period: float, substeps: int, section: str) -> ValveDynamics:
        """From the parsed ``valve.*`` values; raises :class:`ConfigError` for a joint with both a lag
        and a second-order valve, or a valve too fast for RK4 substeps of ``control_period / substeps`` [s]."""
        tau, omega, zeta = p["valve.time_constant"], p["valve.natural_frequency"], p["valve.damping"]
        model = _models(tau, omega, zeta, control_period, substeps, section)
        first = model == VALVE_FIRST_ORDER
        inv_tau = np.where(first, 1.0 / np.where(first, tau, 1.0), 0.0)
        return cls(tau, omega, zeta, model, ~(model != VALVE_PROPORTIONAL), inv_tau)


def _models(tau_all: np.ndarray, omega_all: np.ndarray, zeta_all: np.ndarray, control_period: float,
            substeps: int, section: str) -> np.ndarray:
    """Per joint: proportional, first-order or second-order valve, checked against the RK4 step."""
    h = control_period / substeps
    n = len(tau_all)
    model = np.full(n, VALVE_PROPORTIONAL)
    for i in range(n):
        tau, omega, zeta = tau_all[i], omega_all[i], zeta_all[i]
        if omega > 0.0:
            if tau > 0.0:
                raise ConfigError(f"{section}.valve.time_constant[{i}]",
                                  "set either a first-order lag or a second-order valve "
                                  "(valve.natural_frequency), not both")
            model[i] = VALVE_SECOND_ORDER
            # the fastest eigenvalue of xv_ddot + 2 zeta omega xv_dot + omega^2 xv
            fastest = omega * (zeta + np.sqrt(zeta * zeta - 1.0)) if zeta > 1.0 else omega
            name, what = f"valve.natural_frequency[{i}]", f"{omega:g} rad/s (damping {zeta:g})"
        elif tau > 0.0:
            model[i] = VALVE_FIRST_ORDER
            fastest = 1.0 / tau
            name, what = f"valve.time_constant[{i}]", f"{tau:g} s"
        else:
            continue
        if fastest * h > RK4_STABLE:
            need = int(np.ceil(fastest * control_period / RK4_STABLE))
            raise ConfigError(f"{section}.{name}", f"a valve of {what} is too fast for RK4 substeps of "
                              f"{h:g} s: set integration.substeps >= {need}")
    return model
