"""Controllers: the estimates they rely on, adaptation signs, bounds, gains, and the paper's result."""

from __future__ import annotations

import numpy as np
import pytest

from hydro_analysis.sim import simulate
from hydro_common.errors import ConfigError
from hydro_controller.factory import make_controller
from hydro_controller.rbfnn import AdaptiveWeights
from hydro_model.disturbances import Disturbance
from hydro_model.examples import serial_chain_sections, serial_chain_urdf

DT = 1e-3


def rel_rms(estimate: np.ndarray, truth: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean((estimate - truth) ** 2, axis=0)) / np.sqrt(np.mean(truth**2, axis=0))


@pytest.fixture(scope="module")
def c1_run(paper_sections):
    return simulate(paper_sections, "mrbfnn_rise", 10.0)


def test_acceleration_and_alpha2_dot_against_finite_differences(c1_run):
    s, t = c1_run.series, c1_run.t
    keep = t[1:-1] > 0.5  # after the filter and the integrals settle
    fd_acc = (s["velocity"][2:] - s["velocity"][:-2]) / (2 * DT)
    err_acc = rel_rms(s["signal.y_ddot_hat"][1:-1][keep], fd_acc[keep])
    assert np.all(err_acc < 0.02), err_acc  # measured 0.2-0.8 %
    fd_alpha2 = (s["signal.alpha2"][2:] - s["signal.alpha2"][:-2]) / (2 * DT)
    err_alpha2 = rel_rms(s["signal.alpha2_dot"][1:-1][keep], fd_alpha2[keep])
    assert np.all(err_alpha2 < 0.15), err_alpha2  # measured 3-10 %: the unknown jerk and x2_dot error


def test_model_based_acceleration_option_tracks(paper_sections):
    run = simulate(paper_sections, "mrbfnn_rise", 3.0, overrides={"controller": {"acceleration.source": "model"}})
    m = run.metrics()
    assert all(j["max_abs"] < 5e-3 for j in m["joints"]), m


def matched_truth(sections) -> dict:
    """Plant truth equal to the nominal model except for the injected disturbances of eq. (43)."""
    ctrl = sections["controller"]
    return {"payload.mass": 0.0, "hydraulics.bulk_modulus": ctrl["hydraulics.bulk_modulus"],
            "hydraulics.leakage_coefficient": ctrl["hydraulics.leakage_coefficient"],
            "friction.viscous": [0.0] * 3, "friction.coulomb": [0.0] * 3}


def estimate_errors(sections, plant_overrides: dict, controller_overrides: dict, duration: float = 20.0):
    """Run nn_only (networks on, RISE off, so nothing else absorbs the disturbances) with the plant
    truth equal to the nominal model but for the injected disturbances; return, for t > 10 s, the
    RMS of each disturbance, of its estimation error, and the mean estimate, per joint."""
    plant = {**matched_truth(sections), **plant_overrides}
    run = simulate(sections, "nn_only", duration, overrides={"plant": plant, "controller": controller_overrides})
    values = {**sections["/**"], **sections["plant"], **plant}
    dist = Disturbance(values, 3)
    late = run.t > 10.0
    out = {}
    for name, fn, sig in (("t1", dist.torque, "signal.delta_t1_hat"), ("t2", dist.force_rate, "signal.delta_t2_hat")):
        truth = np.array([fn(x) for x in run.t[late]])
        est = run.series[sig][late]
        out[name] = (np.sqrt(np.mean(truth**2, 0)), np.sqrt(np.mean((truth - est) ** 2, 0)), est.mean(0))
    return out


def test_network_2_moves_toward_the_injected_force_rate_disturbance(paper_sections):
    # Delta_t2 of eq. (43) alone, paper gains (Gamma_2 = 20): every joint's estimate follows it.
    e = estimate_errors(paper_sections, {"disturbance.torque_offset": [0.0] * 3,
                                         "disturbance.torque_reference_velocity_gain": [0.0] * 3}, {})
    rms, err, _ = e["t2"]
    assert np.all(err < 0.6 * rms), (err, rms)  # measured 0.41-0.46: an estimate stuck at 0 gives 1.0


def test_network_1_moves_toward_the_injected_torque_disturbance(paper_sections):
    # Delta_t1 = 50 N*m alone. With the paper's Gamma_1 = 25 the weights barely move in 20 s (z2 is
    # ~1e-3), so the rate is raised on joint 1 (the motor) to make the direction visible.
    e = estimate_errors(paper_sections, {"disturbance.force_rate_amplitude": [0.0] * 3,
                                         "disturbance.torque_reference_velocity_gain": [0.0] * 3},
                        {"nn1.gamma": [2.0e4, 25.0, 25.0], "nn2.gamma": [0.0] * 3})
    rms, err, mean = e["t1"]
    assert mean[0] > 40.0 and err[0] < 0.2 * rms[0], (mean, err, rms)  # measured: mean 50, error 4 %


def test_projection_keeps_weights_in_their_box():
    w = AdaptiveWeights(2, 4, gamma=np.array([1e3, 1e3]), bound=np.array([0.5, 2.0]), rate_bound=np.array([1e9, 1e9]))
    push = np.ones((2, 4))
    for _ in range(1000):
        w.integrate(w.rate(push), 1e-3)
    assert np.allclose(w.W[0], 0.5) and np.allclose(w.W[1], 2.0)
    assert np.all(w.rate(push) == 0.0)  # projection: no rate further out
    assert np.all(w.rate(-push) < 0.0)  # but free to come back
    w2 = AdaptiveWeights(1, 3, gamma=np.array([1.0]), bound=np.array([10.0]), rate_bound=np.array([2.0]))
    assert np.isclose(np.linalg.norm(w2.rate(np.full((1, 3), 100.0))), 2.0)  # sat_M


def test_runtime_gains_are_validated(controller_values):
    c = make_controller(controller_values)
    c.set_gains({"gains.k1": [30.0, 20.0, 20.0]})
    assert np.allclose(c.gain("k1"), [30.0, 20.0, 20.0])
    with pytest.raises(ConfigError, match=r"gains\.k2\[1\]: must be >= 0"):
        c.set_gains({"gains.k1": [1.0, 1.0, 1.0], "gains.k2": [1.0, -5.0, 1.0]})
    assert np.allclose(c.gain("k1"), [30.0, 20.0, 20.0])  # nothing applied from a refused change
    with pytest.raises(ConfigError, match=r"gains\.k9: not a run-time gain"):
        c.set_gains({"gains.k9": [1.0, 1.0, 1.0]})
    pid = make_controller(controller_values, "pid")
    with pytest.raises(ConfigError, match=r"pid\.kp: expected 3 entries"):
        pid.set_gains({"pid.kp": [1.0]})


@pytest.mark.parametrize("kind", ["rise_only", "nn_only", "pid", "feedback_linearization"])
def test_every_controller_tracks_the_start_up(paper_sections, kind):
    m = simulate(paper_sections, kind, 4.0).metrics()
    limit = 10e-3 if kind == "pid" else 5e-3
    assert all(j["max_abs"] < limit for j in m["joints"]), m


def test_any_number_of_joints(tmp_path, paper_sections):
    urdf = tmp_path / "chain6.urdf"
    urdf.write_text(serial_chain_urdf(6))
    sections = serial_chain_sections(6, urdf, paper_sections)
    sections["plant"]["disturbance.enabled"] = False
    for kind in ("mrbfnn_rise", "pid"):
        m = simulate(sections, kind, 2.0).metrics()
        assert len(m["joints"]) == 6
        assert all(np.isfinite(j["rms"]) and j["max_abs"] < 0.05 for j in m["joints"]), m


@pytest.fixture(scope="module")
def paper_result(paper_sections):
    """The paper's comparison: 40 s of eq. (43)/(44) with plant truth differing from the model."""
    return {kind: simulate(paper_sections, kind, 40.0).metrics() for kind in ("mrbfnn_rise", "feedback_linearization")}


def test_paper_result_c1_at_most_half_of_c2(paper_result):
    c1, c2 = paper_result["mrbfnn_rise"], paper_result["feedback_linearization"]
    for j1, j2 in zip(c1["joints"], c2["joints"], strict=True):
        # both track: errors are a small fraction of the 0.2-0.25 rad amplitude
        assert j1["max_abs"] < 5e-3 and j2["max_abs"] < 10e-3, (j1, j2)
        for phase in ("rms_startup", "rms_after_startup"):
            assert j1[phase] <= 0.5 * j2[phase], (j1["name"], phase, j1[phase], j2[phase])
