"""The controller's estimate of the transport its law is not told of, from the plant's reports (ROS-free).

The loop with the plant is in test_robustness.py (``unseen_transport_max``).
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from minimal_law import minimal_law

from hydro_controller.answer_timing import AnswerTiming
from hydro_controller.transport import UntoldTransport

DT_NS = 1_000_000  # 1 kHz
FREE = np.zeros(3)


def command(k: int) -> np.ndarray:
    """A different command for every sample, as a law's are."""
    return np.array([0.1, -0.2, 0.3]) * np.sin(0.01 * k) + 1e-3 * k


def run(transport: UntoldTransport, delays_ns: list[int | None], departure_ns: int = 1_100_000,
        origin_ns: int = 0) -> list[float]:
    """Commands for samples 0.. (stamped ``origin_ns + k`` periods) leave ``departure_ns`` after their
    sample and act ``delays_ns[k]`` after that (in order; None: sample k is not answered, as a missed
    tick's); the plant reports the command acting at every sample. Returns the estimate after each
    report."""
    acts: list[tuple[int, np.ndarray]] = []
    last = -1
    told = []
    for k, delay in enumerate(delays_ns):
        stamp = origin_ns + k * DT_NS
        acting = [u for t, u in acts if t <= stamp]
        if acting:
            transport.report(stamp, acting[-1], FREE)
        told.append(transport.extra_s(stamp))
        if delay is None:
            continue
        departed = stamp + departure_ns
        last = max(departed + delay, last + 1)  # in the order sent
        acts.append((last, command(k)))
        transport.sent(departed, command(k))
    return told


def test_no_delay_beyond_the_departure_is_told_nothing() -> None:
    told = run(UntoldTransport(1e-3), [30_000] * 200)
    assert max(told) == 0.0


@pytest.mark.parametrize("delay_ms", [1.5, 3.0])
def test_a_delay_that_lasts_is_told_within_half_a_period(delay_ms: float) -> None:
    told = run(UntoldTransport(1e-3), [round(delay_ms * 1e6)] * 200)
    settled = np.array(told[20:])
    assert np.all(np.abs(settled - delay_ms * 1e-3) <= 0.5e-3 + 1e-9), settled
    assert told.index(next(x for x in told if x > 0)) <= 8  # within a few periods of the first command


def late_alone(delays: list[int | None], k: int) -> None:
    """Command ``k`` 1.5 ms late, and sample ``k + 1`` not answered: the plant shows ``k`` acting alone,
    one report after it was due (a bound of 0.9 ms)."""
    delays[k], delays[k + 1] = 1_500_000, None


def test_a_single_late_command_is_not_told_and_two_in_a_row_are() -> None:
    delays: list[int | None] = [30_000] * 200
    late_alone(delays, 100)
    transport = UntoldTransport(1e-3)
    assert max(run(transport, delays)) == 0.0 and transport.matched > 150
    late_alone(delays, 102)  # the next command late as well: a delay that lasts
    told = run(UntoldTransport(1e-3), delays)
    assert max(told[:104]) == 0.0
    assert told[105] == pytest.approx(0.9e-3 + 0.5e-3), told[100:110]  # the bound plus half a period
    assert max(told[110:]) == 0.0  # on time again: two bounds of 0 tell nothing


def test_held_joints_are_not_compared_and_a_full_hold_forgets_the_commands() -> None:
    transport = UntoldTransport(1e-3)
    transport.sent(0, np.array([0.2, 0.3, 0.4]))
    transport.report(DT_NS, np.array([0.2, 0.0, 0.4]), np.array([0.0, 1.0, 0.0]))  # joint 2 held at null
    assert transport.matched == 1
    transport.sent(DT_NS + 100, np.array([0.5, 0.5, 0.5]))
    transport.report(2 * DT_NS, np.zeros(3), np.ones(3))  # every joint held
    assert transport.matched == 1 and transport.extra_s(2 * DT_NS) == 0.0
    transport.report(3 * DT_NS, np.array([0.5, 0.5, 0.5]), FREE)  # the cleared command bounds nothing
    assert transport.matched == 1


def test_an_older_report_is_ignored_and_a_lost_command_bounds_nothing() -> None:
    transport = UntoldTransport(1e-3)
    transport.report(5 * DT_NS, np.zeros(3), FREE)
    transport.report(4 * DT_NS, np.zeros(3), FREE)
    assert transport.reports == 1
    transport.sent(5 * DT_NS + 100, np.ones(3) * 0.1)
    for k in range(6, 30):  # not acting for 24 periods: lost, dropped after 20
        transport.report(k * DT_NS, np.zeros(3), FREE)
    transport.report(30 * DT_NS, np.ones(3) * 0.1, FREE)  # acting at last: not matched, bounds nothing
    assert transport.extra_s(30 * DT_NS) == 0.0 and transport.matched == 0


def test_reports_that_stopped_or_went_back_tell_nothing() -> None:
    transport = UntoldTransport(1e-3)
    told = run(transport, [1_500_000] * 50)
    assert told[-1] > 1e-3
    assert transport.extra_s(49 * DT_NS + 21 * DT_NS) == 0.0  # no report for over 20 periods
    taken = transport.reports
    transport.report(10 * DT_NS, np.zeros(3), FREE)  # 39 periods back: another timeline, taken afresh
    assert transport.reports == taken + 1 and transport.extra_s(10 * DT_NS) == 0.0
    transport.report(9 * DT_NS, np.zeros(3), FREE)  # a period back from that: an old report, not taken
    assert transport.reports == taken + 1


def test_equal_commands_give_no_bound_and_a_float32_report_matches() -> None:
    transport = UntoldTransport(1e-3)
    transport.report(0, np.zeros(3), FREE)
    same = np.array([1.0, -1.0, 1.0])  # saturated twice: which of the two acts is not known
    transport.sent(100, same)
    transport.sent(DT_NS + 100, same)
    transport.report(2 * DT_NS, same, FREE)
    assert transport.matched == 1 and not transport._bounds
    transport.sent(2 * DT_NS + 100, np.array([0.3, 0.1, -0.7]))
    transport.report(3 * DT_NS, np.array([0.3, 0.1, -0.7], dtype=np.float32), FREE)
    assert transport.matched == 2 and list(transport._bounds) == [(0.0, 1e-3)]


def test_a_nominal_delay_the_law_adds_itself_is_not_told_twice() -> None:
    law = minimal_law()
    law.takes_sample_age = True
    ages: list[float] = []
    law.set_sample_age = ages.append  # type: ignore[method-assign]
    timing = AnswerTiming(True, (), law, 0.01, 1e-3, nominal_delay=1.5e-3)
    assert timing.transport is not None
    origin = time.time_ns() - 50 * DT_NS
    run(timing.transport, [1_500_000] * 50, origin_ns=origin)
    now = origin + 50 * DT_NS
    assert timing.transport.extra_s(now) > 1e-3  # the plant's 1.5 ms, seen
    timing.feed_age(now)
    elapsed = (time.time_ns() - now) * 1e-9  # the sample's age itself
    assert ages[-1] < elapsed + 0.5e-3  # the law adds its 1.5 ms itself: told twice it would be 1.5 ms more
    timing.reset()
    assert timing.transport.extra_s(now) == 0.0 and timing.transport.reports == 0


def test_the_law_is_told_the_transport_with_its_age() -> None:
    law = minimal_law()
    law.takes_sample_age = True
    ages: list[float] = []
    law.set_sample_age = ages.append  # type: ignore[method-assign]
    timing = AnswerTiming(True, (), law, 0.01, 1e-3)
    assert timing.transport is not None
    assert AnswerTiming(False, (), law, 0.01, 1e-3).transport is None  # lockstep: the nominal delay, as before
    origin = time.time_ns() - 50 * DT_NS
    run(timing.transport, [2_000_000] * 50, origin_ns=origin)
    now = origin + 50 * DT_NS
    extra = timing.transport.extra_s(now)
    assert extra > 1e-3
    timing.feed_age(now)
    assert extra <= ages[-1] <= extra + 0.005
    assert int(timing.summary()["untold_transport_count"]) == 1
