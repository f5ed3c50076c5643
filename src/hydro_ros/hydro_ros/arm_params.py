"""The arm node's own parameters (an arm's come with it), as declared data."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from hydro_common.errors import ConfigError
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


@dataclass(frozen=True)
class ArmSettings:
    """The arm node's own parameters as it uses them (:data:`ARM_NODE_SPECS`), read once at construction."""

    mode: str  # lockstep or realtime (MODES)
    keep_all: bool  # lockstep keep-all QoS of the sample's writers: see hydro_ros.node.keep_all
    max_steps: int | None  # periods after which the run finishes (duration); None: until stopped
    timeout_ns: int  # realtime: a command older than this [ns] puts the arm in the safe hold
    warn_after_ns: int  # lockstep: a command awaited this long [ns] is warned about
    #: matched joint_states, actuator_pressures subscriptions, valve_command publishers, /clock subscriptions
    start_counts: tuple[int, int, int, int]
    truth_start: int  # matched plant/true_joint_states subscriptions awaited
    valve_start: int  # matched valve_states subscriptions awaited
    diagnostics_period: float  # [s], wall clock
    #: the overload rule's window [periods], max and resume late shares, auto resume (OverloadMonitor's args)
    overload: tuple[int, float, float, bool]
    command_owner: str  # the node whose valve_command is obeyed (empty: the first heard)
    handoff: bool  # loop_handoff
    thread_priority: int  # SCHED_FIFO priority of the loop's threads (0 in lockstep)

    @property
    def sim_time(self) -> bool:
        """Lockstep: the node owns simulated time and publishes ``/clock``."""
        return self.mode == "lockstep"

    @classmethod
    def read(cls, own: dict[str, Any], dt: float, dt_ns: int, section: str) -> ArmSettings:
        """From the parsed :data:`ARM_NODE_SPECS` values and the control period ``dt`` [s] (``dt_ns``
        [ns]); raises :class:`ConfigError` for an overload rule that would clear as it trips, or a
        ``loop_handoff`` in lockstep."""
        sim_time = own["mode"] == "lockstep"
        if own["overload.resume_late_share"] > own["overload.max_late_share"]:
            raise ConfigError(f"{section}.overload.resume_late_share",
                              f"{own['overload.resume_late_share']} is above overload.max_late_share "
                              f"({own['overload.max_late_share']}): the trip would clear as it trips")
        handoff: bool = own["loop_handoff"]
        if handoff and sim_time:
            raise ConfigError(f"{section}.loop_handoff", "true needs mode realtime (lockstep's pairing and restarts "
                              "go through the middleware)")
        return cls(
            mode=own["mode"], keep_all=sim_time and bool(own["lockstep_keep_all"]),
            max_steps=max(1, round(own["duration"] / dt)) if own["duration"] > 0.0 else None,
            timeout_ns=own["command_timeout_periods"] * dt_ns, warn_after_ns=int(own["lockstep_warn_after"] * 1e9),
            start_counts=(own["start.joint_states_subscribers"], own["start.actuator_pressures_subscribers"],
                          own["start.command_publishers"], own["start.clock_subscribers"]),
            truth_start=own["start.true_joint_states_subscribers"], valve_start=own["start.valve_states_subscribers"],
            diagnostics_period=own["diagnostics_period"],
            overload=(max(1, round(own["overload.window"] / dt)), own["overload.max_late_share"],
                      own["overload.resume_late_share"], own["overload.auto_resume"]),
            command_owner=own["command_owner"], handoff=handoff,
            thread_priority=0 if sim_time else own["thread_priority"])
