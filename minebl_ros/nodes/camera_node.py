"""camera_node: publishes what realsense-ros 4.x publishes, from the built-in mine simulator.

Topics: colour (rgb8) and aligned depth (16UC1, mm, 0 = no reading) with their camera_info, plus
the simulator's ground truth on /minebl/ground_truth/pose and /minebl/ground_truth/targets.
Frames follow the wall clock: when rendering falls behind the rate, frames are skipped, not slowed.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import Header

from minebl_msgs.msg import TargetArray
from minebl_ros.core.anchors import AnchorMap as CoreAnchorMap
from minebl_ros.core.sim.render import SimFrame, TunnelSimulator
from minebl_ros.core.sim.scenario import Scenario
from minebl_ros.core.transforms import Transform
from minebl_ros.resources import scenario_path
from minebl_ros.ros import qos
from minebl_ros.ros.convert import (
    intrinsics_to_camera_info,
    numpy_to_image,
    pose_stamped,
    sec_to_stamp,
    target_array,
    target_msg,
)
from minebl_ros.ros.params import CAMERA_IN_BASE_SPEC, ParamBinding, ParamSpec, TypedEmpty
from minebl_ros.ros.runtime import spin_node

COLOR_NS = "/camera/camera/color"
DEPTH_NS = "/camera/camera/aligned_depth_to_color"

SPECS = [
    ParamSpec("scenario", "default", "Scenario name in params/scenarios or a path to a scenario YAML file."),
    ParamSpec("seed", -1, "Random seed; -1 keeps the scenario's.", (-1, 2**31 - 1)),
    ParamSpec("rate_hz", 0.0, "Frame rate; 0 keeps the scenario's.", (0.0, 90.0)),
    ParamSpec("loop", True, "Start the scenario again when it ends."),
    ParamSpec(
        "anchor_ids", TypedEmpty(Parameter.Type.STRING_ARRAY), "Ids of the anchor balls placed in the scene."
    ),
    ParamSpec(
        "anchor_positions", TypedEmpty(Parameter.Type.DOUBLE_ARRAY), "Flat x, y, z per anchor, map frame (m)."
    ),
    ParamSpec("anchor_radius", 0.035, "Radius of the anchor balls (m).", (0.005, 0.2)),
    CAMERA_IN_BASE_SPEC,
    ParamSpec("frame_id", "camera_color_optical_frame", "Frame of the images and camera_info."),
    ParamSpec("map_frame", "map", "Frame of the ground truth."),
]


@dataclass(frozen=True)
class CameraConfig:
    simulator: TunnelSimulator
    rate_hz: float
    loop: bool
    frame_id: str
    map_frame: str

    @classmethod
    def build(cls, v: dict[str, Any]) -> CameraConfig:
        anchors = CoreAnchorMap.from_flat(
            v["anchor_ids"], v["anchor_positions"], radius=float(v["anchor_radius"])
        )
        Transform.from_xyzquat(v["camera_in_base"])
        path = scenario_path(v["scenario"])
        try:
            raw = yaml.safe_load(Path(path).read_text()) or {}
        except yaml.YAMLError as exc:
            raise ValueError(f"scenario file '{path}' is not valid YAML: {exc}") from exc
        raw = dict(raw)
        raw["camera_in_base"] = list(v["camera_in_base"])
        raw["ball_radius"] = float(v["anchor_radius"])
        if int(v["seed"]) >= 0:
            raw["seed"] = int(v["seed"])
        if float(v["rate_hz"]) > 0:
            raw["rate_hz"] = float(v["rate_hz"])
        scenario = Scenario.from_dict(raw)
        sim = TunnelSimulator(scenario, list(anchors.ids), anchors.positions)
        return cls(sim, scenario.rate_hz, bool(v["loop"]), v["frame_id"], v["map_frame"])


class CameraNode(Node):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__("camera_node", **kwargs)
        self._color_pub = self.create_publisher(Image, f"{COLOR_NS}/image_raw", qos.SENSOR)
        self._color_info_pub = self.create_publisher(CameraInfo, f"{COLOR_NS}/camera_info", qos.SENSOR)
        self._depth_pub = self.create_publisher(Image, f"{DEPTH_NS}/image_raw", qos.SENSOR)
        self._depth_info_pub = self.create_publisher(CameraInfo, f"{DEPTH_NS}/camera_info", qos.SENSOR)
        self._gt_pose_pub = self.create_publisher(PoseStamped, "/minebl/ground_truth/pose", qos.RELIABLE)
        self._gt_targets_pub = self.create_publisher(
            TargetArray, "/minebl/ground_truth/targets", qos.RELIABLE
        )
        self._timer = None
        self._params = ParamBinding(self, SPECS, CameraConfig.build, self._on_config)
        self._on_config(self._params.snapshot)

    def _on_config(self, cfg: CameraConfig) -> None:
        self._t0 = self.get_clock().now().nanoseconds
        self._last_index = -1
        if self._timer is not None:
            self.destroy_timer(self._timer)
        self._timer = self.create_timer(1.0 / cfg.rate_hz, self._tick)

    def _tick(self) -> None:
        cfg = self._params.snapshot
        sim = cfg.simulator
        now = self.get_clock().now().nanoseconds
        k = int((now - self._t0) * 1e-9 * cfg.rate_hz)
        if k >= sim.num_frames:
            if not cfg.loop:
                return
            self._t0, k = now, 0
            self._last_index = -1
        if k <= self._last_index:
            return
        self._last_index = k
        self._publish(sim.frame(k), now, cfg)

    def _publish(self, frame: SimFrame, now_ns: int, cfg: CameraConfig) -> None:
        stamp = sec_to_stamp(now_ns * 1e-9)
        header = Header(frame_id=cfg.frame_id, stamp=stamp)
        info = intrinsics_to_camera_info(cfg.simulator.intrinsics, header)
        self._color_pub.publish(numpy_to_image(frame.color, "rgb8", header))
        self._color_info_pub.publish(info)
        self._depth_pub.publish(numpy_to_image(frame.depth_mm, "16UC1", header))
        self._depth_info_pub.publish(info)
        gt_header = Header(frame_id=cfg.map_frame, stamp=stamp)
        self._gt_pose_pub.publish(pose_stamped(frame.base_in_map, gt_header))
        targets = [target_msg(str(t.id), t.position, [0.0] * 9, 0.0, 0) for t in frame.targets]
        self._gt_targets_pub.publish(target_array(targets, gt_header))


def main(args: list[str] | None = None) -> int:
    return spin_node(CameraNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
