"""The lumped uncertainty the networks should learn, computed from the plant's truth
(hydro_analysis.networks): on a plant equal to the nominal model it is exactly the injected terms
of eq. (43)."""

from __future__ import annotations

import copy

import numpy as np

from hydro_analysis.networks import lumped_truth
from hydro_analysis.sim import simulate


def test_lumped_truth_on_the_nominal_plant_is_the_injected_terms(paper_sections):
    sections = copy.deepcopy(paper_sections)
    ctrl = sections["controller"]
    sections["plant"].update({"payload.mass": 0.0, "hydraulics.bulk_modulus": ctrl["hydraulics.bulk_modulus"],
                              "hydraulics.leakage_coefficient": ctrl["hydraulics.leakage_coefficient"],
                              "friction.viscous": [0.0] * 3, "friction.coulomb": [0.0] * 3})
    run = simulate(sections, "feedback_linearization", 3.0)
    d1, d2 = lumped_truth(sections, run)
    t = run.t[:-1] + 0.5 * (run.t[1] - run.t[0])  # each value is for the middle of its period
    x1d_dot = run.series["reference_velocity"]
    # eq. (43): Delta_t1 = x1d_dot + 50 N*m, Delta_t2 = [2e4, 1e4, 1e4] sin(0.5 t)
    assert np.allclose(d1, 0.5 * (x1d_dot[:-1] + x1d_dot[1:]) + 50.0, rtol=0, atol=0.5)  # measured 0.043
    injected = np.array([2e4, 1e4, 1e4]) * np.sin(0.5 * t)[:, None]
    assert np.allclose(d2[100:], injected[100:], rtol=0, atol=5.0)  # measured 0.22 N/s after 0.1 s
    # the true plant misses far more: payload, friction, oil (the networks' real target)
    full = simulate(paper_sections, "feedback_linearization", 3.0)
    d1_full, _ = lumped_truth(paper_sections, full)
    assert np.all(np.abs(d1_full - d1).max(axis=0) > 10.0)
