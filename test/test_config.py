"""Bad configuration is rejected before anything runs, with a message naming the key."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from conftest import PAPER_CONFIG
from hydro_common.errors import ConfigError
from hydro_common.params_file import apply_overrides, parse_override, read_params_file
from hydro_controller.factory import make_controller
from hydro_plant.plant import HydraulicManipulatorPlant

BAD_PLANT = [
    ({"actuator.area_1": [1e-4, 1.2e-3]}, r"plant\.actuator\.area_1: expected 3 entries \(one per joint\), got 2"),
    ({"hydraulics.bulk_modulus": -7e8}, r"plant\.hydraulics\.bulk_modulus: must be > 0\.0, got -7"),
    ({"actuator.kind": ["motor", "piston", "cylinder"]}, r"plant\.actuator\.kind\[1\]: unknown value 'piston'"),
    ({"friction.viscous": [1.0, float("nan"), 1.0]}, r"plant\.friction\.viscous\[1\]: must be finite"),
    ({"integration.substeps": 2.5}, r"plant\.integration\.substeps: expected an integer"),
    ({"hydraulics.return_pressure": 30e6}, r"hydraulics\.return_pressure: must be below the supply pressure"),
    ({"actuator.volume_2": [1.5e-3, 1e-5, 3.5e-4]}, r"plant\.actuator\.volume_2\[1\]: chamber 2 volume .* <= 0"),
    ({"joint_names": ["joint1", "joint2", "wrist3"]}, r"joint_names: must equal the URDF's movable joints"),
    ({"frition.viscous": [1.0, 1.0, 1.0]}, r"plant\.frition\.viscous: unknown parameter"),
    ({"initial.pressure_2": [5e6, 30e6, 5e6]}, r"initial\.pressure_2\[1\]: holding the load needs p1"),
    ({"robot_description_file": "nowhere.urdf"}, r"robot_description_file: URDF not found"),
]


@pytest.mark.parametrize(("change", "message"), BAD_PLANT)
def test_bad_plant_config_names_the_key(plant_values, change, message):
    with pytest.raises(ConfigError, match=message):
        HydraulicManipulatorPlant({**plant_values, **change})


def test_missing_key_is_named(plant_values):
    values = dict(plant_values)
    del values["hydraulics.bulk_modulus"]
    with pytest.raises(ConfigError, match=r"plant\.hydraulics\.bulk_modulus: missing required parameter"):
        HydraulicManipulatorPlant(values)


@pytest.mark.parametrize(("change", "message"), [
    ({"gains.k1": [60.0, 20.0]}, r"controller\.gains\.k1: expected 3 entries"),
    ({"controller_type": "lqr"}, r"controller\.controller_type: unknown value 'lqr'"),
    ({"nn1.grid": [4, 4, 2]}, r"nn1\.grid: the grid \[4, 4, 2\] has 32 points, nn1\.nodes is 16"),
    ({"gains.beta2": [1000.0, -1.0, 150.0]}, r"controller\.gains\.beta2\[1\]: must be >= 0"),
])
def test_bad_controller_config_names_the_key(controller_values, change, message):
    with pytest.raises(ConfigError, match=message):
        make_controller({**controller_values, **change})


def test_params_file_errors(tmp_path):
    with pytest.raises(ConfigError, match="cannot read params file"):
        read_params_file(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("plant:\n  gains: [1, 2\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        read_params_file(bad)
    flat = tmp_path / "flat.yaml"
    flat.write_text("plant:\n  payload: 3\n")
    with pytest.raises(ConfigError, match="plant: section has no 'ros__parameters'"):
        read_params_file(flat)
    exp = tmp_path / "exp.yaml"
    exp.write_text("/**:\n  ros__parameters:\n    a: 5.0e6\n    b: 1e-3\n")
    assert read_params_file(exp)["/**"] == {"a": 5.0e6, "b": 1e-3}  # read as rcl reads them


def test_hydro_sim_cli(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "hydro_analysis.sim", "--config", str(PAPER_CONFIG), "--controller",
                           "mrbfnn_rise", "--duration", "1.0", "--out", str(out)], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["controller"] == "mrbfnn_rise" and metrics["duration_s"] == pytest.approx(0.999)
    assert [j["name"] for j in metrics["joints"]] == ["joint1", "joint2", "joint3"]
    assert all(set(j) >= {"name", "rms", "max_abs", "rms_after_startup"} for j in metrics["joints"])
    assert (out / "timeseries.npz").exists() and "| mrbfnn_rise |" in proc.stdout
    assert "100 %" in proc.stderr  # progress


def test_hydro_sim_cli_bad_config(tmp_path):
    cfg = tmp_path / "bad.yaml"
    cfg.write_text(PAPER_CONFIG.read_text().replace("bulk_modulus: 600.0e+6", "bulk_modulus: -600.0e+6"))
    proc = subprocess.run([sys.executable, "-m", "hydro_analysis.sim", "--config", str(cfg), "--duration", "1",
                           "--out", str(tmp_path / "o")], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "plant.hydraulics.bulk_modulus: must be > 0.0" in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "o").exists()


def test_parse_override_reads_values_as_a_params_file_and_names_bad_ones():
    assert parse_override("controller.nn1.gamma=[25.0, 25.0, 25.0]") == ("controller", "nn1.gamma", [25.0] * 3)
    assert parse_override("/**.control_period=1e-3") == ("/**", "control_period", 1e-3)
    for bad, message in (("controller.nn1.gamma", "expected NODE.NAME=VALUE"), ("gamma=1.0", "expected NODE"),
                         ("controller.a=[1, 2.0]", "mixes integers and decimals"),
                         ("controller.a=[1, 2", "not valid YAML"), ("controller.a={b: 1}", "not a mapping")):
        with pytest.raises(ConfigError, match=message):
            parse_override(bad)
    sections = read_params_file(PAPER_CONFIG)
    changed = apply_overrides(sections, ["controller.nn1.width=3.0", "plant.payload.mass=3.0"])
    assert changed["controller"]["nn1.width"] == 3.0 and changed["plant"]["payload.mass"] == 3.0
    assert sections == read_params_file(PAPER_CONFIG)  # the file's sections are left as they were


def test_hydro_compare_set_replaces_a_parameter(tmp_path):
    # the README's paper-Gamma_1 line: --set gives the run the file's sections with that value replaced
    args = ["--config", str(PAPER_CONFIG), "--controllers", "mrbfnn_rise", "--duration", "0.5"]
    proc = subprocess.run([sys.executable, "-m", "hydro_analysis.compare", *args, "--out", str(tmp_path / "a"),
                           "--set", "controller.nn1.width=1.0", "--set", "controller.nn1.gamma=[25.0,25.0,25.0]"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    bad = subprocess.run([sys.executable, "-m", "hydro_analysis.compare", *args, "--out", str(tmp_path / "b"),
                          "--set", "controller.nn1.width=-1.0"], capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "nn1.width" in bad.stderr and "Traceback" not in bad.stderr, bad.stderr
