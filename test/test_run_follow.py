"""The controller node's view of the plant's run, ROS-free: grid and time, rejoins, holds, clock check.

Restarted nodes in a running stack are in test_ros_recovery.py; the join itself in test_recovery.py.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import pytest
from minimal_law import minimal_law

from hydro_common.errors import MessageError
from hydro_common.signals import Measurement, ValveState
from hydro_controller.answer_timing import AnswerTiming
from hydro_controller.run_follow import RUN_WAIT_NS, ClockCheck, PlantHold, RunFollower
from hydro_model.trajectories import ReferenceSample
from hydro_ros.cdr import ValveStatesCodec

NAMES = ["j1", "j2", "j3"]
DT_NS = 1_000_000  # 1 kHz
GAP_NS = 100_000_000  # recovery.gap 0.1 s
OWN = {"recovery.gap": 0.1, "recovery.join_time": 0.5, "recovery.max_velocity": 0.5, "recovery.max_acceleration": 2.0,
       "stamp_tolerance": 0.00025, "max_stamp_lead": 1.0, "max_clock_offset": 0.005}


class _BumplessLaw:
    """Records its bumpless starts (the follower needs nothing else of a law)."""

    def __init__(self) -> None:
        self.starts: list[tuple[float, np.ndarray, np.ndarray]] = []

    def start_bumpless(self, t: float, state: Measurement, reference: ReferenceSample, valves: ValveState | None,
                       command: np.ndarray) -> None:
        self.starts.append((t, reference.position.copy(), command.copy()))


def _follower(sim_time: bool = True) -> tuple[RunFollower, list[str]]:
    lines: list[str] = []
    return RunFollower.from_params(OWN, 1000.0, sim_time, ValveStatesCodec(NAMES), lines.append), lines


def _state(q: float) -> Measurement:
    z = np.zeros(3)
    return Measurement(np.full(3, q), z, z, z, z)


def _ref(x: float) -> ReferenceSample:
    return ReferenceSample(np.full(3, x), np.zeros(3), np.zeros(3), np.zeros(3))


def _valves(locked: bool, applied: float = 0.0) -> ValveState:
    return ValveState(np.zeros(3), np.full(3, applied), np.full(3, 1.0 if locked else 0.0))


# -- grid and time ---------------------------------------------------------------------------------
def test_sim_time_runs_on_the_grid_from_zero_as_hydro_sim_counts() -> None:
    follow, _ = _follower(sim_time=True)
    assert follow.time(1234 * DT_NS) == 1234 * (1.0 / 1000.0)  # k * dt, bit for bit
    assert follow.on_grid(7 * DT_NS) == 7 * DT_NS
    with pytest.raises(MessageError) as err:
        follow.on_grid(7 * DT_NS + 1)
    assert err.value.reason == "stamp"
    with pytest.raises(MessageError) as err:
        follow.within_lead(3_000_000_000, now_ns=1_000_000_000)  # 2 s ahead, 1 s allowed
    assert err.value.reason == "future"
    assert follow.within_lead(1_900_000_000, now_ns=1_000_000_000) == 1_900_000_000


def test_wall_time_counts_from_the_first_answer_until_the_plant_run_is_known() -> None:
    follow, _ = _follower(sim_time=False)
    assert follow.grid is None and follow.on_grid(5_000_123) == 5_000_123  # no grid: taken as sent
    assert follow.time(5_000_000) == 0.0 and follow.time(8_000_000) == 3 * (1.0 / 1000.0)
    assert follow.on_grid(9_200_000) == 9_000_000  # 200 us: within stamp_tolerance of the grid
    with pytest.raises(MessageError):
        follow.on_grid(8_700_000)  # 300 us off
    assert follow.follow((20_000_000, 1), answered=True) is False  # the run came late, on another grid
    assert follow.resume == "plant_run" and follow.runs == 1 and follow.time(23_000_000) == 3 * (1.0 / 1000.0)
    follow.reactivate(answered=True)
    assert follow.grid is not None and follow.resume == "activate"  # the run's grid stays


def test_a_new_run_is_a_restarted_plant_the_same_or_an_older_one_none() -> None:
    follow, _ = _follower(sim_time=True)
    assert follow.follow((0, 100), answered=False) is False and follow.resume == "start"
    assert follow.follow((0, 100), answered=True) is None
    assert follow.follow((0, 50), answered=True) is None
    follow.hold.track(5 * DT_NS, locked=True)
    assert follow.follow((0, 200), answered=True) is True
    assert follow.runs == 2 and follow.resume == "plant_restart" and follow.hold.locked_since is None


# -- rejoins ---------------------------------------------------------------------------------------
def test_a_fresh_law_at_the_start_of_a_run_follows_the_trajectory_as_is() -> None:
    follow, lines = _follower()
    law: Any = _BumplessLaw()
    ref = _ref(0.2)
    assert follow.reference_for(0, 0.0, _state(0.5), ref, None, None, law) is ref
    assert follow.resume is None and follow.join is None and follow.rejoins == {} and law.starts == [] and not lines


def test_on_the_wall_clock_a_fresh_law_takes_the_resting_machine_over_bumpless() -> None:
    """Wall time: the machine rests, valves null, until the first command; the fresh law starts from
    the command it applies (no join: the machine rests on the trajectory's start), not with a kick."""
    follow, lines = _follower(sim_time=False)
    law: Any = _BumplessLaw()
    follow.hold.note(ValveStatesCodec(NAMES).encode(10 * DT_NS, np.zeros(3), np.zeros(3), np.zeros(3)))
    ref = _ref(0.2)
    assert follow.reference_for(11 * DT_NS, 0.011, _state(0.2), ref, None, None, law) is ref
    assert len(law.starts) == 1 and law.starts[0][0] == 0.011
    np.testing.assert_array_equal(law.starts[0][2], np.zeros(3))
    assert follow.join is None and follow.rejoins == {} and not lines
    follow.reference_for(12 * DT_NS, 0.012, _state(0.2), ref, None, 11 * DT_NS, law)
    assert len(law.starts) == 1  # once


def test_a_gap_starts_a_bumpless_rejoin_from_the_measured_state() -> None:
    follow, lines = _follower()
    law: Any = _BumplessLaw()
    follow.reference_for(0, 0.0, _state(0.0), _ref(0.0), None, None, law)
    follow.hold.note(ValveStatesCodec(NAMES).encode(GAP_NS, np.zeros(3), np.full(3, 0.25), np.zeros(3)))
    stamp = 2 * GAP_NS  # the last answer at 0: a gap of 0.2 s
    t = stamp * 1e-9
    joined = follow.reference_for(stamp, t, _state(0.4), _ref(0.1), None, 0, law)
    assert joined is not None
    np.testing.assert_allclose(joined.position, 0.4, atol=1e-12)  # the join starts where the arm is
    assert follow.rejoins == {"gap": 1} and follow.join is not None and len(lines) == 1 and "(gap)" in lines[0]
    assert len(law.starts) == 1
    np.testing.assert_array_equal(law.starts[0][2], np.full(3, 0.25))  # from the command the plant applies
    later = t + follow.join.duration
    ref = _ref(0.3)
    assert follow.reference_for(stamp + 1, later, _state(0.3), ref, None, stamp, law) is ref
    assert follow.join is None and follow.rejoins == {"gap": 1}


def test_a_long_hold_stops_the_law_and_the_next_sample_rejoins() -> None:
    follow, _ = _follower()
    law: Any = _BumplessLaw()
    follow.resume = None  # running
    ref = _ref(0.0)
    assert follow.reference_for(DT_NS, 0.001, _state(0.0), ref, _valves(True), 0, law) is ref
    held = DT_NS + GAP_NS
    assert follow.reference_for(held, 0.101, _state(0.0), ref, _valves(True), DT_NS, law) is None
    follow.resume = "hold"  # the node sent the null it holds
    resumed = follow.reference_for(held + DT_NS, 0.102, _state(0.1), ref, _valves(False, 0.0), held,
                                   law)
    assert resumed is not None and follow.rejoins == {"hold": 1} and follow.hold.locked_since is None
    np.testing.assert_array_equal(law.starts[0][2], np.zeros(3))  # valve_states' applied command


# -- the plant's hold ------------------------------------------------------------------------------
def test_plant_hold_reads_the_lock_in_place_and_from_any_layout() -> None:
    codec = ValveStatesCodec(NAMES)
    hold = PlantHold(codec, GAP_NS)
    z = np.zeros(3)
    hold.note(codec.encode(10, z, np.full(3, 0.5), np.array([0.0, 1.0, 0.0])))
    assert hold.locked_since == 10 and not hold.held_long(10 + GAP_NS - 1) and hold.held_long(10 + GAP_NS)
    hold.note(codec.encode(20, z, z, np.array([0.0, 1.0, 0.0])))
    assert hold.locked_since == 10  # locked in a row: since the first
    np.testing.assert_array_equal(hold.applied(None), z)  # the newest valve_states' command
    reordered = ValveStatesCodec(["j3", "j1", "j2"]).encode(30, z, np.array([0.3, 0.1, 0.2]), z)
    assert codec.hold(reordered) == (30, False)  # the same size: read in place (a lock is one in any order)
    hold.note(reordered)
    assert hold.locked_since is None
    np.testing.assert_array_equal(hold.applied(None), [0.1, 0.2, 0.3])
    np.testing.assert_array_equal(hold.applied(_valves(False, 0.7)), np.full(3, 0.7))
    hold.note(b"\x00\x01\x00\x00broken")  # ignored: this topic only informs a rejoin
    assert hold.locked_since is None
    np.testing.assert_array_equal(hold.applied(None), z)  # the null of the safe hold
    with pytest.raises(MessageError):
        codec.hold(b"\x00\x01\x00\x00broken")


def test_valve_states_hold_agrees_with_the_decoded_message() -> None:
    codec = ValveStatesCodec(NAMES)
    rng = np.random.default_rng(3)
    for _ in range(20):
        locked = rng.integers(0, 2, 3).astype(float)
        msg = codec.encode(int(rng.integers(0, 10**12)), rng.uniform(-1, 1, 3), rng.uniform(-1, 1, 3), locked)
        stamp, _, _, effort = codec.decode(msg)
        assert codec.hold(msg) == (stamp, bool(effort.any()))


# -- the clock check -------------------------------------------------------------------------------
def test_clock_check_refuses_a_plant_clock_ahead_or_behind_and_recovers() -> None:
    assert ClockCheck(0).check(0, -10**9) is None  # not checked
    check = ClockCheck(5_000_000)
    start = 10**12
    assert check.check(start, 1_000_000) is None
    assert check.check(start + 1, -6_000_000) is not None and "ahead" in (check.refusal or "")
    # a whole second on: the freshest age was -6 ms, beyond the bound the other way: still refused
    assert check.check(start + 10**9, 1_000_000) is not None and check.min_age_us == -6000.0
    assert check.check(start + 2 * 10**9, 1_000_000) is None  # a second within the bound: agreed again
    assert check.check(start + 3 * 10**9, 7_000_000) is not None and "behind" in (check.refusal or "")


# -- answer timing ---------------------------------------------------------------------------------
def test_answer_timing_reports_wall_clock_histograms_only_with_the_wall_clock() -> None:
    law = minimal_law()  # takes no sample age
    wall = AnswerTiming(True, ("joint_states",), law, 0.01, 0.001)
    sim = AnswerTiming(False, ("joint_states",), law, 0.01, 0.001)
    assert wall.set_age is None
    assert "latency_p50_us" in wall.summary() and "arrival_joint_states_count" in wall.summary()
    assert "latency_p50_us" not in sim.summary() and "answer_total_p50_us" in sim.summary()
    assert np.isnan(sim.cpu_per_update_us(1))
    sim.updated(0.0001)
    sim.updated(0.0001)
    assert sim.compute.count == 2 and sim.cpu_per_update_us(2) >= 0.0
    sim.reset()
    assert sim.compute.count == 0 and np.isnan(sim.cpu_per_update_us(5))


def test_answer_timing_feeds_a_bounded_age() -> None:
    ages: list[float] = []
    law = minimal_law()  # takes no sample age
    timing = AnswerTiming(True, (), law, 0.01, 0.001)
    timing.set_age = ages.append
    now = time.time_ns()
    timing.feed_age(now - 5_000_000_000)  # 5 s old: a clock off, not a delay
    timing.feed_age(now + 5_000_000_000)  # from the future: no negative delay
    timing.feed_age(now - 2_000_000)
    assert ages[0] == 0.01 and ages[1] == 0.0 and 0.002 <= ages[2] < 0.01


def test_a_fresh_law_mid_run_and_a_restart_near_zero_rejoin() -> None:
    law: Any = _BumplessLaw()
    follow, lines = _follower()
    assert follow.reference_for(1_000 * DT_NS, 1.0, _state(0.3), _ref(0.0), None, None, law) is not None
    assert follow.rejoins == {"start": 1} and len(law.starts) == 1  # a restarted controller, mid-run
    follow.follow((0, 1), answered=True)
    follow.follow((0, 2), answered=True)  # a restarted lockstep plant: its run starts at 0 again
    follow.reference_for(50 * DT_NS, 0.05, _state(0.3), _ref(0.0), None, None, law)
    assert follow.rejoins == {"start": 1, "plant_restart": 1} and len(law.starts) == 2 and len(lines) == 2


def test_after_the_samples_stopped_they_wait_for_a_restarted_plants_run_a_bounded_time() -> None:
    follow, _ = _follower(sim_time=False)
    follow.follow((1_000_000_000, 1), answered=False)
    follow.resume = None
    silence, period, now = follow.gap_ns + 1_000_000, 1_000_000, 5_000_000_000
    assert not follow.awaits_run(period, now, publishes_run=lambda: True)  # the samples kept coming: answered
    assert not follow.awaits_run(silence, now, publishes_run=lambda: False)  # no run published
    assert not RunFollower.from_params(OWN, 1000.0, True, ValveStatesCodec(NAMES), print).awaits_run(
        silence, now, publishes_run=lambda: True)  # lockstep: the run is always known first
    # the samples stopped, the plant publishes its run: the next ones wait, until a new run comes
    assert follow.awaits_run(silence, now, publishes_run=lambda: True)
    assert follow.resume == "gap"  # due whatever ends the wait: the waiting samples close the gap unanswered
    assert follow.awaits_run(period, now + 1_000_000, publishes_run=lambda: True)
    assert follow.follow((9_000_000_000, 2), answered=True) is True and follow.resume == "plant_restart"
    assert not follow.awaits_run(period, now + 2_000_000, publishes_run=lambda: True)
    # no new run within the wait: the gap's rejoin goes ahead
    follow.resume = None
    assert follow.awaits_run(silence, now, publishes_run=lambda: True)
    assert follow.awaits_run(period, now + RUN_WAIT_NS - 1, publishes_run=lambda: True)
    assert not follow.awaits_run(period, now + RUN_WAIT_NS, publishes_run=lambda: True)
    assert not follow.awaits_run(period, now + RUN_WAIT_NS + 1_000_000, publishes_run=lambda: True)
    assert follow.resume == "gap"
