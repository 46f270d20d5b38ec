"""Topic names, message types, frame ids and QoS of the bags: what camera_node and realsense-ros publish.

The QoS profiles mirror ``minebl_ros.ros.qos`` (SENSOR, RELIABLE, LATCHED) as rosbags ``Qos``
values, so they can be written into a bag's ``offered_qos_profiles`` without rclpy and a player
can offer them again (the anchor map latched, the camera streams best effort).
"""

from __future__ import annotations

from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)

COLOR_NS = "/camera/camera/color"
DEPTH_NS = "/camera/camera/aligned_depth_to_color"

COLOR_IMAGE = f"{COLOR_NS}/image_raw"
COLOR_INFO = f"{COLOR_NS}/camera_info"
DEPTH_IMAGE = f"{DEPTH_NS}/image_raw"
DEPTH_INFO = f"{DEPTH_NS}/camera_info"
INFRA_IMAGE = "/camera/camera/infra1/image_rect_raw"
GT_POSE = "/minebl/ground_truth/pose"
GT_TARGETS = "/minebl/ground_truth/targets"
GT_DETECTIONS = "/minebl/ground_truth/detections"
ANCHORS = "/minebl/anchors"
ODOM = "/odom"
TF = "/tf"
TF_STATIC = "/tf_static"
IMU = "/camera/camera/imu"

IMAGE = "sensor_msgs/msg/Image"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
TARGET_ARRAY = "minebl_msgs/msg/TargetArray"
DETECTION_ARRAY = "minebl_msgs/msg/NodeDetectionArray"
ANCHOR_MAP = "minebl_msgs/msg/AnchorMap"
ODOMETRY = "nav_msgs/msg/Odometry"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
IMU_MSG = "sensor_msgs/msg/Imu"

# camera_node stamps colour, aligned depth, their camera_info, infrared and the ground-truth
# detections (pixel coordinates) with the colour optical frame; pose and targets with map.
COLOR_FRAME = "camera_color_optical_frame"
MAP_FRAME = "map"
ODOM_FRAME = "odom"
BASE_FRAME = "base_link"
IMU_FRAME = "camera_imu_optical_frame"  # realsense-ros' united IMU (unite_imu_method)

COLOR_ENCODING = "rgb8"
DEPTH_ENCODING = "16UC1"  # millimetres, 0 = no reading
INFRA_ENCODING = "mono8"

# Labels of /minebl/ground_truth/detections: "anchor:<anchor id>" or "target:<target id>".
ANCHOR_LABEL_PREFIX = "anchor:"
TARGET_LABEL_PREFIX = "target:"

_DEFAULT_TIME = QosTime(0, 0)  # rmw "default": no deadline, no lifespan, no lease


def _qos(depth: int, reliability: QosReliability, durability: QosDurability) -> Qos:
    return Qos(
        history=QosHistory.KEEP_LAST,
        depth=depth,
        reliability=reliability,
        durability=durability,
        deadline=_DEFAULT_TIME,
        lifespan=_DEFAULT_TIME,
        liveliness=QosLiveliness.SYSTEM_DEFAULT,
        liveliness_lease_duration=_DEFAULT_TIME,
        avoid_ros_namespace_conventions=False,
    )


SENSOR_QOS = _qos(5, QosReliability.BEST_EFFORT, QosDurability.VOLATILE)
"""rclpy's qos_profile_sensor_data (minebl_ros.ros.qos.SENSOR): the camera streams."""
RELIABLE_QOS = _qos(10, QosReliability.RELIABLE, QosDurability.VOLATILE)
"""minebl_ros.ros.qos.RELIABLE: ground truth and pipeline outputs."""
LATCHED_QOS = _qos(1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL)
"""minebl_ros.ros.qos.LATCHED: the anchor map, so a player re-offers it to late joiners."""

# topic -> (message type, QoS) of everything a simulated bag holds, in per-frame write order.
SIM_TOPICS: dict[str, tuple[str, Qos]] = {
    ANCHORS: (ANCHOR_MAP, LATCHED_QOS),
    COLOR_IMAGE: (IMAGE, SENSOR_QOS),
    COLOR_INFO: (CAMERA_INFO, SENSOR_QOS),
    DEPTH_IMAGE: (IMAGE, SENSOR_QOS),
    DEPTH_INFO: (CAMERA_INFO, SENSOR_QOS),
    INFRA_IMAGE: (IMAGE, SENSOR_QOS),
    GT_POSE: (POSE_STAMPED, RELIABLE_QOS),
    GT_TARGETS: (TARGET_ARRAY, RELIABLE_QOS),
    GT_DETECTIONS: (DETECTION_ARRAY, RELIABLE_QOS),
}
CAMERA_TOPICS = (COLOR_IMAGE, COLOR_INFO, DEPTH_IMAGE, DEPTH_INFO)
GROUND_TRUTH_TOPICS = (GT_POSE, GT_TARGETS, GT_DETECTIONS)

TF_QOS = _qos(100, QosReliability.RELIABLE, QosDurability.VOLATILE)
"""tf2_ros' /tf profile (minebl_ros.ros.tf.TF_QOS)."""
TF_STATIC_QOS = _qos(1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL)
"""tf2_ros' static broadcaster profile (minebl_ros.ros.tf.TF_STATIC_BROADCASTER_QOS)."""
IMU_QOS = _qos(100, QosReliability.BEST_EFFORT, QosDurability.VOLATILE)
"""The camera IMU at 200 Hz: best effort as the camera streams, deeper so a burst is not lost."""

# topic -> (message type, QoS) of what a robot records besides the camera (simulated bags of
# scenarios with ``odometry`` / ``imu``; minebl_ros.sim.odometry).
ROBOT_TOPICS: dict[str, tuple[str, Qos]] = {
    TF_STATIC: (TF_MESSAGE, TF_STATIC_QOS),
    ODOM: (ODOMETRY, RELIABLE_QOS),
    TF: (TF_MESSAGE, TF_QOS),
    IMU: (IMU_MSG, IMU_QOS),
}
