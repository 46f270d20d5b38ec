"""The only layer that knows both numpy arrays and ROS messages."""
