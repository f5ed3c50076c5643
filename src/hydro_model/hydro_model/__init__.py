"""ROS-free model of a hydraulic manipulator: rigid body from the URDF (pinocchio), servo valves,
cylinders and motors, hydraulics, disturbances and reference trajectories. Plant and controller both
build on it: the plant with its truth, the controller with its nominal values."""
