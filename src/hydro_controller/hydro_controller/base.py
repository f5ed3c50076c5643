"""The controller interface and the parameters every controller shares."""

from __future__ import annotations

import math
from typing import Any, Protocol, runtime_checkable

import numpy as np

from hydro_common.errors import HydroError
from hydro_common.signals import Measurement, ValveState
from hydro_model.trajectories import ReferenceSample


class Controller(Protocol):
    """A plain controller class, as in ros2_controllers: ROS only moves data in and out.

    ``update`` returns the valve command (normalised spool position, -1..1, one per joint) for
    the measurement ``state`` at time ``t`` [s]; it is called once per sample. Its integrals
    advance by the real time since the previous sample (a skipped sample counts), at most
    ``timing.max_step``, and not at all for a joint ``valves`` reports held at null (nothing
    winds up while the plant holds the valves). After a call, ``signals`` holds the internal
    signals of that update, one array per name.
    """

    name: str
    #: the runner passes the plant's valve states to ``update`` (parameter ``valve_states.use``)
    uses_valve_states: bool

    @property
    def signals(self) -> dict[str, np.ndarray]: ...

    def update(self, t: float, state: Measurement, reference: ReferenceSample,
               valves: ValveState | None = None) -> np.ndarray: ...

    def reset(self) -> None: ...

    def set_gains(self, values: dict[str, Any]) -> None: ...


#: Largest magnitude an entry of a law's state may take, in its SI unit (integrals [N, N*m, N/s],
#: network weights and estimates, filtered acceleration [rad/s^2]). No state of a hydraulic arm's law
#: comes near it (forces ~1e6 N, pressures ~1e8 Pa, accelerations ~1e3 rad/s^2); beyond it, or
#: non-finite, an update is rejected (the check: the magnitudes of the state rows sum to at most this).
ABSURD = 1e12


class RejectedUpdateError(HydroError):
    """An update whose new state (integrals, weights, filters) or command is non-finite or absurd
    (beyond :data:`ABSURD`): the law put its state back as it was before the update, and no command
    comes of it. The node counts it (``rejected_updates``) and publishes nothing for that sample."""


def sane(values: np.ndarray) -> bool:
    """True if every entry is finite and the magnitudes sum to at most :data:`ABSURD` (a NaN or an
    inf makes the sum one; a list sum costs a small array less than numpy's reductions)."""
    return bool(sum(map(abs, values.ravel().tolist())) <= ABSURD)


def finite(values: np.ndarray) -> bool:
    """True if every entry is finite."""
    return all(map(math.isfinite, values.ravel().tolist()))


class SampleClock:
    """The real time between the samples a law answers, for its integrals and differentiator.

    :meth:`step` returns ``t - t_previous`` [s]: one ``period`` for the first sample, a whole
    number of periods when the gap is one (exactly, so that lockstep and ``hydro-sim`` agree bit
    for bit however ``t`` was formed), and at most ``max_step``: after a longer gap (a stall) the
    integrals take one bounded step instead of one sized by the stall, and the differentiator
    restarts, so the command resumes without a jump.
    """

    def __init__(self, period: float, max_step: float) -> None:
        self.period = float(period)
        self.max_step = max(float(max_step), self.period)
        self.reset()

    def reset(self) -> None:
        """Forget the previous sample."""
        self.previous: float | None = None
        self.gap = False

    def step(self, t: float) -> float:
        """Seconds since the previous sample, snapped to whole periods and capped (see the class)."""
        prev, self.previous = self.previous, float(t)
        if prev is None:
            self.gap = False
            return self.period
        dt = max(float(t) - prev, 0.0)
        periods = round(dt / self.period)
        if periods >= 1 and abs(dt - periods * self.period) <= 1e-6 * self.period * periods:
            dt = periods * self.period
        self.gap = dt > self.max_step
        return min(dt, self.max_step)


def held_joints(valves: ValveState | None, n: int) -> np.ndarray:
    """Boolean mask of the joints whose valve the plant holds at null (none without a report)."""
    return np.zeros(n, dtype=bool) if valves is None else valves.held()


@runtime_checkable
class PackedSignals(Protocol):
    """A controller that also exposes its signals as one ``(len(signals), n)`` array (a view)."""

    @property
    def signal_array(self) -> np.ndarray: ...
