"""Package boundaries: ROS-free modules load without rclpy, every package.xml declares what its package
imports, and no package imports one above it."""

from __future__ import annotations

import ast
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"

#: The layers, lowest first: a package may import only packages of a lower layer.
LAYERS: dict[str, int] = {
    "hydro_common": 0,
    "hydro_model": 1, "hydro_ros": 1,
    "hydro_trajectory": 2, "hydro_plant": 2, "hydro_controller": 2, "hydro_bag": 2,
    "hydro_analysis": 3,
    "hydro_bringup": 4,
}

#: Modules that must import without rclpy (ROS-free cores and the analysis side).
ROS_FREE_PACKAGES = ("hydro_common", "hydro_model", "hydro_analysis")
ROS_FREE_MODULES = ("hydro_plant.plant", "hydro_plant.simulated_arm", "hydro_controller.factory",
                    "hydro_controller.backstepping",
                    "hydro_controller.pid", "hydro_controller.law", "hydro_controller.rbfnn",
                    "hydro_controller.compensation", "hydro_controller.predictor", "hydro_controller.riccati",
                    "hydro_controller.registry",
                    "hydro_bag.bagio", "hydro_bag.recorder", "hydro_bag.replay", "hydro_bag.bagtopics",
                    "hydro_bag.bagtime", "hydro_bag.recorder_status",
                    "hydro_ros.topics", "hydro_ros.supervisor", "hydro_controller.setup_check",
                    "hydro_ros.grid", "hydro_ros.cdr", "hydro_ros.cdr_base", "hydro_ros.cdr_reference",
                    "hydro_controller.pairing", "hydro_controller.run_follow",
                    "hydro_controller.answer_timing")

#: rosdep keys of the third-party Python modules the packages import.
ROSDEP_KEYS: dict[str, str] = {
    "numpy": "python3-numpy", "yaml": "python3-yaml", "pinocchio": "pinocchio", "numba": "python3-numba",
    "matplotlib": "python3-matplotlib", "rosbags": "python3-rosbags", "mcap": "python3-mcap",
    "scipy": "python3-scipy", "dask": "python3-dask", "distributed": "python3-distributed",
    "zstandard": "python3-zstandard",
}
#: Optional imports, each guarded by try/except ImportError where it is used (compression codecs).
OPTIONAL = {"backports", "compression", "lz4"}


def _imports(package: str) -> set[str]:
    found: set[str] = set()
    for f in (SRC / package / package).rglob("*.py"):
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.Import):
                found.update(a.name.split(".")[0] for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                found.add(node.module.split(".")[0])
    return found - set(sys.stdlib_module_names) - {package, "__future__"} - OPTIONAL


def _exec_depends(package: str) -> set[str]:
    root = ET.parse(SRC / package / "package.xml").getroot()
    return {e.text or "" for tag in ("exec_depend", "depend") for e in root.iter(tag)}


def test_every_package_has_a_layer() -> None:
    assert {p.name for p in SRC.iterdir() if (p / "package.xml").exists()} == set(LAYERS)


@pytest.mark.parametrize("package", sorted(LAYERS))
def test_no_package_imports_one_above_it(package: str) -> None:
    upward = {m for m in _imports(package) if m in LAYERS and LAYERS[m] >= LAYERS[package]}
    assert not upward, f"{package} (layer {LAYERS[package]}) imports {sorted(upward)}"


@pytest.mark.parametrize("package", sorted(LAYERS))
def test_package_xml_declares_every_import(package: str) -> None:
    declared = _exec_depends(package)
    missing = {ROSDEP_KEYS.get(m, m) for m in _imports(package)} - declared
    assert not missing, f"{package}/package.xml lacks exec_depend {sorted(missing)}"


def _modules(package: str) -> list[str]:
    base = SRC / package
    return sorted(".".join(f.relative_to(base).with_suffix("").parts) for f in (base / package).rglob("*.py")
                  if f.name != "__init__.py")


def test_ros_free_modules_load_without_rclpy() -> None:
    modules = [m for p in ROS_FREE_PACKAGES for m in _modules(p)] + list(ROS_FREE_MODULES)
    code = ("import importlib, sys\n"
            f"for m in {modules!r}:\n"
            "    importlib.import_module(m)\n"
            "    bad = sorted(k for k in sys.modules if k == 'rclpy' or k.startswith('rclpy.'))\n"
            "    assert not bad, f'{m} loads rclpy'\n"
            "print('ok', len(sys.modules))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.startswith("ok")


#: The node modules, and the middleware tactics (hydro_ros.runtime's and the OS calls under them) that
#: only hydro_ros.runtime applies to a node's process: a node never calls one itself.
NODE_MODULES = ("hydro_ros/hydro_ros/arm_node.py", "hydro_plant/hydro_plant/plant_node.py",
                "hydro_controller/hydro_controller/controller_node.py",
                "hydro_trajectory/hydro_trajectory/trajectory_node.py", "hydro_bag/hydro_bag/recorder_node.py",
                "hydro_bag/hydro_bag/replay_node.py")
TACTICS = {"ctypes", "gc", "freeze_heap", "prepare_loop", "set_timer_slack", "bound_received_memory", "enter_realtime",
           "check_domain_id", "mallopt"}


@pytest.mark.parametrize("module", NODE_MODULES)
def test_nodes_leave_the_middleware_tactics_to_the_runtime(module: str) -> None:
    names: set[str] = set()
    for node in ast.walk(ast.parse((SRC / module).read_text())):
        if isinstance(node, ast.Import):
            names.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.Attribute) and node.attr in TACTICS:  # a call through the base class
            names.add(node.attr)
    assert not names & TACTICS, f"{module} imports {sorted(names & TACTICS)}: hydro_ros.runtime applies them"
