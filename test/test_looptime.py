"""Per-period instrumentation of the hot paths (hydro_ros.looptime): phases, heap growth, GC pauses."""

from __future__ import annotations

import gc
import time

from hydro_ros.looptime import GcPauses, PeriodProfile
from hydro_ros.runtime import freeze_heap


def test_period_profile_times_each_phase_and_the_total() -> None:
    profile = PeriodProfile("tick", ("step", "publish"))
    for _ in range(20):
        profile.begin()
        time.sleep(0.002)
        profile.lap("step")
        profile.lap("publish")
        profile.end()
    step, publish, total = profile.phases["step"], profile.phases["publish"], profile.total
    assert step.count == publish.count == total.count == 20
    assert step.percentile(50.0) >= 1900.0  # slept 2 ms (sleep never returns early)
    assert publish.percentile(50.0) < step.percentile(50.0)
    assert total.max >= step.max and total.percentile(50.0) >= step.percentile(50.0)
    values = profile.summary()
    assert values["tick_step_count"] == 20 and values["tick_total_p50_us"] >= 1900.0
    assert values["tick_kept_objects"] >= 0 and "tick_growing_periods" in values


def test_period_profile_sees_a_hot_path_that_keeps_objects() -> None:
    kept: list[object] = []
    profile = PeriodProfile("p", ("work",))
    for _ in range(50):
        profile.begin()
        kept.append([[] for _ in range(10)])  # 11 tracked objects (lists) kept per period
        profile.lap("work")
        profile.end()
    assert profile.kept_objects >= 400 and profile.growing_periods >= 40
    balanced = PeriodProfile("q", ("work",))
    for _ in range(50):
        balanced.begin()
        _ = [[] for _ in range(10)]  # made and freed within the period
        del _
        balanced.lap("work")
        balanced.end()
    assert balanced.kept_objects < profile.kept_objects / 5


def test_gc_pauses_counts_collections_by_generation() -> None:
    pauses = GcPauses.install()
    assert GcPauses.install() is pauses  # one per process: the in-process stack's nodes share it
    before = list(pauses.by_generation)
    count = pauses.pauses.count
    gc.collect(0)
    gc.collect()
    assert pauses.by_generation[0] >= before[0] + 1 and pauses.by_generation[2] >= before[2] + 1
    assert pauses.pauses.count >= count + 2 and pauses.pauses.max > 0.0
    values = pauses.summary()
    assert values["gc_collections_gen2"] == pauses.by_generation[2] and values["gc_pause_total_ms"] > 0.0


def test_freezing_the_heap_leaves_the_start_up_collections_out_of_the_pauses() -> None:
    """The collection before ``gc.freeze`` walks the whole start-up heap while no sample is due: it
    used to be the run's longest pause in every node's figures (15-90 ms)."""
    pauses = GcPauses.install()
    gc.collect()
    assert pauses.by_generation[2] >= 1  # the start-up's own collection was counted
    try:
        freeze_heap()
        assert pauses.by_generation == [0, 0, 0] and pauses.pauses.count == 0 and pauses.total_us == 0.0
        gc.collect(0)  # the loop's collections after it are counted
        assert pauses.by_generation[0] == 1 and pauses.pauses.count == 1
    finally:
        gc.unfreeze()


def test_overload_monitor_trips_above_the_late_share_and_clears_after_a_clean_window() -> None:
    from hydro_ros.looptime import OverloadMonitor

    m = OverloadMonitor(window=10, max_late_share=0.2, resume_late_share=0.1, auto_resume=True)
    assert [m.record(True) for _ in range(9)] == [None] * 9  # no decision before a full window
    assert m.record(False) is True and m.tripped and m.trips == 1  # 9 of 10 late
    events = [m.record(False) for _ in range(10)]
    assert events[-1] is False and not m.tripped and events[:-1] == [None] * 9  # a whole clean window after
    # exactly the limit is not above it; one more late period is
    for late in [True, True] + [False] * 8:
        assert m.record(late) is None
    assert m.late_in_window == 2 and not m.tripped
    assert m.record(True) is None and m.late_in_window == 2  # the oldest late one left the window
    assert m.record(False) is None and m.late_in_window == 1
    assert m.record(True) is None and m.late_in_window == 2
    assert m.record(True) is True and m.late_in_window == 3 and m.trips == 2


def test_overload_monitor_without_auto_resume_stays_tripped() -> None:
    from hydro_ros.looptime import OverloadMonitor

    m = OverloadMonitor(window=4, max_late_share=0.25, resume_late_share=0.0, auto_resume=False)
    for late in (True, True, False, False):
        m.record(late)
    assert m.tripped
    assert all(m.record(False) is None for _ in range(50)) and m.tripped and m.worst_share == 0.5


def test_histogram_percentiles_in_one_pass_equal_the_cumulative_sum() -> None:
    import numpy as np

    from hydro_ros.looptime import Histogram

    rng = np.random.default_rng(11)
    for n, scale in ((1, 10.0), (7, 3.0), (5000, 200.0), (3000, 1e6)):  # the last overflows into the last bin
        h = Histogram(resolution_us=1.0, bins=2050)  # not a whole number of blocks
        for v in rng.gamma(2.0, scale, n):
            h.add(float(v))
        cum = np.cumsum(h.counts)
        for q in (0.1, 50.0, 90.0, 99.0, 99.9, 100.0):
            rank = max(1, int(np.ceil(q / 100.0 * h.count)))
            expected = min((int(np.searchsorted(cum, rank)) + 1) * 1.0, h.max)
            assert h.percentile(q) == expected, (n, q)
        assert h.percentiles((0.1, 50.0, 99.9, 100.0)) == [h.percentile(q) for q in (0.1, 50.0, 99.9, 100.0)]
        assert h.percentiles((50.0, 99.0)) == [h.percentile(50.0), h.percentile(99.0)]
    assert np.isnan(Histogram().percentiles((50.0, 99.0))).all()


def test_overload_monitor_reset_clears_the_trip_and_the_window() -> None:
    from hydro_ros.looptime import OverloadMonitor

    m = OverloadMonitor(window=4, max_late_share=0.25, resume_late_share=0.0, auto_resume=False)
    for _ in range(4):
        m.record(True)
    assert m.tripped and m.trips == 1
    m.reset()
    assert not m.tripped and m.late_in_window == 0 and m.trips == 1 and m.late_share == 0.0
    assert [m.record(False) for _ in range(4)] == [None] * 4 and not m.tripped


def test_the_plant_default_overload_rule_spares_a_loaded_loop_and_trips_a_starved_one() -> None:
    """The plant's defaults (1 s window at 1 kHz, trip above 90 % late, resume at 50 %): a loop as late
    as this 2-core machine makes it beside two CPU hogs (30 % of periods late over a run, in bursts up to
    a second 82 % late) never trips; a starved one (97 % late) does, and resumes within a window of
    keeping up again."""
    import numpy as np

    from hydro_plant.plant_node import PLANT_NODE_SPECS
    from hydro_ros.looptime import OverloadMonitor

    spec = {s.name: s.default for s in PLANT_NODE_SPECS}
    window = round(spec["overload.window"] * 1000)

    def monitor() -> OverloadMonitor:
        return OverloadMonitor(window, spec["overload.max_late_share"], spec["overload.resume_late_share"], True)

    rng = np.random.default_rng(3)
    loaded = monitor()
    lateness = [rng.random() < 0.82 for _ in range(1000)] + [rng.random() < 0.3 for _ in range(30_000)]
    assert not any(loaded.record(late) for late in lateness) and loaded.trips == 0
    starved = monitor()
    events = [starved.record(rng.random() < 0.97) for _ in range(3000)]
    assert events.count(True) == 1 and starved.tripped
    events = [starved.record(rng.random() < 0.3) for _ in range(2 * window)]
    assert events.count(False) == 1 and not starved.tripped and starved.trips == 1
    # once the window is at most half late: within a window of keeping up, not at its first good period
    assert window // 3 < events.index(False) < window


def test_the_safety_supervisor_holds_a_lost_command_and_not_a_late_one() -> None:
    """ROS-free: with a 20 ms timeout a command 15 ms old is late, not lost (no hold); at 21 ms the arm
    is held once (counted once however many periods pass), the next command releases it; a
    deactivated arm's hold is not taken over by a timeout; an overload trip holds it and says so."""
    from hydro_ros.looptime import OverloadMonitor
    from hydro_ros.supervisor import SafetySupervisor

    class Arm:
        def __init__(self) -> None:
            self.calls: list[str] = []

        def hold(self) -> None:
            self.calls.append("hold")

        def release(self) -> None:
            self.calls.append("release")

    arm, lines, forgotten = Arm(), [], []
    ms = 1_000_000
    sup = SafetySupervisor(arm, 20 * ms, OverloadMonitor(10, 0.8, 0.5, True),  # type: ignore[arg-type]
                           lines.append, lines.append, lambda: forgotten.append(1))
    sup.command_arrived(0, obeyed=True)
    sup.pass_arrivals(None)
    for t in range(1, 21):
        sup.check_timeout(t * ms)
    assert sup.running and arm.calls == [] and sup.timeouts == 0
    for t in range(21, 30):
        sup.check_timeout(t * ms)
    assert sup.reason == "command_timeout" and sup.timeouts == 1 and sup.null_periods == 9 and arm.calls == ["hold"]
    assert forgotten == [1] and "safe hold (command_timeout)" in lines[-1]
    sup.command_arrived(30 * ms, obeyed=True)
    sup.release()
    sup.pass_arrivals(None)
    sup.end_wake()
    assert sup.running and arm.calls[-1] == "release" and not sup.timed_out
    sup.enter("inactive", "deactivated")
    for t in range(60, 80):
        sup.check_timeout(t * ms)
    assert sup.reason == "inactive" and sup.timeouts == 1  # the hold of a deactivate is not a timeout
    sup.release()
    assert sup.watch_load(True, 9) is True and sup.reason == "overload" and sup.holds["overload"] == 1
