"""The arm node's own parameters (an arm's come with it), as declared data."""

from __future__ import annotations

from hydro_common.params import ParamSpec
from hydro_ros.node import LOCKSTEP_SPECS, LOOP_NODE_SPECS, MANAGED_NODE_SPECS

MODES = ("lockstep", "realtime")

#: Parameters of the arm node itself (an arm's own come with it: the plant's are
#: :func:`~hydro_plant.plant.plant_specs`).
ARM_NODE_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("mode", str, "lockstep: wait for each command, publish /clock; realtime: wall-clock timer",
              choices=MODES, default="realtime"),
    ParamSpec("duration", float, "simulated time after which the plant stops stepping; 0 runs until stopped",
              "s", low=0.0, default=0.0),
    ParamSpec("command_timeout_periods", int, "realtime: a late command is not a lost one: the last command "
              "is kept until it is older than this many control periods, then the safe hold (valves null, "
              "load-holding valves locked); 20 as libfranka's 20 lost packets (docs/safety.md)",
              low=1, high=1000000, default=20),
    ParamSpec("lockstep_warn_after", float, "lockstep: warn when a command is awaited longer than this",
              "s", low=0.0, low_open=True, default=2.0),
    ParamSpec("start.joint_states_subscribers", int,
              "matched joint_states subscriptions awaited before the first sample", low=0, default=1),
    ParamSpec("start.actuator_pressures_subscribers", int,
              "matched actuator_pressures subscriptions awaited before the first sample", low=0, default=1),
    ParamSpec("start.command_publishers", int, "matched valve_command publishers awaited before the first "
              "sample", low=0, default=1),
    ParamSpec("start.true_joint_states_subscribers", int, "matched plant/true_joint_states subscriptions "
              "awaited before the first sample (published with non-ideal sensors only)", low=0, default=0),
    ParamSpec("start.valve_states_subscribers", int, "matched valve_states subscriptions awaited before the first "
              "sample", low=0, default=0),
    ParamSpec("start.clock_subscribers", int, "lockstep: matched /clock subscriptions awaited before the first "
              "sample", low=0, default=0),
    ParamSpec("command_owner", str, "the node whose valve_command is obeyed (the stack's own controller); a new "
              "publisher of that node takes over only once the old one is gone (a restart); empty: the first "
              "publisher heard. Any other publisher's commands are refused, one by one (hydro_ros.owner)",
              default="controller"),
    ParamSpec("diagnostics_period", float, "period of the /diagnostics status (wall clock)", "s",
              low=0.0, low_open=True, default=1.0),
    ParamSpec("overload.window", float, "realtime: the sliding window over which late periods are counted", "s",
              low=0.0, low_open=True, default=1.0),
    ParamSpec("overload.max_late_share", float, "realtime: the weakly-hard bound: more than this share of any "
              "window's periods late (no command within the period, or a tick missed) trips the plant to its "
              "safe hold, reason overload (a starved loop); 1 turns the trip off", low=0.0, high=1.0, default=0.9),
    ParamSpec("overload.resume_late_share", float, "realtime: after an overload trip, commands are obeyed again "
              "once a whole window has passed since the trip with at most this share late (as a loaded machine "
              "keeps up: the hysteresis)", low=0.0, high=1.0, default=0.5),
    ParamSpec("overload.auto_resume", bool, "realtime: resume after an overload trip by itself (false: stay in "
              "the safe hold until the node is deactivated and activated again)", default=True),
    *MANAGED_NODE_SPECS,
    *LOOP_NODE_SPECS,
    *LOCKSTEP_SPECS,
)
