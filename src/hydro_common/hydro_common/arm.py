"""The hardware boundary: what the arm node asks of an arm, simulated or real (ROS-free).

Shaped like ros2_control's ``SystemInterface``: :meth:`ArmInterface.read` and
:meth:`ArmInterface.write` once per control period, plus the states that have a physical meaning
(:meth:`~ArmInterface.hold` is the safe hold, :meth:`~ArmInterface.release` ends it). The node
(``hydro_ros.arm_node``) owns the clock, the topics, the command owner and the safety supervisor;
an arm owns only its physics or its I/O. ``docs/hardware.md`` shows a driver author what to write.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np

from hydro_common.signals import Measurement, ValveState


@runtime_checkable
class ArmInterface(Protocol):
    """An n-joint valve-controlled arm, sampled every ``1 / control_rate_hz`` seconds.

    Time is the node's: it calls :meth:`advance` once per period that ended, then :meth:`read`.
    A simulator integrates the period in :meth:`advance`; a real arm's period passes by itself,
    so its :meth:`advance` only latches the newest sensor readings.
    """

    @property
    def joint_names(self) -> Sequence[str]:
        """The joints, in the order of every array in and out."""
        ...

    @property
    def control_rate_hz(self) -> float:
        """The control rate [Hz]; the period is its inverse."""
        ...

    @property
    def areas(self) -> tuple[np.ndarray, np.ndarray]:
        """Per joint, the piston areas A1, A2 [m^2] of its cylinder (a motor: its displacements
        [m^3/rad]), so that ``x3 = A1 p1 - A2 p2`` is the actuator's force [N] (torque [N*m])."""
        ...

    def read(self) -> Measurement:
        """What the sensors read at the current sample instant (positions [rad], velocities
        [rad/s], actuator torque [N*m], chamber pressures [Pa])."""
        ...

    def valves(self) -> ValveState:
        """The valves at the current sample instant: spool [-1, 1], the command acting, the locks."""
        ...

    def truth(self) -> Measurement | None:
        """The true state where the sensors are not ideal (a simulator's); None for a real arm."""
        ...

    def write(self, u: np.ndarray, after: float) -> None:
        """Apply the spool command ``u`` [-1, 1] per joint from ``after`` [s] into the current
        period (its arrival; a command that came before the period's start acts from 0)."""
        ...

    def advance(self) -> None:
        """The current period ended: the arm is at the next sample instant."""
        ...

    def hold(self) -> None:
        """The safe hold: valves to null (commands in flight dropped), load-holding valves locked."""
        ...

    def release(self) -> None:
        """End the safe hold: load-holding valves open; the next :meth:`write` acts."""
        ...

    def reset(self) -> None:
        """Back to the initial state (a simulator's rest pose; a real arm: forget the run)."""
        ...

    def fault(self) -> str | None:
        """Why the arm cannot go on (e.g. a simulation that diverged), or None."""
        ...

    def stats(self) -> dict[str, Any]:
        """Counters of the arm's own for ``/diagnostics`` (may be empty)."""
        ...
