"""The plant's safe state: valves to null and the load-holding valves locked hold the arm still.

The paper scenario runs under C1; at the fault the valves go to null and the load-holding valves
lock, the holding brake and the rod clamps engaging (what the plant node does on a command timeout
or a deactivate). The arm must come to rest within 0.3 s and then drift less than 5 mrad over 10 s,
with the eq. (43) disturbances still on, from mid-stroke and from the reference's top speed. The
same fault with the valves at null but nothing locked drifts far more, and without the rod clamps
the cylinders ring for longer than 0.3 s (the tests can fail).
"""

from __future__ import annotations

from functools import cache
from typing import Any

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
#: the reference's top speed, A_i * frequency (eq. 44 once its start-up ramp is over), at t = 4 pi
TOP_SPEED_S = 12.6


@cache
def _state_at_fault(fault_s: float) -> tuple[np.ndarray, int]:
    """The plant's state and step count after ``fault_s`` of the paper scenario under C1."""
    sections = read_params_file(CONFIG)
    plant = HydraulicManipulatorPlant(node_params(sections, "plant"))
    controller = make_controller(node_params(sections, "controller"))
    reference = trajectory_from_params(node_params(sections, "trajectory"), plant.n)
    for k in range(round(fault_s / DT)):
        plant.step(controller.update(k * DT, measure(plant), reference.sample(k * DT)))
    return plant.x.copy(), plant.steps


def _run_to_fault(fault_s: float, **overrides: Any) -> HydraulicManipulatorPlant:
    """A plant of the paper config (with ``overrides`` of its keys) in the scenario's state at ``fault_s``."""
    plant = HydraulicManipulatorPlant({**node_params(read_params_file(CONFIG), "plant"), **overrides})
    x, steps = _state_at_fault(fault_s)
    plant.x, plant.steps, plant.t = x.copy(), steps, steps * plant.control_period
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


def _top_speed() -> np.ndarray:
    """The reference's top speed per joint [rad/s] (eq. 44: A_i sin(w t) has the slope A_i w)."""
    values = node_params(read_params_file(CONFIG), "trajectory")
    return np.asarray(values["reference.amplitude"]) * values["reference.frequency"]


@pytest.mark.parametrize("fault_s", [4.0, TOP_SPEED_S])
def test_locked_arm_comes_to_rest_and_holds(fault_s: float) -> None:
    plant = _run_to_fault(fault_s)
    speed = np.abs(plant.x[plant.n:2 * plant.n])
    assert speed.max() > 0.02  # it was moving
    if fault_s == TOP_SPEED_S:
        assert np.all(speed > 0.98 * _top_speed()), speed  # every joint at its top speed
    q, v = _hold(plant, lock=True)
    assert plant.locked
    rest = round(REST_S / DT)
    assert np.abs(v[rest - 1:]).max() < REST_SPEED, np.abs(v[rest - 1:]).max(axis=0)
    drift = np.abs(q[-1] - q[rest - 1])
    assert drift.max() < 5e-3, drift
    assert np.abs(q - q[rest - 1]).max() < 5e-3  # not only at the end


def test_without_rod_clamps_the_cylinders_ring_past_the_limit() -> None:
    """Closed ports alone hold the cylinders, but from top speed the trapped oil and the link ring
    with only friction to damp them (docs/safety.md): still moving after 0.3 s, while the brake
    still stops the motor."""
    plant = _run_to_fault(TOP_SPEED_S, **{"load_holding.rod_clamp_force": [0.0, 0.0, 0.0]})
    _, v = _hold(plant, lock=True, rest_s=0.0)
    late = np.abs(v[round(REST_S / DT):round(1.0 / DT)]).max(axis=0)
    assert late[0] < REST_SPEED and late[1] > 3 * REST_SPEED, late


def test_a_slower_engagement_lets_the_arm_travel_further() -> None:
    """The brake and clamps reach their capacity over load_holding.engage_time: at once, the arm
    stops shorter than with the paper config's 0.1 s; both rest within the limit."""
    travel = []
    for engage in (0.0, 0.1):
        plant = _run_to_fault(TOP_SPEED_S, **{"load_holding.engage_time": [engage] * 3})
        start = plant.x[:plant.n].copy()
        q, v = _hold(plant, lock=True, rest_s=0.0)
        q, v = q[:round(1.0 / DT)], v[:round(1.0 / DT)]
        assert np.abs(v[round(REST_S / DT):]).max() < REST_SPEED
        travel.append(np.abs(q - start).max(axis=0))
    # joints 1 and 2; joint 3 rides on joint 2 (M(q) couples them), so how far it goes depends on how
    # abruptly joint 2 stops, not on its own clamp alone
    assert np.all(travel[1][:2] > 1.5 * travel[0][:2]), travel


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
    with pytest.raises(ConfigError) as info:  # joint 1 is a motor: no rod to clamp
        HydraulicManipulatorPlant({**values, "load_holding.rod_clamp_force": [1.0e4, 0.0, 0.0]})
    assert info.value.key == "plant.load_holding.rod_clamp_force[0]"
    with pytest.raises(ConfigError) as info:
        HydraulicManipulatorPlant({**values, "load_holding.engage_time": [0.1, -0.1, 0.1]})
    assert info.value.key == "plant.load_holding.engage_time[1]"


def _rest_time(v: np.ndarray) -> int:
    """Periods until every joint stays below REST_SPEED."""
    moving = np.nonzero(np.abs(v).max(axis=1) >= REST_SPEED)[0]
    return int(moving[-1] + 1) if moving.size else 0


def main() -> None:
    """Print the table of docs/safety.md: ``python test/test_safety.py``."""
    print("| fault at [s] | speed at the fault [rad/s] | at rest after [s] | drift over the next 10 s [mrad] | "
          "without the rod clamps: at rest after [s] | without the lock [mrad] |")
    print("|---|---|---|---|---|---|")
    for fault_s in (4.0, 9.0, TOP_SPEED_S):
        plant = _run_to_fault(fault_s)
        speed = np.abs(plant.x[plant.n:2 * plant.n]).max()
        q, v = _hold(plant, lock=True, rest_s=1.0)
        rest = _rest_time(v)
        drift = 1e3 * np.abs(q[min(rest + round(HOLD_S / DT), len(q) - 1)] - q[rest])
        _, v_free = _hold(_run_to_fault(fault_s, **{"load_holding.rod_clamp_force": [0.0] * plant.n}), lock=True,
                          rest_s=1.0)
        q_open, _ = _hold(_run_to_fault(fault_s), lock=False, rest_s=REST_S)
        open_drift = 1e3 * np.abs(q_open[-1] - q_open[round(REST_S / DT) - 1])
        print(f"| {fault_s:g} | {speed:.3f} | {rest * DT:.3f} | {', '.join(f'{d:.2f}' for d in drift)} | "
              f"{_rest_time(v_free) * DT:.2f} | {', '.join(f'{d:.0f}' for d in open_drift)} |")


def sweep() -> None:
    """Print the top-speed sensitivity tables of docs/safety.md: ``python test/test_safety.py --sweep``."""
    values = node_params(read_params_file(CONFIG), "plant")
    none = [0.0] * 3
    print("| from top speed, valves locked | at rest after [s] (joints 1, 2, 3) | "
          "largest travel after the lock [mrad] |")
    print("|---|---|---|")
    cases: list[tuple[str, dict[str, Any]]] = [("paper config", {})]
    cases += [(f"rod clamps {f / 1e3:g} kN", {"load_holding.rod_clamp_force": [0.0, f, f]})
              for f in (1e3, 3e3, 1e4)]
    cases += [(f"engage time {e:g} s", {"load_holding.engage_time": [e] * 3}) for e in (0.0, 0.02, 0.05, 0.2)]
    cases += [("no rod clamps", {"load_holding.rod_clamp_force": none}),
              ("no rod clamps, Coulomb friction x2",
               {"load_holding.rod_clamp_force": none, "friction.coulomb": 2 * np.asarray(values["friction.coulomb"])}),
              ("no rod clamps, viscous friction x10",
               {"load_holding.rod_clamp_force": none, "friction.viscous": 10 * np.asarray(values["friction.viscous"])}),
              # the hoses' oil cut off (valves on the ports): 10 mL of dead volume left in each chamber
              ("no rod clamps, the cylinders' own oil only",
               {"load_holding.rod_clamp_force": none, "actuator.volume_1": [1.5e-3, 1e-5, 1e-5],
                "actuator.volume_2": [1.5e-3, 2.03e-4, 2.03e-4]})]
    for name, overrides in cases:
        plant = _run_to_fault(TOP_SPEED_S, **overrides)
        start = plant.x[:plant.n].copy()
        q, v = _hold(plant, lock=True, rest_s=1.0)
        q, v = q[:round(1.0 / DT)], v[:round(1.0 / DT)]
        rests = [_rest_time(v[:, [j]]) * DT for j in range(plant.n)]
        print(f"| {name} | {', '.join(f'{r:.3f}' for r in rests)} | "
              f"{', '.join(f'{1e3 * d:.2f}' for d in np.abs(q - start).max(axis=0))} |")


if __name__ == "__main__":
    import sys

    sweep() if "--sweep" in sys.argv[1:] else main()
