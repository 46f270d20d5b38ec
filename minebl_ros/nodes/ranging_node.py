"""ranging_node: detections + aligned depth + camera_info -> labelled ball centres and ranges.

Publishes on /minebl/ranges a RangeArray: every measured ball (camera optical frame) labelled
with its anchor id or a target id, the range from the camera to each anchor (target_id
"camera"), and from each target to each anchor (Eq. 7), each with its variance.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from geometry_msgs.msg import PoseWithCovarianceStamped
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image

from minebl_msgs.msg import AnchorMap, NodeDetectionArray, RangeArray
from minebl_ros.core.anchors import AnchorMap as CoreAnchorMap
from minebl_ros.core.association import PosePredictor, TargetTracker
from minebl_ros.core.localizer import label_nodes, node_ranges
from minebl_ros.core.ranging import RangingParams, measure_nodes
from minebl_ros.core.transforms import Transform
from minebl_ros.ros import qos
from minebl_ros.ros.convert import (
    ConversionError,
    anchor_map_from_msg,
    camera_info_to_intrinsics,
    detections_to_numpy,
    image_to_depth_m,
    pose_to_transform,
    range_array_msg,
    stamp_to_ns,
)
from minebl_ros.ros.params import CAMERA_IN_BASE_SPEC, ParamBinding, ParamSpec
from minebl_ros.ros.runtime import spin_node
from minebl_ros.ros.sync import StampSynchronizer

SPECS = [
    CAMERA_IN_BASE_SPEC,
    ParamSpec("initial_pose", [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0], "base_link in map before the first /minebl/pose."),
    ParamSpec("ball_radius", 0.035, "Radius of the reflective balls (m).", (0.005, 0.2)),
    ParamSpec("disparity_sigma_px", 0.08, "Sub-pixel disparity noise of the stereo matcher (px).", (0.001, 2.0)),
    ParamSpec("baseline", 0.095, "Stereo baseline (m); D455: 0.095.", (0.01, 1.0)),
    ParamSpec("max_depth", 10.0, "Depth readings beyond this are ignored (m).", (0.5, 50.0)),
    ParamSpec("association_gate", 0.6, "Max distance from a predicted anchor to accept a match (m).", (0.05, 5.0)),
    ParamSpec("max_speed", 1.0, "Fastest the robot moves; widens the gate as the pose ages (m/s).", (0.0, 10.0)),
    ParamSpec("target_gate", 0.6, "Max frame-to-frame motion of a target keeping its id (m).", (0.05, 5.0)),
    ParamSpec(
        "reinit_after_s",
        2.0,
        "With no /minebl/pose this long (or time going back), predict from initial_pose again (s).",
        (0.1, 3600.0),
    ),
    ParamSpec("sync_slop_ms", 5.0, "Max stamp difference between paired detections and depth (ms).", (0.0, 100.0)),
]


@dataclass(frozen=True)
class RangingConfig:
    camera_in_base: Transform
    initial_pose: Transform
    ranging: RangingParams
    association_gate: float
    max_speed: float
    target_gate: float
    reinit_after_s: float
    sync_slop_ns: int

    @classmethod
    def build(cls, v: dict[str, Any]) -> RangingConfig:
        return cls(
            camera_in_base=Transform.from_xyzquat(v["camera_in_base"]),
            initial_pose=Transform.from_xyzquat(v["initial_pose"]),
            ranging=RangingParams(
                ball_radius=float(v["ball_radius"]),
                baseline=float(v["baseline"]),
                disparity_sigma_px=float(v["disparity_sigma_px"]),
                max_depth=float(v["max_depth"]),
            ),
            association_gate=float(v["association_gate"]),
            max_speed=float(v["max_speed"]),
            target_gate=float(v["target_gate"]),
            reinit_after_s=float(v["reinit_after_s"]),
            sync_slop_ns=int(float(v["sync_slop_ms"]) * 1e6),
        )


class RangingNode(Node):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__("ranging_node", **kwargs)
        self._params = ParamBinding(self, SPECS, RangingConfig.build, self._on_config)
        cfg = self._params.snapshot
        self._anchors: CoreAnchorMap | None = None
        self._predictor = PosePredictor(cfg.initial_pose, cfg.reinit_after_s)
        self._tracker = TargetTracker(gate=cfg.target_gate, prefix="target_")
        self._sync = StampSynchronizer(["det", "depth", "info"], self._on_frame, slop_ns=cfg.sync_slop_ns)
        self._pub = self.create_publisher(RangeArray, "/minebl/ranges", qos.RELIABLE)
        self.create_subscription(NodeDetectionArray, "/minebl/detections", self._on_det, qos.RELIABLE)
        depth_ns = "/camera/camera/aligned_depth_to_color"
        self.create_subscription(Image, f"{depth_ns}/image_raw", self._on_depth, qos.SENSOR)
        self.create_subscription(CameraInfo, f"{depth_ns}/camera_info", self._on_info, qos.SENSOR)
        self.create_subscription(PoseWithCovarianceStamped, "/minebl/pose", self._on_pose, qos.RELIABLE)
        self.create_subscription(AnchorMap, "/minebl/anchors", self._on_anchors, qos.LATCHED)

    def _on_config(self, cfg: RangingConfig) -> None:
        self._tracker.gate = cfg.target_gate
        self._predictor.initial = cfg.initial_pose
        self._predictor.reinit_after = cfg.reinit_after_s
        self._sync = StampSynchronizer(["det", "depth", "info"], self._on_frame, slop_ns=cfg.sync_slop_ns)

    def _on_det(self, msg: NodeDetectionArray) -> None:
        self._sync.add("det", stamp_to_ns(msg.header.stamp), msg)

    def _on_depth(self, msg: Image) -> None:
        self._sync.add("depth", stamp_to_ns(msg.header.stamp), msg)

    def _on_info(self, msg: CameraInfo) -> None:
        self._sync.add("info", stamp_to_ns(msg.header.stamp), msg)

    def _on_pose(self, msg: PoseWithCovarianceStamped) -> None:
        try:
            self._predictor.update(pose_to_transform(msg.pose.pose), stamp_to_ns(msg.header.stamp) * 1e-9)
        except ValueError as exc:
            self.get_logger().warning(f"/minebl/pose ignored: {exc}", throttle_duration_sec=5.0)

    def _on_anchors(self, msg: AnchorMap) -> None:
        try:
            self._anchors = anchor_map_from_msg(msg)
        except ValueError as exc:
            self.get_logger().error(f"anchor map on /minebl/anchors rejected: {exc}")

    def _on_frame(self, det: NodeDetectionArray, depth: Image, info: CameraInfo) -> None:
        cfg = self._params.snapshot
        if self._anchors is None:
            self.get_logger().warning("no anchor map received on /minebl/anchors yet", throttle_duration_sec=5.0)
            return
        try:
            intr = camera_info_to_intrinsics(info)
            depth_m = image_to_depth_m(depth)
            dets = detections_to_numpy(det)
            measured = measure_nodes(dets[:, :3], depth_m, intr, cfg.ranging)
        except (ConversionError, ValueError) as exc:
            self.get_logger().warning(f"frame skipped: {exc}", throttle_duration_sec=5.0)
            return
        measured = [m for m in measured if m is not None]
        stamp_ns = stamp_to_ns(det.header.stamp)
        base, age_s, dropped = self._predictor.predict(stamp_ns * 1e-9)
        if dropped:
            self.get_logger().warning(
                "no recent pose: predicting anchors from initial_pose again", throttle_duration_sec=5.0
            )
            self._tracker.reset()
        # The robot may have moved up to max_speed * age since the pose the prediction comes from.
        gate = cfg.association_gate + cfg.max_speed * age_s
        camera_in_map = base @ cfg.camera_in_base
        nodes = label_nodes(measured, camera_in_map, self._anchors, gate, self._tracker, stamp_ns * 1e-9)
        ranges = node_ranges(nodes, set(self._anchors.ids))
        self._pub.publish(range_array_msg(nodes, ranges, det.header))


def main(args: list[str] | None = None) -> int:
    return spin_node(RangingNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
