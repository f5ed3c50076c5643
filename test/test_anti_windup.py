"""C1's anti-windup (``controller.anti_windup``): where the valve saturates, the integrals and weights
do not take the steps that push the command further beyond it, and a realtime-like loop with the
plant's safe holds no longer makes joint 1 run away."""

from __future__ import annotations

import copy
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from held_loop import run_held_loop, stall_schedule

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
    """The realtime loop on a loaded machine (held_loop.run_held_loop): each command acts from
    0.5 ms after its sample; every 0.5-1 s the controller's commands are held back for 20-100
    periods. Returns the tracking error [rad]."""
    plant, trajectory, controller = build(sections, anti_windup)
    stalls = stall_schedule(duration, plant.control_period, (0.5, 1.0), lambda rng: rng.integers(20, 101),
                            np.random.default_rng(seed))
    return run_held_loop(plant, trajectory, controller, duration, stalls, 0.5e-3)[0]


def test_the_safe_holds_of_a_loaded_loop_no_longer_make_joint_1_run_away(paper_sections: dict[str, Any]) -> None:
    """Without the anti-windup, joint 1's integrals wind up against its saturated valve through the
    holds and it runs away (measured: 0.43 rad at 8 s, 1.3 rad at 10 s, in the realtime runs too);
    with it, joint 1 stays within 11 mrad and joints 2 and 3 track no worse."""
    wound = np.abs(held_loop(paper_sections, False, 10.0, seed=1)).max(axis=0)
    assert wound[0] > 0.3, wound  # the scenario does wind the paper's law up
    kept = np.abs(held_loop(paper_sections, True, 10.0, seed=1)).max(axis=0)
    assert kept[0] < 0.03, kept  # measured 8.8 mrad
    assert np.all(kept[1:] < 1.5 * wound[1:]), (kept, wound)


def probe(law: Any, state: Any, reference: Any, saved: tuple[np.ndarray, ...], y_ddot: np.ndarray) -> np.ndarray:
    """The law's unsaturated command on ``state`` with its integrals and weights set to ``saved``, the
    same acceleration estimate, and nothing advanced (a step of 0 s); the law is left as it was."""
    kept = (law.integrals.copy(), law.w1.W.copy(), law.w2.W.copy(), law.signal_array.copy(), law.delta_t1_hat)
    step = law._tables.scalars[3]
    np.copyto(law.integrals, saved[0])
    np.copyto(law.w1.W, saved[1])
    np.copyto(law.w2.W, saved[2])
    law._tables.scalars[3] = 0.0
    try:
        xs, S, dS = law.hyd.linkage.kinematics(state.position)
        return np.array(law._law(state, reference, xs, S, dS, y_ddot), copy=True)
    finally:
        np.copyto(law.integrals, kept[0])
        np.copyto(law.w1.W, kept[1])
        np.copyto(law.w2.W, kept[2])
        np.copyto(law.signal_array, kept[3])
        law.delta_t1_hat, law._tables.scalars[3] = kept[4], step


def saturated_steps(sections: dict[str, Any], anti_windup: bool) -> Iterator[tuple[int, np.ndarray, np.ndarray,
                                                                                  np.ndarray]]:
    """1.5 s of the paper scenario with the valves driven into saturation (a sluggish plant: the law
    assumes a fast valve); for every update with a saturated joint, ``(k, u, u_before, u_after)``: its
    unsaturated command and the command recomputed (same inputs, nothing advanced) from the integrals
    and weights before and after it."""
    sections = copy.deepcopy(sections)
    sections["plant"]["valve.time_constant"] = [0.02, 0.02, 0.02]
    plant, trajectory, law = build(sections, anti_windup)
    for k in range(1500):
        t = k * plant.control_period
        state, reference = measure(plant), trajectory.sample(t)
        before = (law.integrals.copy(), law.w1.W.copy(), law.w2.W.copy())
        u = law.update(t, state, reference)
        raw, y_ddot = law.signal_array[12].copy(), law.signal_array[11].copy()
        if (np.abs(raw) >= 1.0).any():
            after = (law.integrals.copy(), law.w1.W.copy(), law.w2.W.copy())
            yield (k, raw, probe(law, state, reference, before, y_ddot), probe(law, state, reference, after, y_ddot))
        plant.command(u, 0.0)
        plant.advance()


def test_saturated_steps_never_push_further_beyond(paper_sections: dict[str, Any]) -> None:
    """What an update does to the integrals and weights of a saturated joint never moves that joint's
    command further beyond the valve's travel: the command from the state after the update is no
    further out than the one from the state before. Measured on the law itself, so a wrong sign in any
    of the four gates shows."""
    saturated = 0
    for k, raw, u_before, u_after in saturated_steps(paper_sections, True):
        np.testing.assert_allclose(u_before, raw, rtol=1e-9, atol=1e-12)  # the probe is the update's law
        for i in np.flatnonzero(np.abs(raw) >= 1.0):
            saturated += 1
            pushed = np.sign(raw[i]) * (u_after[i] - u_before[i])
            assert pushed <= 1e-9 * max(1.0, abs(u_before[i])), (k, i, u_before[i], u_after[i])
    assert saturated > 50, saturated  # the path was exercised


def test_without_it_the_steps_do_push_further(paper_sections: dict[str, Any]) -> None:
    """The same measure on the paper's law (anti_windup false): its steps do push saturated commands
    further out, so the test above can fail."""
    pushed_out = sum(int(np.sum((np.abs(raw) >= 1.0) & (np.sign(raw) * (u_after - u_before) > 1e-9)))
                     for _, raw, u_before, u_after in saturated_steps(paper_sections, False))
    assert pushed_out > 10, pushed_out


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
