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
from hydro_plant.simulated_arm import ENGINES, SimulatedArm
from hydro_ros.arm_node import ARM_NODE_SPECS, ArmNode
from hydro_ros.node import run_node

NODE_NAME = "plant"

#: The simulator's parameters of the node (the model's are :func:`~hydro_plant.plant.plant_specs`).
SIMULATOR_NODE_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("realtime_engine", str, "realtime: each RK4 step as one compiled call (hydro_plant.fast; "
              "the model's rigid body compiled, checked against pinocchio) or pinocchio's ABA called from Python "
              "(reference, as lockstep and hydro-sim's reference path)", choices=ENGINES, default="compiled"),
    ParamSpec("early_integration", bool, "realtime: integrate a period as soon as its command is in (taken back "
              "if another comes before the period ends), so the tick that ends it only publishes; false: the tick "
              "integrates", default=True),
)
#: Every parameter of the plant node: the model's, the simulator's, the arm node's.
PLANT_NODE_SPECS: tuple[ParamSpec, ...] = SIMULATOR_NODE_SPECS + ARM_NODE_SPECS


def simulated_arm(values: dict[str, Any], own: dict[str, Any]) -> SimulatedArm:
    """The simulator for the node's ``mode``: lockstep on the reference path (it equals ``hydro-sim``),
    realtime on ``realtime_engine``, integrating early and resting until the first command."""
    model = {k: v for k, v in values.items() if k not in {s.name for s in SIMULATOR_NODE_SPECS}}
    realtime = own["mode"] == "realtime"
    return SimulatedArm(model, NODE_NAME, engine=values["realtime_engine"] if realtime else "reference",
                        eager=realtime and bool(values["early_integration"]), rest_until_commanded=realtime)


class PlantNode(ArmNode):
    """The simulated arm in a managed node (the protocol and lifecycle: :mod:`hydro_ros.arm_node`)."""

    arm: SimulatedArm

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, plant_specs() + SIMULATOR_NODE_SPECS, simulated_arm, **kwargs)

    @property
    def plant(self) -> HydraulicManipulatorPlant:
        """The simulator itself."""
        return self.arm.plant


def main(args: list[str] | None = None) -> int:
    """``ros2 run hydro_plant plant_node --ros-args --params-file config/wrist_3dof.yaml``."""
    return run_node(PlantNode, args, NODE_NAME)


if __name__ == "__main__":
    sys.exit(main())
