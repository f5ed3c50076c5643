"""Reference trajectories for the hydro stack (ROS-free core) and the trajectory node."""
