"""Parameters every node shares (the ``/**`` section of a params file) and the joint count."""

from __future__ import annotations

from typing import Any

from hydro_common.errors import ConfigError
from hydro_common.params import PER_JOINT, ParamSpec

#: What every node of the loop needs to agree on a sample: the joints and the period.
LOOP_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("joint_names", str, "joint names, in URDF order", length=PER_JOINT),
    ParamSpec("control_rate_hz", float, "control rate: one plant step and one controller update per period",
              "Hz", low=0.0, low_open=True, high=100000.0),
)

#: Parameters every model user shares: the loop's and the robot description.
COMMON_SPECS: tuple[ParamSpec, ...] = (
    *LOOP_SPECS,
    ParamSpec("robot_description_file", str, "URDF file; empty for the wrist shipped in hydro_model",
              default=""),
)


def joint_count(values: dict[str, Any]) -> int:
    """Number of joints, from ``joint_names``; raises :class:`ConfigError` if absent or empty."""
    names = values.get("joint_names")
    if not isinstance(names, (list, tuple)) or not names or not all(isinstance(n, str) for n in names):
        raise ConfigError("joint_names", f"expected a non-empty list of joint names, got {names!r}")
    if len(set(names)) != len(names):
        raise ConfigError("joint_names", f"joint names must be unique, got {names!r}")
    return len(names)
