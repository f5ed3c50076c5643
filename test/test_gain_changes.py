"""Run-time gain changes (``gains.*``, ``pid.*``) take effect bumplessly: the command does not step at
the change, and a sequence of changes restored to the start leaves the loop tracking as it was."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from hydro_common.params_file import node_params
from hydro_controller.factory import make_controller
from hydro_model.common import joint_count
from hydro_model.trajectories import trajectory_from_params
from hydro_plant.plant import HydraulicManipulatorPlant, measure

PERIOD_S = 1e-3


def run(sections: dict[str, Any], kind: str, duration: float, changes: dict[int, dict[str, Any]],
        hand_over: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """The loop of ``kind`` for ``duration`` [s], ``changes[k]`` set as run-time gains before the
    update of period ``k``. Returns the tracking error [rad] and the commands, one row per period.
    ``hand_over=False`` drops the hand-over (the change steps the command): the test's contrast."""
    plant = HydraulicManipulatorPlant(node_params(sections, "plant"))
    n = joint_count(node_params(sections, "plant"))
    trajectory = trajectory_from_params(node_params(sections, "trajectory"), n)
    law = make_controller(node_params(sections, "controller"), kind)
    steps = round(duration / PERIOD_S)
    error, commands = np.zeros((steps, n)), np.zeros((steps, n))
    for k in range(steps):
        t = k * PERIOD_S
        state, ref = measure(plant), trajectory.sample(t)
        if k in changes:
            law.set_gains(changes[k])
            if not hand_over:
                law._retuned_from = None
        error[k] = state.position - ref.position
        commands[k] = u = law.update(t, state, ref)
        plant.command(u, 0.0)
        plant.advance()
    return error, commands


def gains_of(sections: dict[str, Any], prefix: str) -> dict[str, list[float]]:
    values = node_params(sections, "controller")
    return {key: list(np.asarray(value, dtype=float) * np.ones(3)) for key, value in values.items()
            if key.startswith(prefix)}


def scaled(gains: dict[str, list[float]], factors: dict[str, float]) -> dict[str, list[float]]:
    return {key: [v * factors[key] for v in gains[key]] for key in factors}


C1_CHANGE = {"gains.k2": 0.5, "gains.k3": 2.0, "gains.ks": 2.0, "gains.beta2": 3.0, "gains.kr2": 3.0}
PID_CHANGE = {"pid.kp": 2.0, "pid.ki": 0.3, "pid.kd": 3.0}


@pytest.mark.parametrize(("kind", "prefix", "factors"), [("mrbfnn_rise", "gains.", C1_CHANGE),
                                                         ("pid", "pid.", PID_CHANGE)])
def test_a_gain_change_does_not_step_the_command(paper_sections: dict[str, Any], kind: str, prefix: str,
                                                 factors: dict[str, float]) -> None:
    """At the change the command moves no more than in the periods before it; without the hand-over
    the same change steps it by far more (so the bound can fail)."""
    at = 1500
    change = {at: scaled(gains_of(paper_sections, prefix), factors)}
    _, smooth = run(paper_sections, kind, 1.6, change)
    _, stepped = run(paper_sections, kind, 1.6, change, hand_over=False)
    before = np.abs(np.diff(smooth[at - 200:at], axis=0)).max()
    jump = np.abs(smooth[at + 1] - smooth[at]).max()  # the first command on the new gains
    naive = np.abs(stepped[at + 1] - stepped[at]).max()
    print(kind, f"largest step in the 200 periods before {before:.2e}, at the change {jump:.2e}, "
          f"without the hand-over {naive:.2e}")
    assert jump <= 2.0 * before + 1e-4, (jump, before)
    assert naive > 5.0 * jump, (naive, jump)


def test_a_sequence_of_changes_restored_leaves_the_loop_where_it_was(paper_sections: dict[str, Any]) -> None:
    """C1: five changes 0.3 s apart, then every gain back to its start. No change steps the command
    (without the hand-over they kick the valves by 0.014-0.073), and a second later the tracking
    error is that of the run without changes, without chatter."""
    start = gains_of(paper_sections, "gains.")
    factors = [{"gains.k1": 3.0}, {"gains.beta2": 5.0}, {"gains.k3": 0.3}, {"gains.kr2": 4.0}, {"gains.ks": 0.5}]
    changes: dict[int, dict[str, Any]] = {1000 + 300 * i: scaled(start, f) for i, f in enumerate(factors)}
    changes[2500] = start
    clean_error, clean_u = run(paper_sections, "mrbfnn_rise", 4.0, {})
    error, u = run(paper_sections, "mrbfnn_rise", 4.0, changes)
    during = slice(1000, 2600)
    kick = np.abs(np.diff(u[during], axis=0)).max(axis=0)
    clean_kick = np.abs(np.diff(clean_u[during], axis=0)).max(axis=0)
    assert np.all(kick <= 5.0 * clean_kick + 1e-4), (kick, clean_kick)
    tail = slice(3500, 4000)
    clean_rms = np.sqrt(np.mean(clean_error[tail] ** 2, axis=0))
    rms = np.sqrt(np.mean(error[tail] ** 2, axis=0))
    rate = np.abs(np.diff(u[tail], axis=0)).max(axis=0)
    clean_rate = np.abs(np.diff(clean_u[tail], axis=0)).max(axis=0)
    print("RMS after [mrad]", rms * 1e3, "clean", clean_rms * 1e3, "command step", rate, "clean", clean_rate)
    assert np.all(rms <= 1.5 * clean_rms + 2e-5), (rms, clean_rms)
    assert np.all(rate <= 2.0 * clean_rate + 1e-3), (rate, clean_rate)
