"""The plant's safe state: valves to null and the load-holding valves locked hold the arm still.

The paper scenario runs under C1; at the fault the valves go to null and the load-holding valves
lock (what the plant node does on a command timeout or a deactivate). The arm must come to rest
within 0.3 s and then drift less than 5 mrad over 10 s, with the eq. (43) disturbances still on.
The same fault with the valves at null but nothing locked drifts far more (the test can fail).
"""

from __future__ import annotations

import numpy as np
import pytest

from hydro_common.errors import ConfigError
from hydro_common.params_file import node_params, read_params_file
from hydro_controller.factory import make_controller
from hydro_model.trajectories import trajectory_from_params
from hydro_plant.plant import HydraulicManipulatorPlant, measure
from ros_helpers import CONFIG

DT = 1e-3
REST_S = 0.3
HOLD_S = 10.0
REST_SPEED = 1e-3  # rad/s: "at rest"


def _run_to_fault(fault_s: float) -> HydraulicManipulatorPlant:
    sections = read_params_file(CONFIG)
    plant = HydraulicManipulatorPlant(node_params(sections, "plant"))
    controller = make_controller(node_params(sections, "controller"))
    reference = trajectory_from_params(node_params(sections, "trajectory"), plant.n)
    for k in range(round(fault_s / DT)):
        plant.step(controller.update(k * DT, measure(plant), reference.sample(k * DT)))
    return plant


def _hold(plant: HydraulicManipulatorPlant, lock: bool, rest_s: float = REST_S) -> tuple[np.ndarray, np.ndarray]:
    """Valves to null (and locked), then ``rest_s`` + HOLD_S of positions and velocities."""
    plant.override(np.zeros(plant.n))
    if lock:
        plant.lock()
    q, v = [], []
    for _ in range(round((rest_s + HOLD_S) / DT)):
        plant.step(np.zeros(plant.n))
        q.append(plant.x[:plant.n].copy())
        v.append(plant.x[plant.n:2 * plant.n].copy())
    return np.array(q), np.array(v)


# mid-stroke (0.03 rad/s); at the reference's top speed (t = 4 pi, 0.125 rad/s), where joint 2 rings
# at its hydraulic resonance (about 10 Hz, the oil column on the link inertia, damping ratio about
# 0.1 from friction alone) and needs 0.45 s to stay below 1e-3 rad/s: measured, see docs/safety.md
@pytest.mark.parametrize(("fault_s", "rest_s"), [(4.0, REST_S), (12.6, 0.5)])
def test_locked_arm_comes_to_rest_and_holds(fault_s: float, rest_s: float) -> None:
    plant = _run_to_fault(fault_s)
    assert np.abs(plant.x[plant.n:2 * plant.n]).max() > 0.02  # it was moving
    q, v = _hold(plant, lock=True, rest_s=rest_s)
    assert plant.locked
    rest = round(rest_s / DT)
    assert np.abs(v[rest - 1:]).max() < REST_SPEED, np.abs(v[rest - 1:]).max(axis=0)
    drift = np.abs(q[-1] - q[rest - 1])
    assert drift.max() < 5e-3, drift
    assert np.abs(q - q[rest - 1]).max() < 5e-3  # not only at the end


def test_without_the_lock_the_arm_drifts() -> None:
    plant = _run_to_fault(4.0)
    q, _ = _hold(plant, lock=False)
    rest = round(REST_S / DT)
    drift = np.abs(q[-1] - q[rest - 1])
    assert drift[0] > 0.5, drift  # joint 1: the flow disturbance drives the motor through the null valve
    assert drift.max() > 20 * 5e-3


def test_unlock_gives_the_model_back() -> None:
    sections = read_params_file(CONFIG)
    locked = HydraulicManipulatorPlant(node_params(sections, "plant"))
    free = HydraulicManipulatorPlant(node_params(sections, "plant"))
    locked.lock()
    locked.unlock()
    for plant in (locked, free):
        for _ in range(200):
            plant.step(np.array([0.2, -0.1, 0.1]))
    assert np.array_equal(locked.x, free.x)  # bit for bit: unlocking restores every coefficient


def test_lock_is_off_unless_enabled_and_checked() -> None:
    values = node_params(read_params_file(CONFIG), "plant")
    off = HydraulicManipulatorPlant({**values, "load_holding.enabled": False})
    off.lock()
    assert not off.locked
    with pytest.raises(ConfigError) as info:
        HydraulicManipulatorPlant({**values, "load_holding.internal_leakage_share": [1.5, 0.0, 0.0]})
    assert info.value.key == "plant.load_holding.internal_leakage_share[0]"


def main() -> None:
    """Print the table of docs/safety.md: ``python test/test_safety.py``."""
    print("| fault at [s] | speed at the fault [rad/s] | at rest after [s] | drift over the next 10 s [mrad] | "
          "without the lock [mrad] |")
    print("|---|---|---|---|---|")
    for fault_s in (4.0, 9.0, 12.6):
        plant = _run_to_fault(fault_s)
        speed = np.abs(plant.x[plant.n:2 * plant.n]).max()
        q, v = _hold(plant, lock=True, rest_s=1.0)
        moving = np.nonzero(np.abs(v).max(axis=1) >= REST_SPEED)[0]
        rest = (moving[-1] + 1) if moving.size else 0
        drift = 1e3 * np.abs(q[min(rest + round(HOLD_S / DT), len(q) - 1)] - q[rest])
        q_open, _ = _hold(_run_to_fault(fault_s), lock=False, rest_s=REST_S)
        open_drift = 1e3 * np.abs(q_open[-1] - q_open[round(REST_S / DT) - 1])
        print(f"| {fault_s:g} | {speed:.3f} | {rest * DT:.2f} | {', '.join(f'{d:.2f}' for d in drift)} | "
              f"{', '.join(f'{d:.0f}' for d in open_drift)} |")


if __name__ == "__main__":
    main()
