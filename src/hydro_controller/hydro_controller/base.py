"""The one law interface (:class:`Controller`) and what every law shares: state bounds, the sample clock."""

from __future__ import annotations

import math
from abc import abstractmethod
from typing import TYPE_CHECKING, Any, Protocol, TypeAlias

import numpy as np

from hydro_common.errors import HydroError
from hydro_common.signals import Measurement, ValveState
from hydro_model.trajectories import ReferenceSample

if TYPE_CHECKING:
    from hydro_controller.backstepping import BacksteppingArrays
    from hydro_controller.compensation import CompensatedArrays
    from hydro_controller.pid import PidArrays

    #: What :meth:`Controller.state_arrays` hands out: one type per compiled kernel, told apart by ``kernel``.
    LawArrays: TypeAlias = "BacksteppingArrays | PidArrays | CompensatedArrays"


class Controller(Protocol):
    """The one interface of a control law, as ros2_controllers' ``ControllerInterface``: ROS only moves
    data in and out, and the host (the controller node, ``hydro-sim``, the compensation wrapper) calls
    these members and reads the declared flags, never probing a law for what it can do.

    Every law subclasses this protocol and implements each member itself (the methods and properties
    are abstract: a law missing one cannot be built; ``test_law_registry.py`` checks the flags). A law
    without an ability declares its flag False and implements the method as the documented no-op.
    Arrays are ``(n,)``, one entry per joint, in SI units; a valve command is the normalised spool
    position, -1..1.

    ``update`` is called once per sample. The law's integrals advance by the real time since the
    previous sample (a skipped sample counts), at most ``timing.max_step``, and not at all for a joint
    ``valves`` reports held at null (nothing winds up while the plant holds the valves).
    """

    #: the law's name: its ``controller_type``
    name: str
    #: the host passes the plant's valve states (the measured spool, the holds) to :meth:`update`
    #: (parameter ``valve_states.use``, set by the factory); False: it passes None
    uses_valve_states: bool
    #: the host gives each update its sample's age by :meth:`set_sample_age` first: a law built to
    #: measure its delay (``timing.delay_source`` measured, on the wall clock); False: it does not
    takes_sample_age: bool
    #: :meth:`lumped_estimates` is the law's estimate of the lumped uncertainties; False: it is zeros
    #: (the delay prediction then runs the nominal model alone)
    has_lumped_estimates: bool
    #: updates by the law's compiled kernel where one covers the set-up (the wall-clock node's law);
    #: False: the reference path, the one lockstep and ``hydro-sim`` equal bit for bit. A law without a
    #: compiled update of its own keeps it False (setting it changes nothing)
    compiled_updates: bool
    #: the host paces the law (:meth:`pace`) by the time between the samples it answers (the
    #: compensation wrapper, whose law answers for the instants its commands act); False: the law
    #: paces itself by its own clock at each update
    paced_by_host: bool

    @property
    @abstractmethod
    def signals(self) -> dict[str, np.ndarray]:
        """The internal signals of the last update, one ``(n,)`` array per name (SI units)."""

    @property
    @abstractmethod
    def signal_array(self) -> np.ndarray | None:
        """The same signals as one ``(len(signals), n)`` array in the order of :attr:`signals` (a view:
        copy to keep), or None for a law that keeps them by name only."""

    @abstractmethod
    def update(self, t: float, state: Measurement, reference: ReferenceSample,
               valves: ValveState | None = None) -> np.ndarray:
        """The valve command for the measurement ``state`` at time ``t`` [s] following ``reference``;
        after it :attr:`signals` holds this update's signals.

        Raises:
            RejectedUpdateError: the new state or the command is non-finite or absurd; the law's state
                is put back as it was.
        """

    @abstractmethod
    def reset(self) -> None:
        """Forget everything learnt and integrated: the law as built (its gains as last set)."""

    @abstractmethod
    def start_bumpless(self, t: float, state: Measurement, reference: ReferenceSample,
                       valves: ValveState | None, command: np.ndarray) -> None:
        """Set the law's integrals so that its next update (at ``t`` [s], on ``state`` and
        ``reference``) commands ``command`` (-1..1, the one the plant applies now) instead of a jump;
        the host calls it at each rejoin. A law with nothing to set implements it as a no-op."""

    @abstractmethod
    def set_sample_age(self, age: float) -> None:
        """The next update's sample will be ``age`` [s] old when its command goes out (see
        :attr:`takes_sample_age`); for that update only. A law that does not measure its delay
        implements it as a no-op."""

    @abstractmethod
    def lumped_estimates(self) -> tuple[np.ndarray, np.ndarray]:
        """The law's current estimate of the lumped uncertainties ``Delta_t1`` [N*m] and ``Delta_t2``
        [N/s, N*m/s for a motor], which the delay prediction adds to the
        nominal model; zeros where :attr:`has_lumped_estimates` is False."""

    @abstractmethod
    def gain(self, name: str) -> np.ndarray:
        """A copy of the current value of run-time gain ``name`` (its parameter's name without the
        section: ``k1`` for ``gains.k1``, ``kp`` for ``pid.kp``), in that parameter's unit.

        Raises:
            ValueError: the law has no gain ``name``.
        """

    @property
    @abstractmethod
    def gain_scale(self) -> float:
        """The factor the law's fastest loop gain acts with at its current update interval (the
        backstepping laws' k2, ``timing.k2_interval_margin``); 1.0: as set, and for a law without one."""

    @abstractmethod
    def pace(self, interval: float) -> tuple[float, float]:
        """Set the gains in force for an update ``interval`` [s] of sample time after the previous one
        (see :attr:`gain_scale`); returns the pacing before, for :meth:`unpace`. A law without a
        rate-bounded gain implements it as a no-op."""

    @abstractmethod
    def unpace(self, before: tuple[float, float]) -> None:
        """Put back the pacing :meth:`pace` returned (the update was rejected)."""

    @abstractmethod
    def set_gains(self, values: dict[str, Any]) -> None:
        """Change run-time gains (parameter names, ``gains.k1`` ...); all are validated before any is
        applied, and the change acts from the next update without a step of the command.

        Raises:
            ConfigError: a value is invalid or not a run-time gain of the law (nothing applied).
        """

    @abstractmethod
    def state_arrays(self) -> LawArrays | None:
        """The law's tables and state as the arrays its compiled kernel runs on (``hydro_controller.fast``,
        ``hydro_controller.fast_compensation``, ``hydro_analysis.fastsim``), valid until :meth:`reset`;
        None: no compiled kernel covers the law (the reference path runs it)."""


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
