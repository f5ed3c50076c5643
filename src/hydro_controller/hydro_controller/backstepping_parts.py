"""Parts of the backstepping law (:mod:`hydro_controller.backstepping`): the pacing of k2, the
acceleration low-pass and the tables :func:`~hydro_controller.law.control` reads."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hydro_controller.law import NetworkArrays


@dataclass
class K2Pacing:
    """k2 scaled down for updates further apart than the period (``timing.k2_interval_margin``)."""

    margin: float  # timing.k2_interval_margin; 0: off
    interval: float  # the smoothed update interval [s]
    scale: float = 1.0  # the factor k2 acts with


@dataclass(frozen=True)
class AccelerationLowPass:
    """The estimate of ``y_ddot`` and its first-order low-pass (``acceleration.*``)."""

    source: str  # acceleration.source: differentiated or model
    time_constant: float  # acceleration.filter_time_constant [s]
    alpha: float  # the low-pass's gain over one period

    @classmethod
    def of(cls, source: str, time_constant: float, period: float) -> AccelerationLowPass:
        """For updates every ``period`` [s]."""
        return cls(source, time_constant, period / (time_constant + period))


@dataclass(frozen=True)
class LawTables:
    """What :func:`~hydro_controller.law.control` reads besides the period's inputs, packed once at
    the law's reset (the networks' weights by reference)."""

    #: ``(6, n)``, rows :data:`~hydro_controller.law.HYDRAULIC_ROWS`
    hydraulics: np.ndarray
    #: entries :data:`~hydro_controller.law.SCALAR_NAMES`; entry 3 is the step of the next update [s]
    scalars: np.ndarray
    net1: NetworkArrays
    net2: NetworkArrays
