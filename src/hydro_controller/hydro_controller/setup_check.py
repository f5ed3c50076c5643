"""Set-ups the laws cannot use well: one warning line each, naming the parameter to set (ROS-free)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

_SENSOR_NOISE = ("sensors.position_resolution", "sensors.position_noise", "sensors.velocity_noise",
                 "sensors.pressure_noise")
_FILTER_NOISE = ("state_filter.position_noise", "state_filter.velocity_noise", "state_filter.pressure_noise")


def _any_positive(values: Mapping[str, Any], key: str) -> bool:
    value = values.get(key, 0.0)
    return bool(np.any(np.asarray(value, dtype=float) > 0.0))


def setup_warnings(controller: Mapping[str, Any], plant: Mapping[str, Any] | None = None) -> list[str]:
    """What in the controller's parameters (and, where given, the plant's) the laws cannot use well.

    Args:
        controller: the controller's flat parameters (its section with ``/**`` merged in).
        plant: the plant's, where the caller runs it too (``hydro-sim``, ``hydro-stack``); None for a
            controller alone (the controller node: the plant may be a machine).

    Returns:
        One line per finding, each naming the parameter to set; empty for a sound set-up.
    """
    out = []
    if _any_positive(controller, "valve.time_constant") and not controller.get("valve_states.use", False):
        out.append("controller valve.time_constant (a nominal spool lag) is set but valve_states.use is false: "
                   "the lag inversion then runs on its own model of the spool, not the measured one; set "
                   "controller valve_states.use: true")
    if plant is None:
        return out
    if any(_any_positive(plant, k) for k in _SENSOR_NOISE) and not any(_any_positive(controller, k)
                                                                       for k in _FILTER_NOISE):
        out.append("the plant's sensors are noisy or quantised (plant sensors.*) but the controller has no state "
                   "filter (every controller state_filter.*_noise is 0): the law then differentiates raw readings; "
                   "set controller state_filter.position_noise, velocity_noise and pressure_noise to the sensors'")
    if ((_any_positive(plant, "valve.time_constant") or _any_positive(plant, "valve.natural_frequency"))
            and not _any_positive(controller, "valve.time_constant")):
        out.append("the plant's valves lag (plant valve.time_constant or valve.natural_frequency) but the controller "
                   "takes them as proportional; set controller valve.time_constant to the valves' lag (with "
                   "valve_states.use: true)")
    if _any_positive(plant, "actuation.delay") and not _any_positive(controller, "timing.actuation_delay"):
        out.append("the plant has an actuation delay (plant actuation.delay) but the controller assumes none; set "
                   "controller timing.actuation_delay to it")
    return out
