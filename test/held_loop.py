"""The realtime loop as the plant node sees it, without ROS: commands stalled and short safe holds.

Shared by the tests of what such holds do to the laws (test_anti_windup.py, test_short_holds.py).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hydro_plant.plant import HydraulicManipulatorPlant, measure


def stall_schedule(duration: float, period: float, gap: tuple[float, float], length: Any,
                   rng: np.random.Generator) -> dict[int, int]:
    """``{first period: periods}`` of the controller's stalls: one every ``gap`` [s] (uniform), each
    ``length(rng)`` periods long."""
    stalls, t = {}, rng.uniform(*gap)
    while t < duration:
        stalls[round(t / period)] = int(length(rng))
        t += rng.uniform(*gap)
    return stalls


def run_held_loop(plant: HydraulicManipulatorPlant, trajectory: Any, law: Any, duration: float,
                  stalls: dict[int, int], delay: float) -> tuple[np.ndarray, np.ndarray]:
    """Each command acts ``delay`` [s] after its sample. From each period of ``stalls`` on, the
    controller's commands are held back for that many periods (it answers every sample, as if its
    commands acted) and then come out together. The plant's command timeout (3 periods after the
    last arrival) nulls and locks the valves meanwhile, as ``PlantNode`` does, and the next command
    releases them. Returns the tracking error [rad] and the commands, one row per period."""
    n, period = plant.n, plant.control_period
    steps = round(duration / period)
    pending: list[tuple[float, np.ndarray]] = []
    last_arrival, stall_until, held = 0.0, -1, False
    error, commands = np.zeros((steps, n)), np.zeros((steps, n))
    for k in range(steps):
        t_k = k * period
        state, ref = measure(plant), trajectory.sample(t_k)
        error[k] = state.position - ref.position
        if k in stalls:
            stall_until = k + stalls[k]
        commands[k] = u = law.update(t_k, state, ref)
        pending.append(((stall_until if k < stall_until else k) * period + delay, u))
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
    return error, commands
