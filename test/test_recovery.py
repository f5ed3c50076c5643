"""Recovery after a restart, ROS-free: the minimum-jerk join and the bumpless start of the laws.

The node-level faults (a controller, trajectory or plant process killed and restarted, lockstep
and realtime) are in test_ros_recovery.py.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from hydro_common.params_file import node_params
from hydro_controller.factory import make_controller
from hydro_controller.recovery import MinJerkJoin
from hydro_model.trajectories import ReferenceSample, trajectory_from_params
from hydro_plant.plant import HydraulicManipulatorPlant, measure


def _ref(x: float, v: float, a: float, j: float = 0.0, n: int = 3) -> ReferenceSample:
    return ReferenceSample(np.full(n, x), np.full(n, v), np.full(n, a), np.full(n, j))


def test_join_starts_at_the_measured_state_and_ends_on_the_trajectory() -> None:
    q0, v0 = np.array([0.3, -0.2, 0.05]), np.array([0.0, 0.1, -0.4])
    r0 = ReferenceSample(np.array([0.1, 0.1, 0.0]), np.array([0.2, -0.1, 0.0]), np.array([1.0, 0.0, -0.5]),
                         np.zeros(3))
    join = MinJerkJoin(2.0, q0, v0, r0, join_time=0.5, max_velocity=0.5, max_acceleration=2.0)
    start = join.apply(2.0, r0)
    np.testing.assert_allclose(start.position, q0, atol=1e-12)
    np.testing.assert_allclose(start.velocity, v0, atol=1e-12)
    np.testing.assert_allclose(start.acceleration, 0.0, atol=1e-9)  # the arm's acceleration is taken as 0
    T = join.duration
    assert T >= 0.5
    r1 = _ref(0.7, 0.3, -0.2, 1.5)
    # just before the end it has joined the trajectory in position, velocity and acceleration
    end = join.apply(2.0 + T - 1e-7, r1)
    for got, want in zip((end.position, end.velocity, end.acceleration),
                         (r1.position, r1.velocity, r1.acceleration), strict=True):
        np.testing.assert_allclose(got, want, atol=1e-5)
    assert join.apply(2.0 + T, r1) is r1 and join.apply(2.0 + T + 1.0, r1) is r1  # then it is the trajectory
    assert join.done(2.0 + T) and not join.done(2.0 + 0.9 * T)


def test_join_derivatives_are_consistent_and_bounded() -> None:
    """The join's offset: its velocity, acceleration and jerk are the derivatives of its position
    (finite differences), and its velocity and acceleration stay within the bounds, the join
    lengthening as needed."""
    q0 = np.array([1.2, -0.6, 0.02])  # 1.2 rad away: 0.5 s would need 4.5 rad/s
    r = _ref(0.0, 0.0, 0.0)
    join = MinJerkJoin(0.0, q0, np.zeros(3), r, join_time=0.5, max_velocity=0.5, max_acceleration=2.0)
    assert join.duration > 0.5
    assert np.all(join.peak_velocity <= 0.5 + 1e-9) and np.all(join.peak_acceleration <= 2.0 + 1e-9)
    assert join.peak_velocity[0] > 0.5 / 1.3  # not longer than needed (one growth step of 1.2 at most)
    h = 1e-5
    for t in np.linspace(0.01, join.duration - 0.01, 7):
        a, b = join.apply(t - h, r), join.apply(t + h, r)
        mid = join.apply(t, r)
        np.testing.assert_allclose((b.position - a.position) / (2 * h), mid.velocity, rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose((b.velocity - a.velocity) / (2 * h), mid.acceleration, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose((b.acceleration - a.acceleration) / (2 * h), mid.jerk, rtol=1e-5, atol=1e-5)
    # a start faster than the bound: the join never goes faster than it started
    fast = MinJerkJoin(0.0, np.zeros(3), np.full(3, 0.8), r, 0.5, 0.5, 2.0)
    assert np.all(fast.peak_velocity <= 0.8 + 1e-9)
    # moving away from the trajectory fast: no join meets the bounds; the longest is 10 join times
    away = MinJerkJoin(0.0, np.full(3, 0.3), np.full(3, 3.0), r, 0.5, 0.5, 2.0)
    assert 0.5 < away.duration <= 5.0 + 1e-9
    assert np.all(np.isfinite(away.apply(1.0, r).position))


def _mid_run(sections: dict[str, Any], controller_type: str, seconds: float) -> tuple[Any, Any, Any]:
    """Plant, trajectory and the law after ``seconds`` of the paper scenario."""
    plant = HydraulicManipulatorPlant(node_params(sections, "plant"))
    n = plant.n
    trajectory = trajectory_from_params(node_params(sections, "trajectory"), n)
    law = make_controller(node_params(sections, "controller"), controller_type)
    dt = plant.control_period
    for k in range(round(seconds / dt)):
        plant.step(law.update(k * dt, measure(plant), trajectory.sample(k * dt)))
    return plant, trajectory, law


@pytest.mark.parametrize("controller_type", ["mrbfnn_rise", "rise_only", "pid"])
def test_a_fresh_law_started_bumpless_commands_what_the_plant_applies(sections: dict[str, Any],
                                                                       controller_type: str) -> None:
    """A restarted controller (a fresh law, mid-run) whose integrals are set by ``start_bumpless``
    commands exactly the command the plant applies (the null of its safe hold, or the last command),
    where without it the first command jumps."""
    if controller_type == "pid":
        sections["controller"].update({"pid.ki": [5.0, 5.0, 5.0]})
    plant, trajectory, running = _mid_run(sections, controller_type, 3.0)
    t = 3.0
    state = measure(plant)
    ref = trajectory.sample(t)
    applied = running.update(t, state, ref)  # the command the running law gives at this sample
    for target in (np.zeros(plant.n), applied):
        fresh = make_controller(node_params(sections, "controller"), controller_type)
        jump = np.abs(fresh.update(t, state, ref) - target).max()
        fresh = make_controller(node_params(sections, "controller"), controller_type)
        fresh.start_bumpless(t, state, ref, None, target)
        u = fresh.update(t, state, ref)
        np.testing.assert_allclose(u, target, atol=1e-9)
        assert jump > 1e-3, f"the un-started law does not jump ({jump}): nothing shown"
