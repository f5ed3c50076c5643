"""Bad start-up input, tried as a user would: the console scripts on broken params files.

Every malformed or missing params file and every missing or inconsistent key stops the nodes and
``hydro-stack`` before anything runs, with exit code 2 and one line that names the file or the key,
never a traceback (issue 8, item 7).
"""

from __future__ import annotations

import subprocess
from collections.abc import Callable
from pathlib import Path

import pytest

from ros_helpers import CONFIG, PYTHON, ros_domain, ros_env

BIN = Path(PYTHON).parent
NODES = ("plant_node", "controller_node", "trajectory_node")
PAPER = CONFIG.read_text()


def _replace(old: str, new: str) -> Callable[[Path], None]:
    def write(path: Path) -> None:
        assert old in PAPER, old
        path.write_text(PAPER.replace(old, new))
    return write


def _text(text: str) -> Callable[[Path], None]:
    return lambda path: path.write_text(text)


def _binary(path: Path) -> None:
    path.write_bytes(bytes(range(256)) * 8)


# (case, how to write the file (None: no file), what the line must name, the commands it applies to)
ALL = (*NODES, "hydro-stack")
CASES = [
    ("missing_file", None, "{file}: cannot read params file", ALL),
    ("binary", _binary, "{file}: not a params file: not UTF-8", ALL),
    ("empty", _text(""), "{file}: a params file is a mapping", ALL),
    ("not_yaml", _text("/**:\n  ros__parameters:\n    a: [1.0,\n"), "{file}: not valid YAML", ALL),
    ("no_ros_parameters", _text("plant:\n  payload: 3.0\n"), "{file}: plant: section has no 'ros__parameters'", ALL),
    ("null_value", _replace("bulk_modulus: 600.0e+6", "bulk_modulus:"), "{file}: plant.hydraulics.bulk_modulus", ALL),
    ("mixed_list", _replace("viscous: [200.0, 150.0, 100.0]", "viscous: [200, 150.0, 100.0]"),
     "{file}: plant.friction.viscous: mixes integers and decimals", ALL),
    ("no_joint_names", _replace("    joint_names: [joint1, joint2, joint3]\n", ""), "joint_names: missing", ALL),
    ("two_joint_names", _replace("joint_names: [joint1, joint2, joint3]", "joint_names: [joint1, joint2]"),
     "joint_names: 2 joint names", ALL),
    ("joint_names_not_the_urdfs", _replace("joint_names: [joint1, joint2, joint3]", "joint_names: [a, b, c]"),
     "joint_names: must equal the URDF's movable joints in order", ALL),
    ("no_rate", _replace("    control_rate_hz: 1000.0\n", ""), "control_rate_hz: missing required", ALL),
    ("rate_not_a_number", _replace("control_rate_hz: 1000.0", "control_rate_hz: fast"), "control_rate_hz", ALL),
    ("one_list_short", _replace("viscous: [200.0, 150.0, 100.0]", "viscous: [200.0, 150.0]"),
     "plant.friction.viscous: expected 3 entries", ("plant_node", "hydro-stack")),
    ("controller_key_missing", _replace("    supply_pressure: 21.0e+6                 # Pa\n", ""),
     "hydraulics.supply_pressure: missing required", ("plant_node", "controller_node", "hydro-stack")),
    ("unknown_key", _replace("      substeps: 2\n", "      substeps: 2\n      substep: 2\n"),
     "plant.integration.substep: unknown parameter", ("plant_node", "hydro-stack")),
]


def _command(name: str, config: Path, out: Path) -> list[str]:
    if name == "hydro-stack":
        return [str(BIN / name), "--config", str(config), "--out", str(out), "--duration", "0.2",
                "--startup-timeout", "60", "--quiet"]  # progress lines off: only the error
    return [str(BIN / name), "--ros-args", "--params-file", str(config)]


def test_console_scripts_are_installed() -> None:
    for name in (*NODES, "hydro-stack"):
        assert (BIN / name).exists(), f"{BIN / name}: run make setup"


@pytest.mark.parametrize(("case", "write", "named", "commands"), CASES, ids=[c[0] for c in CASES])
def test_bad_params_file_one_line_exit_2(tmp_path: Path, case: str, write: Callable[[Path], None] | None,
                                         named: str, commands: tuple[str, ...]) -> None:
    config = tmp_path / f"{case}.yaml"
    if write is not None:
        write(config)
    env = ros_env(ros_domain())
    procs = {name: subprocess.Popen(_command(name, config, tmp_path / "out"), env=env, stdout=subprocess.PIPE,
                                    stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)
             for name in commands}
    try:
        results = {name: p.communicate(timeout=120) for name, p in procs.items()}
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
    want = named.format(file=config)
    for name, (stdout, stderr) in results.items():
        lines = [line for line in (stdout + stderr).splitlines() if line.strip()]
        assert procs[name].returncode == 2, (name, stdout, stderr)
        assert "Traceback" not in stderr, (name, stderr)
        assert len(lines) == 1, (name, lines)
        assert want in lines[0], (name, want, lines[0])


@pytest.mark.parametrize("value", ["233", "abc", "-1", "\u00b2"])
def test_a_bad_ros_domain_id_one_line_exit_2(tmp_path: Path, value: str) -> None:
    """Fast DDS would fail deep in its start-up with several lines of port arithmetic; the nodes, the
    recorder and hydro-stack name the variable instead."""
    env = {**ros_env(ros_domain()), "ROS_DOMAIN_ID": value}
    commands = {name: _command(name, CONFIG, tmp_path / "out") for name in ALL}
    commands["recorder_node"] = [str(BIN / "recorder_node"), "--ros-args", "-p", f"output:={tmp_path / 'bag'}"]
    commands["replay_node"] = [str(BIN / "replay_node"), "--ros-args", "-p", f"bag:={tmp_path / 'bag'}"]
    for name, command in commands.items():
        proc = subprocess.run(command, env=env, capture_output=True, text=True, stdin=subprocess.DEVNULL,
                              timeout=120)
        lines = [line for line in (proc.stdout + proc.stderr).splitlines() if line.strip()]
        assert proc.returncode == 2 and "Traceback" not in proc.stderr, (name, proc.stdout, proc.stderr)
        assert len(lines) == 1 and "ROS_DOMAIN_ID" in lines[0] and value in lines[0], (name, lines)


@pytest.mark.parametrize(("args", "names"), [
    (["--duration", "inf"], "--duration inf"),
    (["--duration", "1e300"], "--duration 1e+300"),
    (["--duration", "nan"], "--duration nan"),
    (["--duration", "1e-9"], "--duration 1e-09 s is shorter than one control period"),
    (["--startup-timeout", "-1"], "--startup-timeout -1.0"),
    (["--stall-timeout", "0"], "--stall-timeout 0.0"),
    (["--fifo-priority", "100"], "--fifo-priority 100"),
])
def test_hydro_stack_refuses_bad_flags_in_one_line(tmp_path: Path, args: list[str], names: str) -> None:
    """A non-finite, absurd or too-short duration or timeout: one line naming the flag, exit 2, no traceback."""
    proc = subprocess.run([str(BIN / "hydro-stack"), "--config", str(CONFIG), "--out", str(tmp_path / "o"), *args],
                          env=ros_env(ros_domain()), capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert names in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    assert not (tmp_path / "o").exists()


def test_hydro_stack_refuses_an_out_that_is_a_file(tmp_path: Path) -> None:
    out = tmp_path / "a_file"
    out.write_text("x")
    proc = subprocess.run([str(BIN / "hydro-stack"), "--config", str(CONFIG), "--out", str(out), "--duration", "0.1"],
                          env=ros_env(ros_domain()), capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 2 and "--out" in proc.stderr and "is a file" in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr and out.read_text() == "x"
