"""C1's anti-windup (``controller.anti_windup``): where the valve saturates, the integrals and weights
do not take the steps that push the command further beyond it, and a realtime-like loop with the
plant's safe holds no longer makes joint 1 run away."""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import pytest

from hydro_common.params_file import node_params
from hydro_controller.factory import make_controller
from hydro_model.common import joint_count
from hydro_model.trajectories import trajectory_from_params
from hydro_plant.plant import HydraulicManipulatorPlant, measure


def build(sections: dict[str, Any], anti_windup: bool) -> tuple[HydraulicManipulatorPlant, Any, Any]:
    sections = copy.deepcopy(sections)
    sections["controller"]["anti_windup"] = anti_windup
    plant = HydraulicManipulatorPlant(node_params(sections, "plant"))
    n = joint_count(node_params(sections, "plant"))
    return plant, trajectory_from_params(node_params(sections, "trajectory"), n), make_controller(
        node_params(sections, "controller"))


def held_loop(sections: dict[str, Any], anti_windup: bool, duration: float, seed: int) -> np.ndarray:
    """The realtime loop as the plant node sees it on a loaded machine, without ROS: each command
    acts from 0.5 ms after its sample; every 0.5-1 s the controller's commands are held back for
    20-100 periods (it answers every sample, as if its commands acted) and come out together; the
    plant's command timeout (3 periods after the last arrival) nulls and locks the valves meanwhile,
    as ``PlantNode`` does, and the next command releases them. Returns the tracking error [rad]."""
    plant, trajectory, controller = build(sections, anti_windup)
    n, period = plant.n, plant.control_period
    steps = round(duration / period)
    rng = np.random.default_rng(seed)
    stalls, t = {}, rng.uniform(0.5, 1.0)
    while t < duration:
        stalls[round(t / period)] = int(rng.integers(20, 101))
        t += rng.uniform(0.5, 1.0)
    pending: list[tuple[float, np.ndarray]] = []
    last_arrival, stall_until, held = 0.0, -1, False
    error = np.zeros((steps, n))
    for k in range(steps):
        t_k = k * period
        state, ref = measure(plant), trajectory.sample(t_k)
        error[k] = state.position - ref.position
        if k in stalls:
            stall_until = k + stalls[k]
        u = controller.update(t_k, state, ref)
        arrival = (stall_until if k < stall_until else k) * period + 0.5e-3
        pending.append((arrival, u))
        while pending and pending[0][0] < t_k + period:
            arrival, u = pending.pop(0)
            if held:
                plant.unlock()
                held = False
            plant.command(u, max(0.0, arrival - t_k))
            last_arrival = arrival
        if k > 5 and t_k + period - last_arrival > 3 * period + 1e-9:
            plant.override(np.zeros(n))
            plant.lock()
            held = True
        plant.advance()
    return error


def test_the_safe_holds_of_a_loaded_loop_no_longer_make_joint_1_run_away(paper_sections: dict[str, Any]) -> None:
    """Without the anti-windup, joint 1's integrals wind up against its saturated valve through the
    holds and it runs away (measured: 0.43 rad at 8 s, 1.3 rad at 10 s, in the realtime runs too);
    with it, joint 1 stays within 11 mrad and joints 2 and 3 track no worse."""
    wound = np.abs(held_loop(paper_sections, False, 10.0, seed=1)).max(axis=0)
    assert wound[0] > 0.3, wound  # the scenario does wind the paper's law up
    kept = np.abs(held_loop(paper_sections, True, 10.0, seed=1)).max(axis=0)
    assert kept[0] < 0.03, kept  # measured 8.8 mrad
    assert np.all(kept[1:] < 1.5 * wound[1:]), (kept, wound)


def test_saturated_steps_never_push_further_beyond(paper_sections: dict[str, Any]) -> None:
    """Through the start of a run with the valves driven into saturation (a sluggish plant), every
    integral step taken on a saturated joint moves the command back towards the valve's travel."""
    sections = copy.deepcopy(paper_sections)
    sections["plant"]["valve.time_constant"] = [0.02, 0.02, 0.02]  # the law assumes a fast valve
    plant, trajectory, wrapper = build(sections, True)
    controller = getattr(wrapper, "inner", wrapper)  # the law itself (a delay compensation wraps it)
    saturated = 0
    for k in range(1500):
        t = k * plant.control_period
        state = measure(plant)
        before = controller.integrals.copy()
        u = wrapper.update(t, state, trajectory.sample(t))
        raw = controller.signal_array[12]
        S_sign = np.sign(controller.hyd.linkage.kinematics(state.position)[1])
        for i in np.flatnonzero(np.abs(raw) >= 1.0):
            saturated += 1
            beyond = np.sign(raw[i])
            assert beyond * (controller.integrals[1, i] - before[1, i]) <= 0.0, (k, i)  # du/du_s2 > 0
            assert beyond * (controller.integrals[0, i] - before[0, i]) * S_sign[i] <= 0.0, (k, i)
        plant.command(u, 0.0)
        plant.advance()
    assert saturated > 50, saturated  # the path was exercised


@pytest.mark.parametrize("kind", ["mrbfnn_rise", "rise_only"])
def test_the_ideal_loop_does_not_saturate_so_nothing_changes(paper_sections: dict[str, Any], kind: str) -> None:
    runs = []
    for anti_windup in (True, False):
        sections = copy.deepcopy(paper_sections)
        sections["controller"]["controller_type"] = kind
        plant, trajectory, controller = build(sections, anti_windup)
        err = []
        for k in range(2000):
            t = k * plant.control_period
            state = measure(plant)
            ref = trajectory.sample(t)
            plant.command(controller.update(t, state, ref), 0.0)
            plant.advance()
            err.append(state.position - ref.position)
        runs.append(np.array(err))
    np.testing.assert_allclose(runs[0], runs[1], rtol=0, atol=1e-12)
