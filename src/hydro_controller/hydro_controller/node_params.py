"""The controller node's own parameters (the core controller's are in :mod:`hydro_controller.params`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from hydro_common.errors import ConfigError
from hydro_common.params import ParamSpec
from hydro_controller.input_bounds import LIMIT_SPECS
from hydro_controller.recovery import RECOVERY_SPECS
from hydro_ros.node import LOCKSTEP_SPECS, LOOP_NODE_SPECS, MANAGED_NODE_SPECS
from hydro_ros.source import PLANT_SOURCE, TRAJECTORY_SOURCE

#: Parameters ``set_parameters`` may change while the controller runs (the law's gains); every other is read-only.
RUNTIME_PREFIXES = ("gains.", "pid.")

CONTROLLER_NODE_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("publish_signals", bool, "publish the update's internal signals on controller/signals",
              default=True),
    ParamSpec("diagnostics_period", float, "period of the /diagnostics status (wall clock)", "s",
              low=0.0, low_open=True, default=1.0),
    ParamSpec("start.command_subscribers", int, "matched valve_command subscriptions awaited before the first "
              "command (the plant; a recorder)", low=0, default=1),
    ParamSpec("start.signals_subscribers", int, "matched controller/signals subscriptions awaited before the "
              "first command", low=0, default=0),
    ParamSpec("stamp_tolerance", float, "wall time: a sample or reference stamp this close to the plant's sample "
              "grid is taken as that grid point (a driver's sensor stamp near its sample instant); further off it is "
              "dropped (reason stamp); sim time: exact", "s", low=0.0, default=0.00025),
    ParamSpec("max_stamp_lead", float, "a message stamped further ahead of this node's clock is dropped (it would "
              "silence the controller until its time); 0: no limit", "s", low=0.0, default=1.0),
    ParamSpec("max_clock_offset", float, "wall time: the plant's clock may be this far from this node's. A sample "
              "stamped further ahead of its arrival, or a second in which even the freshest sample arrived older, "
              "stops the commands (samples dropped, reason clock; ERROR) until the clocks agree again; 0: not "
              "checked", "s", low=0.0, default=0.005),
    PLANT_SOURCE,
    TRAJECTORY_SOURCE,
    *LIMIT_SPECS,
    *RECOVERY_SPECS,
    *MANAGED_NODE_SPECS,
    *LOOP_NODE_SPECS,
    *LOCKSTEP_SPECS,
)


def is_runtime_parameter(name: str) -> bool:
    """Gains that ``set_parameters`` may change while the controller runs."""
    return name.startswith(RUNTIME_PREFIXES)


@dataclass(frozen=True)
class NodeSettings:
    """The node's own parameters that shape its entities and its start (:data:`CONTROLLER_NODE_SPECS`)."""

    publish_signals: bool
    keep_all: bool  # lockstep keep-all QoS: see hydro_ros.node.keep_all
    plant_source: str
    trajectory_source: str
    handoff: bool  # loop_handoff
    diagnostics_period: float
    start_counts: tuple[int, int]  # matched valve_command and controller/signals subscriptions awaited
    thread_priority: int

    @classmethod
    def read(cls, own: dict[str, Any], sim_time: bool, section: str) -> NodeSettings:
        """From the parsed :data:`CONTROLLER_NODE_SPECS` values; raises :class:`ConfigError` for a
        ``loop_handoff`` with sim time (lockstep's pairing and restarts go through the middleware)."""
        if own["loop_handoff"] and sim_time:
            raise ConfigError(f"{section}.loop_handoff", "true needs the wall clock (use_sim_time false): "
                              "lockstep's pairing and restarts go through the middleware")
        return cls(own["publish_signals"], sim_time and bool(own["lockstep_keep_all"]), own["sources.plant"],
                   own["sources.trajectory"], bool(own["loop_handoff"]), own["diagnostics_period"],
                   (own["start.command_subscribers"], own["start.signals_subscribers"]),
                   0 if sim_time else own["thread_priority"])
