"""Camera frame sources behind camera_node: the simulator and a RealSense device (ROS-free)."""
