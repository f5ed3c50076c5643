"""The ``ros2 run`` layout: colcon builds the packages into a temporary folder, each node executable is
resolved as ``ros2 run`` does (ament index package prefix, then ``lib/<package>/<executable>``),
started from the install, and seen in the ROS graph.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from ament_index_python.packages import get_package_prefix
from rclpy.node import Node

from hydro_ros.executor import LeanExecutor
from ros_helpers import CONFIG, REPO, NodeProcess, node_names, processes, ros_context, ros_domain, ros_env, spin_until

PACKAGES = ("hydro_common", "hydro_model", "hydro_ros", "hydro_trajectory", "hydro_plant", "hydro_controller",
            "hydro_bag", "hydro_analysis", "hydro_bringup")
EXECUTABLES = {"hydro_plant": "plant_node", "hydro_trajectory": "trajectory_node",
               "hydro_controller": "controller_node"}
COLCON = Path(sys.executable).parent / "colcon"


@pytest.fixture(scope="module")
def install(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``colcon build`` of src/ into a temporary build and install folder (no symlinks)."""
    if not COLCON.exists():
        pytest.fail(f"colcon is not installed next to {sys.executable} (make setup installs it)")
    base = tmp_path_factory.mktemp("colcon")
    cmd = [str(COLCON), "--log-base", str(base / "log"), "build", "--base-paths", str(REPO / "src"),
           "--build-base", str(base / "build"), "--install-base", str(base / "install")]
    proc = subprocess.run(cmd, cwd=base, capture_output=True, text=True, timeout=600, check=False)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return base / "install"


def install_env(install: Path, domain: int) -> dict[str, str]:
    """What sourcing the install's setup does for these packages: AMENT_PREFIX_PATH and PYTHONPATH."""
    site = f"lib/python{sys.version_info.major}.{sys.version_info.minor}/site-packages"
    env = ros_env(domain)
    env["AMENT_PREFIX_PATH"] = os.pathsep.join(str(install / p) for p in PACKAGES)
    env["PYTHONPATH"] = os.pathsep.join([*(str(install / p / site) for p in PACKAGES), env.get("PYTHONPATH", "")])
    return env


def test_install_layout(install: Path) -> None:
    for package in PACKAGES:
        assert (install / package / "share/ament_index/resource_index/packages" / package).is_file()
        assert (install / package / "share" / package / "package.xml").is_file()
    for package, executable in EXECUTABLES.items():
        path = install / package / "lib" / package / executable
        assert path.is_file() and os.access(path, os.X_OK), path
        shebang = path.read_text().splitlines()[0]
        # colcon writes the interpreter that ran it: the venv's, which has rclpy and the core
        assert shebang.startswith("#!") and Path(shebang[2:]).resolve() == Path(sys.executable).resolve(), shebang


def resolve(package: str, executable: str, env: dict[str, str]) -> Path:
    """``ros2 run package executable``: the package prefix from the ament index, then lib/<package>/."""
    saved = os.environ.get("AMENT_PREFIX_PATH")
    os.environ["AMENT_PREFIX_PATH"] = env["AMENT_PREFIX_PATH"]
    try:
        prefix = Path(get_package_prefix(package))
    finally:
        if saved is None:
            del os.environ["AMENT_PREFIX_PATH"]
        else:
            os.environ["AMENT_PREFIX_PATH"] = saved
    return prefix / "lib" / package / executable


def test_ros2_run_starts_every_node_from_the_install(install: Path, tmp_path: Path) -> None:
    domain = ros_domain()
    env = install_env(install, domain)
    paths = {package: resolve(package, executable, env) for package, executable in EXECUTABLES.items()}
    for package, path in paths.items():
        assert path.is_relative_to(install / package), path
    # the installed copies are the ones imported, not the editable sources
    probe = subprocess.run([sys.executable, "-c", "import hydro_plant, hydro_controller; "
                            "print(hydro_plant.__file__); print(hydro_controller.__file__)"],
                           env=env, capture_output=True, text=True, check=True)
    assert all(Path(line).is_relative_to(install) for line in probe.stdout.split()), probe.stdout
    started = [NodeProcess([str(path), "--ros-args", "--params-file", str(CONFIG)], env, tmp_path / f"{package}.log")
               for package, path in paths.items()]
    with processes(*started), ros_context(domain) as ctx:
        executor = LeanExecutor(ctx)
        watcher = Node("watcher", context=ctx)
        executor.add_node(watcher)
        try:
            def all_up() -> bool:
                for p in started:
                    assert p.proc.poll() is None, p.output()
                return {"plant", "trajectory", "controller"} <= node_names(watcher)

            spin_until(executor, all_up, 60.0, "plant, trajectory and controller in the graph")
            wanted = {"/joint_states", "/actuator_pressures", "/valve_command", "/reference", "/controller/signals"}
            # a node joins the graph before it compiles its kernels (numba, cold in a fresh install) and only
            # then creates its topics: on a loaded 2-core machine that took over 30 s
            # and a subscriber alone makes a topic appear: wait for the publishers (the plant's after its compile)
            spin_until(executor, lambda: wanted <= {t for t, _ in watcher.get_topic_names_and_types()}
                       and all(watcher.count_publishers(t) > 0 for t in wanted), 180.0, "the nodes' topics")
            topics = dict(watcher.get_topic_names_and_types())
            assert topics["/joint_states"] == ["sensor_msgs/msg/JointState"]
            assert topics["/valve_command"] == ["sensor_msgs/msg/JointState"]
            assert topics["/reference"] == ["trajectory_msgs/msg/JointTrajectory"]
        finally:
            executor.shutdown()
            watcher.destroy_node()
    for p in started:
        assert p.proc.returncode == 0, p.output()  # stopped by SIGINT, cleanly
