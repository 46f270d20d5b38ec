"""pose_solver_node: labelled ranges -> robot pose (/minebl/pose) and targets (/minebl/targets).

Owns the anchor map: declared as parameters, validated on every set (an invalid map is refused
with the reason and the previous one stays in force), published latched on /minebl/anchors.
The camera pose comes from a covariance-weighted rigid alignment of the anchors' measured centres
onto the map (pose_method "rigid"), or its position from multilateration of the camera-to-anchor
ranges and its orientation from that alignment ("multilateration"); base_link follows through the
fixed camera_in_base extrinsic. Targets are located by multilateration of their anchor ranges.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from geometry_msgs.msg import PoseWithCovarianceStamped
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_msgs.msg import Header
from visualization_msgs.msg import MarkerArray

from minebl_msgs.msg import AnchorMap, RangeArray, TargetArray
from minebl_ros.core.anchors import AnchorMap as CoreAnchorMap
from minebl_ros.core.anchors import degeneracy
from minebl_ros.core.localizer import POSE_METHODS, solve_frame
from minebl_ros.core.solver import METHODS
from minebl_ros.core.transforms import Transform
from minebl_ros.ros import qos
from minebl_ros.ros.convert import (
    anchor_map_msg,
    pose_with_covariance,
    range_array_from_msg,
    target_array,
    target_msg,
)
from minebl_ros.ros.markers import anchor_markers, pose_and_target_markers
from minebl_ros.ros.params import CAMERA_IN_BASE_SPEC, ParamBinding, ParamSpec, TypedEmpty, workspace_from
from minebl_ros.ros.runtime import spin_node

SPECS = [
    ParamSpec("anchor_ids", TypedEmpty(Parameter.Type.STRING_ARRAY), "Anchor ids, one per anchor."),
    ParamSpec("anchor_positions", TypedEmpty(Parameter.Type.DOUBLE_ARRAY), "Flat x, y, z per anchor, map frame (m)."),
    ParamSpec("anchor_radius", 0.035, "Radius of the anchor balls (m).", (0.005, 0.2)),
    CAMERA_IN_BASE_SPEC,
    ParamSpec("solver_method", "robust", "Multilateration method of minebl_ros.core.solver.locate."),
    ParamSpec("pose_method", "rigid", "Camera pose: 'rigid' (point alignment) or 'multilateration' (ranges)."),
    ParamSpec("workspace_min", TypedEmpty(Parameter.Type.DOUBLE_ARRAY), "Working volume low corner x y z (m)."),
    ParamSpec("workspace_max", TypedEmpty(Parameter.Type.DOUBLE_ARRAY), "Working volume high corner x y z (m)."),
    ParamSpec("min_anchors", 4, "Anchors needed before a pose is published.", (4, 64)),
    ParamSpec("map_frame", "map", "Frame of the published pose, targets and anchors."),
]


@dataclass(frozen=True)
class SolverConfig:
    anchors: CoreAnchorMap | None
    camera_in_base: Transform
    method: str
    pose_method: str
    workspace: tuple | None
    min_anchors: int
    map_frame: str

    @classmethod
    def build(cls, v: dict[str, Any]) -> SolverConfig:
        ids, flat = list(v["anchor_ids"]), list(v["anchor_positions"])
        anchors = None if not ids and not flat else CoreAnchorMap.from_flat(ids, flat, radius=float(v["anchor_radius"]))
        if v["solver_method"] not in METHODS:
            raise ValueError(f"solver_method '{v['solver_method']}' is unknown (known: {', '.join(METHODS)})")
        if v["pose_method"] not in POSE_METHODS:
            raise ValueError(f"pose_method '{v['pose_method']}' is unknown (known: {', '.join(POSE_METHODS)})")
        if not v["map_frame"]:
            raise ValueError("map_frame must not be empty")
        return cls(
            anchors=anchors,
            camera_in_base=Transform.from_xyzquat(v["camera_in_base"]),
            method=v["solver_method"],
            pose_method=v["pose_method"],
            workspace=workspace_from(list(v["workspace_min"]), list(v["workspace_max"])),
            min_anchors=int(v["min_anchors"]),
            map_frame=v["map_frame"],
        )


class PoseSolverNode(Node):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__("pose_solver_node", **kwargs)
        self._anchor_pub = self.create_publisher(AnchorMap, "/minebl/anchors", qos.LATCHED)
        self._pose_pub = self.create_publisher(PoseWithCovarianceStamped, "/minebl/pose", qos.RELIABLE)
        self._target_pub = self.create_publisher(TargetArray, "/minebl/targets", qos.RELIABLE)
        self._marker_pub = self.create_publisher(MarkerArray, "/minebl/markers", qos.RELIABLE)
        self._anchor_marker_pub = self.create_publisher(MarkerArray, "/minebl/markers/anchors", qos.LATCHED)
        self._params = ParamBinding(self, SPECS, SolverConfig.build, self._on_config)
        self._on_config(self._params.snapshot)
        self.create_subscription(RangeArray, "/minebl/ranges", self._on_ranges, qos.RELIABLE)

    def _on_config(self, cfg: SolverConfig) -> None:
        if cfg.anchors is None:
            self.get_logger().warning("no anchor map set (anchor_ids / anchor_positions are empty)")
            return
        deg = degeneracy(cfg.anchors.positions)
        if deg.kind != "ok":
            self.get_logger().warning(f"anchor map is {deg.kind}: {deg.message}")
        header = Header(frame_id=cfg.map_frame, stamp=self.get_clock().now().to_msg())
        self._anchor_pub.publish(anchor_map_msg(cfg.anchors, header))
        self._anchor_marker_pub.publish(anchor_markers(cfg.anchors, header))
        self.get_logger().info(f"anchor map in force: {len(cfg.anchors)} anchors")

    def _on_ranges(self, msg: RangeArray) -> None:
        cfg = self._params.snapshot
        if cfg.anchors is None:
            self.get_logger().warning("no pose: no anchor map is set", throttle_duration_sec=5.0)
            return
        try:
            nodes, ranges = range_array_from_msg(msg)
            pose, targets = solve_frame(
                nodes,
                ranges,
                cfg.anchors,
                cfg.camera_in_base,
                method=cfg.method,
                pose_method=cfg.pose_method,
                min_anchors=cfg.min_anchors,
                workspace=cfg.workspace,
            )
        except ValueError as exc:
            self.get_logger().info(f"no pose: {exc}", throttle_duration_sec=5.0)
            return
        header = Header(frame_id=cfg.map_frame, stamp=msg.header.stamp)
        self._pose_pub.publish(pose_with_covariance(pose.base_in_map, pose.covariance, header))
        self._target_pub.publish(
            target_array(
                [target_msg(t.id, t.position, t.covariance, t.residual, t.num_anchors) for t in targets],
                header,
            )
        )
        self._marker_pub.publish(pose_and_target_markers(pose.base_in_map, targets, header))


def main(args: list[str] | None = None) -> int:
    return spin_node(PoseSolverNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
