"""Set-ups the laws cannot use well warn with one line naming the parameter to set (issue 21, item 4)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hydro_common.params_file import node_params, read_params_file
from hydro_controller.setup_check import setup_warnings

CONFIG = Path(__file__).resolve().parents[1] / "config" / "wrist_3dof.yaml"


@pytest.fixture(scope="module")
def sections() -> dict[str, dict[str, Any]]:
    return read_params_file(CONFIG)


def warnings_for(sections: dict[str, dict[str, Any]], plant: dict[str, Any] | None = None,
                 controller: dict[str, Any] | None = None, alone: bool = False) -> list[str]:
    p = {**node_params(sections, "plant"), **(plant or {})}
    c = {**node_params(sections, "controller"), **(controller or {})}
    return setup_warnings(c, None if alone else p)


def test_the_shipped_config_is_sound(sections: dict[str, dict[str, Any]]) -> None:
    assert warnings_for(sections) == [] and warnings_for(sections, alone=True) == []


@pytest.mark.parametrize(("plant", "controller", "names"), [
    ({"valve.time_constant": [0.008] * 3}, {"valve.time_constant": [0.0104] * 3}, "valve_states.use: true"),
    ({"sensors.position_noise": [2e-5] * 3}, {}, "state_filter.position_noise"),
    ({"sensors.position_resolution": [2.4e-5] * 3}, {}, "state_filter.position_noise"),
    ({"valve.natural_frequency": [80.0] * 3}, {}, "controller valve.time_constant"),
    ({"actuation.delay": 0.001}, {}, "controller timing.actuation_delay"),
])
def test_each_trap_warns_once_naming_the_parameter(sections: dict[str, dict[str, Any]], plant: dict[str, Any],
                                                   controller: dict[str, Any], names: str) -> None:
    found = warnings_for(sections, plant, controller)
    assert len(found) == 1 and names in found[0], found
    assert "\n" not in found[0]


def test_set_right_the_traps_are_quiet(sections: dict[str, dict[str, Any]]) -> None:
    assert warnings_for(sections, {"valve.time_constant": [0.008] * 3, "sensors.position_noise": [2e-5] * 3,
                                   "actuation.delay": 0.001},
                        {"valve.time_constant": [0.008] * 3, "valve_states.use": True,
                         "state_filter.position_noise": [2e-5] * 3, "timing.actuation_delay": 0.001}) == []


def test_the_controller_alone_warns_only_of_its_own(sections: dict[str, dict[str, Any]]) -> None:
    """Without the plant's section (the controller node: the plant may be a machine) only the
    controller's own inconsistency is found."""
    assert warnings_for(sections, {"sensors.position_noise": [2e-5] * 3}, alone=True) == []
    found = warnings_for(sections, controller={"valve.time_constant": [0.01] * 3}, alone=True)
    assert len(found) == 1 and "valve_states.use" in found[0]


def test_hydro_sim_prints_the_warning(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "hydro_analysis.sim", "--config", str(CONFIG), "--duration", "0.05",
                           "--quiet", "--out", str(tmp_path / "out"), "--engine", "reference",
                           "--set", "plant.sensors.position_noise=[2e-5, 2e-5, 2e-5]"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if "warning" in line]
    assert len(lines) == 1 and lines[0].startswith("hydro-sim: warning: ") and "state_filter" in lines[0], lines


def test_hydro_compare_prints_the_warning(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "hydro_analysis.compare", "--config", str(CONFIG), "--duration",
                           "0.05", "--controllers", "pid", "--out", str(tmp_path / "out"),
                           "--set", "plant.actuation.delay=0.001"], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if "warning" in line]
    assert len(lines) == 1 and lines[0].startswith("hydro-compare: warning: ") and "timing.actuation_delay" in lines[0]


def test_a_campaign_warns_once_per_trap_with_the_draws_it_concerns(tmp_path: Path) -> None:
    """A spread of plant valve lags from 0 with no nominal lag in the controller: one line, counting the
    draws whose valves lag; a spread the laws handle: none."""
    from hydro_analysis.campaign import draw_warnings
    from hydro_analysis.campaign_spec import load_spec
    from hydro_common.params_file import read_params_file

    sections = read_params_file(CONFIG)
    spec_path = tmp_path / "spec.yaml"
    spec_path.write_text("controllers: [mrbfnn_rise]\nduration: 1.0\nsamples: 8\nseed: 1\nparameters:\n"
                         "  plant.valve.time_constant: {values: [0.0, 0.005], joints: [1]}\n")
    spec, _ = load_spec(spec_path, sections)
    draws = spec.draws()
    lagging = sum(1 for d in draws if np.any(np.asarray(spec.overrides(d, sections)["plant"]["valve.time_constant"])
                                             > 0.0))
    lines = draw_warnings(spec, draws, sections)
    assert 0 < lagging < len(draws)
    assert len(lines) == 1 and "controller valve.time_constant" in lines[0]
    assert lines[0].endswith(f"({lagging} of {len(draws)} draws)")
    spec_path.write_text("controllers: [mrbfnn_rise]\nduration: 1.0\nsamples: 4\nseed: 1\nparameters:\n"
                         "  plant.payload.mass: {uniform: [5.0, 20.0]}\n")
    spec, _ = load_spec(spec_path, sections)
    assert draw_warnings(spec, spec.draws(), sections) == []
