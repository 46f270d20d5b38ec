"""ROS-free algorithms: numpy, OpenCV, scipy and the standard library only.

Frames used throughout:
- ``map``: x along the tunnel axis, y to the left, z up (metres).
- ``base_link``: the robot; x forward, y left, z up.
- camera optical frame: z forward along the optical axis, x right, y down.
Quaternions are (x, y, z, w), as in geometry_msgs.
"""
