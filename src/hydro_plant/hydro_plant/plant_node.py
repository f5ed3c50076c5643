"""``plant_node``: the simulated hydraulic arm, the arm node (:mod:`hydro_ros.arm_node`) over the simulator.

Everything on the ROS side (the two modes, the lifecycle, the safety layer, the command owner) is
the arm node's; here only the simulator's own parameters and how it is built
(:class:`~hydro_plant.simulated_arm.SimulatedArm`).
"""

from __future__ import annotations

import sys
from typing import Any

from hydro_common.params import ParamSpec
from hydro_plant.plant import HydraulicManipulatorPlant, plant_specs
from hydro_plant.simulated_arm import SimulatedArm
from hydro_ros.arm_node import ArmNode
from hydro_ros.arm_params import ARM_NODE_SPECS
from hydro_ros.runtime import run_node

NODE_NAME = "plant"

#: Every parameter of the plant node: the model's and the arm node's.
PLANT_NODE_SPECS: tuple[ParamSpec, ...] = ARM_NODE_SPECS


def simulated_arm(values: dict[str, Any], own: dict[str, Any]) -> SimulatedArm:
    """The simulator for the node's ``mode``. Lockstep: the reference path (it equals ``hydro-sim``).
    Realtime: each period one compiled call (the reference path where the URDF is not a serial
    chain), each period integrated as soon as its command is in, at rest until the first command.
    Both won their A/B rounds (``early_steps``, ``engine`` on /diagnostics; docs/journal)."""
    realtime = own["mode"] == "realtime"
    return SimulatedArm(values, NODE_NAME, engine="compiled" if realtime else "reference", eager=realtime,
                        rest_until_commanded=realtime)


class PlantNode(ArmNode):
    """The simulated arm in a managed node (the protocol and lifecycle: :mod:`hydro_ros.arm_node`)."""

    arm: SimulatedArm

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, plant_specs(), simulated_arm, **kwargs)

    @property
    def plant(self) -> HydraulicManipulatorPlant:
        """The simulator itself."""
        return self.arm.plant


def main(args: list[str] | None = None) -> int:
    """``ros2 run hydro_plant plant_node --ros-args --params-file config/wrist_3dof.yaml``."""
    return run_node(PlantNode, args, NODE_NAME)


if __name__ == "__main__":
    sys.exit(main())
