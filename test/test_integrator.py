"""The fixed-step integrator against a tight-tolerance reference solve (scipy Radau, rtol 1e-10)."""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

from hydro_controller.factory import make_controller
from hydro_model.trajectories import trajectory_from_params
from hydro_plant.plant import HydraulicManipulatorPlant, measure

# The bound this project states for the default integration (RK4, 2 substeps per 1 ms period) on
# the paper scenario in closed loop: joint angles within 1e-8 rad, velocities within 1e-5 rad/s and
# chamber pressures within 5 Pa of the reference solution over 0.3 s with C1 driving the valves.
BOUND_POSITION = 1e-8
BOUND_VELOCITY = 1e-5
BOUND_PRESSURE = 5.0


def test_fixed_step_meets_its_bound_against_radau(plant_values, controller_values):
    plant = HydraulicManipulatorPlant(plant_values)
    controller = make_controller(controller_values)
    trajectory = trajectory_from_params(plant_values, plant.n)
    dt = plant.control_period
    steps = 300
    commands, states = [], [plant.x.copy()]
    for k in range(steps):
        t = k * dt
        u = np.clip(controller.update(t, measure(plant), trajectory.sample(t)), -1.0, 1.0)
        commands.append(u)
        plant.step(u)
        states.append(plant.x.copy())
    n = plant.n
    atol = np.concatenate([np.full(2 * n, 1e-13), np.full(2 * n, 1e-4), np.full(2 * n, 1e-13)])
    x = states[0].copy()
    worst = np.zeros(3)
    for k, u in enumerate(commands):  # the same zero-order-hold command, period by period
        sol = solve_ivp(lambda t, x, u=u: plant.derivative(t, x, u), (k * dt, (k + 1) * dt), x, method="Radau",
                        rtol=1e-10, atol=atol)
        assert sol.success
        x = sol.y[:, -1]
        err = np.abs(x - states[k + 1])
        worst = np.maximum(worst, [err[:n].max(), err[n:2 * n].max(), err[2 * n:4 * n].max()])
    assert worst[0] < BOUND_POSITION, worst
    assert worst[1] < BOUND_VELOCITY, worst
    assert worst[2] < BOUND_PRESSURE, worst
    # the run is not trivial: the arm moved and the valves worked
    assert np.max(np.abs(np.array(commands))) > 1e-3
