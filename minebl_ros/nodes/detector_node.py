"""detector_node: colour or infrared image -> /minebl/detections (NodeDetectionArray, same header).

Two backends, by the ``detector`` parameter: ``onnx`` (the BallNet model in models/, run by
onnxruntime on ``num_threads`` CPU threads) and ``classical`` (bright, round blobs; the baseline).
``input_stream`` picks the colour image or the left infrared image (both aligned to colour).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from sensor_msgs.msg import Image

from minebl_msgs.msg import NodeDetectionArray
from minebl_ros.bag.convert import image_to_mono
from minebl_ros.core.detection.classical import ClassicalParams, detect_nodes
from minebl_ros.core.detection.onnx_detector import OnnxDetector, OnnxParams
from minebl_ros.ros import diagnostics as diag
from minebl_ros.ros import inputs, qos
from minebl_ros.ros.convert import ConversionError, RawImage, detections_msg, handle_serialized_image
from minebl_ros.ros.params import ParamBinding, ParamSpec
from minebl_ros.ros.runtime import spin_node

DETECTORS = ("onnx", "classical")
STREAMS = {"color": "camera/camera/color/image_raw", "infra1": "camera/camera/infra1/image_rect_raw"}

SPECS = [
    ParamSpec("detector", "classical", "Detector backend: 'onnx' (BallNet model) or 'classical' (bright round blobs)."),
    ParamSpec("model_path", "", "ONNX model file for detector 'onnx'; empty: the shipped models/ballnet.onnx."),
    ParamSpec("num_threads", 1, "onnxruntime intra-op threads for detector 'onnx'.", (1, 64)),
    ParamSpec("input_stream", "color", "Image to detect in: 'color' (rgb8/bgr8/mono8) or 'infra1' (mono8)."),
    ParamSpec("score_threshold", 0.0, "onnx: minimum heatmap score; 0 takes the model's calibrated one.", (0.0, 1.0)),
    ParamSpec("nms_radius_px", 3.0, "onnx: detections nearer than max(this, their radii) are one ball.", (0.0, 100.0)),
    ParamSpec("min_score", 0.2, "Detections scoring below this are dropped.", (0.0, 1.0)),
    ParamSpec("max_detections", 64, "Keep at most this many detections, best first.", (1, 1024)),
]


@dataclass(frozen=True)
class DetectorConfig:
    detector: str
    model_path: str
    num_threads: int
    input_stream: str
    score_threshold: float
    nms_radius_px: float
    min_score: float
    max_detections: int

    @classmethod
    def build(cls, v: dict[str, Any]) -> DetectorConfig:
        if v["detector"] not in DETECTORS:
            raise ValueError(f"detector '{v['detector']}' is not available (available: {', '.join(DETECTORS)})")
        if v["input_stream"] not in STREAMS:
            raise ValueError(f"input_stream '{v['input_stream']}' is not one of {', '.join(STREAMS)}")
        thr = float(v["score_threshold"])
        if thr >= 1.0:
            raise ValueError(f"score_threshold must be below 1 (0 = the model's), got {thr}")
        return cls(
            v["detector"],
            str(v["model_path"]),
            int(v["num_threads"]),
            v["input_stream"],
            thr,
            float(v["nms_radius_px"]),
            float(v["min_score"]),
            int(v["max_detections"]),
        )

    def onnx_params(self) -> OnnxParams:
        return OnnxParams(
            num_threads=self.num_threads,
            score_threshold=self.score_threshold or None,
            nms_min_px=self.nms_radius_px,
            max_detections=self.max_detections,
        )


class DetectorNode(Node):
    """Ball detection in the colour (or left infrared) image.

    Consumes camera/camera/color/image_raw (or the infrared image, by ``input_stream``). Publishes
    minebl/detections (NodeDetectionArray with the image's header: centre, radius and score of each
    ball) and /diagnostics; a bad image is reported there and publishes nothing."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("detector_node", **kwargs)
        self._classical = ClassicalParams()
        self._onnx: OnnxDetector | None = None
        self._onnx_key: tuple | None = None
        self._sub = None
        self._stream: str | None = None
        self._pub = self.create_publisher(NodeDetectionArray, "minebl/detections", qos.RELIABLE)
        self.health = diag.NodeHealth(f"{self.get_name()}: detector", self.get_logger(), ("image",))
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", qos.RELIABLE)
        self._params = ParamBinding(self, SPECS, self._build, self._configure)
        self._configure(self._params.snapshot)
        self.create_timer(0.5, self._publish_diagnostics)

    def _publish_diagnostics(self) -> None:
        self.health.values["detector"] = self._params.snapshot.detector
        self._diag_pub.publish(diag.array(self.get_clock().now().to_msg(), self.health.status()))

    def _build(self, v: dict[str, Any]) -> DetectorConfig:
        """Validate, and for 'onnx' also load the model, so a bad model_path is refused at set time."""
        cfg = DetectorConfig.build(v)
        if cfg.detector == "onnx":
            self._load(cfg)
        return cfg

    def _load(self, cfg: DetectorConfig) -> OnnxDetector:
        key = (cfg.model_path, cfg.onnx_params())
        if self._onnx is None or self._onnx_key != key:
            try:
                det = OnnxDetector(cfg.model_path or None, cfg.onnx_params())
            except ValueError as exc:
                raise ValueError(f"detector 'onnx': {exc}") from exc
            self._onnx, self._onnx_key = det, key
            self.get_logger().info(f"onnx detector: {det.path} (threshold {det.score_threshold:.3f})")
        return self._onnx

    def _configure(self, cfg: DetectorConfig) -> None:
        if cfg.input_stream != self._stream:
            if self._sub is not None:
                self.destroy_subscription(self._sub)
            # Raw: the image is decoded by image_from_cdr, off rclpy's slower message conversion.
            self._sub = self.create_subscription(
                Image, STREAMS[cfg.input_stream], self._on_serialized_image, qos.SENSOR, raw=True
            )
            self._stream = cfg.input_stream

    def _on_serialized_image(self, data: bytes) -> None:
        handle_serialized_image(data, self._on_image, self._undecodable)

    def _undecodable(self, exc: ConversionError) -> None:
        self.health.input("image")
        self.health.fault("bad_image", f"{self._params.snapshot.input_stream} image rejected: {exc}")

    def _on_image(self, msg: Image | RawImage) -> None:
        t0 = time.perf_counter()
        self.health.input("image")
        cfg = self._params.snapshot
        try:
            if cfg.input_stream == "infra1":
                inputs.check_image(msg, "infrared image", ("mono8",))
                img = image_to_mono(msg)
            else:
                img = inputs.color_to_rgb(msg)
            if cfg.detector == "onnx":
                dets = self._load(cfg).detect(img)
            else:
                dets = detect_nodes(img, self._classical)
        except inputs.InputError as exc:
            self.health.fault(exc.fault, f"{cfg.input_stream} image rejected: {exc}")
            return
        except (ConversionError, ValueError) as exc:
            self.health.fault("bad_image", f"{cfg.input_stream} image rejected: {exc}")
            return
        dets = sorted((d for d in dets if d.score >= cfg.min_score), key=lambda d: -d.score)
        self._pub.publish(detections_msg(dets[: cfg.max_detections], msg.header))
        self.health.output("/minebl/detections")
        self.health.processing(time.perf_counter() - t0)
        self.health.values["detections"] = min(len(dets), cfg.max_detections)


def main(args: list[str] | None = None) -> int:
    return spin_node(DetectorNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
