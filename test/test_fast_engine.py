"""The compiled engine: its rigid body against pinocchio to 1e-12, its runs against the reference
path (same metrics on the paper scenario), and the runs it refuses, which the reference path runs."""

from __future__ import annotations

import os
import subprocess
import sys
from typing import Any

import numpy as np
import pytest

from conftest import PAPER_CONFIG, REPO
from hydro_analysis import fastsim
from hydro_analysis.sim import simulate
from hydro_common.errors import HydroError
from hydro_model import jit
from hydro_model.chain import (
    SerialChain,
    check_against_pinocchio,
    forward_dynamics,
    gravity_torque,
    mass_matrix,
    rnea_derivatives,
)
from hydro_model.examples import serial_chain_urdf
from hydro_model.rigid_body import RigidBodyModel, default_urdf_path


def _assert_series_agree(fast: Any, ref: Any, rtol: float = 1e-9) -> None:
    """Every series of the reference run, within ``rtol`` of its largest magnitude in the compiled run."""
    for name, values in ref.series.items():
        scale = max(float(np.max(np.abs(values))), 1e-300)
        assert np.max(np.abs(fast.series[name] - values)) <= rtol * scale, name


@pytest.mark.parametrize("payload", [0.0, 12.5])
def test_chain_kernels_equal_pinocchio_on_the_wrist(payload) -> None:
    rb = RigidBodyModel(default_urdf_path(), ["joint1", "joint2", "joint3"], payload, "tool_flange")
    chain = SerialChain(rb)
    rng = np.random.default_rng(3)
    for _ in range(20):
        q, v, a = rng.uniform(-1.5, 1.5, size=(3, 3))
        assert check_against_pinocchio(rb, chain, q, v, a) < 1e-12


def test_chain_kernels_equal_pinocchio_on_a_generated_7_joint_chain(tmp_path) -> None:
    urdf = tmp_path / "chain.urdf"
    urdf.write_text(serial_chain_urdf(7))
    rb = RigidBodyModel(urdf, [f"joint{i}" for i in range(1, 8)], 3.0, "tool_flange")
    chain = SerialChain(rb)
    rng = np.random.default_rng(4)
    for _ in range(10):
        q, v, a = rng.uniform(-1.0, 1.0, size=(3, 7))
        assert check_against_pinocchio(rb, chain, q, v, a) < 1e-12
    # the pieces separately, for a reader: M symmetric positive definite, ABA inverts RNEA
    tau, _, _, M = rnea_derivatives(q, v, a, *chain.arrays())
    assert np.allclose(M, M.T, rtol=0, atol=1e-14) and np.all(np.linalg.eigvalsh(M) > 0)
    assert np.allclose(forward_dynamics(q, v, tau, *chain.arrays()), a, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("controller", ["mrbfnn_rise", "feedback_linearization"])
def test_compiled_engine_gives_the_reference_metrics_on_the_paper_scenario(controller) -> None:
    """8 s (past the 7 s start-up, so the RMS after it exists): every series to rounding."""
    fast = simulate(PAPER_CONFIG, controller, 8.0, engine="compiled")
    ref = simulate(PAPER_CONFIG, controller, 8.0, engine="reference")
    assert fast.engine == "compiled" and ref.engine == "reference"
    assert set(fast.series) == set(ref.series)
    _assert_series_agree(fast, ref)
    for jf, jr in zip(fast.metrics()["joints"], ref.metrics()["joints"], strict=True):
        for key in ("rms", "max_abs", "rms_startup", "rms_after_startup", "max_abs_after_startup"):
            assert jf[key] == pytest.approx(jr[key], rel=1e-9), (jf["name"], key)


def test_compiled_engine_runs_whole_period_delays_and_valve_lags_as_the_reference() -> None:
    """1 ms of actuation delay and first-order valves, for 0.3 s. With the paper's gains this loop is
    chaotic: in the reference path itself a change of 1e-15 rad in an initial angle grows to
    1e-3 rad in 0.3 s and 1e-2 rad in 0.6 s, so no two implementations can agree for long; over
    0.3 s the engines agree to 1e-13 rad."""
    over = {"plant": {"actuation.delay": 0.001, "valve.time_constant": [0.001, 0.001, 0.001]}}
    fast = simulate(PAPER_CONFIG, "mrbfnn_rise", 0.3, overrides=over, engine="auto")
    ref = simulate(PAPER_CONFIG, "mrbfnn_rise", 0.3, overrides=over, engine="reference")
    assert fast.engine == "compiled"
    for name in ("position", "pressure_1", "spool", "command"):
        scale = float(np.max(np.abs(ref.series[name])))
        assert np.max(np.abs(fast.series[name] - ref.series[name])) <= 1e-9 * scale, name
    assert not np.array_equal(fast.series["spool"][1:], fast.series["command"][1:])  # the lag is there


#: Compensated set-ups: the delay alone; the delay, 5 ms valves on the measured spool and the observer;
#: C2 with the valves on the nominal spool estimate, no observer, no estimates in the prediction.
COMPENSATED = [
    ("mrbfnn_rise", {"plant": {"actuation.delay": 0.001}, "controller": {"timing.actuation_delay": 0.001}}),
    ("mrbfnn_rise", {"plant": {"actuation.delay": 0.001, "valve.time_constant": [0.005] * 3},
                     "controller": {"timing.actuation_delay": 0.001, "valve.time_constant": [0.005] * 3,
                                    "valve_states.use": True, "timing.observer_time_constant": 0.02}}),
    # 5 ms: the prediction's span is longer than the compiled model's stage rows, so it runs in pieces
    ("mrbfnn_rise", {"plant": {"actuation.delay": 0.005}, "controller": {"timing.actuation_delay": 0.005}}),
    ("feedback_linearization", {"plant": {"valve.time_constant": [0.004] * 3},
                                "controller": {"timing.actuation_delay": 0.0005, "valve.time_constant": [0.004] * 3,
                                               "timing.observer_time_constant": 0.0,
                                               "timing.prediction_estimates": False}}),
]


@pytest.mark.parametrize("controller,over", COMPENSATED,
                         ids=["delay", "delay_valves_spool_observer", "long_delay", "c2_valves"])
def test_compiled_engine_runs_the_compensated_laws_as_the_reference(controller, over) -> None:
    """The delay prediction, the spool-lag inversion and the observer compiled
    (hydro_controller.fast_compensation): every series to rounding over 2 s (these set-ups track, the
    loop is not chaotic), and the controller left in the reference path's final state."""
    fast = simulate(PAPER_CONFIG, controller, 2.0, overrides=over, engine="auto")
    ref = simulate(PAPER_CONFIG, controller, 2.0, overrides=over, engine="reference")
    assert fast.engine == "compiled", fast.engine
    _assert_series_agree(fast, ref)


#: The robustness table's sensors (2^20 counts, 1e-5 rad, 1e-3 rad/s, 0.05 MPa), per joint.
SENSED = {"sensors.position_resolution": [2 * np.pi / 2**20] * 3, "sensors.position_noise": [1e-5] * 3,
          "sensors.velocity_noise": [1e-3] * 3, "sensors.pressure_noise": [5e4] * 3, "sensors.seed": 7}
FILTER = {"state_filter.position_noise": [1e-5] * 3, "state_filter.velocity_noise": [1e-3] * 3,
          "state_filter.pressure_noise": [5e4] * 3}
#: Noisy sensors: the law on the raw readings; the state filter with 1 ms of delay; the filter, 5 ms
#: valves on the measured spool; the filter with a 3 ms delay (commands in flight past the next sample).
SENSED_SETUPS = [
    {"plant": SENSED},
    {"plant": {**SENSED, "actuation.delay": 0.001}, "controller": {"timing.actuation_delay": 0.001, **FILTER}},
    {"plant": {**SENSED, "actuation.delay": 0.001, "valve.time_constant": [0.005] * 3},
     "controller": {"timing.actuation_delay": 0.001, "valve.time_constant": [0.005] * 3, "valve_states.use": True,
                    **FILTER}},
    {"plant": {**SENSED, "actuation.delay": 0.003}, "controller": {"timing.actuation_delay": 0.003, **FILTER}},
]


#: Delays on the grid of the two RK4 substeps but not of the periods: the command switches mid-period.
GRID_DELAYS = [
    {"plant": {"actuation.delay": 0.0005}, "controller": {"timing.actuation_delay": 0.0005}},
    {"plant": {"actuation.delay": 0.0015}, "controller": {"timing.actuation_delay": 0.0015}},
    {"plant": {"actuation.delay": 0.0005, "valve.time_constant": [0.005] * 3},
     "controller": {"timing.actuation_delay": 0.0005, "valve.time_constant": [0.0065] * 3, "valve_states.use": True}},
]


PID_SETUPS = [{}, {"plant": {"actuation.delay": 0.0005, "valve.time_constant": [0.005] * 3, **SENSED},
                   "controller": {"valve_states.use": True}}]


@pytest.mark.parametrize("over", PID_SETUPS, ids=["ideal", "delay_valves_sensors"])
def test_compiled_engine_runs_pid_as_the_reference(over) -> None:
    """The PID baseline compiled: every series, its signals included, to rounding over 2 s."""
    fast = simulate(PAPER_CONFIG, "pid", 2.0, overrides=over, engine="auto")
    ref = simulate(PAPER_CONFIG, "pid", 2.0, overrides=over, engine="reference")
    assert fast.engine == "compiled", fast.engine
    assert set(fast.series) == set(ref.series) and "signal.integral" in ref.series
    _assert_series_agree(fast, ref)


DISTURBANCES = [{"plant": {"disturbance.torque_amplitude": [20.0, 30.0, 10.0],
                            "disturbance.torque_frequency": [3.0, 2.0, 2.0]}},
                 {"plant": {"disturbance.enabled": False}},
                 {"/**": {"reference.kind": "min_jerk", "reference.goal": [0.2, 0.1, -0.1],
                          "reference.move_time": 0.5}}]


@pytest.mark.parametrize("over", DISTURBANCES, ids=["torque_sine", "off", "min_jerk_tables"])
def test_compiled_engine_makes_the_disturbances_as_the_reference(over) -> None:
    """The disturbances of eq. (43) made in the loop (a torque sine, none) and, for a reference
    other than eq. (44)'s in the x1d_dot term, from tables up front: every series to rounding."""
    fast = simulate(PAPER_CONFIG, "mrbfnn_rise", 1.0, overrides=over, engine="auto")
    ref = simulate(PAPER_CONFIG, "mrbfnn_rise", 1.0, overrides=over, engine="reference")
    assert fast.engine == "compiled", fast.engine
    _assert_series_agree(fast, ref)


@pytest.mark.parametrize("over", GRID_DELAYS, ids=["0.5ms", "1.5ms", "0.5ms_valves_spool"])
def test_compiled_engine_switches_commands_mid_period_as_the_reference(over) -> None:
    """A delay of whole substeps (0.5 ms with the default two): every series to rounding over 1 s,
    and the loop is not that of the whole period nearest (the switch falls mid-period)."""
    fast = simulate(PAPER_CONFIG, "mrbfnn_rise", 1.0, overrides=over, engine="auto")
    ref = simulate(PAPER_CONFIG, "mrbfnn_rise", 1.0, overrides=over, engine="reference")
    assert fast.engine == "compiled", fast.engine
    _assert_series_agree(fast, ref)
    whole = simulate(PAPER_CONFIG, "mrbfnn_rise", 0.01, engine="compiled",
                     overrides={"plant": {"actuation.delay": 0.001}, "controller": {"timing.actuation_delay": 0.001}})
    assert not np.allclose(fast.series["position"][:10], whole.series["position"][:10], rtol=0, atol=1e-12)


@pytest.mark.parametrize("over", SENSED_SETUPS, ids=["raw", "filter_delay", "filter_valves_spool", "filter_delay_3ms"])
def test_compiled_engine_reads_the_sensors_and_runs_the_state_filter_as_the_reference(over) -> None:
    """Noisy, quantised sensors and the state filter compiled: every series, the readings included,
    to rounding over 1 s, the same noise in both engines (the sensors' seeded generator)."""
    fast = simulate(PAPER_CONFIG, "mrbfnn_rise", 1.0, overrides=over, engine="auto")
    ref = simulate(PAPER_CONFIG, "mrbfnn_rise", 1.0, overrides=over, engine="reference")
    assert fast.engine == "compiled", fast.engine
    assert set(fast.series) == set(ref.series) and "measured_velocity" in ref.series
    _assert_series_agree(fast, ref)
    noise = fast.series["measured_velocity"] - fast.series["velocity"]
    np.testing.assert_allclose(noise, ref.series["measured_velocity"] - ref.series["velocity"], rtol=0, atol=1e-12)
    assert 0.8e-3 < float(np.std(noise)) < 1.2e-3


def test_the_compiled_engine_draws_the_noise_of_its_seed() -> None:
    """Another seed, other noise: the readings come from the seed, not from the engine."""
    over = SENSED_SETUPS[0]
    other = {"plant": {**over["plant"], "sensors.seed": 8}}
    a = simulate(PAPER_CONFIG, "mrbfnn_rise", 0.05, overrides=over, engine="compiled")
    b = simulate(PAPER_CONFIG, "mrbfnn_rise", 0.05, overrides=other, engine="compiled")
    assert not np.allclose(a.series["measured_velocity"][0], b.series["measured_velocity"][0])
    again = simulate(PAPER_CONFIG, "mrbfnn_rise", 0.05, overrides=over, engine="compiled")
    assert np.array_equal(a.series["measured_velocity"], again.series["measured_velocity"])


def test_compiled_engine_runs_second_order_valves_as_the_reference() -> None:
    """95 Hz second-order valves, the first-order inversion on the measured spool: every series to
    rounding over 0.5 s. This loop is sensitive: the engines' 1e-14 grows to 1e-8 rad by 2 s."""
    over = {"plant": {"valve.natural_frequency": [600.0] * 3},
            "controller": {"valve.time_constant": [0.003] * 3, "valve_states.use": True}}
    fast = simulate(PAPER_CONFIG, "mrbfnn_rise", 0.5, overrides=over, engine="auto")
    ref = simulate(PAPER_CONFIG, "mrbfnn_rise", 0.5, overrides=over, engine="reference")
    assert fast.engine == "compiled", fast.engine
    _assert_series_agree(fast, ref)
    assert not np.allclose(fast.series["spool"][1:], fast.series["command"][:-1], atol=1e-3)  # the valve lags


def test_the_compiled_compensation_hands_its_state_back() -> None:
    """A compiled run leaves the predictor and the law where the reference path leaves them: the next
    update of either, on the same sample, gives the same command."""
    from hydro_analysis.fastsim import run_compiled
    from hydro_analysis.sim import measure, node_params, valve_state
    from hydro_common.params_file import read_params_file
    from hydro_controller.factory import make_controller
    from hydro_model.common import joint_count
    from hydro_model.trajectories import trajectory_from_params
    from hydro_plant.plant import HydraulicManipulatorPlant

    _, over = COMPENSATED[1]
    sections = read_params_file(PAPER_CONFIG)
    for node, values in over.items():
        sections[node].update(values)
    plant_values, ctrl_values = node_params(sections, "plant"), node_params(sections, "controller")
    trajectory = trajectory_from_params(node_params(sections, "trajectory"), joint_count(plant_values))
    steps, dt = 200, 1e-3
    plant, ref_ctrl = HydraulicManipulatorPlant(plant_values), make_controller(ctrl_values)
    for k in range(steps):
        plant.step(ref_ctrl.update(k * dt, measure(plant), trajectory.sample(k * dt), valve_state(plant)))
    fast_ctrl = make_controller(ctrl_values)
    run_compiled(HydraulicManipulatorPlant(plant_values), fast_ctrl, trajectory, steps)
    a, b = ref_ctrl.predictor, fast_ctrl.predictor
    assert len(a.commands) == len(b.commands) and a.spool_time == b.spool_time
    for (ta, ua), (tb, ub) in zip(a.commands, b.commands, strict=True):
        assert ta == tb and np.allclose(ua, ub, rtol=1e-9, atol=1e-12)
    for x, y in ((a.spool, b.spool), (a.ahead, b.ahead), (a.residual_torque, b.residual_torque),
                 (ref_ctrl.inner.integrals, fast_ctrl.inner.integrals), (ref_ctrl.spool_hat, fast_ctrl.spool_hat)):
        assert np.allclose(x, y, rtol=1e-9, atol=1e-9)
    t = steps * dt
    sample, point, valves = measure(plant), trajectory.sample(t), valve_state(plant)
    assert np.max(np.abs(ref_ctrl.update(t, sample, point, valves) - fast_ctrl.update(t, sample, point, valves))) < 1e-9


@pytest.mark.parametrize("controller,over,reason", [
    ("pid", {"controller": {"timing.actuation_delay": 0.001}}, "the compensated pid controller"),
    ("mrbfnn_rise", {"plant": {"actuation.delay": 0.0013}}, "actuation.delay"),
])
def test_what_the_compiled_engine_refuses_runs_on_the_reference_path(controller, over, reason) -> None:
    with pytest.raises(HydroError, match="the compiled engine does not support .*" + reason):
        simulate(PAPER_CONFIG, controller, 0.05, overrides=over, engine="compiled")
    auto = simulate(PAPER_CONFIG, controller, 0.05, overrides=over, engine="auto")
    assert auto.engine.startswith("reference (the compiled engine does not support") and reason in auto.engine
    ref = simulate(PAPER_CONFIG, controller, 0.05, overrides=over, engine="reference")
    assert np.array_equal(auto.series["position"], ref.series["position"])


def test_a_parameter_the_compiled_engine_does_not_know_sends_the_run_to_the_reference_path(monkeypatch) -> None:
    """A feature added after the engine (here simulated by forgetting that it knows friction) is
    refused when set away from its default, accepted at its default."""
    monkeypatch.setattr(fastsim, "PLANT_KNOWN", tuple(k for k in fastsim.PLANT_KNOWN if k != "friction."))
    run = simulate(PAPER_CONFIG, "mrbfnn_rise", 0.02, engine="auto")
    assert "plant.friction.viscous" in run.engine
    zero = {"plant": {"friction.viscous": [0.0] * 3, "friction.coulomb": [0.0] * 3}}
    assert simulate(PAPER_CONFIG, "mrbfnn_rise", 0.02, overrides=zero, engine="auto").engine == "compiled"


def test_compiled_period_splits_periods_at_command_arrivals_as_the_reference(plant_values) -> None:
    """The realtime plant's compiled RK4 (commands switching inside periods, valve lag, the
    load-holding lock) follows the reference path's pinocchio steps to round-off."""
    from hydro_plant.fast import compiled_period
    from hydro_plant.plant import HydraulicManipulatorPlant

    values = {**plant_values, "valve.time_constant": [0.003] * 3, "load_holding.enabled": True}
    ref, fast = HydraulicManipulatorPlant(values), HydraulicManipulatorPlant(values)
    integrate = compiled_period(fast)
    assert integrate is not None
    fast.integrate = integrate
    rng = np.random.default_rng(3)
    for k in range(400):
        u, after = rng.uniform(-0.3, 0.3, 3), float(rng.uniform(0.0, 1e-3))
        for plant in (ref, fast):
            plant.command(u, after)
            if k == 250:
                plant.lock()
            plant.advance()
    assert ref.locked and fast.locked
    scale = np.abs(ref.x) + 1.0
    assert np.max(np.abs(fast.x - ref.x) / scale) < 1e-9
    assert not np.array_equal(ref.x[:3], plant_values["initial.position"])  # the arm moved


def test_a_restored_checkpoint_repeats_the_period_exactly(plant_values) -> None:
    """The realtime plant integrates a period early and goes back when a second command comes:
    checkpoint, advance, restore, then the second command gives what both commands at once give."""
    from hydro_plant.plant import HydraulicManipulatorPlant

    values = {**plant_values, "sensors.position_noise": [1e-5] * 3, "load_holding.enabled": True,
              "actuation.delay": 0.0015}
    early, direct = HydraulicManipulatorPlant(values), HydraulicManipulatorPlant(values)
    rng = np.random.default_rng(5)
    for k in range(60):
        first, second = rng.uniform(-0.3, 0.3, 3), rng.uniform(-0.3, 0.3, 3)
        direct.command(first, 2e-4)
        direct.command(second, 7e-4)
        if k == 40:
            direct.lock()
        direct.advance()
        early.command(first, 2e-4)
        saved = early.checkpoint()
        early.advance()  # integrated at the first command's arrival ...
        early.restore(saved)  # ... taken back when the second came
        early.command(second, 7e-4)
        if k == 40:
            early.lock()
        early.advance()
        np.testing.assert_array_equal(early.x, direct.x)
        np.testing.assert_array_equal(early.sensors.read(*np.split(early.x[:12], 4)),
                                      direct.sensors.read(*np.split(direct.x[:12], 4)))
    assert early.locked and early.steps == direct.steps == 60


def test_the_kernel_digest_covers_every_module_that_defines_kernels() -> None:
    """numba's cache misses a change of a called kernel in another file: the digest of these files
    names the cache, so the list must hold every module with a kernel."""
    src = REPO / "src"
    defining = set()
    for path in src.glob("*/hydro_*/*.py"):
        text = path.read_text()
        if any(f"@{kind}\n" in text for kind in ("compiled", "inlined", "uncounted")):
            defining.add(f"{path.parent.name}.{path.stem}")
    assert defining | {"hydro_model.jit"} == set(jit.KERNEL_MODULES)
    assert len(jit.kernel_sources()) == len(jit.KERNEL_MODULES)


def _hydro_sim(out, env_extra) -> subprocess.CompletedProcess[str]:
    code = ("import sys; sys.argv = ['hydro-sim'] + sys.argv[1:]; from hydro_analysis.sim import main; "
            "rc = main(); print('numba imported:', 'numba' in sys.modules, 'pinocchio imported:', "
            "'pinocchio' in sys.modules); sys.exit(rc)")
    env = {**os.environ, **env_extra}
    return subprocess.run([sys.executable, "-c", code, "--config", str(PAPER_CONFIG), "--duration", "2", "--quiet",
                           "--out", str(out)], capture_output=True, text=True, env=env, timeout=600, check=True)


@pytest.mark.skipif(jit.aot_status() != "ahead-of-time build", reason=f"the kernels are not built ahead of time "
                    f"({jit.aot_status()}); make setup builds them")
def test_the_ahead_of_time_build_runs_without_numba_and_equals_the_jit_bit_for_bit(tmp_path) -> None:
    aot = _hydro_sim(tmp_path / "aot", {})
    jitted = _hydro_sim(tmp_path / "jit", {jit.AOT_ENV: "0"})
    assert "numba imported: False" in aot.stdout and "numba imported: True" in jitted.stdout
    with np.load(tmp_path / "aot" / "timeseries.npz") as a, np.load(tmp_path / "jit" / "timeseries.npz") as b:
        assert set(a.files) == set(b.files)
        for name in a.files:
            assert np.array_equal(a[name], b[name]), name


_REALTIME_PLANT = """
import sys, numpy as np
from hydro_common.params_file import read_params_file, node_params
from hydro_model import jit
from hydro_plant.simulated_arm import SimulatedArm
arm = SimulatedArm(node_params(read_params_file(sys.argv[1]), "plant"), engine="compiled", eager=True,
                   rest_until_commanded=True)
rng = np.random.default_rng(0)
for k in range(300):  # 0-2 commands a period, from the period's start to two periods on
    for _ in range(int(rng.integers(0, 3))):
        arm.write(rng.uniform(-0.1, 0.1, 3), float(rng.choice([0.0, 5e-4, rng.uniform(0.0, 1e-3), 2e-3])))
    arm.advance()
    arm.read()
print("numba imported:", "numba" in sys.modules, jit._active)
"""


@pytest.mark.skipif(jit.aot_status() != "ahead-of-time build", reason=f"the kernels are not built ahead of time "
                    f"({jit.aot_status()}); make setup builds them")
def test_the_realtime_plant_runs_on_the_ahead_of_time_build_alone() -> None:
    """The realtime plant node's simulator never activates numba: a kernel call the build lacks would
    compile (20-45 ms) in the middle of a run, past the plant's command timeout."""
    done = subprocess.run([sys.executable, "-c", _REALTIME_PLANT, str(PAPER_CONFIG)], capture_output=True, text=True,
                          timeout=600, check=True)
    assert "numba imported: False False" in done.stdout, done.stdout + done.stderr


@pytest.mark.parametrize("joints,payload", [(3, 0.0), (3, 12.5), (7, 3.0)])
def test_the_urdf_reader_gives_pinocchios_model(tmp_path, joints, payload) -> None:
    """hydro_model.urdf (no pinocchio) against pinocchio's model of the same file: placements, axes,
    inertias with the fixed flange merged and the payload added, limits, gravity."""
    if joints == 3:
        urdf, names = default_urdf_path(), ["joint1", "joint2", "joint3"]
    else:
        urdf, names = tmp_path / "chain.urdf", [f"joint{i}" for i in range(1, joints + 1)]
        urdf.write_text(serial_chain_urdf(joints))
    rb = RigidBodyModel(urdf, names, payload, "tool_flange")
    chain = SerialChain(rb)
    assert rb._model is None  # nothing so far needed pinocchio
    model = rb.model
    for i in range(1, model.njoints):
        j = i - 1
        placement, inertia = model.jointPlacements[i], model.inertias[i]
        R = np.array(placement.rotation)
        np.testing.assert_allclose(chain.rotation[j], R, rtol=0, atol=1e-12)
        np.testing.assert_allclose(chain.translation[j], placement.translation, rtol=0, atol=1e-12)
        axis = np.array(model.joints[i].extract().axis if "Unaligned" in model.joints[i].shortname()
                        else np.eye(3)["XYZ".index(model.joints[i].shortname()[-1])])
        np.testing.assert_allclose(chain.axis[j], axis / np.linalg.norm(axis), rtol=0, atol=1e-12)
        assert chain.mass[j] == pytest.approx(inertia.mass, rel=1e-12)
        np.testing.assert_allclose(chain.com[j], inertia.lever, rtol=0, atol=1e-12)
        np.testing.assert_allclose(chain.inertia[j], inertia.inertia, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(rb.lower_limit, model.lowerPositionLimit)
    np.testing.assert_array_equal(rb.upper_limit, model.upperPositionLimit)
    np.testing.assert_allclose(chain.gravity, model.gravity.linear, rtol=0, atol=0)
    # what the plant's start takes from the kernels instead of pinocchio: G(q) and M(q)
    q = np.linspace(-0.5, 0.6, joints)
    ref_M, ref_G = rb.mass_matrix(q), rb.gravity(q)
    np.testing.assert_allclose(mass_matrix(chain, q), ref_M, rtol=0, atol=1e-12 * np.max(np.abs(ref_M)))
    np.testing.assert_allclose(gravity_torque(chain, q), ref_G, rtol=0, atol=1e-12 * np.max(np.abs(ref_G)))


def _wall_clock_loop(compiled: bool, steps: int = 1500, bad_at: int | None = None, sensed: bool = False
                     ) -> tuple[np.ndarray, Any]:
    """A node-like loop on the wall clock: each update's delay measured (jittered around the plant's
    1 ms), a rejoin at step 600 and a gain change at step 1000; ``bad_at``: a non-finite sample there;
    ``sensed``: noisy sensors and the state filter."""
    from hydro_analysis.sim import measure, node_params
    from hydro_common.params_file import read_params_file
    from hydro_controller.base import RejectedUpdateError
    from hydro_controller.factory import make_controller
    from hydro_model.common import joint_count
    from hydro_model.trajectories import trajectory_from_params
    from hydro_plant.plant import HydraulicManipulatorPlant

    sections = read_params_file(PAPER_CONFIG)
    sections["plant"]["actuation.delay"] = 0.001
    if sensed:
        sections["plant"].update(SENSED)
        sections["controller"].update(FILTER)
    plant_values, ctrl_values = node_params(sections, "plant"), node_params(sections, "controller")
    trajectory = trajectory_from_params(node_params(sections, "trajectory"), joint_count(plant_values))
    plant, law = HydraulicManipulatorPlant(plant_values), make_controller(ctrl_values, wall_time=True)
    law.compiled_updates = compiled
    ages = 0.001 + 1e-5 * np.random.default_rng(1).standard_normal(steps)
    commands = []
    for k in range(steps):
        t = k * 1e-3
        sample, point = measure(plant), trajectory.sample(t)
        report = None
        if k == bad_at:
            law.set_sample_age(ages[k])
            with pytest.raises(RejectedUpdateError):
                law.update(t, type(sample)(sample.position * np.nan, sample.velocity, sample.effort,
                                           sample.pressure_1, sample.pressure_2), point, report)
        law.set_sample_age(ages[k])
        u = law.update(t, sample, point, report)
        commands.append(u)
        plant.step(u)
        if k == 600:
            law.start_bumpless(t + 1e-3, measure(plant), trajectory.sample(t + 1e-3), report, u)
        if k == 1000:
            law.set_gains({"gains.k1": [60.0, 21.0, 20.0]})
    return np.array(commands), law


def test_the_wall_clock_node_runs_the_compiled_law_as_the_reference_path() -> None:
    """The controller node's law on the wall clock (compiled_updates: measured delays, a rejoin, a gain
    change handed over on the reference path) gives the reference path's commands to rounding, and a
    rejected update leaves no trace."""
    reference, _ = _wall_clock_loop(False)
    compiled, law = _wall_clock_loop(True)
    assert law._fast is not None  # the compiled law ran
    assert np.max(np.abs(compiled - reference)) < 1e-9
    rejected, _ = _wall_clock_loop(True, bad_at=300)
    assert np.max(np.abs(rejected - reference)) < 1e-9


def test_the_wall_clock_node_runs_the_state_filter_compiled_as_the_reference_path() -> None:
    """With noisy sensors and the state filter: the first update designs the filter on the reference
    path, the rest run compiled, and the commands agree to rounding up to the rejoin at step 600.
    The rejoin designs the filter anew at the state then, by finite differences of steps ~1e-8 rad,
    which turn the paths' 1e-14 of rounding into 1e-6 of the gain: after it they agree to 1e-6."""
    reference, _ = _wall_clock_loop(False, steps=900, sensed=True)
    compiled, law = _wall_clock_loop(True, steps=900, sensed=True)
    assert law._fast is not None and law._fast.filtered  # the compiled law ran, filtered
    assert np.max(np.abs(compiled[:601] - reference[:601])) < 1e-9
    assert np.max(np.abs(compiled - reference)) < 1e-6
