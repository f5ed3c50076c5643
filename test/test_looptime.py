"""Per-period instrumentation of the hot paths (hydro_ros.looptime): phases, heap growth, GC pauses."""

from __future__ import annotations

import gc
import time

from hydro_ros.looptime import GcPauses, IdleCollector, PeriodProfile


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


def test_idle_collector_moves_collections_out_of_the_profiled_periods() -> None:
    GcPauses.install()
    threshold = gc.get_threshold()
    gc.set_threshold(100, 10, 10)
    try:
        for hold, inside in ((False, True), (True, False)):
            if hold:
                IdleCollector.hold()
            profile = PeriodProfile("p", ("work",))
            garbage: list[object] = []
            try:
                for _ in range(200):
                    profile.begin()
                    garbage.append([[] for _ in range(20)])  # crosses generation 0's threshold every few periods
                    if len(garbage) > 20:
                        garbage.pop(0)
                    profile.lap("work")
                    profile.end()
                    IdleCollector.collect_if_due()  # the idle point, outside the period
                assert (profile.collected_in > 0) == inside, (hold, profile.collected_in)
            finally:
                if hold:
                    before = IdleCollector.collections
                    IdleCollector.release()
                    assert before > 0 and gc.isenabled()
    finally:
        gc.set_threshold(*threshold)
