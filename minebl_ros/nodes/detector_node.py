"""detector_node: colour image -> /minebl/detections (NodeDetectionArray, same header)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from rclpy.node import Node
from sensor_msgs.msg import Image

from minebl_msgs.msg import NodeDetectionArray
from minebl_ros.core.detection.classical import ClassicalParams, detect_nodes
from minebl_ros.ros import qos
from minebl_ros.ros.convert import ConversionError, detections_msg, image_to_rgb
from minebl_ros.ros.params import ParamBinding, ParamSpec
from minebl_ros.ros.runtime import spin_node

SPECS = [
    ParamSpec("detector", "classical", "Detector backend; 'classical' (bright, round blobs) for now."),
    ParamSpec("min_score", 0.2, "Detections scoring below this are dropped.", (0.0, 1.0)),
    ParamSpec("max_detections", 64, "Keep at most this many detections, best first.", (1, 1024)),
]


@dataclass(frozen=True)
class DetectorConfig:
    detector: str
    min_score: float
    max_detections: int

    @classmethod
    def build(cls, v: dict[str, Any]) -> DetectorConfig:
        if v["detector"] != "classical":
            raise ValueError(f"detector '{v['detector']}' is not available (available: classical)")
        return cls(v["detector"], float(v["min_score"]), int(v["max_detections"]))


class DetectorNode(Node):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__("detector_node", **kwargs)
        self._params = ParamBinding(self, SPECS, DetectorConfig.build)
        self._classical = ClassicalParams()
        self._pub = self.create_publisher(NodeDetectionArray, "/minebl/detections", qos.RELIABLE)
        self.create_subscription(Image, "/camera/camera/color/image_raw", self._on_image, qos.SENSOR)

    def _on_image(self, msg: Image) -> None:
        cfg = self._params.snapshot
        try:
            rgb = image_to_rgb(msg)
            dets = detect_nodes(rgb, self._classical)
        except (ConversionError, ValueError) as exc:
            self.get_logger().warning(f"colour image rejected: {exc}", throttle_duration_sec=5.0)
            return
        dets = sorted((d for d in dets if d.score >= cfg.min_score), key=lambda d: -d.score)
        self._pub.publish(detections_msg(dets[: cfg.max_detections], msg.header))


def main(args: list[str] | None = None) -> int:
    return spin_node(DetectorNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
