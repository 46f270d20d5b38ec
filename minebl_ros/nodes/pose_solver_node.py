"""pose_solver_node: labelled ranges -> robot pose (/minebl/pose) and targets (/minebl/targets).

Owns the anchor map: declared as parameters, validated on every set (an invalid map is refused
with the reason and the previous one stays in force), published latched on /minebl/anchors.
The camera position comes from multilateration of the camera-to-anchor ranges, its orientation
from a rigid alignment of the anchors' measured points onto the map; base_link follows through
the fixed camera_in_base extrinsic.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseWithCovarianceStamped
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_msgs.msg import Header

from minebl_msgs.msg import AnchorMap, RangeArray, TargetArray
from minebl_ros.core.anchors import AnchorMap as CoreAnchorMap
from minebl_ros.core.anchors import degeneracy
from minebl_ros.core.pose import compose_base_pose, estimate_camera_pose
from minebl_ros.core.solver import METHODS, locate
from minebl_ros.core.transforms import Transform
from minebl_ros.ros import qos
from minebl_ros.ros.convert import (
    anchor_map_msg,
    point_to_numpy,
    pose_with_covariance,
    target_array,
    target_msg,
)
from minebl_ros.ros.params import ParamBinding, ParamSpec, TypedEmpty
from minebl_ros.ros.runtime import spin_node

CAMERA_ID = "camera"

SPECS = [
    ParamSpec("anchor_ids", TypedEmpty(Parameter.Type.STRING_ARRAY), "Anchor ids, one per anchor."),
    ParamSpec("anchor_positions", TypedEmpty(Parameter.Type.DOUBLE_ARRAY), "Flat x, y, z per anchor, map frame (m)."),
    ParamSpec("anchor_radius", 0.035, "Radius of the anchor balls (m).", (0.005, 0.2)),
    ParamSpec("camera_in_base", [0.2, 0.0, 0.5, -0.5, 0.5, -0.5, 0.5], "Camera optical frame in base_link: x y z qx qy qz qw."),
    ParamSpec("solver_method", "wls", "Multilateration method of minebl_ros.core.solver.locate."),
    ParamSpec("min_anchors", 4, "Anchors needed before a pose is published.", (4, 64)),
    ParamSpec("map_frame", "map", "Frame of the published pose, targets and anchors."),
]


@dataclass(frozen=True)
class SolverConfig:
    anchors: CoreAnchorMap | None
    camera_in_base: Transform
    method: str
    min_anchors: int
    map_frame: str

    @classmethod
    def build(cls, v: dict[str, Any]) -> SolverConfig:
        ids, flat = list(v["anchor_ids"]), list(v["anchor_positions"])
        anchors = None if not ids and not flat else CoreAnchorMap.from_flat(ids, flat, radius=float(v["anchor_radius"]))
        if v["solver_method"] not in METHODS:
            raise ValueError(f"solver_method '{v['solver_method']}' is unknown (known: {', '.join(METHODS)})")
        if not v["map_frame"]:
            raise ValueError("map_frame must not be empty")
        return cls(anchors, Transform.from_xyzquat(v["camera_in_base"]), v["solver_method"], int(v["min_anchors"]), v["map_frame"])


class PoseSolverNode(Node):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__("pose_solver_node", **kwargs)
        self._anchor_pub = self.create_publisher(AnchorMap, "/minebl/anchors", qos.LATCHED)
        self._pose_pub = self.create_publisher(PoseWithCovarianceStamped, "/minebl/pose", qos.RELIABLE)
        self._target_pub = self.create_publisher(TargetArray, "/minebl/targets", qos.RELIABLE)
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
        self.get_logger().info(f"anchor map in force: {len(cfg.anchors)} anchors")

    def _on_ranges(self, msg: RangeArray) -> None:
        cfg = self._params.snapshot
        if cfg.anchors is None:
            return
        header = Header(frame_id=cfg.map_frame, stamp=msg.header.stamp)
        known = set(cfg.anchors.ids)
        seen = [n for n in msg.nodes if n.id in known]
        cam = {r.anchor_id: r for r in msg.ranges if r.target_id == CAMERA_ID and r.anchor_id in known}
        ids = [n.id for n in seen if n.id in cam]
        if len(ids) < cfg.min_anchors:
            self.get_logger().info(
                f"no pose: {len(ids)} anchors identified, {cfg.min_anchors} needed", throttle_duration_sec=5.0
            )
            return
        try:
            pose = self._solve_pose(cfg, seen, cam, ids)
        except ValueError as exc:
            self.get_logger().warning(f"no pose: {exc}", throttle_duration_sec=5.0)
            return
        self._pose_pub.publish(pose_with_covariance(*pose, header))
        self._target_pub.publish(target_array(self._solve_targets(cfg, msg, known), header))

    def _solve_pose(self, cfg: SolverConfig, seen, cam, ids) -> tuple[Transform, np.ndarray]:
        amap = cfg.anchors
        anchors = np.array([amap.position(i) for i in ids])
        ranges = np.array([cam[i].range for i in ids])
        variances = np.array([cam[i].variance for i in ids])
        fix = locate(anchors, ranges, variances, method=cfg.method)
        by_id = {n.id: n for n in seen}
        points = np.array([point_to_numpy(by_id[i].position) for i in ids])
        covs = np.array([np.reshape(by_id[i].covariance, (3, 3)) for i in ids])
        rigid = estimate_camera_pose(points, anchors, covs)
        camera_in_map = Transform(rigid.transform.rotation, fix.position)
        cov6 = np.zeros((6, 6))
        cov6[:3, :3] = fix.covariance
        cov6[3:, 3:] = rigid.covariance[3:, 3:]
        return compose_base_pose(camera_in_map, cfg.camera_in_base, cov6)

    def _solve_targets(self, cfg: SolverConfig, msg: RangeArray, known: set[str]) -> list:
        per_target: dict[str, list] = {}
        for r in msg.ranges:
            if r.target_id != CAMERA_ID and r.anchor_id in known:
                per_target.setdefault(r.target_id, []).append(r)
        out = []
        for tid, rs in sorted(per_target.items()):
            if len(rs) < cfg.min_anchors:
                continue
            anchors = np.array([cfg.anchors.position(r.anchor_id) for r in rs])
            try:
                fix = locate(anchors, [r.range for r in rs], [r.variance for r in rs], method=cfg.method)
            except ValueError as exc:
                self.get_logger().warning(f"target {tid} not located: {exc}", throttle_duration_sec=5.0)
                continue
            out.append(target_msg(tid, fix.position, fix.covariance, fix.residual, fix.num_anchors))
        return out


def main(args: list[str] | None = None) -> int:
    return spin_node(PoseSolverNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
