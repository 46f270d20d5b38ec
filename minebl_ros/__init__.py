"""MineBL-ROS: depth-camera localization from battery-free retroreflective balls."""

__version__ = "0.1.0"
