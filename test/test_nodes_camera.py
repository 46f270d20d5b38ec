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
