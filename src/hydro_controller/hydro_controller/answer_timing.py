"""Timing of the controller node's answers (histograms, the age a delay-measuring law reads), its warm-up; ROS-free."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING, Any

import numpy as np

from hydro_common.signals import Measurement, ValveState
from hydro_controller.base import Controller
from hydro_controller.transport import UntoldTransport
from hydro_model.trajectories import ReferenceSample
from hydro_ros.looptime import GcPauses, Histogram, PeriodProfile

if TYPE_CHECKING:
    from hydro_controller.run_follow import PlantHold

#: The phases of an answering callback: decode and pairing, the law's update, the command, the signals.
PHASES = ("take", "update", "publish", "signals")


class AnswerTiming:
    """Histograms of the answers [us] and the age fed to a law that measures its delay.

    ``compute``: the law's update. With the wall clock also ``input_age`` (sample stamp -> its set
    complete here), ``latency`` (sample stamp -> command published) and ``arrival`` per topic (sample
    stamp -> its message's callback: publish, middleware, wake-up). ``profile`` splits an answering
    callback into :data:`PHASES`. A law that measures its delay (``timing.delay_source`` measured,
    built for the wall clock) gets each sample's age when its command goes out: its age now plus
    the smoothed time of the update and the publish, plus what the plant's reports show its commands
    take beyond that to act (``transport``, :class:`~hydro_controller.transport.UntoldTransport`),
    bounded by ``max_age`` (beyond it is a clock off, not a delay). ``period`` is the control period [s];
    ``nominal_delay`` [s] (``timing.actuation_delay``) is what the law adds to every age itself, so only
    the transport beyond it is added.
    """

    def __init__(self, wall_time: bool, topics: Iterable[str], law: Controller, max_age: float,
                 period: float, nominal_delay: float = 0.0) -> None:
        self.wall_time = wall_time
        self.topics = tuple(topics)
        self.set_age: Callable[[float], None] | None = law.set_sample_age if law.takes_sample_age else None
        self.transport = UntoldTransport(period) if wall_time and self.set_age is not None else None
        self.max_age = max_age
        self.nominal_delay = nominal_delay
        self.answer_s = 0.0  # the law's update and the publish [s], smoothed: the rest of the sample's age
        self._acting_reported: int | None = None  # the stamp of the last valve_states told to the transport
        self.gc_pauses = GcPauses.install()
        self.reset()

    def reset(self) -> None:
        """Empty histograms (the smoothed answer time and the collector's pauses kept)."""
        self.compute = Histogram(resolution_us=1.0)
        self.latency = Histogram()
        self.input_age = Histogram()
        self.untold = Histogram()  # the transport added to the ages the law was told [us]
        self.arrival = {topic: Histogram() for topic in self.topics}
        self.profile = PeriodProfile("answer", PHASES)
        self._cpu_start: int | None = None  # process CPU time at the first update
        if self.transport is not None:
            self.transport.reset()
            self.transport.reports = self.transport.matched = 0

    def feed_age(self, stamp: int) -> None:
        """Give the law the age its command for sample ``stamp`` will have when it goes out."""
        if self.set_age is not None:
            extra = 0.0
            if self.transport is not None:
                extra = max(self.transport.extra_s(stamp) - self.nominal_delay, 0.0)
                self.untold.add(extra * 1e6)
            self.set_age(min(max((time.time_ns() - stamp) * 1e-9 + self.answer_s + extra, 0.0), self.max_age))

    def report_acting(self, stamp: int, valves: ValveState | None, hold: PlantHold) -> None:
        """Tell the transport estimate the command the plant reports acting: at sample ``stamp``
        (``valves``, with ``valve_states.use``), else at the newest ``valve_states`` not told yet."""
        transport = self.transport
        if transport is None:
            return
        if valves is not None:
            transport.report(stamp, valves.applied, valves.locked)
            return
        if hold.newest_stamp is not None and hold.newest_stamp != self._acting_reported:
            self._acting_reported = hold.newest_stamp
            newest = hold.newest()
            if newest is not None:
                transport.report(*newest)

    def forget_transport(self, hold: PlantHold) -> None:
        """A hold, a re-activation or a new run: what the reports said of the commands before no longer
        holds (the newest report noted is of then, and stays untold)."""
        if self.transport is not None:
            self.transport.reset()
        self._acting_reported = hold.newest_stamp

    def published(self, stamp: int, started: float, command: np.ndarray) -> None:
        """Wall clock: ``command``, for ``stamp``, went out; ``started`` the ``perf_counter`` before the update."""
        if self.wall_time:
            now = time.time_ns()
            self.latency.add((now - stamp) * 1e-3)
            self.answer_s += 0.1 * (time.perf_counter() - started - self.answer_s)
            if self.transport is not None:
                self.transport.sent(now, command)

    def updated(self, compute_s: float) -> None:
        """One update answered, taking ``compute_s`` seconds."""
        if self._cpu_start is None:
            self._cpu_start = time.process_time_ns()
        self.compute.add(compute_s * 1e6)

    def cpu_per_update_us(self, updates: int) -> float:
        """Process CPU time per update after the first [us] (every thread of the process); NaN before two."""
        if self._cpu_start is None or updates <= 1:
            return float("nan")
        return (time.process_time_ns() - self._cpu_start) * 1e-3 / (updates - 1)

    def summary(self) -> dict[str, Any]:
        """The wall-clock histograms' summaries, then the profile's and the collector's."""
        values: dict[str, Any] = {}
        if self.wall_time:
            values.update(self.latency.summary("latency"))
            values.update(self.input_age.summary("input_age"))
            if self.transport is not None:
                values.update(self.untold.summary("untold_transport"))
                values["untold_reports"], values["untold_matched"] = self.transport.reports, self.transport.matched
            for topic, hist in self.arrival.items():
                values.update(hist.summary(f"arrival_{topic}"))
        values.update(self.profile.summary())
        values.update(self.gc_pauses.summary())
        return values


def warm_up(law: Controller, n: int, mid_pressure: float, debug: Callable[[str], None]) -> None:
    """Updates on a resting state, a bumpless start and the delay prediction among them, then
    ``reset()``: compiles and caches what the first samples and the first rejoin run (a cold
    bumpless start takes about 4 ms, 0.2 ms warm: four periods late on a restarted controller's first
    answer). A failing update is only reported to ``debug``."""
    zero = np.zeros(n)
    mid = np.full(n, mid_pressure)
    state, rest = Measurement(zero, zero, zero, mid, mid), ReferenceSample(zero, zero, zero, zero)
    compiled = law.compiled_updates
    with np.errstate(all="ignore"):
        try:
            law.compiled_updates = False  # the reference path first: a stall or a gain change takes it mid-run
            law.update(0.0, state, rest)
            law.compiled_updates = compiled
            law.start_bumpless(0.001, state, rest, None, zero)
            for k in (1, 2):
                if law.takes_sample_age:
                    law.set_sample_age(0.001)
                law.update(0.001 * k, state, rest)
        except Exception as exc:
            debug(f"warm-up update failed: {exc}")
        finally:
            law.compiled_updates = compiled
    law.reset()
