"""detector_node and ranging_node in-process on a simulated frame: detections, labels and ranges."""

from __future__ import annotations

import numpy as np
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import CameraInfo, Image
from simdata import bundled_anchors, default_simulator
from std_msgs.msg import Header

from minebl_msgs.msg import AnchorMap, NodeDetection, NodeDetectionArray, RangeArray
from minebl_ros.core.labelling import SIZE_MODELS
from minebl_ros.nodes.detector_node import DetectorNode
from minebl_ros.nodes.ranging_node import RangingNode
from minebl_ros.ros import qos
from minebl_ros.ros.convert import anchor_map_msg, intrinsics_to_camera_info, numpy_to_image, sec_to_stamp

DEPTH = "/camera/camera/aligned_depth_to_color"


def frame_messages(k: int):
    sim = default_simulator()
    f = sim.frame(k)
    header = Header(frame_id="camera_color_optical_frame", stamp=sec_to_stamp(100.0 + f.stamp))
    info = intrinsics_to_camera_info(sim.intrinsics, header)
    return f, numpy_to_image(f.color, "rgb8", header), numpy_to_image(f.depth_mm, "16UC1", header), info


def test_detector_node_finds_the_visible_balls(ros) -> None:
    ros.add(DetectorNode(context=ros.context))
    probe = ros.add(Node("probe_det", context=ros.context))
    got: list[NodeDetectionArray] = []
    probe.create_subscription(NodeDetectionArray, "/minebl/detections", got.append, qos.RELIABLE)
    pub = probe.create_publisher(Image, "/camera/camera/color/image_raw", qos.SENSOR)
    f, color, _, _ = frame_messages(30)
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0)
    pub.publish(color)
    assert ros.spin_until(lambda: bool(got))
    assert got[0].header.stamp == color.header.stamp
    dets = np.array([[d.u, d.v] for d in got[0].detections])
    near = [n for n in f.visible if n.range_m < 8.0]
    assert near
    for n in near:
        assert np.min(np.hypot(dets[:, 0] - n.u, dets[:, 1] - n.v)) < 1.5


def ranging_rig(ros, name: str, extra: list[Parameter], topic: str, msg_type, qos_profile):
    """A ranging node started at frame 45's pose with the bundled anchor map, and a probe node with
    publishers of detections, depth and camera_info and a subscription collecting ``topic``;
    returns (node, probe, got, (det_pub, depth_pub, info_pub)) once all are connected."""
    sim = default_simulator()
    f, _, _, _ = frame_messages(45)
    overrides = [
        *extra,
        Parameter("initial_pose", value=f.base_in_map.to_xyzquat().tolist()),
        Parameter("camera_in_base", value=list(sim.scenario.camera_in_base)),
    ]
    node = ros.add(RangingNode(context=ros.context, parameter_overrides=overrides))
    probe = ros.add(Node(name, context=ros.context))
    got: list = []
    probe.create_subscription(msg_type, topic, got.append, qos_profile)
    anchors_pub = probe.create_publisher(AnchorMap, "/minebl/anchors", qos.LATCHED)
    det_pub = probe.create_publisher(NodeDetectionArray, "/minebl/detections", qos.RELIABLE)
    depth_pub = probe.create_publisher(Image, f"{DEPTH}/image_raw", qos.SENSOR)
    info_pub = probe.create_publisher(CameraInfo, f"{DEPTH}/camera_info", qos.SENSOR)
    anchors_pub.publish(anchor_map_msg(bundled_anchors(), Header(frame_id="map")))
    pubs = (det_pub, depth_pub, info_pub)
    assert ros.spin_until(lambda: all(p.get_subscription_count() > 0 for p in pubs))
    assert ros.spin_until(lambda: probe.count_publishers(topic) > 0)
    assert ros.spin_until(lambda: node._anchors is not None)
    return node, probe, got, pubs


def _three_frames(ros, got, pubs):
    """Frames 45-47 with detections from the simulator's truth; the last frame and its depth message."""
    det_pub, depth_pub, info_pub = pubs
    for k in (45, 46, 47):
        f, _, depth, info = frame_messages(k)
        dets = NodeDetectionArray(header=depth.header)
        dets.detections = [NodeDetection(u=n.u, v=n.v, radius=n.radius_px, score=1.0, label="node") for n in f.visible]
        depth_pub.publish(depth)
        info_pub.publish(info)
        det_pub.publish(dets)
        assert ros.spin_until(lambda k=k: len(got) >= k - 44)
    return f, depth


def test_ranging_node_labels_anchors_and_ranges_them(ros) -> None:
    # M of N alone here (3 hits of 5): the evidence a target needs besides is test_tracking's.
    _, _, got, pubs = ranging_rig(
        ros,
        "probe_rng",
        [Parameter("target_require_evidence", value=False)],
        "/minebl/ranges",
        RangeArray,
        qos.RELIABLE,
    )
    # Detections straight from the simulator's truth: this test is about ranging and labelling.
    # Three consecutive frames: a target is published once its track is confirmed (3 hits of 5).
    f, depth = _three_frames(ros, got, pubs)
    msg = got[-1]
    assert msg.header.stamp == depth.header.stamp
    truth = {str(n.id): n for n in f.visible}
    anchors = [n for n in msg.nodes if n.id in bundled_anchors().ids]
    assert len(anchors) >= 4
    for n in anchors:
        p = np.array([n.position.x, n.position.y, n.position.z])
        assert np.linalg.norm(p - truth[n.id].position_cam) < 0.1
    cam_ranges = {r.anchor_id: r for r in msg.ranges if r.target_id == "camera"}
    assert set(cam_ranges) == {n.id for n in anchors}
    for aid, r in cam_ranges.items():
        assert abs(r.range - truth[aid].range_m) < 0.1 and r.variance > 0
    assert not [n for n in got[0].nodes if n.id.startswith("target_")]
    targets = [n for n in msg.nodes if n.id.startswith("target_")]
    assert len(targets) == sum(1 for n in f.visible if n.kind == "target")


def test_ranging_node_publishes_the_denoised_depth_when_asked(ros) -> None:
    """publish_denoised: the full-frame chain's depth (16UC1 mm) on the depth image's header,
    holes no wider than the fill reach filled, and no depth where the frame had none at all."""
    f, _, depth, info = frame_messages(45)
    _, _, got, (det_pub, depth_pub, info_pub) = ranging_rig(
        ros, "probe_denoised", [Parameter("publish_denoised", value=True)], "/minebl/depth/denoised", Image, qos.SENSOR
    )
    dets = NodeDetectionArray(header=depth.header)
    dets.detections = [NodeDetection(u=n.u, v=n.v, radius=n.radius_px, score=1.0, label="node") for n in f.visible]
    depth_pub.publish(depth)
    info_pub.publish(info)
    det_pub.publish(dets)
    assert ros.spin_until(lambda: bool(got))
    msg = got[0]
    assert msg.header.stamp == depth.header.stamp and msg.encoding == "16UC1"
    out = np.frombuffer(bytes(msg.data), np.uint16).reshape(msg.height, msg.width)
    raw = f.depth_mm
    assert out.shape == raw.shape
    both = (raw > 0) & (out > 0)
    rel = np.abs(out[both].astype(float) - raw[both]) / raw[both]
    assert np.median(rel) < 0.01  # smoothing, not a different scene
    assert np.count_nonzero(out) > np.count_nonzero(raw)  # small holes filled


def test_ranging_node_publishes_no_target_at_a_mapped_distractor(ros) -> None:
    f, _, _, _ = frame_messages(45)
    at_targets = [float(x) for t in f.targets for x in t.position]
    extra = [Parameter("target_require_evidence", value=False), Parameter("distractor_positions", value=at_targets)]
    node, _, got, pubs = ranging_rig(ros, "probe_rng_d", extra, "/minebl/ranges", RangeArray, qos.RELIABLE)
    _three_frames(ros, got, pubs)
    assert not [n for m in got for n in m.nodes if n.id.startswith("target_")]
    assert len([n for n in got[-1].nodes if n.id in bundled_anchors().ids]) >= 4
    res = node.set_parameters([Parameter("distractor_positions", value=[1.0, 2.0])])[0]
    assert not res.successful and "x, y, z per distractor" in res.reason


def test_ranging_node_size_test_parameters(ros) -> None:
    extra = [Parameter("target_size_gate", value=False), Parameter("target_size_p", value=0.05)]
    node = ros.add(RangingNode(context=ros.context, parameter_overrides=extra))
    cfg = node._params.snapshot.tracker
    assert not cfg.size_gate and cfg.size_p == 0.05
    res = node.set_parameters([Parameter("target_size_p", value=0.0)])[0]
    assert not res.successful
    res = node.set_parameters([Parameter("target_size_gate", value=True)])[0]
    assert res.successful and node._params.snapshot.tracker.size_gate
    assert node._params.snapshot.tracker.size_p == 0.05
    # The size error follows the detector whose detections arrive.
    assert node.set_parameters([Parameter("centre_error_model", value="onnx")])[0].successful
    assert node._params.snapshot.tracker.size_log_bias == SIZE_MODELS["onnx"].log_bias
