"""Why the controller estimates ``y_ddot`` from its model on the wall clock
(``acceleration.realtime_source``, docs/robustness.md "Short holds").

A ROS-free loop as the realtime plant sees it. Each command acts 0.9 ms after its sample, and the
law knows that delay. Every 0.3-0.9 s the controller's answers are held back for 6 periods and
then come out together. Meanwhile a 3-period command timeout nulls and locks the valves (a short
safe hold; the arm node's default timeout is 20 periods), and the next command releases them.
With the differentiated estimate, C1 falls into a full-travel chatter on joints 2 and 3 that it
keeps between the holds. With the model's estimate it tracks as without holds.
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
from held_loop import run_held_loop, stall_schedule

from hydro_common.params_file import node_params
from hydro_controller.factory import make_controller
from hydro_model.trajectories import trajectory_from_params
from hydro_plant.plant import HydraulicManipulatorPlant

DELAY = 0.0009
DURATION = 10.0
STARTUP = 7.0


def held_loop(sections: dict[str, Any], source: str, stall: int) -> tuple[np.ndarray, np.ndarray]:
    """C1's RMS error after start-up [rad] per joint, and the share of its commands at full travel."""
    sections = copy.deepcopy(sections)
    sections["controller"]["acceleration.source"] = source
    sections["controller"]["timing.actuation_delay"] = DELAY
    plant = HydraulicManipulatorPlant(node_params(sections, "plant"))
    trajectory = trajectory_from_params(node_params(sections, "trajectory"), plant.n)
    law = make_controller(node_params(sections, "controller"))
    stalls = (stall_schedule(DURATION, plant.control_period, (0.3, 0.9), lambda rng: stall,
                             np.random.default_rng(1)) if stall else {})
    error, commands = run_held_loop(plant, trajectory, law, DURATION, stalls, DELAY)
    after = round(STARTUP / plant.control_period)
    rms = np.sqrt(np.mean(error[after:] ** 2, axis=0))
    return rms, np.mean(np.abs(commands[after:]) >= 0.999, axis=0)


def test_short_holds_throw_the_differentiated_estimate_into_chatter_and_not_the_models(
        paper_sections: dict[str, Any]) -> None:
    quiet, _ = held_loop(paper_sections, "differentiated", 0)
    chatter, saturated = held_loop(paper_sections, "differentiated", 6)
    modelled, model_saturated = held_loop(paper_sections, "model", 6)
    print(f"no holds {quiet * 1e3}, holds {chatter * 1e3} (full travel {saturated}), "
          f"holds with the model's y_ddot {modelled * 1e3} (full travel {model_saturated}) mrad")
    # measured: 0.046 / 0.18 without holds, 2.7 / 7.0 with them (96 % / 76 % of commands at full travel)
    assert np.all(chatter[1:] > 10 * quiet[1:]), (chatter, quiet)
    assert np.all(saturated[1:] > 0.5), saturated
    # measured: 0.065 / 0.23, no command at full travel
    assert np.all(modelled[1:] < 2.5 * quiet[1:]), (modelled, quiet)
    assert np.all(model_saturated[1:] < 0.01), model_saturated
