"""pose_solver_node: labelled ranges -> robot pose (/minebl/pose) and targets (/minebl/targets).

Owns the anchor map: declared as parameters, validated on every set (an invalid map is refused
with the reason and the previous one stays in force), published latched on /minebl/anchors.
The camera pose comes from a covariance-weighted rigid alignment of the anchors' measured centres
onto the map (pose_method "rigid"), or its position from multilateration of the camera-to-anchor
ranges and its orientation from that alignment ("multilateration"); base_link follows through the
fixed camera_in_base extrinsic. Targets are located by multilateration of their anchor ranges.

A managed (lifecycle) node, so nav2_lifecycle_manager can bring it up: configure creates the
publishers and the ranges subscription, activate enables the publishers (and latches the anchor
map), deactivate disables them, cleanup destroys them. ``autostart: true`` (what ``minebl run``
passes) configures and activates it at start. /diagnostics is published in every state.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseWithCovarianceStamped
from rcl_interfaces.msg import ParameterDescriptor
from rclpy._rclpy_pybind11 import RCLError
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.parameter import Parameter
from std_msgs.msg import Header
from visualization_msgs.msg import MarkerArray

from minebl_msgs.msg import AnchorMap, RangeArray, TargetArray
from minebl_ros.core.anchors import AnchorMap as CoreAnchorMap
from minebl_ros.core.anchors import degeneracy
from minebl_ros.core.frame_solver import POSE_METHODS, NoPose, PoseSolution, solve_frame
from minebl_ros.core.solver import DEFAULT_METHOD, METHODS
from minebl_ros.core.transforms import Transform
from minebl_ros.ros import diagnostics as diag
from minebl_ros.ros import qos
from minebl_ros.ros.convert import (
    ConversionError,
    anchor_map_msg,
    pose_with_covariance,
    range_array_from_msg,
    stamp_to_ns,
    target_array,
    target_msg,
)
from minebl_ros.ros.inputs import InputError, LagGate
from minebl_ros.ros.localization import LOCALIZATION_SPECS, Localization, LocalizationConfig
from minebl_ros.ros.markers import anchor_markers, pose_and_target_markers
from minebl_ros.ros.params import CAMERA_IN_BASE_SPEC, ParamBinding, ParamSpec, TypedEmpty, workspace_from
from minebl_ros.ros.runtime import LAST_POSE_TOPIC, BackgroundPublisher, spin_node

SPECS = [
    ParamSpec("anchor_ids", TypedEmpty(Parameter.Type.STRING_ARRAY), "Anchor ids, one per anchor."),
    ParamSpec("anchor_positions", TypedEmpty(Parameter.Type.DOUBLE_ARRAY), "Flat x, y, z per anchor, map frame (m)."),
    ParamSpec("anchor_radius", 0.035, "Radius of the anchor balls (m).", (0.005, 0.2)),
    CAMERA_IN_BASE_SPEC,
    ParamSpec(
        "solver_method",
        DEFAULT_METHOD,
        f"Multilateration method of minebl_ros.core.solver.locate: one of {', '.join(METHODS)}.",
    ),
    ParamSpec("pose_method", "rigid", "Camera pose: 'rigid' (point alignment) or 'multilateration' (ranges)."),
    ParamSpec("workspace_min", TypedEmpty(Parameter.Type.DOUBLE_ARRAY), "Working volume low corner x y z (m)."),
    ParamSpec("workspace_max", TypedEmpty(Parameter.Type.DOUBLE_ARRAY), "Working volume high corner x y z (m)."),
    ParamSpec("min_anchors", 4, "Anchors needed before a pose is published.", (4, 64)),
    ParamSpec("map_frame", "map", "Frame of the published pose, targets and anchors."),
    ParamSpec("max_input_age", 0.5, "Ranges arriving this much later than usual (s) are stale: no pose.", (0.01, 60.0)),
    ParamSpec("stale_after", 0.5, "Diagnostics turn STALE when no ranges came for this long (s).", (0.05, 60.0)),
    *LOCALIZATION_SPECS,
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
    max_input_age: float
    stale_after: float
    localization: LocalizationConfig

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
            max_input_age=float(v["max_input_age"]),
            stale_after=float(v["stale_after"]),
            localization=LocalizationConfig.build(v),
        )


MARKER_PERIOD_S = 0.1
"""/minebl/markers shows the latest pose and targets at this period, not per frame: building them
is a sizeable share of a frame's work, and RViz needs no more than 10 Hz."""


class PoseSolverNode(LifecycleNode):
    """Labelled ranges in, robot pose and targets out; the per-frame decisions are core's.

    Consumes /minebl/ranges (RangeArray: labelled nodes and their Eq. 7 ranges, from the ranging
    node) and, through :class:`~minebl_ros.ros.localization.Localization`, wheel odometry, the
    camera IMU, /initialpose and the camera mount from /tf_static. Publishes /minebl/pose and its
    latched copy (PoseWithCovarianceStamped, base_link in map, from the estimator started and
    corrected by :func:`~minebl_ros.core.frame_solver.solve_frame`'s fixes), /minebl/targets
    (TargetArray), /minebl/anchors and /minebl/markers/anchors (latched), /minebl/markers (at
    MARKER_PERIOD_S), minebl/odometry and map->odom on /tf (Localization), and /diagnostics in
    every state.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("pose_solver_node", **kwargs)
        self._anchor_pub = self._pose_pub = self._target_pub = self._marker_pub = self._anchor_marker_pub = None
        # The latest pose, latched: a restarted ranging node resumes tracking from it (no global search).
        self._last_pose_pub = None
        self._ranges_sub = None
        self._guard_change_state()
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", qos.RELIABLE)
        self.health = diag.NodeHealth(f"{self.get_name()}: pose", self.get_logger(), ("/minebl/ranges",))
        self._map_state = "none"
        self._map_publisher = BackgroundPublisher("anchor_map_publisher")  # a 10,000-anchor map: seconds
        autostart = self.declare_parameter(
            "autostart",
            False,
            ParameterDescriptor(description="Configure and activate at start (no lifecycle manager).", read_only=True),
        ).value
        self._params = ParamBinding(self, SPECS, SolverConfig.build, self._on_config)
        cfg = self._params.snapshot
        # The estimator between and across fixes: /minebl/pose at every frame, map->odom on /tf.
        self.localization = Localization(self, cfg.localization, cfg.camera_in_base)
        self.localization.enabled = False  # until activated: the node's one active flag
        self._on_config(cfg)
        # 4 Hz, so STALE shows within stale_after + 0.25 s of the last input.
        self.create_timer(0.25, self._publish_diagnostics)
        # Markers of the latest solution at 10 Hz (RViz needs no more), built off the frame's path.
        self._markers_due: tuple | None = None
        self.create_timer(MARKER_PERIOD_S, self._publish_markers)
        if autostart:
            self.trigger_configure()
            self.trigger_activate()

    def _guard_change_state(self) -> None:
        """An invalid transition (activate while unconfigured) is answered success=false: rclpy's own
        handler raises it out of the executor and the node would die."""
        for srv in self.services:
            if srv.srv_name.endswith("/change_state"):
                inner = srv.callback

                def guarded(req: Any, resp: Any, inner: Any = inner) -> Any:
                    try:
                        return inner(req, resp)
                    except RCLError as exc:
                        self.get_logger().warning(f"lifecycle transition {req.transition.id} refused: {exc}")
                        resp.success = False
                        return resp

                srv.callback = guarded

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._anchor_pub = self.create_lifecycle_publisher(AnchorMap, "minebl/anchors", qos.LATCHED)
        self._pose_pub = self.create_lifecycle_publisher(PoseWithCovarianceStamped, "minebl/pose", qos.RELIABLE)
        self._target_pub = self.create_lifecycle_publisher(TargetArray, "minebl/targets", qos.RELIABLE)
        self._marker_pub = self.create_lifecycle_publisher(MarkerArray, "minebl/markers", qos.RELIABLE)
        self._anchor_marker_pub = self.create_lifecycle_publisher(MarkerArray, "minebl/markers/anchors", qos.LATCHED)
        self._last_pose_pub = self.create_lifecycle_publisher(PoseWithCovarianceStamped, LAST_POSE_TOPIC, qos.LATCHED)
        self._ranges_sub = self.create_subscription(RangeArray, "minebl/ranges", self._on_ranges, qos.RELIABLE)
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        result = super().on_activate(state)
        self.localization.enabled = True
        self._on_config(self._params.snapshot)  # latch the anchor map now that the publishers are enabled
        return result

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.localization.enabled = False
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._destroy_entities()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.localization.enabled = False
        self._destroy_entities()
        return TransitionCallbackReturn.SUCCESS

    def _destroy_entities(self) -> None:
        pubs = (self._anchor_pub, self._pose_pub, self._target_pub, self._marker_pub, self._anchor_marker_pub)
        for pub in (*pubs, self._last_pose_pub):
            if pub is not None:
                self.destroy_lifecycle_publisher(pub)
        if self._ranges_sub is not None:
            self.destroy_subscription(self._ranges_sub)
        self._anchor_pub = self._pose_pub = self._target_pub = self._marker_pub = self._anchor_marker_pub = None
        self._last_pose_pub = self._ranges_sub = None

    def _publish_markers(self) -> None:
        due, self._markers_due = self._markers_due, None
        if due is not None and self.localization.enabled and self._marker_pub is not None:
            self._marker_pub.publish(pose_and_target_markers(*due))

    def _publish_diagnostics(self) -> None:
        self.health.values["anchor map"] = self._map_state
        self.health.values["localization"] = self.localization.status
        self._diag_pub.publish(diag.array(self.get_clock().now().to_msg(), self.health.status()))

    def _on_config(self, cfg: SolverConfig) -> None:
        if hasattr(self, "localization"):
            self.localization.set_config(cfg.localization, cfg.camera_in_base)
        self._lag = LagGate(cfg.max_input_age)
        self.health.stale_after_s = cfg.stale_after
        if cfg.anchors is None:
            self._map_state = "none"
            self.get_logger().warning("no anchor map set (anchor_ids / anchor_positions are empty)")
            return
        deg = degeneracy(cfg.anchors.positions)
        self._map_state = f"{len(cfg.anchors)} anchors, {deg.kind}"
        if deg.kind != "ok":
            self.get_logger().warning(f"anchor map is {deg.kind}: {deg.message}")
        if not self.localization.enabled:
            return
        header = Header(frame_id=cfg.map_frame, stamp=self.get_clock().now().to_msg())
        anchors = cfg.anchors

        def publish_map() -> None:  # off the executor: the map is in force for the solver already
            self._anchor_pub.publish(anchor_map_msg(anchors, header))
            self._anchor_marker_pub.publish(anchor_markers(anchors, header))

        self._map_publisher.submit(publish_map)
        self.get_logger().info(f"anchor map in force: {len(cfg.anchors)} anchors")

    def _on_ranges(self, msg: RangeArray) -> None:
        t0 = time.perf_counter()
        self.health.input("/minebl/ranges")
        if not self.localization.enabled:
            self.health.no_output("no pose: inactive (lifecycle state), activate to publish")
            return
        cfg = self._params.snapshot
        if cfg.anchors is None:
            self.health.fault("no_anchor_map", "no pose: no anchor map is set", diag.ERROR)
            return
        try:
            verdict = self._lag.check(stamp_to_ns(msg.header.stamp), self.get_clock().now().nanoseconds)
            if verdict.event is not None:  # a bag loop or a jump: the estimate's timeline is gone
                self.health.fault(verdict.event, verdict.message)
                self.localization.new_timeline(verdict.event)
            nodes, ranges = range_array_from_msg(msg)
        except (InputError, ConversionError) as exc:
            self.health.fault(getattr(exc, "fault", "bad_ranges"), f"no pose: {exc}")
            return
        header = Header(frame_id=cfg.map_frame, stamp=msg.header.stamp)

        published: list[PoseSolution] = []
        stamp = stamp_to_ns(msg.header.stamp) * 1e-9

        def publish_estimate(fix: PoseSolution | None) -> bool:
            """/minebl/pose from the estimator (started by a fix, then corrected by every anchor)."""
            state = self.localization.on_frame(stamp, nodes, cfg.anchors, fix, msg.header.frame_id)
            if state is None:
                return False
            out = pose_with_covariance(state.base_in_map, state.covariance, header)
            self._pose_pub.publish(out)
            self._last_pose_pub.publish(out)
            self.health.output("/minebl/pose")
            return True

        def publish_pose(pose: PoseSolution) -> None:
            publish_estimate(pose)
            published.append(pose)

        try:
            pose, targets = solve_frame(
                nodes,
                ranges,
                cfg.anchors,
                cfg.camera_in_base,
                method=cfg.method,
                pose_method=cfg.pose_method,
                min_anchors=cfg.min_anchors,
                workspace=cfg.workspace,
                on_pose=publish_pose,
            )
        except NoPose as exc:
            # An expected outcome (too few anchors in view, labels refused): a reason, not a fault.
            # The estimator still carries the pose and takes in the anchors there are.
            if publish_estimate(None):
                return
            self.health.values["anchors visible"] = exc.anchors_seen
            deg = "" if self._map_state.endswith(", ok") else f" (anchor map: {self._map_state})"
            self.health.no_output(f"no pose: {exc}{deg}")
            return
        except ValueError as exc:  # the core refused the measurements (covariance, degenerate geometry)
            self.health.fault("solver_input", f"{'no targets' if published else 'no pose'}: {exc}")
            return
        self._target_pub.publish(
            target_array(
                [target_msg(t.id, t.position, t.covariance, t.residual, t.num_anchors) for t in targets],
                header,
            )
        )
        self._markers_due = (pose.base_in_map, targets, header)
        self.health.processing(time.perf_counter() - t0)
        self.health.values["anchors visible"] = pose.num_anchors
        self.health.values["solver residual (m)"] = float(pose.residual)
        self.health.values["targets"] = len(targets)

    def destroy_node(self) -> None:
        self._map_publisher.stop()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    return spin_node(PoseSolverNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
