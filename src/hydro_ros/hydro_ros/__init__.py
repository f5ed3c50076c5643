"""ROS 2 support of the hydro nodes: message encoding, executor, parameter declaration, node base class."""
