"""The plant's sensors: noise statistics, quantisation, seed repeatability, and hydro-sim scoring
the truth while the controller sees the measurement."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from hydro_analysis.sim import simulate
from hydro_common.errors import ConfigError
from hydro_plant.plant import HydraulicManipulatorPlant, measure, truth
from hydro_plant.sensors import sensors_ideal

NOISE = {"sensors.position_noise": [1e-5, 2e-5, 3e-5], "sensors.velocity_noise": [1e-3, 2e-3, 5e-4],
         "sensors.pressure_noise": [5e4, 1e5, 2e4], "sensors.seed": 7}


def readings(values: dict[str, Any], steps: int) -> tuple[np.ndarray, np.ndarray]:
    """(measured, true) ``[y, y_dot, p1, p2]`` rows per sample, valves held at a small opening."""
    plant = HydraulicManipulatorPlant(values)
    meas, true = [], []
    for _ in range(steps):
        m, t = measure(plant), truth(plant)
        meas.append(np.concatenate([m.position, m.velocity, m.pressure_1, m.pressure_2]))
        true.append(np.concatenate([t.position, t.velocity, t.pressure_1, t.pressure_2]))
        plant.step(np.full(plant.n, 0.01))
    return np.array(meas), np.array(true)


def test_ideal_sensors_read_the_truth(plant_values):
    meas, true = readings(plant_values, 50)
    assert np.array_equal(meas, true)
    assert sensors_ideal(plant_values, 3)
    assert not sensors_ideal({**plant_values, **NOISE}, 3)


def test_noise_is_white_zero_mean_with_the_set_deviation_per_joint_and_quantity(plant_values):
    steps = 4000
    meas, true = readings({**plant_values, **NOISE}, steps)
    e = meas - true
    std = np.concatenate([NOISE["sensors.position_noise"], NOISE["sensors.velocity_noise"],
                          NOISE["sensors.pressure_noise"], NOISE["sensors.pressure_noise"]])
    z = e / std
    # N = 4000: the sample std is within 5 % and the mean within 0.1 std with a wide margin (~4.5 sigma)
    np.testing.assert_allclose(z.std(axis=0), 1.0, atol=0.05)
    assert np.all(np.abs(z.mean(axis=0)) < 0.07)
    lag1 = np.mean(z[1:] * z[:-1], axis=0)  # white: no correlation from one sample to the next
    assert np.all(np.abs(lag1) < 0.07)
    corr = np.corrcoef(z.T) - np.eye(12)  # independent channels (p1 and p2 too)
    assert np.abs(corr).max() < 0.07
    # the measured effort is eq. (14) of the measured angle and pressures
    plant = HydraulicManipulatorPlant({**plant_values, **NOISE})
    m = measure(plant)
    np.testing.assert_array_equal(m.effort, plant.hydraulics.joint_torque(m.position, m.pressure_1, m.pressure_2))


def test_angle_quantisation(plant_values):
    q = np.array([2 * np.pi / 2**20, 1e-4, 0.0])  # the last joint: no quantiser
    meas, true = readings({**plant_values, "sensors.position_resolution": list(q)}, 300)
    y, y_true = meas[:, :3], true[:, :3]
    steps = y[:, :2] / q[:2]
    np.testing.assert_allclose(steps, np.round(steps), rtol=0, atol=1e-6)
    assert np.all(np.abs(y[:, :2] - y_true[:, :2]) <= q[:2] / 2 * (1 + 1e-9))
    assert np.array_equal(y[:, 2], y_true[:, 2]) and np.array_equal(meas[:, 3:], true[:, 3:])
    assert np.any(y[:, 1] != y_true[:, 1])  # the arm moved across quantisation steps
    assert len(np.unique(y[:, 1])) > 3


def test_a_seed_repeats_the_noise_and_another_seed_does_not(plant_values):
    a, _ = readings({**plant_values, **NOISE}, 200)
    b, _ = readings({**plant_values, **NOISE}, 200)
    c, _ = readings({**plant_values, **NOISE, "sensors.seed": 8}, 200)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    plant = HydraulicManipulatorPlant({**plant_values, **NOISE})
    first = measure(plant).position
    assert np.array_equal(measure(plant).position, first)  # one draw per sample, however often it is read
    plant.step(np.zeros(3))
    plant.reset()
    assert np.array_equal(measure(plant).position, first)  # reset restarts the sequence


def test_hydro_sim_scores_the_truth_and_the_controller_sees_the_measurement(sections):
    noisy = simulate(sections, None, 0.5, overrides={"plant": dict(NOISE)})
    ideal = simulate(sections, None, 0.5)
    s = noisy.series
    assert not np.array_equal(s["position"], s["measured_position"])
    noise = s["measured_position"] - s["position"]
    np.testing.assert_allclose(noise.std(axis=0), NOISE["sensors.position_noise"], rtol=0.2)
    # the metrics are of the true error
    err = s["position"] - s["reference"]
    assert noisy.metrics()["joints"][2]["max_abs"] == pytest.approx(np.abs(err[:, 2]).max(), rel=1e-12)
    assert not np.array_equal(s["command"], ideal.series["command"])  # the controller saw the noise
    assert "measured_position" not in ideal.series


def test_sensor_parameter_errors(plant_values):
    with pytest.raises(ConfigError, match=r"plant\.sensors\.velocity_noise\[1\].*>= 0"):
        HydraulicManipulatorPlant({**plant_values, "sensors.velocity_noise": [0.0, -1.0, 0.0]})
    with pytest.raises(ConfigError, match=r"plant\.sensors\.position_noise.*3 entries"):
        HydraulicManipulatorPlant({**plant_values, "sensors.position_noise": [1e-5]})
    with pytest.raises(ConfigError, match=r"plant\.sensors\.seed.*integer"):
        HydraulicManipulatorPlant({**plant_values, "sensors.seed": 1.5})
