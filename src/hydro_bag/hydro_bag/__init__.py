"""rosbag2 recording, reading and replay of the hydro stack's topics (rosbags library)."""
