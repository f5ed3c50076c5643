"""The plant's actuation delay and valve dynamics: exact switch instants, queued commands, the
servo valve against its analytic response, the spool's end stops, and the checks on bad values."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from hydro_common.errors import ConfigError
from hydro_plant.plant import HydraulicManipulatorPlant

PERIOD = 1e-3  # s, the paper scenario's control period


def commands(steps: int, n: int = 3) -> list[np.ndarray]:
    """An open-loop command sequence that switches every period: a sine plus a square wave."""
    k = np.arange(steps)[:, None]
    u = 0.3 * np.sin(0.05 * k + np.arange(n)) + 0.2 * np.where(k % 7 < 3, 1.0, -1.0)
    return list(u)


def run(values: dict[str, Any], sequence: list[np.ndarray]) -> np.ndarray:
    """States after each period of the open-loop ``sequence`` (handed over one per period)."""
    plant = HydraulicManipulatorPlant(values)
    states = []
    for u in sequence:
        plant.step(u)
        states.append(plant.x.copy())
    return np.array(states)


def test_a_one_period_delay_is_the_command_held_one_period_later(plant_values):
    seq = commands(60)
    delayed = run({**plant_values, "actuation.delay": PERIOD}, seq)
    shifted = run(plant_values, [np.zeros(3), *seq[:-1]])
    assert np.array_equal(delayed, shifted)  # the same arithmetic: bit for bit
    assert not np.array_equal(delayed, run(plant_values, seq))


@pytest.mark.parametrize("delay", [0.3e-3, 1.7e-3])
def test_the_switch_acts_at_the_delay_instant_exactly(plant_values, delay):
    """Each period integrated by a tight Radau solve, split by hand at ``t_k + delay``: the plant
    stays within the integrator's stated bound (test_integrator), and a switch a tenth of a
    period off would not."""
    seq = commands(40)
    states = run({**plant_values, "actuation.delay": delay}, seq)
    plant = HydraulicManipulatorPlant(plant_values)
    n = plant.n
    atol = np.concatenate([np.full(2 * n, 1e-13), np.full(2 * n, 1e-4), np.full(2 * n, 1e-13)])

    def reference(switch_delay: float) -> np.ndarray:
        m = math.floor(switch_delay / PERIOD)
        f = switch_delay - m * PERIOD  # the command of sample k acts from (k + m) T + f
        acting = [np.zeros(3)] * (m + 1) + seq
        x, out = plant.x.copy(), []
        for k in range(len(seq)):
            t0 = k * PERIOD
            for a, b, u in ((t0, t0 + f, acting[k]), (t0 + f, t0 + PERIOD, acting[k + 1])):
                if b > a:
                    sol = solve_ivp(lambda t, x, u=u: plant.derivative(t, x, u), (a, b), x, method="Radau",
                                    rtol=1e-10, atol=atol)
                    assert sol.success
                    x = sol.y[:, -1]
            out.append(x)
        return np.array(out)

    exact = reference(delay)
    err = np.abs(states - exact)
    assert err[:, :n].max() < 1e-8 and err[:, n:2 * n].max() < 1e-5 and err[:, 2 * n:4 * n].max() < 5.0
    off = np.abs(states - reference(delay + 0.1 * PERIOD))
    assert off[:, 2 * n:4 * n].max() > 100.0  # the test sees a mistimed switch


def test_delays_longer_than_a_period_queue(plant_values):
    """2.5 periods of delay equal 0.5 of a period with the commands fed two periods late."""
    seq = commands(50)
    long = run({**plant_values, "actuation.delay": 2.5 * PERIOD}, seq)
    short = run({**plant_values, "actuation.delay": 0.5 * PERIOD}, [np.zeros(3), np.zeros(3), *seq[:-2]])
    np.testing.assert_allclose(long, short, rtol=1e-12, atol=1e-9)
    plant = HydraulicManipulatorPlant({**plant_values, "actuation.delay": 2.5 * PERIOD})
    for u in seq[:5]:
        plant.step(u)
    assert plant.schedule.in_flight == 2  # two commands issued, not acting yet
    assert np.array_equal(plant.applied_command, np.clip(seq[2], -1, 1))


def test_arrival_offsets_and_overrides(plant_values):
    """``command(u, after)`` acts ``after + delay`` into the period; ``override`` drops what is in flight."""
    seq = commands(30)
    a = HydraulicManipulatorPlant({**plant_values, "actuation.delay": 0.2 * PERIOD})
    b = HydraulicManipulatorPlant({**plant_values, "actuation.delay": 0.5 * PERIOD})
    for u in seq:
        a.command(u, after=0.3 * PERIOD)
        a.advance()
        b.step(u)
    np.testing.assert_allclose(a.x, b.x, rtol=1e-12, atol=1e-9)
    a.command(np.ones(3), after=0.0)
    a.override(np.zeros(3))
    assert a.schedule.in_flight == 0 and np.array_equal(a.applied_command, np.zeros(3))


def spool_run(values: dict[str, Any], u: np.ndarray, steps: int) -> np.ndarray:
    plant = HydraulicManipulatorPlant(values)
    out = []
    for _ in range(steps):
        plant.step(u)
        out.append(plant.x[4 * plant.n:].copy())
    return np.array(out)


@pytest.mark.parametrize("zeta", [0.4, 0.7, 1.0, 1.5])
def test_servo_valve_step_response_is_the_analytic_second_order_one(plant_values, zeta):
    omega = 2 * np.pi * 60.0  # rad/s
    values = {**plant_values, "valve.natural_frequency": [omega] * 3, "valve.damping": [zeta] * 3}
    step = np.array([0.5, -0.3, 0.2])
    x = spool_run(values, step, 60)
    t = PERIOD * np.arange(1, 61)
    if zeta < 1.0:
        wd = omega * np.sqrt(1 - zeta**2)
        g = 1 - np.exp(-zeta * omega * t) * (np.cos(wd * t) + zeta / np.sqrt(1 - zeta**2) * np.sin(wd * t))
        gd = np.exp(-zeta * omega * t) * omega / np.sqrt(1 - zeta**2) * np.sin(wd * t)
    elif zeta == 1.0:
        g = 1 - np.exp(-omega * t) * (1 + omega * t)
        gd = omega**2 * t * np.exp(-omega * t)
    else:
        r = np.sqrt(zeta**2 - 1)
        s1, s2 = -omega * (zeta - r), -omega * (zeta + r)
        g = 1 + (s2 * np.exp(s1 * t) - s1 * np.exp(s2 * t)) / (s1 - s2)
        gd = s1 * s2 * (np.exp(s1 * t) - np.exp(s2 * t)) / (s1 - s2)
    np.testing.assert_allclose(x[:, :3], np.outer(g, step), atol=1e-4)  # RK4 local error at |lambda| h <= 0.7
    np.testing.assert_allclose(x[:, 3:], np.outer(gd, step), atol=1e-4 * omega)


def test_first_order_valve_step_response(plant_values):
    tau = 0.004
    x = spool_run({**plant_values, "valve.time_constant": [tau] * 3}, np.array([0.8, -0.5, 0.1]), 30)
    t = PERIOD * np.arange(1, 31)
    np.testing.assert_allclose(x[:, :3], np.outer(1 - np.exp(-t / tau), [0.8, -0.5, 0.1]), atol=1e-6)
    assert np.all(x[:, 3:] == 0.0)


def test_the_spool_stops_at_full_travel_and_leaves_when_the_command_reverses(plant_values):
    values = {**plant_values, "valve.natural_frequency": [600.0] * 3, "valve.damping": [0.2] * 3}
    plant = HydraulicManipulatorPlant(values)
    n = plant.n
    spool, speed = [], []
    for k in range(80):
        plant.step(np.full(3, 1.0) if k < 40 else np.full(3, -1.0))
        spool.append(plant.x[4 * n:5 * n].copy())
        speed.append(plant.x[5 * n:].copy())
    spool, speed = np.array(spool), np.array(speed)
    assert spool.max() == 1.0 and spool.min() == -1.0  # an underdamped spool would overshoot to ~1.5
    at_stop = spool[:40] == 1.0
    assert at_stop[5:40].all() and np.all(speed[:40][at_stop] == 0.0)  # held at the stop, at rest
    assert np.all(spool[41] < 1.0) and np.all(speed[41] < 0.0)  # it leaves as soon as the command reverses
    # the free spool (unsaturated) would ring: the stop changes the response, the model keeps it finite
    assert np.all(np.isfinite(plant.x))


def test_valve_parameter_errors(plant_values):
    with pytest.raises(ConfigError, match=r"plant\.valve\.time_constant\[1\].*not both"):
        HydraulicManipulatorPlant({**plant_values, "valve.time_constant": [0.0, 0.002, 0.0],
                                   "valve.natural_frequency": [0.0, 300.0, 0.0]})
    with pytest.raises(ConfigError, match=r"plant\.valve\.natural_frequency\[0\].*integration\.substeps >= 4"):
        HydraulicManipulatorPlant({**plant_values, "valve.natural_frequency": [8000.0, 0.0, 0.0]})
    with pytest.raises(ConfigError, match=r"plant\.valve\.time_constant\[2\].*too fast"):
        HydraulicManipulatorPlant({**plant_values, "valve.time_constant": [0.0, 0.0, 1e-4]})
    with pytest.raises(ConfigError, match=r"plant\.actuation\.delay.*>= 0"):
        HydraulicManipulatorPlant({**plant_values, "actuation.delay": -1e-3})
    with pytest.raises(ConfigError, match=r"plant\.valve\.damping\[0\].*> 0"):
        HydraulicManipulatorPlant({**plant_values, "valve.natural_frequency": [300.0] * 3,
                                   "valve.damping": [0.0, 0.7, 0.7]})


def test_a_joint_driven_into_its_end_stop_stays_on_it_and_leaves_when_the_command_reverses(plant_values):
    """Full valve travel drives every joint to a URDF limit (the mechanical stop): it stops dead there
    (on the limit, no velocity into it), the oil column takes the load, and it leaves as soon as the
    valves reverse; the compiled step (the realtime plant's) stops alike. Without end stops the same
    commands carry the joints past the limits."""
    from hydro_plant.fast import compiled_period

    plant, fast = HydraulicManipulatorPlant(plant_values), HydraulicManipulatorPlant(plant_values)
    integrate = compiled_period(fast)
    assert integrate is not None
    fast.integrate = integrate
    free = HydraulicManipulatorPlant({**plant_values, "end_stops": False})
    n = plant.n
    u = np.array([1.0, -1.0, 1.0])  # joint 2's cylinder lowers the arm to its lower limit
    stop = np.where(u > 0.0, plant.rigid_body.upper_limit, plant.rigid_body.lower_limit)
    for _ in range(2000):  # 2 s at full travel: each joint reaches its stop
        for p in (plant, fast, free):
            p.step(u)
    y, v = plant.x[:n], plant.x[n:2 * n]
    assert np.array_equal(y, stop) and np.all(v == 0.0), (y, v)
    assert np.all(np.abs(free.x[:n] - stop) > 0.1) and np.all(np.sign(free.x[:n] - stop) == np.sign(u))
    assert np.max(np.abs(fast.x - plant.x) / (np.abs(plant.x) + 1.0)) < 1e-9  # both engines stop alike
    for _ in range(300):  # the pressure the stop held at relief turns first
        plant.step(-u)
    assert np.all(np.abs(plant.x[:n]) < np.abs(stop)) and np.all(np.sign(plant.x[n:2 * n]) == -np.sign(u))
