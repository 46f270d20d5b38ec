"""camera_node in-process: realsense-ros topics and encodings, ground truth, parameter rejection."""

from __future__ import annotations

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import CameraInfo, Image
from simdata import bundled_anchors

from minebl_msgs.msg import NodeDetectionArray, TargetArray
from minebl_ros.nodes.camera_node import CameraNode
from minebl_ros.ros import qos


def make_camera(ros, **extra):
    amap = bundled_anchors()
    overrides = [
        Parameter("anchor_ids", value=list(amap.ids)),
        Parameter("anchor_positions", value=amap.positions.reshape(-1).tolist()),
    ] + [Parameter(k, value=v) for k, v in extra.items()]
    return ros.add(CameraNode(context=ros.context, parameter_overrides=overrides))


def test_publishes_realsense_topics_and_ground_truth(ros) -> None:
    make_camera(ros)
    probe = ros.add(Node("probe_cam", context=ros.context))
    got: dict[str, list] = {}

    def sub(kind, topic, q):
        got[topic] = []
        probe.create_subscription(kind, topic, got[topic].append, q)

    sub(Image, "/camera/camera/color/image_raw", qos.SENSOR)
    sub(CameraInfo, "/camera/camera/color/camera_info", qos.SENSOR)
    sub(Image, "/camera/camera/aligned_depth_to_color/image_raw", qos.SENSOR)
    sub(CameraInfo, "/camera/camera/aligned_depth_to_color/camera_info", qos.SENSOR)
    sub(PoseStamped, "/minebl/ground_truth/pose", qos.RELIABLE)
    sub(TargetArray, "/minebl/ground_truth/targets", qos.RELIABLE)
    sub(NodeDetectionArray, "/minebl/ground_truth/detections", qos.RELIABLE)
    sub(DiagnosticArray, "/diagnostics", qos.RELIABLE)
    assert ros.spin_until(lambda: all(got.values()), timeout=10.0)
    color = got["/camera/camera/color/image_raw"][0]
    depth = got["/camera/camera/aligned_depth_to_color/image_raw"][0]
    assert (color.encoding, color.width, color.height) == ("rgb8", 848, 480)
    assert (depth.encoding, depth.width, depth.height) == ("16UC1", 848, 480)
    assert color.header.frame_id == "camera_color_optical_frame"
    mm = np.frombuffer(bytes(depth.data), np.uint16)
    assert np.any(mm == 0) and 400 <= np.median(mm[mm > 0]) <= 10_000
    assert got["/minebl/ground_truth/pose"][0].header.frame_id == "map"
    assert {t.id for t in got["/minebl/ground_truth/targets"][0].targets} == {"101", "102"}
    labels = [d.label for d in got["/minebl/ground_truth/detections"][0].detections]
    assert labels and all(lab.split(":")[0] in ("anchor", "target") for lab in labels)
    camera = got["/diagnostics"][-1].status[0]
    assert "camera" in camera.name and {kv.key for kv in camera.values} >= {"rate_hz", "configured_rate_hz"}


def test_bad_scenario_or_anchors_rejected_with_reason(ros) -> None:
    node = make_camera(ros)
    res = node.set_parameters([Parameter("scenario", value="no_such_scenario")])[0]
    assert not res.successful and "unknown scenario 'no_such_scenario'" in res.reason
    res = node.set_parameters([Parameter("anchor_positions", value=[1.0, 2.0])])[0]
    assert not res.successful and "anchor" in res.reason
    assert node.get_parameter("scenario").value == "default"


def test_realsense_source_without_device_reports_error_and_stays_up(ros) -> None:
    node = ros.add(
        CameraNode(
            context=ros.context,
            parameter_overrides=[
                Parameter("source", value="realsense"),
                Parameter("realsense.wait_for_device", value=False),
                Parameter("realsense.serial", value="000000000000"),
            ],
        )
    )
    probe = ros.add(Node("probe_rs", context=ros.context))
    got: list[DiagnosticArray] = []
    probe.create_subscription(DiagnosticArray, "/diagnostics", got.append, qos.RELIABLE)
    assert ros.spin_until(lambda: any(a.status[0].level == DiagnosticStatus.ERROR for a in got), timeout=10.0)
    err = next(a.status[0] for a in got if a.status[0].level == DiagnosticStatus.ERROR)
    assert "000000000000" in err.message
    res = node.set_parameters([Parameter("realsense.fps", value=7)])[0]
    assert not res.successful and "fps" in res.reason


def test_simulator_publishes_odometry_imu_and_tf(ros) -> None:
    """robot_data: on: /odom and odom->base_link on /tf, the IMU at 200 Hz, the mount on /tf_static."""
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import Imu

    from minebl_ros.core.transforms import Transform
    from minebl_ros.nodes.camera_node import IMU_QOS
    from minebl_ros.ros.convert import stamp_to_ns, stamp_to_sec
    from minebl_ros.ros.tf import TFListener

    node = make_camera(ros, robot_data="on")
    probe = ros.add(Node("probe_cam_robot", context=ros.context))
    odom: list = []
    imu: list = []
    images: list = []
    probe.create_subscription(Odometry, "/odom", odom.append, qos.RELIABLE)
    probe.create_subscription(Imu, "/camera/camera/imu", imu.append, IMU_QOS)
    probe.create_subscription(Image, "/camera/camera/color/image_raw", images.append, qos.SENSOR)
    listener = TFListener(probe)
    buf = listener.buffer

    def ready() -> bool:  # enough IMU, and an image (after the subscriptions matched) inside the odometry
        if len(imu) < 100 or not odom:
            return False
        return any(buf.can_transform("odom", m.header.frame_id, stamp_to_sec(m.header.stamp)) for m in images)

    assert ros.spin_until(ready, timeout=20.0)
    # The mount composes to the camera_in_base the node renders with (the image's frame, exactly).
    mount = buf.lookup("base_link", "camera_color_optical_frame", 0.0)
    cib = Transform.from_xyzquat(node.get_parameter("camera_in_base").value)
    np.testing.assert_allclose(mount.translation, cib.translation, atol=1e-9)
    np.testing.assert_allclose(mount.rotation, cib.rotation, atol=1e-9)
    assert buf.can_transform("base_link", "camera_imu_optical_frame")
    # IMU: realsense-ros' united frame, 200 Hz stamps, no orientation, gravity while standing.
    assert {m.header.frame_id for m in imu} == {"camera_imu_optical_frame"}
    stamps = np.array([stamp_to_ns(m.header.stamp) for m in imu])
    steps = np.diff(stamps) / 5e6  # best effort may drop a sample under load, never shift one
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-6)
    assert np.all(np.round(steps) >= 1) and np.median(np.round(steps)) == 1
    assert imu[0].orientation_covariance[0] == -1.0
    g = np.linalg.norm(
        [[m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z] for m in imu], axis=1
    )
    assert abs(np.median(g) - 9.81) < 0.2
    # Odometry: odom -> base_link with a covariance, the same pose on /tf at the same stamp.
    newest_tf = buf.latest_common_time("odom", "base_link")  # /odom and /tf arrive independently
    o = [m for m in odom if stamp_to_sec(m.header.stamp) <= newest_tf][-1]
    assert (o.header.frame_id, o.child_frame_id) == ("odom", "base_link")
    cov = np.array(o.pose.covariance).reshape(6, 6)
    assert np.all(np.linalg.eigvalsh(cov) > 0)
    at = buf.lookup("odom", "base_link", stamp_to_sec(o.header.stamp))
    np.testing.assert_allclose(at.translation[:2], [o.pose.pose.position.x, o.pose.pose.position.y], atol=1e-9)
    assert node.robot_published["imu"] >= len(imu)
