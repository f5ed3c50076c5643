"""k2 paced by the interval between the law's updates (``timing.k2_interval_margin``), without ROS.

A loaded machine's controller answers only some samples; each command then acts for several
periods. These tests run the node's law (the factory's, on the wall clock: the compiled update)
against the simulator, each command acting 2 ms after its sample and its delay told exactly, with
only some samples answered.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from hydro_common.errors import ConfigError
from hydro_common.params_file import node_params
from hydro_controller.factory import make_controller
from hydro_model.trajectories import trajectory_from_params
from hydro_plant.plant import HydraulicManipulatorPlant, measure

DELAY_S = 2e-3


def run(sections: dict[str, Any], answered: list[bool], margin: float) -> tuple[np.ndarray, list[float]]:
    """C1 answering the samples ``answered`` marks; the largest error per joint after 2 s [rad] and
    the law's gain scale after each update."""
    plant = HydraulicManipulatorPlant(node_params(sections, "plant"))
    trajectory = trajectory_from_params(node_params(sections, "trajectory"), plant.n)
    p = node_params(sections, "controller")
    p["timing.k2_interval_margin"] = margin
    law = make_controller(p, "mrbfnn_rise", wall_time=True)
    worst, scales = np.zeros(plant.n), []
    for k, answer in enumerate(answered):
        t = k * plant.control_period
        if answer:
            law.set_sample_age(DELAY_S)
            plant.command(law.update(t, measure(plant), trajectory.sample(t)), after=DELAY_S)
            scales.append(law.gain_scale)
        plant.advance()
        if t >= 2.0:
            error = measure(plant).position - trajectory.sample(t + plant.control_period).position
            worst = np.maximum(worst, np.abs(error))
    return worst, scales


def test_at_one_update_a_period_k2_acts_as_set(sections: dict[str, Any]) -> None:
    every = [True] * 400
    paced, scales = run(sections, every, 1.0)
    unpaced, _ = run(sections, every, 0.0)
    assert set(scales) == {1.0}
    assert np.array_equal(paced, unpaced)


def test_every_third_sample_answered_c1_holds_with_k2_paced(sections: dict[str, Any]) -> None:
    """Without the pacing the arm goes into the oscillation between the valve stops (23.6 mrad on
    joint 3); with it, it tracks within 3.5 mrad."""
    third = [k % 3 == 0 for k in range(5000)]
    paced, scales = run(sections, third, 1.0)
    unpaced, _ = run(sections, third, 0.0)
    assert scales[-1] == pytest.approx(1.0 / 3.0, rel=1e-6)  # one period / three
    assert paced[2] < 5e-3, paced
    assert unpaced[2] > 10e-3, unpaced


def test_most_samples_skipped_at_random_c1_holds(sections: dict[str, Any]) -> None:
    """60 % of the samples skipped at random: 18-25 mrad on joint 3 unpaced (3 seeds)."""
    rng = np.random.default_rng(2)
    answered = list(rng.uniform(size=5000) >= 0.6)
    paced, scales = run(sections, answered, 1.0)
    unpaced, _ = run(sections, answered, 0.0)
    assert min(scales) < 1.0
    assert paced[2] < 5e-3, paced
    assert unpaced[2] > 10e-3, unpaced


def test_the_gain_reported_is_the_gain_set(sections: dict[str, Any]) -> None:
    p = node_params(sections, "controller")
    law = make_controller(p, "mrbfnn_rise", wall_time=True)
    inner = law.inner  # type: ignore[attr-defined]
    inner.pace(0.004)  # one update four periods after the previous: smoothed 1.6 ms, scale 0.625
    assert law.gain_scale < 1.0
    assert np.array_equal(law.gain("k2"), np.asarray(p["gains.k2"], dtype=float))
    assert np.allclose(inner.gains[1], np.asarray(p["gains.k2"]) * law.gain_scale)


@pytest.mark.parametrize("margin", [0.5, 0.999])
def test_a_margin_below_one_is_refused(sections: dict[str, Any], margin: float) -> None:
    p = node_params(sections, "controller")
    p["timing.k2_interval_margin"] = margin
    with pytest.raises(ConfigError, match=r"timing\.k2_interval_margin"):
        make_controller(p, "mrbfnn_rise", wall_time=True)
