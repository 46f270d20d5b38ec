"""ranging_node: detections + aligned depth + camera_info -> identified ball centres and ranges.

Publishes on /minebl/ranges a RangeArray: every measured ball (camera optical frame) labelled
with its anchor id or a confirmed target's id, the range from the camera to each anchor
(target_id "camera"), and from each target to each anchor (Eq. 7), each with its variance.
Anchors are identified without IDs (core.association.AnchorIdentifier): tracked from the pose
prediction while /minebl/pose keeps coming, from the geometry alone at start-up or after loss;
when two assignments fit comparably well, nothing is labelled and the reason is logged.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseWithCovarianceStamped
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from sensor_msgs.msg import CameraInfo, Image

from minebl_msgs.msg import AnchorMap, NodeDetectionArray, RangeArray
from minebl_ros.core.anchors import AnchorMap as CoreAnchorMap
from minebl_ros.core.denoise import DenoiseParams
from minebl_ros.core.detection import CENTRE_ERROR_MODELS
from minebl_ros.core.frame import RangingStep
from minebl_ros.core.identification import IdentifierConfig
from minebl_ros.core.labelling import SIZE_MODELS, DistractorMap
from minebl_ros.core.ranging import DENOISE_MODES, RangingParams
from minebl_ros.core.tracking import TrackerConfig
from minebl_ros.core.transforms import Transform
from minebl_ros.ros import diagnostics as diag
from minebl_ros.ros import inputs, qos
from minebl_ros.ros.convert import (
    ConversionError,
    DuplicateError,
    RawImage,
    anchor_map_from_msg,
    detections_to_numpy,
    handle_serialized_image,
    numpy_to_image,
    pose_to_transform,
    range_array_msg,
    stamp_to_ns,
)
from minebl_ros.ros.mapsource import AnchorMapSource
from minebl_ros.ros.params import CAMERA_IN_BASE_SPEC, ParamBinding, ParamSpec, TypedEmpty, workspace_from
from minebl_ros.ros.runtime import LAST_POSE_TOPIC, spin_node
from minebl_ros.ros.sync import StampSynchronizer

SPECS = [
    CAMERA_IN_BASE_SPEC,
    ParamSpec("initial_pose", [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0], "base_link in map at start-up (the dock)."),
    ParamSpec("initial_position_sigma", 1.0, "Uncertainty of initial_pose, position (m); 0: no prior.", (0.0, 1000.0)),
    ParamSpec("initial_rotation_sigma", 0.35, "Uncertainty of initial_pose, rotation (rad).", (0.0, 10.0)),
    ParamSpec("ball_radius", 0.035, "Radius of the reflective balls (m).", (0.005, 0.2)),
    ParamSpec("disparity_sigma_px", 0.08, "Sub-pixel disparity noise of the stereo matcher (px).", (0.001, 2.0)),
    ParamSpec("baseline", 0.095, "Stereo baseline (m); D455: 0.095.", (0.01, 1.0)),
    ParamSpec("max_depth", 10.0, "Depth readings beyond this are ignored (m).", (0.5, 50.0)),
    ParamSpec("gate_probability", 0.9999, "Probability an anchor falls in its chi-square gate.", (0.5, 0.999999)),
    ParamSpec("consistency_p", 1e-4, "Alignments less probable than this are refused as mislabelled.", (1e-12, 0.5)),
    ParamSpec("ambiguity_ratio", 1000.0, "Best assignment must be this much likelier than any other.", (1.0, 1e12)),
    ParamSpec("global_min_anchors", 5, "Anchors a search from geometry alone (no pose prior) needs.", (4, 100)),
    ParamSpec("max_pose_age", 2.0, "A pose older than this (s) is not used for prediction.", (0.05, 3600.0)),
    ParamSpec("workspace_min", TypedEmpty(Parameter.Type.DOUBLE_ARRAY), "Working volume low corner x y z (m)."),
    ParamSpec("workspace_max", TypedEmpty(Parameter.Type.DOUBLE_ARRAY), "Working volume high corner x y z (m)."),
    ParamSpec("target_confirm_hits", 3, "A target track is published after this many hits ...", (1, 100)),
    ParamSpec("target_confirm_window", 5, "... within this many frames.", (1, 100)),
    ParamSpec("target_timeout_s", 1.0, "A target unseen this long is dropped (s).", (0.05, 60.0)),
    ParamSpec(
        "max_input_age",
        60.0,
        "Detections stamped this much (s) ahead of or behind their usual lag are refused (a clock glitch).",
        (0.05, 3600.0),
    ),
    ParamSpec("target_require_evidence", True, "Publish a track only once it moves or ranges as one ball."),
    ParamSpec(
        "target_size_gate",
        False,
        "Publish a track only while its implied ball size (image radius x range) fits a ball "
        "(the detector's measured size error: centre_error_model's).",
    ),
    ParamSpec("target_size_p", 0.01, "Significance of the size test (two-sided, on a track's mean size).", (1e-9, 0.5)),
    ParamSpec("target_evidence_view_deg", 5.0, "Lines of sight a static ball's evidence needs (deg).", (0.0, 179.0)),
    ParamSpec(
        "distractor_positions",
        TypedEmpty(Parameter.Type.DOUBLE_ARRAY),
        "Static bright things that are no balls (lamps), x y z each in map (minebl survey): never targets.",
    ),
    ParamSpec(
        "distractor_sigma", 0.05, "How far a distractor's measured centre slides with the view (m).", (1e-3, 1.0)
    ),
    ParamSpec("sync_slop_ms", 5.0, "Max stamp difference between paired detections and depth (ms).", (0.0, 100.0)),
    ParamSpec("disparity_corr_px", 1.0, "Correlation length of the matcher's disparity noise (px).", (0.0, 10.0)),
    ParamSpec(
        "centre_error_model",
        "classical",
        "Centre-error model of the detector whose detections arrive: its measured one "
        f"({', '.join(CENTRE_ERROR_MODELS)}; set it as detector_node's detector) or 'params' (centre_sigma_* below).",
    ),
    ParamSpec("centre_sigma_px", 0.12, "Detector's ball-centre error per image axis (px).", (0.0, 10.0)),
    ParamSpec("centre_sigma_growth", 0.065, "Growth of the centre error per px of radius past the knee.", (0.0, 1.0)),
    ParamSpec("centre_sigma_knee_px", 6.0, "Ball radius beyond which the centre error grows (px).", (0.0, 1000.0)),
    ParamSpec("denoise_mode", "guarded", f"Depth denoising for ranging: one of {', '.join(DENOISE_MODES)}."),
    ParamSpec(
        "innovation_gate_sigmas", 3.0, "guarded: a range this many sigmas off its prediction restarts.", (0.5, 100.0)
    ),
    ParamSpec("fusion_process_sigma_m", 0.005, "guarded: error of a node's predicted range per frame (m).", (0.0, 1.0)),
    ParamSpec("denoise_spatial", True, "Edge-preserving spatial filter (disparity domain)."),
    ParamSpec("spatial_alpha", 0.5, "Spatial filter smoothing alpha (librealsense's default 0.5).", (0.01, 1.0)),
    ParamSpec("spatial_delta_px", 0.625, "Spatial filter edge threshold (px of disparity; 20/32).", (0.01, 20.0)),
    ParamSpec("spatial_passes", 2, "Spatial filter passes.", (0, 10)),
    ParamSpec("denoise_fill", True, "Fill holes from the farthest valid neighbour (not used for ball centres)."),
    ParamSpec("fill_iterations", 2, "Hole-filling rounds (a hole wider than twice this stays).", (0, 50)),
    ParamSpec("denoise_temporal", True, "Temporal filter (Eq. 2), state kept per tracked node."),
    ParamSpec("temporal_alpha", 0.4, "Temporal filter alpha (librealsense's default 0.4).", (0.01, 1.0)),
    ParamSpec("temporal_delta_px", 0.625, "Temporal filter edge threshold (px of disparity).", (0.01, 20.0)),
    ParamSpec("temporal_persistence", 3, "Hold a pixel's value while valid in this many of the last 8 frames.", (0, 8)),
    ParamSpec("estimate_disparity_offset", True, "Self-calibrate the disparity offset from identified anchors."),
    ParamSpec("publish_denoised", False, "Also publish the full-frame denoised depth on /minebl/depth/denoised."),
]


@dataclass(frozen=True)
class RangingConfig:
    camera_in_base: Transform
    initial_pose: Transform
    ranging: RangingParams
    identifier: IdentifierConfig
    tracker: TrackerConfig
    publish_denoised: bool
    centre_error_model: str
    sync_slop_ns: int
    max_input_age: float
    distractors: DistractorMap | None = None

    @classmethod
    def build(cls, v: dict[str, Any]) -> RangingConfig:
        pos_sigma = float(v["initial_position_sigma"])
        size = SIZE_MODELS.get(str(v["centre_error_model"]), SIZE_MODELS["classical"])
        return cls(
            camera_in_base=Transform.from_xyzquat(v["camera_in_base"]),
            initial_pose=Transform.from_xyzquat(v["initial_pose"]),
            ranging=RangingParams(
                ball_radius=float(v["ball_radius"]),
                baseline=float(v["baseline"]),
                disparity_sigma_px=float(v["disparity_sigma_px"]),
                disparity_corr_px=float(v["disparity_corr_px"]),
                centre_sigma_px=float(v["centre_sigma_px"]),
                centre_sigma_growth=float(v["centre_sigma_growth"]),
                centre_sigma_knee_px=float(v["centre_sigma_knee_px"]),
                max_depth=float(v["max_depth"]),
                denoise_mode=str(v["denoise_mode"]),
                denoise=DenoiseParams(
                    spatial=bool(v["denoise_spatial"]),
                    spatial_alpha=float(v["spatial_alpha"]),
                    spatial_delta_px=float(v["spatial_delta_px"]),
                    spatial_passes=int(v["spatial_passes"]),
                    fill=bool(v["denoise_fill"]),
                    fill_iterations=int(v["fill_iterations"]),
                    temporal=bool(v["denoise_temporal"]),
                    temporal_alpha=float(v["temporal_alpha"]),
                    temporal_delta_px=float(v["temporal_delta_px"]),
                    persistence=int(v["temporal_persistence"]),
                ),
                estimate_offset=bool(v["estimate_disparity_offset"]),
                innovation_gate_sigmas=float(v["innovation_gate_sigmas"]),
                fusion_process_sigma_m=float(v["fusion_process_sigma_m"]),
            ),
            publish_denoised=bool(v["publish_denoised"]),
            centre_error_model=_centre_error_choice(v["centre_error_model"]),
            identifier=IdentifierConfig(
                gate_probability=float(v["gate_probability"]),
                consistency_p=float(v["consistency_p"]),
                ambiguity_ratio=float(v["ambiguity_ratio"]),
                global_min_anchors=int(v["global_min_anchors"]),
                max_pose_age=float(v["max_pose_age"]),
                initial_position_sigma=pos_sigma if pos_sigma > 0 else None,
                initial_rotation_sigma=float(v["initial_rotation_sigma"]) if pos_sigma > 0 else None,
                workspace=workspace_from(list(v["workspace_min"]), list(v["workspace_max"])),
                max_pair_distance=2.0 * float(v["max_depth"]),  # no two balls in view are farther apart
            ),
            tracker=TrackerConfig(
                confirm_hits=int(v["target_confirm_hits"]),
                confirm_window=int(v["target_confirm_window"]),
                timeout_s=float(v["target_timeout_s"]),
                require_evidence=bool(v["target_require_evidence"]),
                evidence_view_deg=float(v["target_evidence_view_deg"]),
                size_gate=bool(v["target_size_gate"]),
                size_p=float(v["target_size_p"]),
                size_log_bias=size.log_bias,
                size_log_sigma=size.log_sigma,
                size_frame_sigma=size.frame_sigma,
            ),
            sync_slop_ns=int(float(v["sync_slop_ms"]) * 1e6),
            max_input_age=float(v["max_input_age"]),
            distractors=DistractorMap.from_flat(list(v["distractor_positions"]), float(v["distractor_sigma"]))
            if len(v["distractor_positions"])
            else None,
        )


class _Depth(NamedTuple):
    """A depth message and its conversion to metres (or why it was refused, raised when it is paired)."""

    msg: Image | RawImage
    depth_m: np.ndarray | None
    error: ValueError | None

    @classmethod
    def convert(cls, msg: Image | RawImage) -> _Depth:
        try:
            return cls(msg, inputs.depth_to_m(msg), None)
        except ValueError as exc:  # InputError or ConversionError: reported with the frame it belongs to
            return cls(msg, None, exc)

    def metres(self) -> np.ndarray:
        if self.error is not None:
            raise self.error
        return self.depth_m


class RangingNode(Node):
    """Identified ball centres and ranges from detections and aligned depth.

    Consumes /minebl/detections, the aligned depth image and its camera_info (paired by stamp), the
    colour camera_info (size check), /minebl/pose and the latched last pose (the pose track
    identification predicts from) and /minebl/anchors (latched map). Publishes /minebl/ranges
    (RangeArray), /minebl/depth/denoised (16UC1 mm, with ``publish_denoised``) and /diagnostics.
    The per-frame work is :class:`~minebl_ros.core.frame.RangingStep`'s; this node converts and publishes.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("ranging_node", **kwargs)
        self._anchors: CoreAnchorMap | None = None
        self._map_source = AnchorMapSource(self, self._use_anchors)
        self._pending_pose: PoseWithCovarianceStamped | None = None
        self._step: RangingStep | None = None
        self.health = diag.NodeHealth(f"{self.get_name()}: ranging", self.get_logger(), ("det", "depth", "info"))
        self._color_size: tuple[int, int] | None = None
        self._params = ParamBinding(self, SPECS, RangingConfig.build, self._on_config)
        self._on_config(self._params.snapshot)
        self._pub = self.create_publisher(RangeArray, "minebl/ranges", qos.RELIABLE)
        self._pub_denoised = self.create_publisher(Image, "minebl/depth/denoised", qos.SENSOR)
        self.create_subscription(NodeDetectionArray, "minebl/detections", self._on_det, qos.RELIABLE)
        depth_ns = "camera/camera/aligned_depth_to_color"
        self.create_subscription(Image, f"{depth_ns}/image_raw", self._on_serialized_depth, qos.SENSOR, raw=True)
        self.create_subscription(CameraInfo, f"{depth_ns}/camera_info", self._on_info, qos.SENSOR)
        self.create_subscription(PoseWithCovarianceStamped, "minebl/pose", self._on_pose, qos.RELIABLE)
        # After a restart: the pose solver's latest pose (latched) seeds the track, so the first frames are
        # tracked rather than searched from the dock's prior (seconds on a loaded machine, or no fix at all).
        self.create_subscription(PoseWithCovarianceStamped, LAST_POSE_TOPIC, self._on_last_pose, qos.LATCHED)
        # Depth 10: two latched maps (the pose solver's and a bag's) reach a new reader at once; with depth 1
        # the reader would keep one of them and could not tell there were two.
        anchors_qos = QoSProfile(depth=10, reliability=qos.LATCHED.reliability, durability=qos.LATCHED.durability)
        self.create_subscription(AnchorMap, "minebl/anchors", self._on_anchors, anchors_qos)
        # Input validation and diagnostics (ros.inputs, ros.diagnostics): colour size for the alignment check.
        self.create_subscription(CameraInfo, "camera/camera/color/camera_info", self._on_color_info, qos.SENSOR)
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", qos.RELIABLE)
        self.create_timer(0.5, self._publish_diagnostics)

    def _new_step(self, anchors: CoreAnchorMap, cfg: RangingConfig) -> RangingStep:
        return RangingStep(
            anchors,
            cfg.camera_in_base,
            cfg.ranging,
            cfg.identifier,
            cfg.tracker,
            cfg.initial_pose,
            distractors=cfg.distractors,
            centre_model=CENTRE_ERROR_MODELS.get(cfg.centre_error_model),
        )

    def _on_config(self, cfg: RangingConfig) -> None:
        old = self._step
        self._step = None if self._anchors is None else self._new_step(self._anchors, cfg)
        if old is not None and self._step is not None and old.ranger.params.baseline == cfg.ranging.baseline:
            self._step.ranger.offset = old.ranger.offset  # same camera: keep its calibration
        self._sync = StampSynchronizer(
            ["det", "depth", "info"], self._on_frame, slop_ns=cfg.sync_slop_ns, on_event=self._on_sync_event
        )
        self._lag = inputs.LagGate(cfg.max_input_age)

    def _on_det(self, msg: NodeDetectionArray) -> None:
        self.health.input("det")
        stamp = stamp_to_ns(msg.header.stamp)
        try:  # a frame stamped far ahead (a clock glitch) is refused here and moves no state
            verdict = self._lag.check(stamp, self.get_clock().now().nanoseconds)
        except inputs.InputError as exc:
            self.health.fault(exc.fault, f"frame skipped: {exc}")
            return
        if verdict.event is not None:
            self._on_sync_event(verdict.event, verdict.message)
        self._sync.add("det", stamp, msg)

    def _on_serialized_depth(self, data: bytes) -> None:
        """Raw, decoded by image_from_cdr (a tenth of rclpy's conversion time for a depth image)."""
        handle_serialized_image(data, self._on_depth, self._undecodable_depth)

    def _undecodable_depth(self, exc: ConversionError) -> None:
        self.health.input("depth")
        self.health.fault("bad_frame", f"depth image rejected: {exc}")

    def _on_depth(self, msg: Image | RawImage) -> None:
        """Converted on arrival: the depth comes before the detections of its frame (the detector is
        still at work on the colour image), so the conversion stays off the path from detections to ranges."""
        self.health.input("depth")
        self._sync.add("depth", stamp_to_ns(msg.header.stamp), _Depth.convert(msg))

    def _on_info(self, msg: CameraInfo) -> None:
        self.health.input("info")
        self._sync.add("info", stamp_to_ns(msg.header.stamp), msg)

    def _on_color_info(self, msg: CameraInfo) -> None:
        self._color_size = (int(msg.width), int(msg.height)) if msg.width and msg.height else None

    def _on_sync_event(self, kind: str, message: str) -> None:
        """Time faults of the synchroniser; a bag loop or a jump drops every state predicted over time."""
        self.health.fault(kind, message)
        if kind in ("time_backwards", "time_jump") and self._step is not None:
            self._step.reset()

    def _publish_diagnostics(self) -> None:
        conflict = self._map_source.check()
        if conflict is not None:  # held as an ERROR while the other publisher is there
            self.health.fault("anchor_map_conflict", conflict.message(self._map_source.source), diag.ERROR)
        if self._anchors is not None:
            self.health.values["anchor map"] = f"{len(self._anchors)} anchors, id {self._anchors.map_id}"
        self._diag_pub.publish(diag.array(self.get_clock().now().to_msg(), self.health.status()))

    def _on_pose(self, msg: PoseWithCovarianceStamped) -> None:
        if self._step is None:
            return
        stamp = stamp_to_ns(msg.header.stamp) * 1e-9
        last = self._step.last_stamp
        if last is not None and stamp > last + 1.0:
            # No pose can be newer than the frames it was computed from: one stamped ahead would stop prediction.
            self.health.fault("future_pose", f"/minebl/pose stamped {stamp - last:.3f} s after the last frame: ignored")
            return
        try:
            base = pose_to_transform(msg.pose.pose)
            cov = np.reshape(np.asarray(msg.pose.covariance, dtype=float), (6, 6))
        except ValueError as exc:
            self.get_logger().warning(f"/minebl/pose ignored: {exc}", throttle_duration_sec=5.0)
            return
        self._step.identifier.update_pose(base, cov, stamp)

    def _on_last_pose(self, msg: PoseWithCovarianceStamped) -> None:
        if self._step is None:
            self._pending_pose = msg  # taken in once the anchor map (and with it the identifier) is there
        elif self._step.identifier.predictor.stamp is None:
            self._on_pose(msg)

    def _on_anchors(self, msg: AnchorMap) -> None:
        try:
            anchors = anchor_map_from_msg(msg)
        except ValueError as exc:
            self.get_logger().error(f"anchor map on /minebl/anchors rejected: {exc}")
            return
        self._map_source.received(anchors)

    def _use_anchors(self, anchors: CoreAnchorMap) -> None:
        """The map in force from now on (AnchorMapSource decides: the pose solver's one)."""
        self.get_logger().info(f"anchor map in force: {len(anchors)} anchors, id {anchors.map_id}")
        self._anchors = anchors
        if self._step is None:
            self._step = self._new_step(anchors, self._params.snapshot)
            if self._pending_pose is not None:
                self._on_pose(self._pending_pose)
                self._pending_pose = None
        else:
            self._step.set_anchors(anchors)

    def _on_frame(self, det: NodeDetectionArray, depth: _Depth, info: CameraInfo) -> None:
        t0 = time.perf_counter()
        cfg, step = self._params.snapshot, self._step
        if step is None:
            self.health.fault("no_anchor_map", "no anchor map received on /minebl/anchors yet", diag.ERROR)
            return
        try:
            intr = inputs.camera_info(info)
            depth_m = depth.metres()
            inputs.check_sizes(depth_m, intr, self._color_size)
            kept = inputs.detections_in_image(detections_to_numpy(det), intr.width, intr.height)
            if kept.dropped:
                self.health.fault("detection_outside", kept.reason)
            stamp = stamp_to_ns(det.header.stamp) * 1e-9
            res = step.step(kept.uvr, depth_m, intr, stamp, step.view(intr), denoised=cfg.publish_denoised)
            out = range_array_msg(res.labels.nodes, res.ranges, det.header)
        except inputs.InputError as exc:
            self.health.fault(exc.fault, f"frame skipped: {exc}")
            return
        except DuplicateError as exc:  # a node labelled twice: published once would count twice
            self.health.fault(exc.fault, f"ranges not published: {exc}")
            return
        except (ConversionError, ValueError) as exc:
            self.health.fault("bad_frame", f"frame skipped: {exc}")
            return
        if res.reset:
            self.health.fault("time_backwards", res.reset)
        self._pub.publish(out)  # the pose waits on this; the denoised image (a whole frame) does not
        self.health.output("/minebl/ranges")
        if res.denoised_depth is not None:
            mm = np.clip(np.rint(res.denoised_depth * 1000.0), 0, 65535).astype(np.uint16)
            self._pub_denoised.publish(numpy_to_image(mm, "16UC1", depth.msg.header))
        self.health.processing(time.perf_counter() - t0)
        ident = res.identification
        self.health.values.update(detections=res.detections, measured=len(res.measurements), anchors=ident.num_anchors)
        if not ident.ok:
            self.get_logger().info(f"anchors not identified: {ident.reason}", throttle_duration_sec=5.0)
            self.health.no_output(f"anchors not identified: {ident.reason}")


def _centre_error_choice(value: str) -> str:
    if value != "params" and value not in CENTRE_ERROR_MODELS:
        choices = ", ".join([*CENTRE_ERROR_MODELS, "params"])
        raise ValueError(f"centre_error_model must be one of {choices}, got {value!r}")
    return value


def main(args: list[str] | None = None) -> int:
    return spin_node(RangingNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
