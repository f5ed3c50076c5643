"""The arm node's topics: the codecs of its messages, and the entities ``configure`` makes for them."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hydro_common.arm import ArmInterface
from hydro_common.signals import Measurement
from hydro_ros.cdr import CommandCodec, JointStateCodec
from hydro_ros.handoff import LocalReader, LoopPublisher
from hydro_ros.msgs import ACTUATOR_PRESSURES, JOINT_STATES, TRUE_JOINT_STATES, VALVE_STATES


@dataclass(frozen=True)
class ArmCodecs:
    """The CDR codecs of the arm's topics (:mod:`hydro_ros.cdr`), made once from its joints."""

    joint_states: JointStateCodec
    actuator_pressures: JointStateCodec
    valve_states: JointStateCodec
    #: ``plant/true_joint_states``; None where the arm has no truth (nothing is published there)
    truth: JointStateCodec | None
    command: CommandCodec
    #: the arm's ``areas``: A1, A2 [m^2] (a motor: its displacements [m^3/rad]), for the effort x3
    areas: tuple[np.ndarray, np.ndarray]

    @classmethod
    def of(cls, arm: ArmInterface) -> ArmCodecs:
        """The codecs of ``arm``'s joints; a truth codec only where ``arm.truth()`` gives one."""
        names = list(arm.joint_names)
        truth = JointStateCodec(names, TRUE_JOINT_STATES) if arm.truth() is not None else None
        return cls(JointStateCodec(names, JOINT_STATES), JointStateCodec(names, ACTUATOR_PRESSURES),
                   JointStateCodec(names, VALVE_STATES), truth, CommandCodec(names), arm.areas)

    def pressures(self, stamp_ns: int, m: Measurement) -> bytes:
        """``actuator_pressures`` of a sample: p1, p2 [Pa] and ``x3 = A1 p1 - A2 p2`` in the effort field."""
        a1, a2 = self.areas
        x3 = a1 * m.pressure_1 - a2 * m.pressure_2
        return self.actuator_pressures.encode(stamp_ns, m.pressure_1, m.pressure_2, x3)


@dataclass
class ArmTopics:
    """The entities of the arm's interface, made by ``configure`` and released by ``cleanup``; all
    None before (Any: the hot paths do not test them for None)."""

    joint_states: Any = None
    actuator_pressures: Any = None
    valve_states: Any = None
    #: ``plant/true_joint_states``, where the arm has the truth
    truth: Any = None
    #: ``/clock``, lockstep only
    clock: Any = None
    #: ``plant/time_reference``: the run
    run: Any = None
    diagnostics: Any = None
    #: the ``valve_command`` subscription (None with ``loop_handoff``)
    command: Any = None
    #: ``loop_handoff``: ``valve_command`` by hand-off from the in-process controller
    local_command: LocalReader | None = None
    #: the owner of ``valve_command`` (:mod:`hydro_ros.owner`)
    owner: Any = None
    #: ``loop_handoff``: the sample's publishers that also hand it over
    loop_pubs: list[LoopPublisher] = field(default_factory=list)
    #: what ``cleanup`` releases: the publishers, the subscription and the timers
    entities: list[Any] = field(default_factory=list)
