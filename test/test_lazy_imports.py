"""pinocchio is imported at its first use, not by a process's first logged warning."""

from __future__ import annotations

import subprocess

from ros_helpers import PYTHON

PROBE = """
import sys
import rclpy.logging
import hydro_model.rigid_body as rigid_body
rclpy.logging.get_logger("probe").warning("a first warning")  # rclpy's logger calls inspect.getmodule
print("pinocchio" in sys.modules)
rigid_body.pin.aba
print("pinocchio" in sys.modules)
"""


def test_a_first_warning_does_not_import_pinocchio() -> None:
    """rclpy's logger looks through every module of ``sys.modules`` on a process's first warning; a
    lazily loaded pinocchio there was imported then (50 MB and 0.2 s in hydro-stack's monitor)."""
    out = subprocess.run([PYTHON, "-c", PROBE], capture_output=True, text=True, timeout=120, check=True).stdout
    assert out.split() == ["False", "True"], out
