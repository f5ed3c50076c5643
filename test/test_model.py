"""Plant model: rigid-body properties, actuator kinematics, valve directions, energy balance."""

from __future__ import annotations

import numpy as np
import pytest

from hydro_plant.plant import HydraulicManipulatorPlant

RNG = np.random.default_rng(7)


def workspace_samples(plant: HydraulicManipulatorPlant, count: int = 200) -> np.ndarray:
    lo, hi = plant.rigid_body.lower_limit, plant.rigid_body.upper_limit
    return lo + (hi - lo) * RNG.random((count, plant.n))


def test_mass_matrix_symmetric_positive_definite(plant_values):
    plant = HydraulicManipulatorPlant(plant_values)
    for q in workspace_samples(plant):
        M = plant.rigid_body.mass_matrix(q)
        assert np.allclose(M, M.T, rtol=0, atol=1e-12)
        assert np.linalg.eigvalsh(M).min() > 0.1  # kg m^2: no near-singular configuration


def test_mdot_minus_2c_is_skew_symmetric(plant_values):
    plant = HydraulicManipulatorPlant(plant_values)
    rb = plant.rigid_body
    eps = 1e-6
    for q in workspace_samples(plant, 50):
        v = RNG.normal(size=plant.n)
        M_dot = (rb.mass_matrix(q + eps * v) - rb.mass_matrix(q - eps * v)) / (2 * eps)
        N = M_dot - 2.0 * rb.coriolis_matrix(q, v)
        assert np.max(np.abs(N + N.T)) < 1e-6 * max(1.0, np.max(np.abs(M_dot)))
        # and C v + G is what the dynamics use
        assert np.allclose(rb.coriolis_matrix(q, v) @ v + rb.gravity(q), rb.nonlinear_effects(q, v), atol=1e-9)


def test_lever_arm_is_derivative_of_actuator_displacement(plant_values):
    plant = HydraulicManipulatorPlant(plant_values)
    lk = plant.hydraulics.linkage
    assert lk.kinds == ["motor", "cylinder", "cylinder"]
    h = 1e-6
    for q in workspace_samples(plant, 50):
        _xs, S, dS = lk.kinematics(q)
        fd = (lk.displacement(q + h) - lk.displacement(q - h)) / (2 * h)
        assert np.allclose(S, fd, rtol=1e-7, atol=1e-10)
        S_p = lk.kinematics(q + h)[1]
        S_m = lk.kinematics(q - h)[1]
        assert np.allclose(dS, (S_p - S_m) / (2 * h), rtol=1e-6, atol=1e-9)
    # a motor: x_s = y, S = 1
    q = workspace_samples(plant, 1)[0]
    assert lk.displacement(q)[0] == q[0] and lk.kinematics(q)[1][0] == 1.0


def test_positive_valve_opening_raises_p1_and_lowers_p2(plant_values):
    plant = HydraulicManipulatorPlant(plant_values)
    s = plant.state
    h = plant.hydraulics
    xs = h.linkage.displacement(s.position)
    zero = np.zeros(plant.n)
    p1_dot0, p2_dot0 = h.pressure_derivatives(zero, s.pressure_1, s.pressure_2, xs, zero)
    p1_dot, p2_dot = h.pressure_derivatives(np.full(plant.n, 0.2), s.pressure_1, s.pressure_2, xs, zero)
    assert np.all(p1_dot > p1_dot0) and np.all(p2_dot < p2_dot0)
    p1_dot, p2_dot = h.pressure_derivatives(np.full(plant.n, -0.2), s.pressure_1, s.pressure_2, xs, zero)
    assert np.all(p1_dot < p1_dot0) and np.all(p2_dot > p2_dot0)
    # and the closed loop of plant.step: a positive command moves every joint the positive way
    plant.step(np.zeros(plant.n))
    y0 = plant.state.position
    for _ in range(50):
        plant.step(np.full(plant.n, 0.3))
    assert np.all(plant.state.position > y0)


def test_pressures_stay_within_return_and_supply(plant_values):
    plant = HydraulicManipulatorPlant(plant_values)
    h = plant.hydraulics
    for _ in range(400):  # full opening against the joint: chambers hit supply and return
        plant.step(np.ones(plant.n))
        s = plant.state
        assert np.all(np.isfinite(plant.x))
        for p in (s.pressure_1, s.pressure_2):
            assert np.all(p >= h.pr) and np.all(p <= h.ps)


def conservative(values: dict) -> dict:
    v = dict(values)
    n = len(v["joint_names"])
    v.update({"friction.viscous": [0.0] * n, "friction.coulomb": [0.0] * n,
              "hydraulics.leakage_coefficient": [0.0] * n, "disturbance.enabled": False, "payload.mass": 0.0})
    return v


@pytest.mark.parametrize("kinds", [["motor", "cylinder", "cylinder"], ["motor", "motor", "motor"]])
def test_energy_is_conserved_with_closed_valves(plant_values, kinds):
    v = conservative(plant_values)
    if kinds == ["motor"] * 3:
        v.update({"actuator.kind": kinds, "actuator.area_1": [1e-4, 1e-4, 5e-5],
                  "actuator.area_2": [1e-4, 1e-4, 5e-5], "actuator.volume_1": [1.5e-3] * 3,
                  "actuator.volume_2": [1.5e-3] * 3, "load_holding.rod_clamp_force": [0.0] * 3})  # no rods
    drifts = {}
    for substeps in (2, 4):
        v["integration.substeps"] = substeps
        plant = HydraulicManipulatorPlant(v)
        n = plant.n
        plant.x[n:2 * n] = [0.3, -0.4, 0.5]  # set it swinging on its oil springs
        e0 = plant.total_energy()
        kinetic0 = plant.rigid_body.kinetic_energy(plant.state.position, plant.state.velocity)
        drift = 0.0
        for _ in range(2000):  # 2 s
            plant.step(np.zeros(n))
            drift = max(drift, abs(plant.total_energy() - e0))
        drifts[substeps] = drift / kinetic0
    # Energy sloshes between links and oil (~6 J). With the default 2 substeps (0.5 ms) the total
    # stays within 2e-5 of that; halving the step shrinks the drift like RK4's local error
    # (h^5, 32x), so the model itself conserves energy and what is left is integration error.
    assert drifts[2] < 2e-5, drifts
    assert drifts[4] < drifts[2] / 10.0, drifts
