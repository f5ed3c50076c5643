"""The hydraulic manipulator simulator (plant.py, ROS-free) and its ROS 2 node (plant_node.py)."""
