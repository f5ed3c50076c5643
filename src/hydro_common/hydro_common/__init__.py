"""Shared, ROS-free utilities of the hydro stack: parameter specs, params files, errors."""
