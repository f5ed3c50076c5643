"""Where a realtime period's time goes: per-phase timing, garbage-collector pauses, heap growth.

Cheap enough to stay on in every run (a ``perf_counter_ns`` call and a histogram bin per phase,
a ``gc.get_count`` per period; ``benchmarks/bench_ros.py`` prints the cost per period): the plant
and the controller report the :meth:`PeriodProfile.summary` of their hot path in ``/diagnostics``
(so ``hydro-stack`` keeps it in ``run.json``) and the benchmark prints the breakdown.

- :class:`Histogram`: fixed bins of durations [us], constant cost per sample (no ROS here: the
  nodes re-export it from :mod:`hydro_ros.node`).
- :class:`PeriodProfile`: one :class:`Histogram` per named phase of a period
  [us], filled by :meth:`PeriodProfile.lap` between :meth:`PeriodProfile.begin` and
  :meth:`PeriodProfile.end`, and the container objects a period leaves behind (the collector's
  young-generation count, ``gc.get_count()[0]``: allocations minus deallocations of tracked
  objects; what a hot path keeps is what brings the next collection closer). ``sys.getallocatedblocks``
  would count every block but walks the allocator's arenas: 16 us per call with the nodes' heap.
- :class:`GcPauses`: every collection of the process (``gc.callbacks``): its duration [us] by
  generation. A pause falls on whatever callback runs when a generation's threshold is crossed.
- :func:`set_timer_slack`: the kernel's timer slack of the calling thread (Linux lets a timed wait
  end up to 50 us late by default, to batch wake-ups; the loop's timed waits want none).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import math
import sys
import time
from typing import Any

_perf_ns = time.perf_counter_ns
_gc_count = gc.get_count


#: bins per block of :class:`Histogram`'s second-level counts
BLOCK = 100


class Histogram:
    """Fixed-bin histogram of durations in microseconds: constant memory and cost per sample.

    Percentiles are exact to ``resolution_us`` (the bin width) for values below
    ``resolution_us * bins``; larger values land in the last bin (``max`` stays exact). The bins
    are a Python list: :meth:`add` is on the nodes' hot paths, and indexing a list costs a fifth
    of a NumPy array's. A second list counts the samples per block of :data:`BLOCK` bins, so a
    percentile walks the blocks and then one block's bins, not every bin up to its rank.
    """

    def __init__(self, resolution_us: float = 5.0, bins: int = 20000) -> None:
        self.resolution_us = resolution_us
        self._per_us = 1.0 / resolution_us
        self.counts = [0] * bins
        self.blocks = [0] * -(-bins // BLOCK)
        self._last = bins - 1
        self.count = 0
        self.max = float("nan")
        self._sum = 0.0

    def add(self, value_us: float) -> None:
        i = int(value_us * self._per_us) if value_us > 0.0 else 0
        if i > self._last:
            i = self._last
        self.counts[i] += 1
        self.blocks[i // BLOCK] += 1
        self.count += 1
        self._sum += value_us
        if not value_us <= self.max:  # also the first sample (max is NaN)
            self.max = value_us

    @property
    def mean(self) -> float:
        return self._sum / self.count if self.count else float("nan")

    def percentile(self, q: float) -> float:
        """The upper edge of the bin holding the ``q``-th percentile [us] (NaN when empty)."""
        return self.percentiles((q,))[0]

    def percentiles(self, qs: tuple[float, ...]) -> list[float]:
        """:meth:`percentile` of each of ``qs`` (ascending), in one pass over the blocks.

        In plain Python, walking the blocks and descending only into a block that holds a rank
        asked for: the nodes compute these on their own loop thread for ``/diagnostics``. Turning
        the 20000-bin list into an array for ``np.cumsum`` cost 0.5 ms per percentile, and a walk
        over the bins up to a far rank as much; a node's status of about ten histograms stalled its
        loop by 3 ms on a quiet machine, three periods of its loop.
        """
        if self.count == 0:
            return [float("nan")] * len(qs)
        ranks = [max(1, math.ceil(q / 100.0 * self.count)) for q in qs]
        out: list[float] = []
        counts = self.counts
        acc = 0
        j = 0
        for b, in_block in enumerate(self.blocks):
            if not in_block:
                continue
            if acc + in_block < ranks[j]:
                acc += in_block
                continue
            for i in range(b * BLOCK, min((b + 1) * BLOCK, len(counts))):
                c = counts[i]
                if not c:
                    continue
                acc += c
                while j < len(ranks) and acc >= ranks[j]:
                    out.append(min((i + 1) * self.resolution_us, self.max))
                    j += 1
                if j == len(ranks):
                    return out
        return out

    def share_below(self, limit_us: float) -> float:
        """Share of the samples below ``limit_us`` (to the bin width)."""
        if self.count == 0:
            return float("nan")
        i = int(limit_us / self.resolution_us)
        return float(sum(self.counts[:i])) / self.count

    def summary(self, prefix: str) -> dict[str, float]:
        """``{prefix_p50_us, prefix_p99_us, prefix_max_us, prefix_count}`` for diagnostics."""
        p50, p99 = self.percentiles((50.0, 99.0))
        return {f"{prefix}_p50_us": p50, f"{prefix}_p99_us": p99, f"{prefix}_max_us": self.max,
                f"{prefix}_count": self.count}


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
        self.collected_in = 0  # periods with a garbage collection inside (GcPauses installed)
        self._c0 = 0
        self._t0 = 0
        self._t = 0
        self._b0 = 0

    def begin(self) -> None:
        """Start a period."""
        self._b0 = _gc_count()[0]
        self._c0 = GcPauses.collections
        self._t0 = self._t = _perf_ns()

    def lap(self, phase: str) -> None:
        """End ``phase`` (it began at the last ``begin`` or ``lap``)."""
        t = _perf_ns()
        self.phases[phase].add((t - self._t) * 1e-3)
        self._t = t

    def end(self) -> None:
        """End the period: its total and the tracked objects it left behind."""
        self.total.add((self._t - self._t0) * 1e-3)
        if GcPauses.collections != self._c0:
            self.collected_in += 1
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
        values[f"{self.prefix}_with_gc"] = self.collected_in
        values[f"{self.prefix}_growing_periods"] = self.growing_periods
        return values


class GcPauses:
    """Durations of the process's garbage collections, by generation, from ``gc.callbacks``.

    ``install()`` once per process (the in-process stack shares one between its nodes);
    :meth:`summary` gives ``gc_collections_gen{0,1,2}``, ``gc_pause_p99_us``, ``gc_pause_max_us``,
    ``gc_pause_total_ms``.
    """

    _installed: GcPauses | None = None
    #: collections seen since the monitor was installed (class-wide: :class:`PeriodProfile` reads it)
    collections = 0

    def __init__(self) -> None:
        self._clear()
        self._start = 0

    def _clear(self) -> None:
        self.pauses = Histogram(resolution_us=1.0, bins=100000)
        self.by_generation = [0, 0, 0]
        self.total_us = 0.0

    @classmethod
    def install(cls) -> GcPauses:
        """The process's monitor (created and registered at the first call)."""
        if cls._installed is None:
            cls._installed = cls()
            gc.callbacks.append(cls._installed._on_gc)
        return cls._installed

    @classmethod
    def restart(cls) -> None:
        """Forget the collections so far (the process's start-up, before its heap was frozen), so that
        the figures are the loop's: the collection that precedes ``gc.freeze`` walks the whole start-up
        heap (15-90 ms measured) while no sample is due."""
        if cls._installed is not None:
            cls._installed._clear()

    def _on_gc(self, phase: str, info: dict[str, int]) -> None:
        if phase == "start":
            self._start = _perf_ns()
            return
        pause = (_perf_ns() - self._start) * 1e-3
        GcPauses.collections += 1
        self.pauses.add(pause)
        self.total_us += pause
        self.by_generation[info.get("generation", 0)] += 1

    def summary(self) -> dict[str, Any]:
        """Collections by generation and the pause distribution."""
        values: dict[str, Any] = {f"gc_collections_gen{g}": n for g, n in enumerate(self.by_generation)}
        values.update(self.pauses.summary("gc_pause"))
        values["gc_pause_total_ms"] = self.total_us * 1e-3
        return values


#: ``prctl`` option of Linux: the calling thread's timer slack [ns] (``<linux/prctl.h>``).
_PR_SET_TIMERSLACK = 29
_PR_GET_TIMERSLACK = 30


def set_timer_slack(slack_ns: int) -> int | None:
    """Set the calling thread's timer slack to ``slack_ns`` [ns] (Linux ``prctl``; unprivileged).

    Threads started afterwards inherit it (the middleware's threads are started when the node's
    context is). Returns the slack now in force [ns], or ``None`` where the call is not available
    (not Linux): the loop then runs with the system's default.
    """
    if not sys.platform.startswith("linux") or slack_ns < 1:
        return None
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        if libc.prctl(_PR_SET_TIMERSLACK, ctypes.c_ulong(slack_ns), 0, 0, 0) != 0:
            return None
        return int(libc.prctl(_PR_GET_TIMERSLACK, 0, 0, 0, 0))
    except (OSError, AttributeError):
        return None


class OverloadMonitor:
    """The share of late periods over a sliding window, and the overload trip decided on it.

    ``window`` periods (the plant: ``overload.window`` seconds of them) are kept as one flag each;
    :meth:`record` adds the periods that just ended. The monitor trips when more than
    ``max_late_share`` of a full window was late, and (with ``auto_resume``) clears once a whole
    window has passed since the trip with at most ``resume_late_share`` of it late: a loop that
    cannot keep up must stop the machine, one that keeps up again may resume it.
    """

    def __init__(self, window: int, max_late_share: float, resume_late_share: float, auto_resume: bool) -> None:
        if window < 1:
            raise ValueError("the overload window needs at least one period")
        self.window = window
        self.max_late = max_late_share * window
        self.resume_late = resume_late_share * window
        self.auto_resume = auto_resume
        self.trips = 0
        self._since_trip = 0
        self.worst_share = 0.0
        self.recorded = 0  # periods recorded since construction
        self.worst_at = 0  # the period the worst full window ended at (its ``recorded`` count)
        self.reset()

    def reset(self) -> None:
        """Clear the trip and forget the window (the counts of trips and the worst share stay)."""
        self._flags = bytearray(self.window)
        self._i = self._filled = self.late_in_window = 0
        self.tripped = False

    @property
    def late_share(self) -> float:
        """Late periods over the periods of the window seen so far (0 before any)."""
        return self.late_in_window / self._filled if self._filled else 0.0

    def record(self, late: bool) -> bool | None:
        """One period ended, late or not. Returns True when this period trips the monitor, False when
        it clears it, None when nothing changes."""
        flags, i = self._flags, self._i
        self.recorded += 1
        self.late_in_window += int(late) - flags[i]
        flags[i] = 1 if late else 0
        self._i = (i + 1) % self.window
        if self._filled < self.window:
            self._filled += 1
            if self._filled < self.window:
                return None
        share = self.late_in_window / self.window
        if share > self.worst_share:
            self.worst_share, self.worst_at = share, self.recorded
        if not self.tripped:
            if self.late_in_window > self.max_late:
                self.tripped = True
                self.trips += 1
                self._since_trip = 0
                return True
            return None
        self._since_trip += 1
        if self.auto_resume and self._since_trip >= self.window and self.late_in_window <= self.resume_late:
            self.tripped = False
            return False
        return None
