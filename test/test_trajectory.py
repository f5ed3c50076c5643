"""Reference trajectories: analytic derivatives against finite differences, and their params."""

from __future__ import annotations

import numpy as np
import pytest

from hydro_common.errors import ConfigError
from hydro_model.trajectories import Hold, MinimumJerk, PaperSine, trajectory_from_params


def finite_difference_check(traj, times, h=1e-5):
    for t in times:
        s = traj.sample(t)
        p, m = traj.sample(t + h), traj.sample(t - h)
        assert np.allclose(s.velocity, (p.position - m.position) / (2 * h), rtol=1e-6, atol=1e-9)
        assert np.allclose(s.acceleration, (p.velocity - m.velocity) / (2 * h), rtol=1e-6, atol=1e-9)
        assert np.allclose(s.jerk, (p.acceleration - m.acceleration) / (2 * h), rtol=1e-6, atol=1e-8)
        assert np.allclose(traj.velocity(t), s.velocity, rtol=1e-12, atol=1e-15)


def test_paper_sine_derivatives():
    traj = PaperSine(np.array([0.25, 0.20, 0.25]), 0.5, 0.01)
    finite_difference_check(traj, np.linspace(0.01, 40.0, 97))
    assert np.allclose(traj.velocities(np.array([1.0, 2.0])), [traj.velocity(1.0), traj.velocity(2.0)])
    # eq. (44): at rest at t = 0, and the start-up ramp is over by ~7 s
    s0 = traj.sample(0.0)
    assert np.all(s0.position == 0) and np.all(s0.velocity == 0)
    assert np.allclose(traj.sample(2 * np.pi).position, 0.0, atol=1e-12)
    # velocity reversals at t = pi, 3 pi, ... (the ramp's own rate leaves < 2e-4 rad/s at 3 pi)
    assert np.allclose(traj.sample(3 * np.pi).velocity, 0.0, atol=2e-4)
    assert np.allclose(traj.sample(3 * np.pi).position, [-0.25, -0.2, -0.25], rtol=1e-3)
    assert 1 - np.exp(-0.01 * 7.0**3) > 0.96


def test_minimum_jerk_derivatives_and_ends():
    traj = MinimumJerk(np.array([0.0, 0.1]), np.array([0.5, -0.3]), start_time=1.0, move_time=2.0)
    finite_difference_check(traj, np.linspace(1.01, 2.99, 41))
    assert np.allclose(traj.sample(0.5).position, [0.0, 0.1])
    assert np.allclose(traj.sample(3.5).position, [0.5, -0.3])
    assert np.allclose(traj.sample(2.0).position, [0.25, -0.1])  # symmetric
    assert np.all(traj.sample(3.5).velocity == 0)


def test_hold():
    traj = Hold(np.array([0.1, 0.2]))
    s = traj.sample(12.0)
    assert np.allclose(s.position, [0.1, 0.2]) and not s.velocity.any() and not s.jerk.any()


def test_from_params_and_errors():
    base = {"reference.kind": "paper_sine", "reference.amplitude": [0.1, 0.2]}
    assert isinstance(trajectory_from_params(base, 2), PaperSine)
    with pytest.raises(ConfigError, match=r"reference\.amplitude: expected 3 entries"):
        trajectory_from_params(base, 3)
    with pytest.raises(ConfigError, match=r"reference\.kind: unknown value 'square'"):
        trajectory_from_params({**base, "reference.kind": "square"}, 2)
    with pytest.raises(ConfigError, match=r"reference\.move_time: must be > 0"):
        trajectory_from_params({"reference.kind": "min_jerk", "reference.move_time": 0.0}, 2)
    with pytest.raises(ConfigError, match=r"reference\.kind: missing"):
        trajectory_from_params({}, 2)
