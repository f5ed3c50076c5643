"""When each valve command acts: the plant's actuation delay and its queue of commands in flight.

A command acts from an instant given as (control period index, offset within that period [s]).
``hydro-sim`` and lockstep hand the plant the command computed from the sample at ``t_k``: it acts
from ``t_k + actuation.delay``. In realtime the plant node hands it over at its measured arrival
time within the period, and the delay adds to that. Commands that act in a later period wait
here; delays longer than a period therefore queue, several commands deep.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field

import numpy as np

#: Offsets closer than this fraction of a period (or of an RK4 substep) to a grid point are on it:
#: the float round-off of ``delay - m * period`` must not create a sliver of an integration step.
SNAP = 1e-9


@dataclass(order=True)
class Switch:
    """One command in flight: ``u`` acts from ``offset`` [s] into control period ``period``."""

    period: int
    offset: float
    seq: int
    u: np.ndarray = field(compare=False)


class CommandSchedule:
    """The commands in flight and the one acting now, for a plant of ``n`` valves.

    ``period`` [s] is the control period and ``delay`` [s] the actuation delay. Commands that act
    at the same instant apply in the order they were scheduled (the last one wins).
    """

    def __init__(self, n: int, period: float, delay: float) -> None:
        self.n = n
        self.period = period
        self.delay = delay
        self.reset()

    def reset(self) -> None:
        """Valves at null and nothing in flight."""
        self.acting = np.zeros(self.n)
        self._pending: list[Switch] = []
        self._seq = 0

    def snapshot(self) -> tuple[np.ndarray, list[Switch], int]:
        """What :meth:`restore` needs to put the queue back as it is now."""
        return self.acting, list(self._pending), self._seq

    def restore(self, saved: tuple[np.ndarray, list[Switch], int]) -> None:
        """The queue as it was at :meth:`snapshot` (its commands are never changed in place)."""
        self.acting, pending, self._seq = saved
        self._pending = list(pending)

    @property
    def in_flight(self) -> int:
        """Number of commands scheduled that have not acted yet."""
        return len(self._pending)

    def normalise(self, period: int, offset: float) -> tuple[int, float]:
        """``(period, offset)`` with the offset [s] brought into ``[0, period length)``."""
        T = self.period
        m = math.floor(offset / T)
        f = offset - m * T
        if f < 0.0:
            m, f = m - 1, f + T
        if f >= T * (1.0 - SNAP):
            m, f = m + 1, 0.0
        elif f <= T * SNAP:
            f = 0.0
        return period + m, f

    def push(self, u: np.ndarray, period: int, offset: float = 0.0) -> None:
        """Schedule ``u``, issued ``offset`` [s] into control period ``period``; it acts ``delay`` later."""
        p, f = self.normalise(period, offset + self.delay)
        bisect.insort(self._pending, Switch(p, f, self._seq, np.array(u, dtype=float)))
        self._seq += 1

    def replace(self, u: np.ndarray) -> None:
        """Drop every command in flight and act with ``u`` from now on (a safety override)."""
        self._pending.clear()
        self.acting = np.array(u, dtype=float)

    def take(self, period: int) -> tuple[np.ndarray, list[tuple[float, np.ndarray]]]:
        """What acts during control period ``period``, removed from the queue.

        Returns the command acting at the period's start and the switches inside it, as
        ``(offset [s] in (0, period length), command)`` in time order. Commands due before the
        period (late ones included) act from its start.
        """
        pending = self._pending
        while pending and (pending[0].period < period or (pending[0].period == period and pending[0].offset == 0.0)):
            self.acting = pending.pop(0).u
        start = self.acting
        inside: list[tuple[float, np.ndarray]] = []
        while pending and pending[0].period == period:
            s = pending.pop(0)
            inside.append((s.offset, s.u))
            self.acting = s.u
        return start, inside


def split_switches(switches: list[tuple[float, np.ndarray]], h: float, substeps: int
                   ) -> tuple[dict[int, np.ndarray], dict[int, list[tuple[float, np.ndarray]]]]:
    """Where each switch of a period (:meth:`CommandSchedule.take`) falls among its ``substeps`` RK4
    substeps of ``h`` [s]: on a substep's start (it acts from that substep on, within ``SNAP``), or
    inside one (it splits the substep at that offset [s] into the substep).

    Returns ``(on_grid, inside)``: substep index -> command, and substep index -> its ``(offset,
    command)`` splits in time order.
    """
    on_grid: dict[int, np.ndarray] = {}
    inside: dict[int, list[tuple[float, np.ndarray]]] = {}
    for offset, u_new in switches:
        i = min(int(offset // h), substeps - 1)
        r = offset - i * h
        if r <= SNAP * h:
            on_grid[i] = u_new
        elif r >= (1.0 - SNAP) * h:
            on_grid[i + 1] = u_new  # i + 1 < substeps: offsets near the period's end act from the next
        else:
            inside.setdefault(i, []).append((r, u_new))
    return on_grid, inside
