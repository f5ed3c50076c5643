"""The controller node's intake, ROS-free: samples paired by stamp, parts dropped or held back.

The node-level behaviour (drops counted on /diagnostics, lockstep re-sends, restarts) is in
test_ros_inputs.py, test_ros_nodes.py and test_ros_recovery.py.
"""

from __future__ import annotations

import struct
import time
from collections.abc import Callable

import numpy as np
import pytest
from minimal_law import minimal_law

from hydro_controller.answer_timing import AnswerTiming
from hydro_controller.input_bounds import InputBounds
from hydro_controller.pairing import MAX_PENDING, HeldBack, SampleIntake, SamplePairing
from hydro_controller.run_follow import RunFollower
from hydro_model.trajectories import ReferenceSample
from hydro_ros.cdr import JointStateCodec, ReferenceCodec, ValveStatesCodec
from hydro_ros.topics import ACTUATOR_PRESSURES, JOINT_STATES, REFERENCE, VALVE_STATES

NAMES = ["j1", "j2", "j3"]
DT_NS = 1_000_000  # 1 kHz
SUPPLY = 2.0e7
_NO_LAW = minimal_law()  # a law that does not measure its delay (the intake only reads the histograms)


def _parts(x: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return np.full(3, x), np.full(3, x + 0.1), np.full(3, x + 0.2)


def _ref(x: float) -> ReferenceSample:
    return ReferenceSample(np.full(3, x), np.zeros(3), np.zeros(3), np.zeros(3))


def _complete(pairing: SamplePairing, stamp: int, x: float = 0.0) -> None:
    for topic in (JOINT_STATES, ACTUATOR_PRESSURES, VALVE_STATES):
        pairing.add(topic, stamp, _parts(x), stamp)
    pairing.add_reference(stamp, _ref(x))


# -- SamplePairing -----------------------------------------------------------------------------------
@pytest.mark.parametrize("use_valves", [False, True])
def test_a_sample_is_complete_only_with_every_part(use_valves: bool) -> None:
    pairing = SamplePairing(wall_time=False, use_valves=use_valves, max_references=100, held_back=10)
    pairing.add(JOINT_STATES, 5, _parts(1.0), 5)
    pairing.add(ACTUATOR_PRESSURES, 5, _parts(2.0), 5)
    assert not pairing.complete(5)  # no reference yet
    pairing.add_reference(5, _ref(0.3))
    assert pairing.complete(5) is not use_valves
    pairing.add(VALVE_STATES, 5, _parts(0.5), 5)
    assert pairing.complete(5) and not pairing.complete(6)
    state, ref, valves = pairing.take(5)
    np.testing.assert_array_equal(state.position, np.full(3, 1.0))
    np.testing.assert_array_equal(state.velocity, np.full(3, 1.1))
    np.testing.assert_array_equal(state.pressure_1, np.full(3, 2.0))
    np.testing.assert_array_equal(state.pressure_2, np.full(3, 2.1))
    np.testing.assert_array_equal(ref.position, np.full(3, 0.3))
    if use_valves:
        assert valves is not None
        np.testing.assert_array_equal(valves.applied, np.full(3, 0.6))
    else:
        assert valves is None
    assert not pairing.complete(5)


def test_forget_drops_everything_up_to_the_answered_stamp_and_counts_it() -> None:
    pairing = SamplePairing(wall_time=False, use_valves=True, max_references=100, held_back=10)
    for stamp in (1, 2, 3):
        _complete(pairing, stamp)
    pairing.forget(2)
    assert pairing.last_stamp == 2 and pairing.stale(2) and pairing.stale(1) and not pairing.stale(3)
    assert pairing.unpaired == 6  # stamps 1 and 2 of three topics; references are not counted
    assert list(pairing.references) == [3] and pairing.complete(3)


def test_wall_time_keeps_only_the_newest_part_of_a_topic() -> None:
    pairing = SamplePairing(wall_time=True, use_valves=False, max_references=100, held_back=10)
    pairing.add(JOINT_STATES, 1, _parts(0.0), 1)
    pairing.add(ACTUATOR_PRESSURES, 1, _parts(0.0), 1)
    pairing.add(JOINT_STATES, 2, _parts(0.0), 2)  # sample 1 would be stale when its partner comes
    assert list(pairing.states) == [2] and list(pairing.pressures) == [1] and pairing.unpaired == 1


def test_sim_time_keeps_at_most_max_pending_parts_the_oldest_dropped() -> None:
    pairing = SamplePairing(wall_time=False, use_valves=False, max_references=100, held_back=10)
    for stamp in range(MAX_PENDING + 5):
        pairing.add(JOINT_STATES, stamp, _parts(0.0), stamp)
    assert len(pairing.states) == MAX_PENDING and min(pairing.states) == 5 and pairing.unpaired == 5


def test_the_answer_names_the_joint_states_stamp_as_sent() -> None:
    pairing = SamplePairing(wall_time=True, use_valves=False, max_references=100, held_back=10)
    pairing.add(JOINT_STATES, 1000, _parts(0.0), 1042)  # filed under its grid point
    pairing.add(ACTUATOR_PRESSURES, 2000, _parts(0.0), 2042)  # only joint_states names the sample
    assert pairing.answer_stamp(1000) == 1042
    assert pairing.answer_stamp(1000) == 1000  # taken once
    assert pairing.answer_stamp(2000) == 2000


def test_a_reference_overflow_counts_only_after_an_answer() -> None:
    pairing = SamplePairing(wall_time=False, use_valves=False, max_references=3, held_back=10)
    assert [pairing.add_reference(s, _ref(0.0)) for s in (1, 2, 3, 4)] == [False, False, False, False]
    assert list(pairing.references) == [2, 3, 4]  # a late join's history: its oldest trimmed, not counted
    pairing.forget(2)
    assert pairing.add_reference(5, _ref(0.0)) is False  # 3, 4, 5
    assert pairing.add_reference(6, _ref(0.0)) is True
    assert list(pairing.references) == [4, 5, 6]


def test_restart_forgets_the_old_run_but_drop_samples_keeps_the_references() -> None:
    pairing = SamplePairing(wall_time=True, use_valves=True, max_references=100, held_back=10)
    _complete(pairing, 7)
    pairing.drop_samples()
    assert not pairing.states and not pairing.pressures and not pairing.valves and list(pairing.references) == [7]
    assert pairing.unpaired == 0
    pairing.forget(7)
    _complete(pairing, 8)
    pairing.restart()
    assert pairing.last_stamp is None and not pairing.references and not pairing.states
    assert not pairing.stale(1)


# -- HeldBack ----------------------------------------------------------------------------------------
def test_held_back_keeps_the_newest_and_replays_once_the_clock_runs() -> None:
    taken: list[bytes] = []
    held = HeldBack(limit=2)
    for msg in (b"a", b"b", b"c"):
        held.hold(taken.append, msg)
    assert len(held) == 2
    assert list(held.due()) == []  # nothing waits for the clock
    held.clock_runs()
    assert list(held.due()) == []
    held.hold(taken.append, b"d", until_clock=True)
    assert list(held.due()) == []  # the clock has not run since
    held.clock_runs()
    for callback, msg in held.due():
        callback(msg)
    assert taken == [b"c", b"d"] and len(held) == 0  # b"a" pushed out, oldest first
    assert list(held.due()) == []  # due once


# -- SampleIntake ------------------------------------------------------------------------------------
class _Intake:
    """An intake over real codecs, bounds and run follower, its drops and re-sends recorded."""

    def __init__(self, sim_time: bool = True, use_valves: bool = False, clock: int = 0,
                 again: bool = True, max_lead_ns: int = 1_000_000_000, clock_offset_ns: int = 0) -> None:
        self.now = clock
        self.drops: list[tuple[str, str]] = []
        self.again: list[int] = []
        self.taken: list[int] = []
        self.js = JointStateCodec(NAMES, JOINT_STATES)
        self.ap = JointStateCodec(NAMES, ACTUATOR_PRESSURES)
        self.ref = ReferenceCodec(NAMES)
        vs = ValveStatesCodec(NAMES, VALVE_STATES)
        own = {"recovery.gap": 0.1, "recovery.join_time": 0.5, "recovery.max_velocity": 0.5,
               "recovery.max_acceleration": 2.0, "stamp_tolerance": 0.00025, "max_stamp_lead": max_lead_ns * 1e-9,
               "max_clock_offset": clock_offset_ns * 1e-9}
        self.follow = RunFollower.from_params(own, 1000.0, sim_time, vs, lambda line: None)
        self.pairing = SamplePairing(not sim_time, use_valves, 2000, 20)
        bounds = InputBounds(np.full(3, -2.0), np.full(3, 2.0), np.full(3, 1.0), np.full(3, 1.0), np.full(3, 20.0),
                             np.full(3, 1000.0), SUPPLY)
        timing = AnswerTiming(not sim_time, (JOINT_STATES, ACTUATOR_PRESSURES), _NO_LAW, 0.01, 0.001)
        self.intake = SampleIntake(self.pairing, {JOINT_STATES: self.js, ACTUATOR_PRESSURES: self.ap,
                                                  VALVE_STATES: vs}, self.ref, bounds, self.follow, timing,
                                   sim_time=sim_time, clock_ns=lambda: self.now,
                                   drop=lambda topic, reason, _msg: self.drops.append((topic, reason)),
                                   again=self._again(again))

    def _again(self, answer: bool) -> Callable[[int], bool]:
        def again(stamp: int) -> bool:
            self.again.append(stamp)
            return answer
        return again

    def on_js(self, msg: bytes) -> None:
        stamp = self.intake.sample(JOINT_STATES, msg, self.on_js)
        if stamp is not None:
            self.taken.append(stamp)

    def state(self, stamp: int, q: float = 0.1) -> bytes:
        return self.js.encode(stamp, np.full(3, q), np.zeros(3), np.zeros(3))

    def pressures(self, stamp: int, p: float = 1.0e7) -> bytes:
        return self.ap.encode(stamp, np.full(3, p), np.full(3, p), np.zeros(3))

    def reference(self, stamp: int) -> bytes:
        zero = np.zeros(3)
        return self.ref.encode(stamp, zero, zero, zero, zero)

    def points(self, stamp: int, m: int, offsets: list[int] | None = None, position: np.ndarray | None = None) -> bytes:
        """A multi-point reference message: ``m`` points from ``stamp`` (time_from_start ``i * dt``
        unless ``offsets``), point ``i`` at position ``0.01 i`` rad and velocity ``0.001 i`` rad/s."""
        rows = np.arange(m, dtype=float)[:, None] * np.ones(3)
        return self.ref.encode_points(stamp, offsets if offsets is not None else [i * DT_NS for i in range(m)],
                                      0.01 * rows if position is None else position, 0.001 * rows, np.zeros((m, 3)),
                                      np.zeros((m, 3)))


def test_intake_files_valid_parts_and_drops_malformed_and_absurd_ones() -> None:
    t = _Intake(clock=10 * DT_NS)
    assert t.intake.sample(JOINT_STATES, t.state(3 * DT_NS), t.on_js) == 3 * DT_NS
    assert t.intake.sample(ACTUATOR_PRESSURES, t.pressures(3 * DT_NS), t.on_js) == 3 * DT_NS
    assert t.intake.reference(t.reference(3 * DT_NS), t.on_js) == [3 * DT_NS]
    assert t.pairing.complete(3 * DT_NS) and t.drops == []
    assert t.intake.sample(ACTUATOR_PRESSURES, t.pressures(4 * DT_NS, 1e12), t.on_js) is None  # beyond 3 * supply
    assert t.intake.sample(JOINT_STATES, t.state(4 * DT_NS, float("nan")), t.on_js) is None
    assert t.intake.sample(JOINT_STATES, b"\x00\x01\x00\x00garbage", t.on_js) is None
    assert t.drops == [(ACTUATOR_PRESSURES, "bounds"), (JOINT_STATES, "non_finite"), (JOINT_STATES, "encoding")]
    assert 4 * DT_NS not in t.pairing.states and len(t.pairing.held) == 0  # none of those is held back


def test_intake_holds_back_an_off_grid_sample_until_the_plant_run_makes_it_on_grid() -> None:
    t = _Intake(clock=10 * DT_NS)
    stamp = 2 * DT_NS + 500  # off the lockstep grid starting at 0
    t.on_js(t.state(stamp))
    assert t.drops == [(JOINT_STATES, "stamp")] and t.taken == [] and len(t.pairing.held) == 1
    assert t.follow.follow((500, 1), answered=False) is False  # the plant's run: its grid starts at 500
    t.intake.take_held_back()
    assert t.taken == [stamp] and stamp in t.pairing.states and len(t.pairing.held) == 0


def test_intake_holds_a_future_sample_until_the_sim_clock_runs_then_replays_it() -> None:
    t = _Intake(clock=0, max_lead_ns=5 * DT_NS)
    t.on_js(t.state(10 * DT_NS))  # 10 ms ahead of a clock at 0 (not started)
    assert t.drops == [(JOINT_STATES, "future")] and len(t.pairing.held) == 1
    t.now = 9 * DT_NS  # the first /clock
    t.on_js(t.state(9 * DT_NS))
    t.intake.replay_if_due()
    assert t.taken == [9 * DT_NS, 10 * DT_NS] and len(t.pairing.held) == 0


def test_intake_drops_a_future_sample_of_a_running_clock_without_holding_it() -> None:
    t = _Intake(clock=DT_NS, max_lead_ns=5 * DT_NS)
    t.on_js(t.state(10 * DT_NS))
    assert t.drops == [(JOINT_STATES, "future")] and len(t.pairing.held) == 0


def test_intake_stale_samples_a_lockstep_resend_and_older_ones() -> None:
    t = _Intake(clock=10 * DT_NS, again=True)
    t.on_js(t.state(3 * DT_NS))
    t.pairing.forget(3 * DT_NS)
    t.on_js(t.state(3 * DT_NS))  # the plant sent the answered sample again: the node re-sends, no drop
    assert t.again == [3 * DT_NS] and t.drops == []
    t.on_js(t.state(2 * DT_NS))  # older: perhaps a restarted plant's, held back
    assert t.drops == [(JOINT_STATES, "stale")] and len(t.pairing.held) == 1
    t2 = _Intake(clock=10 * DT_NS, again=False)  # nothing sent yet to send again: stale
    t2.on_js(t2.state(3 * DT_NS))
    t2.pairing.forget(3 * DT_NS)
    t2.on_js(t2.state(3 * DT_NS))
    assert t2.drops == [(JOINT_STATES, "stale")] and len(t2.pairing.held) == 0
    assert t.intake.sample(ACTUATOR_PRESSURES, t.pressures(3 * DT_NS), t.on_js) is None  # only joint_states re-sends
    assert t.again == [3 * DT_NS] and t.drops[-1] == (ACTUATOR_PRESSURES, "stale")


def test_intake_an_answered_reference_point_is_not_needed_and_not_counted() -> None:
    t = _Intake(clock=10 * DT_NS)
    t.pairing.forget(5 * DT_NS)
    assert t.intake.reference(t.reference(4 * DT_NS), t.on_js) == []
    assert t.drops == [] and len(t.pairing.held) == 0 and not t.pairing.references


def test_intake_wall_time_snaps_to_the_grid_and_refuses_a_clock_ahead() -> None:
    now = time.time_ns()
    t = _Intake(sim_time=False, clock=now, clock_offset_ns=5_000_000)
    origin = now // DT_NS * DT_NS - 1_000 * DT_NS  # the plant's run began a second ago
    t.follow.follow((origin, 1), answered=False)
    point = origin + 1_000 * DT_NS
    assert t.intake.sample(ACTUATOR_PRESSURES, t.pressures(point - 100_000), t.on_js) == point
    assert t.intake.sample(ACTUATOR_PRESSURES, t.pressures(point + DT_NS + 400_000), t.on_js) is None
    assert t.drops == [(ACTUATOR_PRESSURES, "stamp")]  # 400 us off the grid, the tolerance 250 us
    t.on_js(t.state(point + DT_NS - 100_000))
    assert t.taken == [point + DT_NS] and t.pairing.answer_stamp(point + DT_NS) == point + DT_NS - 100_000
    t.on_js(t.state(point + 500 * DT_NS))  # stamped half a second after it arrived: the plant's clock is ahead
    assert t.drops[-1] == (JOINT_STATES, "clock") and t.follow.clock.refusal is not None
    assert t.taken == [point + DT_NS]


# -- multi-point reference messages ------------------------------------------------------------------
def _filed(t: _Intake) -> dict[int, tuple[float, float]]:
    """The reference points filed: stamp -> (position, velocity) of joint 1."""
    return {stamp: (float(r.position[0]), float(r.velocity[0])) for stamp, r in t.pairing.references.items()}


def test_intake_files_every_point_of_a_multi_point_message_by_stamp() -> None:
    t = _Intake(clock=10 * DT_NS)
    assert t.intake.reference(t.points(3 * DT_NS, 10), t.on_js) == [k * DT_NS for k in range(3, 13)]
    assert t.drops == [] and _filed(t) == {(3 + i) * DT_NS: (0.01 * i, 0.001 * i) for i in range(10)}
    # a sample answered in the middle of the next message: only the points after it are filed
    t.pairing.forget(14 * DT_NS)
    assert t.intake.reference(t.points(13 * DT_NS, 5), t.on_js) == [15 * DT_NS, 16 * DT_NS, 17 * DT_NS]
    assert _filed(t) == {(15 + i) * DT_NS: (0.01 * (2 + i), 0.001 * (2 + i)) for i in range(3)}
    assert t.drops == [] and len(t.pairing.held) == 0
    # the points complete their samples as one-point messages do
    for k in (15, 16):
        t.intake.sample(JOINT_STATES, t.state(k * DT_NS), t.on_js)
        t.intake.sample(ACTUATOR_PRESSURES, t.pressures(k * DT_NS), t.on_js)
    assert t.pairing.complete(15 * DT_NS) and t.pairing.complete(16 * DT_NS) and not t.pairing.complete(17 * DT_NS)
    _, ref, _ = t.pairing.take(16 * DT_NS)
    np.testing.assert_array_equal(ref.position, np.full(3, 0.03))


def test_intake_wall_time_takes_each_point_onto_the_grid_within_the_tolerance() -> None:
    now = time.time_ns()
    t = _Intake(sim_time=False, clock=now)
    origin = now // DT_NS * DT_NS - 1_000 * DT_NS
    t.follow.follow((origin, 1), answered=False)
    start = origin + 1_001 * DT_NS
    jitter = [0, DT_NS + 200_000, 2 * DT_NS - 100_000, 3 * DT_NS]  # each within 250 us of its grid point
    assert t.intake.reference(t.points(start + 50_000, 4, jitter), t.on_js) == [start + i * DT_NS for i in range(4)]
    t2 = _Intake(sim_time=False, clock=now)
    t2.follow.follow((origin, 1), answered=False)
    beyond = [0, DT_NS, 2 * DT_NS + 300_000, 3 * DT_NS]  # point 2 300 us off
    assert t2.intake.reference(t2.points(start, 4, beyond), t2.on_js) == []
    assert t2.drops == [(REFERENCE, "points")] and not t2.pairing.references and len(t2.pairing.held) == 0
    close = [0, DT_NS, DT_NS + 400_000]  # points 1 and 2 on the same grid point
    assert t2.intake.reference(t2.points(start, 3, close), t2.on_js) == []
    assert t2.drops[-1] == (REFERENCE, "points") and not t2.pairing.references


def test_intake_drops_a_malformed_multi_point_message_whole() -> None:
    """One bad point (off the grid, out of bounds, NaN, a short array, time_from_start back or negative,
    too far ahead): the message is dropped and counted once with its reason, none of its points filed."""
    t = _Intake(clock=10 * DT_NS, max_lead_ns=100 * DT_NS)
    grid = [i * DT_NS for i in range(8)]
    far = np.zeros((8, 3))
    far[5, 2] = 2.5  # beyond the joint limit (2 rad)
    cases = [
        (t.points(3 * DT_NS, 8, [*grid[:4], 4 * DT_NS + 1, *grid[5:]]), "points"),  # point 4 off the sim-time grid
        (t.points(3 * DT_NS, 8, position=far), "bounds"),
        (t.points(3 * DT_NS, 8, [*grid[:6], 5 * DT_NS, 7 * DT_NS]), "points"),  # back in time
        (t.points(3 * DT_NS, 3, [-DT_NS, 0, DT_NS]), "points"),  # negative
        (t.points(100 * DT_NS, 20), "future"),  # its last point 119 ms, beyond the 100 ms lead of the clock
    ]
    nan = bytearray(t.points(3 * DT_NS, 8))
    struct.pack_into("<d", nan, len(nan) - 16, float("nan"))  # point 7's last jerk
    cases.append((bytes(nan), "non_finite"))
    for data, reason in cases:
        assert t.intake.reference(data, t.on_js) == [], reason
        assert t.drops[-1] == (REFERENCE, reason)
    assert len(t.drops) == len(cases) and not t.pairing.references and len(t.pairing.held) == 0
    assert t.intake.reference(t.points(3 * DT_NS, 8), t.on_js) == [k * DT_NS for k in range(3, 11)]  # the path works
