"""Draw docs/figures/architecture.png: the node processes, their topics and the package layers."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.axes import Axes
from matplotlib.patches import FancyArrowPatch, FancyBboxPatch

OUT = Path(__file__).with_name("architecture.png")

#: One colour per package, the same in the node boxes and the layers.
COLOURS: dict[str, str] = {
    "hydro_common": "#e8e8e8", "hydro_model": "#d9e8f5", "hydro_ros": "#d5eedd",
    "hydro_plant": "#fbe3c8", "hydro_trajectory": "#efe0f5", "hydro_controller": "#fff3b8",
    "hydro_bag": "#d8f0f0", "hydro_analysis": "#f6d6d6", "hydro_bringup": "#dde0f7",
}
REPLACED = "#d35400"  # what a real machine replaces
TOPIC = "#1f3b73"
SIDE = "#7a7a7a"  # /diagnostics, /recorder/status


def box(ax: Axes, x: float, y: float, w: float, h: float, face: str, *, edge: str = "#333333",
        dashed: bool = False, lw: float = 1.2) -> None:
    """A rounded box with its lower left corner at (x, y)."""
    ax.add_patch(FancyBboxPatch((x, y), w, h, boxstyle="round,pad=0.02,rounding_size=0.12", facecolor=face,
                                edgecolor=edge, linewidth=lw, linestyle="--" if dashed else "-"))


def text(ax: Axes, x: float, y: float, s: str, *, size: float = 11, weight: str = "normal", colour: str = "black",
         ha: str = "center", va: str = "center", style: str = "normal") -> None:
    ax.text(x, y, s, fontsize=size, fontweight=weight, color=colour, ha=ha, va=va, fontstyle=style,
            linespacing=1.25)


def arrow(ax: Axes, start: tuple[float, float], end: tuple[float, float], *, colour: str = TOPIC,
          lw: float = 1.6, dashed: bool = False, rad: float = 0.0) -> None:
    ax.add_patch(FancyArrowPatch(start, end, arrowstyle="-|>", mutation_scale=16, color=colour, linewidth=lw,
                                 linestyle="--" if dashed else "-", connectionstyle=f"arc3,rad={rad}",
                                 shrinkA=0, shrinkB=0))


def topic(ax: Axes, x: float, y: float, name: str, msgtype: str, *, ha: str = "center") -> None:
    """A topic's label: its name in bold, its message type after it."""
    ax.annotate(name, (x, y), fontsize=11, fontweight="bold", color=TOPIC, ha=ha, va="bottom",
                annotation_clip=False)
    ax.annotate(msgtype, (x, y - 0.05), fontsize=9.5, color=TOPIC, ha=ha, va="top", annotation_clip=False)


def nodes(ax: Axes) -> None:
    """The node processes of a hydro-stack run and the topics between them (docs/interfaces.md)."""
    text(ax, 0.3, 9.78, "Node processes and topics (a hydro-stack run; arrow: publisher to reader)",
         size=14, weight="bold", ha="left")

    # plant: the arm node over an ArmInterface
    box(ax, 0.3, 4.9, 4.6, 4.3, COLOURS["hydro_plant"])
    text(ax, 2.6, 8.9, "plant", size=14, weight="bold")
    text(ax, 2.6, 8.55, "hydro_plant: plant_node", size=10.5, style="italic")
    box(ax, 0.55, 7.05, 4.1, 1.25, COLOURS["hydro_ros"])
    text(ax, 2.6, 7.67, "hydro_ros.arm_node.ArmNode\nsample grid, command owner, safe hold,\n"
         "lifecycle, lockstep / realtime clock", size=10)
    box(ax, 0.55, 5.1, 4.1, 1.7, "#fff7f0", edge=REPLACED, dashed=True, lw=2.2)
    text(ax, 2.6, 6.55, "hydro_common.arm.ArmInterface", size=10.5, weight="bold")
    text(ax, 2.6, 6.02, "SimulatedArm: the simulator\n(hydro_plant.plant, hydro_model)", size=10)
    text(ax, 2.6, 5.4, "a real machine replaces this: its driver\n(docs/hardware.md)", size=10,
         weight="bold", colour=REPLACED)
    arrow(ax, (2.6, 7.05), (2.6, 6.83), colour="#333333", lw=1.2)

    # controller
    box(ax, 11.1, 4.9, 4.6, 4.3, COLOURS["hydro_controller"])
    text(ax, 13.4, 8.9, "controller", size=14, weight="bold")
    text(ax, 13.4, 8.55, "hydro_controller: controller_node", size=10.5, style="italic")
    text(ax, 13.4, 7.25, "pairs each sample with its reference\npoint by stamp, runs the law named by\n"
         "controller_type (registry.LAWS:\nC1, C2, PID, ablations) with its\ndelay and valve compensation,\n"
         "answers the sample", size=10)
    text(ax, 13.4, 5.35, "lifecycle node; in lockstep\non /clock (use_sim_time)", size=10, style="italic")

    # trajectory
    box(ax, 6.8, 8.45, 3.0, 1.0, COLOURS["hydro_trajectory"])
    text(ax, 8.3, 9.15, "trajectory", size=14, weight="bold")
    text(ax, 8.3, 8.72, "hydro_trajectory: trajectory_node\neq. (44), 0.2 s ahead", size=9.5)

    # plant -> controller, controller -> plant
    band = [("joint_states", "sensor_msgs/JointState: one sample, 1 kHz", 7.95),
            ("actuator_pressures", "sensor_msgs/JointState: its chamber pressures", 7.35),
            ("valve_states", "sensor_msgs/JointState: spools, command acting, locks", 6.75),
            ("plant/time_reference", "sensor_msgs/TimeReference: the run's origin", 6.15)]
    for name, msgtype, y in band:
        arrow(ax, (4.95, y), (11.05, y))
        topic(ax, 5.15, y + 0.03, name, msgtype, ha="left")
    red = "#b03a2e"
    arrow(ax, (11.05, 5.5), (4.95, 5.5), colour=red, lw=2.2)
    ax.annotate("valve_command", (5.15, 5.53), fontsize=11, fontweight="bold", color=red, ha="left", va="bottom")
    ax.annotate("sensor_msgs/JointState: the answer to one sample", (5.15, 5.45), fontsize=9.5, color=red,
                ha="left", va="top")

    # plant -> trajectory: its run, in realtime the first sample, in lockstep /clock (also to the controller)
    for y, name, dashed in ((9.08, "plant/time_reference", False), (8.83, "joint_states (realtime)", False),
                            (8.58, "/clock (lockstep)", True)):
        arrow(ax, (4.95, y), (6.75, y), dashed=dashed)
        text(ax, 5.85, y + 0.09, name, size=8.5, colour=TOPIC, weight="bold")
    # trajectory -> controller
    arrow(ax, (9.85, 8.95), (11.05, 8.95))
    topic(ax, 10.45, 9.0, "reference", "trajectory_msgs/\nJointTrajectory")

    # the recorder and hydro-stack's monitor
    box(ax, 11.1, 3.9, 4.6, 0.6, COLOURS["hydro_bag"])
    text(ax, 13.4, 4.2, "recorder (hydro_bag: recorder_node, --bag)\nrecords every topic here but "
         "plant/time_reference", size=9.5)
    box(ax, 5.4, 3.9, 5.3, 0.6, COLOURS["hydro_bringup"])
    text(ax, 8.05, 4.2, "hydro-stack's monitor (hydro_bringup)\n-> metrics.json, timeseries.npz, run.json",
         size=10, weight="bold")
    arrow(ax, (13.4, 4.9), (13.4, 4.53))
    text(ax, 13.5, 4.71, "controller/signals\nstd_msgs/Float64MultiArray", size=8.5, colour=TOPIC, ha="left")
    arrow(ax, (9.5, 8.45), (9.5, 4.53), colour=TOPIC, lw=1.2)
    text(ax, 9.57, 4.75, "reference", size=9.5, colour=TOPIC, ha="left", weight="bold")
    arrow(ax, (4.9, 5.0), (5.4, 4.53), colour=TOPIC, lw=1.2)
    text(ax, 5.45, 4.74, "joint_states, plant/true_joint_states\n(the latter with non-ideal sensors)", size=9,
         colour=TOPIC, ha="left")
    arrow(ax, (11.1, 4.2), (10.73, 4.2), colour=SIDE, lw=1.2)
    text(ax, 10.9, 3.75, "/recorder/status", size=8.5, colour=SIDE)
    text(ax, 0.35, 4.2, "/diagnostics (diagnostic_msgs/DiagnosticArray)\nfrom every node, 1 Hz", size=9,
         colour=SIDE, ha="left")
    arrow(ax, (3.95, 4.2), (5.37, 4.2), colour=SIDE, lw=1.2, dashed=True)


def layers(ax: Axes) -> None:
    """The package layers of test/test_layering.py (LAYERS)."""
    text(ax, 0.3, 3.55, "Packages (src/), by layer: a package imports only from lower layers (test/test_layering.py)",
         size=14, weight="bold", ha="left")
    rows: list[tuple[int, list[tuple[str, str]]]] = [
        (4, [("hydro_bringup", "hydro-stack: the processes, lifecycle, the monitor; hydro-demo")]),
        (3, [("hydro_analysis", "no rclpy: hydro-sim and the compiled engine, hydro-compare, -robustness, "
                                "-campaign, -report")]),
        (2, [("hydro_plant", "plant_node, the simulator"), ("hydro_trajectory", "trajectory_node"),
             ("hydro_controller", "the laws, controller_node"), ("hydro_bag", "recorder, reader, replay")]),
        (1, [("hydro_model", "no ROS: the equations, numba kernels"),
             ("hydro_ros", "rclpy side: ArmNode, topics, CDR, QoS")]),
        (0, [("hydro_common", "no ROS: ParamSpec, ArmInterface, Measurement")]),
    ]
    x0, width, height, gap = 1.2, 14.5, 0.5, 0.12
    for i, (layer, packages) in enumerate(rows):
        y = 2.75 - i * (height + gap)
        text(ax, 0.35, y + height / 2, f"layer {layer}", size=11, weight="bold", ha="left")
        w = (width - gap * (len(packages) - 1)) / len(packages)
        for j, (package, what) in enumerate(packages):
            x = x0 + j * (w + gap)
            box(ax, x, y, w, height, COLOURS[package])
            text(ax, x + w / 2, y + height / 2 + 0.1, package, size=11, weight="bold")
            text(ax, x + w / 2, y + height / 2 - 0.12, what, size=9)


def main() -> None:
    fig = plt.figure(figsize=(16, 10), dpi=100)
    ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
    ax.set_xlim(0, 16)
    ax.set_ylim(0, 10)
    ax.axis("off")
    nodes(ax)
    layers(ax)
    fig.savefig(OUT, dpi=100, facecolor="white")
    plt.close(fig)


if __name__ == "__main__":
    main()
