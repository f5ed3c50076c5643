"""Running the hydro stack: the in-process runner, metrics, and (with ROS) the launcher."""
