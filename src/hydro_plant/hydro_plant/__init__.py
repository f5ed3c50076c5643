"""Hydraulic manipulator simulator: rigid-body dynamics, actuators, servo valves (ROS-free core)."""
