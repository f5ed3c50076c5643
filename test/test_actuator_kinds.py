"""Actuator kinds as data: a double-rod cylinder, one row of hydro_model.actuators.KINDS."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from conftest import PAPER_CONFIG
from hydro_analysis.sim import simulate
from hydro_common.errors import ConfigError
from hydro_common.params_file import node_params, read_params_file
from hydro_model.actuators import KINDS
from hydro_model.hydraulics import HydraulicModel

#: Joint 2 of the paper's wrist as a double-rod cylinder: the rodless area on both sides.
DOUBLE_ROD = {"actuator.kind": ["motor", "double_rod_cylinder", "cylinder"],
              "actuator.area_2": [1.0e-4, 1.257e-3, 7.66e-4]}


def _model(**over: Any) -> HydraulicModel:
    values = {**node_params(read_params_file(PAPER_CONFIG), "controller"), **DOUBLE_ROD, **over}
    return HydraulicModel(values, 3)


def test_a_double_rod_cylinder_has_the_textbook_hydraulic_stiffness() -> None:
    """Valve closed, no leakage: the force's rate over the rod's speed is ``-beta A^2 (1/V1 + 1/V2)``,
    ``2 beta A^2 / V`` at mid-stroke (Merritt: ``4 beta A^2 / V_t``, ``V_t = 2 V`` both chambers)."""
    model = _model(**{"hydraulics.leakage_coefficient": [0.0] * 3})
    A, V0, beta = model.A1[1], model.V01[1], model.beta
    for xs in (0.0, 0.02, -0.03):  # m from the displacement's origin
        x = np.array([0.0, xs, 0.0])
        speed = np.array([0.0, 0.01, 0.0])  # m/s
        p = np.full(3, 5.0e6)
        p1_dot, p2_dot = model.pressure_derivatives(np.zeros(3), p, p, x, speed)
        force_rate = A * p1_dot[1] - A * p2_dot[1]
        V1, V2 = model.volumes(x)
        expected = beta * A * A * (1.0 / V1[1] + 1.0 / V2[1])
        assert -force_rate / speed[1] == pytest.approx(expected, rel=1e-12)
    model_mid = _model(**{"hydraulics.leakage_coefficient": [0.0] * 3,
                          "actuator.volume_2": [1.5e-3, 1.5e-4, 3.5e-4]})  # equal chambers at x_s = 0
    p1_dot, p2_dot = model_mid.pressure_derivatives(np.zeros(3), np.full(3, 5e6), np.full(3, 5e6), np.zeros(3),
                                                    np.array([0.0, 1.0, 0.0]))
    assert -(A * p1_dot[1] - A * p2_dot[1]) == pytest.approx(2.0 * beta * A * A / V0, rel=1e-12)


def test_a_double_rod_cylinder_with_unequal_areas_is_refused_naming_the_area() -> None:
    with pytest.raises(ConfigError, match=r"actuator.area_2\[1\].*double_rod_cylinder.*area_1"):
        _model(**{"actuator.area_2": [1.0e-4, 7.66e-4, 7.66e-4]})
    assert KINDS["double_rod_cylinder"].linkage and KINDS["double_rod_cylinder"].area_2 == "equal"


def test_the_wrist_with_a_double_rod_joint_tracks_on_both_engines() -> None:
    """The kernels take the kind's linkage from the table: the paper's loop with joint 2 double-rod
    runs compiled as on the reference path, to rounding, and C1 tracks."""
    over = {"/**": DOUBLE_ROD}
    fast = simulate(PAPER_CONFIG, "mrbfnn_rise", 8.0, overrides=over, engine="auto")
    ref = simulate(PAPER_CONFIG, "mrbfnn_rise", 8.0, overrides=over, engine="reference")
    assert fast.engine == "compiled"
    for name, values in ref.series.items():
        scale = max(float(np.max(np.abs(values))), 1e-300)
        assert np.max(np.abs(fast.series[name] - values)) <= 1e-9 * scale, name
    rms = [j["rms_after_startup"] for j in fast.metrics()["joints"]]
    assert rms[1] < 1e-4, rms  # rad: tracking as the single-rod joint does (2.2e-5 rad there)
