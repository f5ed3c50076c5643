"""Generated arms for scaling studies and tests: an n-joint serial chain of motor-driven links.

The paper's wrist ships as ``urdf/wrist_3dof.urdf``; these chains exist so that "any n" is
exercised (tests, and the benchmarks at 6 and 12 joints) with the same code.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any


def serial_chain_urdf(n: int, link_length: float = 0.4, link_mass: float = 20.0) -> str:
    """URDF text of ``n`` revolute joints: joint 1 about z, the others about alternating y/x axes."""
    parts = ['<?xml version="1.0"?>', f'<robot name="chain_{n}dof">', '  <link name="base_link"/>']
    parent = "base_link"
    for i in range(1, n + 1):
        axis = "0 0 1" if i == 1 else ("0 -1 0" if i % 2 == 0 else "1 0 0")
        offset = "0 0 0" if i == 1 else f"{link_length} 0 0"
        m = link_mass / i**0.5
        ixx = 0.01 * m
        iyy = m * link_length**2 / 12.0 + 0.01 * m
        parts += [
            f'  <joint name="joint{i}" type="revolute">',
            f'    <parent link="{parent}"/><child link="link{i}"/>',
            f'    <origin xyz="{offset}" rpy="0 0 0"/><axis xyz="{axis}"/>',
            '    <limit lower="-2.0" upper="2.0" effort="2000" velocity="2.0"/>',
            "  </joint>",
            f'  <link name="link{i}"><inertial><origin xyz="{link_length / 2} 0 0" rpy="0 0 0"/>',
            f'    <mass value="{m:.4f}"/><inertia ixx="{ixx:.5f}" ixy="0" ixz="0" iyy="{iyy:.5f}" iyz="0" '
            f'izz="{iyy:.5f}"/></inertial></link>',
        ]
        parent = f"link{i}"
    parts += ['  <joint name="tool_flange_joint" type="fixed">', f'    <parent link="{parent}"/>',
              '    <child link="tool_flange"/>', f'    <origin xyz="{link_length} 0 0" rpy="0 0 0"/>', "  </joint>",
              '  <link name="tool_flange"/>', "</robot>"]
    return "\n".join(parts) + "\n"


def serial_chain_sections(n: int, urdf_path: str | Path, base: dict[str, dict[str, Any]],
                          displacement_scale: float = 1.0) -> dict[str, dict[str, Any]]:
    """Params-file sections for an ``n``-joint motor-driven chain, reusing ``base``'s per-joint
    values of joint 1 (the wrist's motor) for every joint, and ``base``'s scalars.

    ``displacement_scale`` multiplies the motor displacement, chamber volumes and valve flow gain
    (a bigger motor for a longer, heavier chain)."""
    scaled = {"actuator.area_1", "actuator.area_2", "actuator.volume_1", "actuator.volume_2", "valve.flow_gain"}
    out: dict[str, dict[str, Any]] = {}
    for node, values in base.items():
        new: dict[str, Any] = {}
        for key, value in values.items():
            if key == "joint_names":
                new[key] = [f"joint{i}" for i in range(1, n + 1)]
            elif key == "actuator.kind":
                new[key] = ["motor"] * n
            elif key == "nn1.grid":
                new[key] = value
            elif isinstance(value, list) and value and not isinstance(value[0], str):
                new[key] = [value[0] * (displacement_scale if key in scaled else 1.0)] * n
            else:
                new[key] = value
        out[node] = new
    out.setdefault("/**", {})["robot_description_file"] = str(urdf_path)
    return out
