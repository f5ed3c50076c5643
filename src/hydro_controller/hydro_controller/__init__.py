"""Controllers of the hydro stack: mRBFNN-RISE, feedback linearization, PID (ROS-free core)."""
