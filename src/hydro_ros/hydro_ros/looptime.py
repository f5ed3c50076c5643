"""Where a realtime period's time goes: per-phase timing, garbage-collector pauses, heap growth.

Cheap enough to stay on in every run (a ``perf_counter_ns`` call and a histogram bin per phase,
a ``gc.get_count`` per period; ``benchmarks/bench_ros.py`` prints the cost per period): the plant
and the controller report the :meth:`PeriodProfile.summary` of their hot path in ``/diagnostics``
(so ``hydro-stack`` keeps it in ``run.json``) and the benchmark prints the breakdown.

- :class:`PeriodProfile`: one :class:`~hydro_ros.node.Histogram` per named phase of a period
  [us], filled by :meth:`PeriodProfile.lap` between :meth:`PeriodProfile.begin` and
  :meth:`PeriodProfile.end`, and the container objects a period leaves behind (the collector's
  young-generation count, ``gc.get_count()[0]``: allocations minus deallocations of tracked
  objects; what a hot path keeps is what brings the next collection closer). ``sys.getallocatedblocks``
  would count every block but walks the allocator's arenas: 16 us per call with the nodes' heap.
- :class:`GcPauses`: every collection of the process (``gc.callbacks``): its duration [us] by
  generation. A pause falls on whatever callback runs when a generation's threshold is crossed.
"""

from __future__ import annotations

import gc
import time
from typing import Any

from hydro_ros.node import Histogram

_perf_ns = time.perf_counter_ns
_gc_count = gc.get_count


class PeriodProfile:
    """Phase durations of one hot path (``begin``, then one ``lap(phase)`` per phase) [us]."""

    def __init__(self, prefix: str, phases: tuple[str, ...], resolution_us: float = 1.0) -> None:
        self.prefix = prefix
        self.phases = {name: Histogram(resolution_us=resolution_us, bins=20000) for name in phases}
        self.total = Histogram(resolution_us=resolution_us, bins=20000)
        # tracked objects the periods left behind (a later period may free them; a collection within a
        # period resets the count, and that period counts as none)
        self.kept_objects = 0
        self.growing_periods = 0  # periods that ended with more tracked objects than they began with
        self._t0 = 0
        self._t = 0
        self._b0 = 0

    def begin(self) -> None:
        """Start a period."""
        self._b0 = _gc_count()[0]
        self._t0 = self._t = _perf_ns()

    def lap(self, phase: str) -> None:
        """End ``phase`` (it began at the last ``begin`` or ``lap``)."""
        t = _perf_ns()
        self.phases[phase].add((t - self._t) * 1e-3)
        self._t = t

    def end(self) -> None:
        """End the period: its total and the tracked objects it left behind."""
        self.total.add((self._t - self._t0) * 1e-3)
        grown = _gc_count()[0] - self._b0
        if grown > 0:
            self.kept_objects += grown
            self.growing_periods += 1

    def summary(self) -> dict[str, Any]:
        """``{prefix}_{phase}_p50_us``... for each phase and the total, and the kept objects."""
        values: dict[str, Any] = {}
        for name, hist in self.phases.items():
            values.update(hist.summary(f"{self.prefix}_{name}"))
        values.update(self.total.summary(f"{self.prefix}_total"))
        values[f"{self.prefix}_kept_objects"] = self.kept_objects
        values[f"{self.prefix}_growing_periods"] = self.growing_periods
        return values


class GcPauses:
    """Durations of the process's garbage collections, by generation, from ``gc.callbacks``.

    ``install()`` once per process (the in-process stack shares one between its nodes);
    :meth:`summary` gives ``gc_collections_gen{0,1,2}``, ``gc_pause_p99_us``, ``gc_pause_max_us``,
    ``gc_pause_total_ms``.
    """

    _installed: GcPauses | None = None

    def __init__(self) -> None:
        self.pauses = Histogram(resolution_us=1.0, bins=100000)
        self.by_generation = [0, 0, 0]
        self.total_us = 0.0
        self._start = 0

    @classmethod
    def install(cls) -> GcPauses:
        """The process's monitor (created and registered at the first call)."""
        if cls._installed is None:
            cls._installed = cls()
            gc.callbacks.append(cls._installed._on_gc)
        return cls._installed

    def _on_gc(self, phase: str, info: dict[str, int]) -> None:
        if phase == "start":
            self._start = _perf_ns()
            return
        pause = (_perf_ns() - self._start) * 1e-3
        self.pauses.add(pause)
        self.total_us += pause
        self.by_generation[info.get("generation", 0)] += 1

    def summary(self) -> dict[str, Any]:
        """Collections by generation and the pause distribution."""
        values: dict[str, Any] = {f"gc_collections_gen{g}": n for g, n in enumerate(self.by_generation)}
        values.update(self.pauses.summary("gc_pause"))
        values["gc_pause_total_ms"] = self.total_us * 1e-3
        return values
