"""detector_node in-process: the onnx and classical backends, the infrared stream, refused parameters."""

from __future__ import annotations

import numpy as np
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import Image
from std_msgs.msg import Header

from minebl_msgs.msg import NodeDetectionArray
from minebl_ros.nodes.detector_node import STREAMS, DetectorNode
from minebl_ros.ros import qos
from minebl_ros.ros.convert import numpy_to_image, sec_to_stamp
from minebl_ros.sim.dataset import render_scene


def _run(ros, overrides: list[Parameter], stream: str):
    sample = render_scene("heldout", 93, 1)[0]  # a corridor scene at 250 lux with infrared, never trained on
    node = ros.add(DetectorNode(context=ros.context, parameter_overrides=overrides))
    probe = ros.add(Node("probe_detector", context=ros.context))
    got: list[NodeDetectionArray] = []
    probe.create_subscription(NodeDetectionArray, "/minebl/detections", got.append, qos.RELIABLE)
    pub = probe.create_publisher(Image, STREAMS[stream], qos.SENSOR)
    header = Header(frame_id="camera_color_optical_frame", stamp=sec_to_stamp(12.5))
    img = sample.infra if stream == "infra1" else np.repeat(sample.grey[..., None], 3, axis=2)
    msg = numpy_to_image(img, "mono8" if stream == "infra1" else "rgb8", header)
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0)
    pub.publish(msg)
    assert ros.spin_until(lambda: bool(got), timeout=10.0)
    assert got[0].header.stamp == header.stamp
    return node, sample, np.array([[d.u, d.v, d.score] for d in got[0].detections]).reshape(-1, 3)


def _recall(sample, dets: np.ndarray, max_range: float) -> float:
    near = [p for p, f in zip(sample.positives, sample.visible_fraction, strict=True) if p[3] <= max_range and f > 0.5]
    assert len(near) >= 5
    hits = [np.min(np.hypot(dets[:, 0] - u, dets[:, 1] - v)) < max(3.0, r) for u, v, r, _ in near] if len(dets) else []
    return float(np.mean(hits)) if hits else 0.0


def test_onnx_detector_on_colour(ros) -> None:
    node, sample, dets = _run(ros, [Parameter("detector", value="onnx")], "color")
    assert _recall(sample, dets, 10.0) >= 0.8
    assert np.all(dets[:, 2] >= node._onnx.score_threshold)


def test_onnx_detector_on_infrared(ros) -> None:
    overrides = [Parameter("detector", value="onnx"), Parameter("input_stream", value="infra1")]
    _, sample, dets = _run(ros, overrides, "infra1")
    assert sample.infra is not None
    assert _recall(sample, dets, 8.0) >= 0.8


def test_classical_baseline_stays_selectable_and_bad_values_are_refused(ros, tmp_path) -> None:
    node, sample, dets = _run(ros, [Parameter("detector", value="classical")], "color")
    assert _recall(sample, dets, 5.0) >= 0.7
    bad = [
        Parameter("detector", value="yolo"),
        Parameter("input_stream", value="depth"),
        Parameter("score_threshold", value=1.0),
    ]
    for p in bad:
        res = node.set_parameters([p])[0]
        assert not res.successful and str(p.value) in res.reason
    res = node.set_parameters_atomically(
        [Parameter("detector", value="onnx"), Parameter("model_path", value=str(tmp_path / "none.onnx"))]
    )
    assert not res.successful and "none.onnx" in res.reason
    assert node._params.snapshot.detector == "classical"
    assert node.set_parameters([Parameter("detector", value="onnx")])[0].successful
    assert node._onnx is not None
