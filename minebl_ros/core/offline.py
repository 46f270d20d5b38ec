"""The whole pipeline in one process, without DDS: simulator frame -> detection -> ranging -> pose.

Runs the same core calls the nodes make, in the same order: the ranging node's
:class:`~minebl_ros.core.association.AnchorIdentifier` (tracked identification from its own
poses, global identification at start-up and after loss), target tracking and
:func:`~minebl_ros.core.localizer.label_frame`, then the pose solver's :func:`solve_pose` and
:func:`solve_targets`, whose pose is fed back as /minebl/pose feeds the ranging node.
Deterministic; used by the benchmarks and for checking the live pipeline against.
:class:`OfflinePipeline` is the part after ranging, for feeding measurements from elsewhere.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

from minebl_ros.core.anchors import AnchorMap
from minebl_ros.core.association import (
    AnchorIdentifier,
    Identification,
    IdentifierConfig,
    ViewModel,
    camera_motion,
)
from minebl_ros.core.camera_model import CameraIntrinsics
from minebl_ros.core.detection.classical import ClassicalParams, detect_nodes
from minebl_ros.core.localizer import (
    DistractorMap,
    FrameLabels,
    LocalizerError,
    PoseSolution,
    TargetSolution,
    label_frame,
    labelled_anchors,
    node_ranges,
    solve_frame,
    target_velocities,
)
from minebl_ros.core.ranging import NodeMeasurement, NodeRanger, RangingParams
from minebl_ros.core.sim.render import SimFrame, TunnelSimulator
from minebl_ros.core.tracking import TargetTracker, TrackerConfig
from minebl_ros.core.transforms import Transform


@dataclass(frozen=True)
class OfflineConfig:
    """The nodes' parameters that matter to the computation, with the nodes' defaults.

    ``view``: give the identifier the camera's field of view and depth range (the ranging node has
    them from camera_info), so global identification counts anchors expected but not seen.
    """

    ranging: RangingParams = field(default_factory=RangingParams)
    detector: ClassicalParams = field(default_factory=ClassicalParams)
    identifier: IdentifierConfig = field(default_factory=IdentifierConfig)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    detection_probability: float = 0.5
    view: bool = True
    fuse_targets: bool = True
    method: str = "wls"
    pose_method: str = "rigid"
    min_anchors: int = 4


@dataclass(frozen=True, eq=False)
class StepResult:
    """One frame after ranging: identification, labels and tracks, pose (or why not), targets, times (s)."""

    labels: FrameLabels
    pose: PoseSolution | None
    reason: str
    targets: list[TargetSolution]
    timings: dict[str, float]

    @property
    def identification(self) -> Identification:
        return self.labels.identification


@dataclass(frozen=True, eq=False)
class FrameResult:
    """One frame's outcome, its ground truth and per-stage times (s)."""

    frame: SimFrame
    pose: PoseSolution | None
    reason: str
    targets: list[TargetSolution]
    timings: dict[str, float]
    labels: FrameLabels | None = None
    measurements: tuple[NodeMeasurement, ...] = ()

    @property
    def identification(self) -> Identification | None:
        return None if self.labels is None else self.labels.identification


def depth_mm_to_m(depth_mm: np.ndarray) -> np.ndarray:
    """16UC1 millimetres to float metres, NaN where there is no reading (as the ranging node converts)."""
    d = depth_mm.astype(np.float32) * np.float32(0.001)
    d[depth_mm == 0] = np.nan
    return d


class OfflinePipeline:
    """The ranging node's ranging (:attr:`ranger`), identification and tracking, and the pose solver.

    :meth:`measure` ranges a frame's detections as the ranging node does (denoising state and the
    disparity offset estimate are kept here); :meth:`process` takes measured balls from anywhere.
    """

    def __init__(
        self,
        anchors: AnchorMap,
        camera_in_base: Transform,
        initial_pose: Transform | None = None,
        config: OfflineConfig = OfflineConfig(),
        intrinsics: CameraIntrinsics | None = None,
        distractors: DistractorMap | None = None,
    ) -> None:
        self.anchors = anchors
        self.distractors = distractors
        self.camera_in_base = camera_in_base
        self.config = config
        idc = config.identifier
        if idc.min_anchors != config.min_anchors:
            from dataclasses import replace

            idc = replace(idc, min_anchors=config.min_anchors)
        self.identifier = AnchorIdentifier(anchors, camera_in_base, idc, initial_pose)
        self.tracker = TargetTracker(config.tracker)
        self.ranger = NodeRanger(config.ranging)
        self._last_stamp: float | None = None
        self.view = None
        if intrinsics is not None and config.view:
            r = config.ranging
            self.view = ViewModel(intrinsics, r.min_depth, r.max_depth, config.detection_probability, anchors.radius)

    def measure(
        self,
        detections: Sequence[tuple[float, float, float]],
        depth_m: np.ndarray,
        intr: CameraIntrinsics,
        stamp: float,
    ) -> list[NodeMeasurement]:
        """Ball centres of a frame's (u, v, radius_px) detections (those with enough depth)."""
        motion = camera_motion(self.identifier, self._last_stamp, stamp)
        self._last_stamp = stamp
        return [m for m in self.ranger.measure(detections, depth_m, intr, stamp, motion) if m is not None]

    def process(self, stamp: float, measurements: Sequence[NodeMeasurement]) -> StepResult:
        cfg = self.config
        t0 = time.perf_counter()
        ident = self.identifier.identify(measurements, stamp, view=self.view)
        t1 = time.perf_counter()
        labels = label_frame(measurements, ident, self.tracker, stamp, self.distractors)
        self.ranger.set_velocities(target_velocities(labels, measurements))
        ranges = node_ranges(labels.nodes, set(self.anchors.ids))
        if labels.nodes:
            self.ranger.update_offset(*labelled_anchors(labels.nodes, self.anchors), stamp)
        t2 = time.perf_counter()
        pose, reason, targets = None, ident.reason, []
        if ident.ok:
            try:
                pose, targets = solve_frame(
                    labels.nodes,
                    ranges,
                    self.anchors,
                    self.camera_in_base,
                    method=cfg.method,
                    pose_method=cfg.pose_method,
                    min_anchors=cfg.min_anchors,
                    fuse_targets=cfg.fuse_targets,
                )
                # As /minebl/pose reaches the ranging node (ignored there when it already holds this frame).
                self.identifier.update_pose(pose.base_in_map, pose.covariance, stamp)
            except (LocalizerError, ValueError) as exc:
                reason = str(exc)
        t3 = time.perf_counter()
        timings = {"identify": t1 - t0, "label": t2 - t1, "solve": t3 - t2}
        return StepResult(labels, pose, reason, targets, timings)


def run_offline(
    sim: TunnelSimulator,
    anchors: AnchorMap,
    initial_pose: Transform | None,
    config: OfflineConfig = OfflineConfig(),
    frames: Iterable[int] | None = None,
) -> list[FrameResult]:
    """Process frames (default: all) in order; returns one FrameResult per frame.

    ``initial_pose`` (base_link in map, or None) is the identifier's start-up prior.
    """
    pipe = OfflinePipeline(anchors, sim.camera_in_base, initial_pose, config, sim.intrinsics)
    intr = sim.intrinsics
    out = []
    for k in range(sim.num_frames) if frames is None else frames:
        t0 = time.perf_counter()
        f = sim.frame(k)
        t1 = time.perf_counter()
        dets = detect_nodes(f.color, config.detector)
        t2 = time.perf_counter()
        measured = pipe.measure([(d.u, d.v, d.radius) for d in dets], depth_mm_to_m(f.depth_mm), intr, f.stamp)
        t3 = time.perf_counter()
        step = pipe.process(f.stamp, measured)
        tm = step.timings
        # "range" is the ranging node's share (measure, identify, label); "solve" the pose solver's.
        timings = {
            "render": t1 - t0,
            "detect": t2 - t1,
            "range": t3 - t2 + tm["identify"] + tm["label"],
            "identify": tm["identify"],
            "solve": tm["solve"],
        }
        out.append(FrameResult(f, step.pose, step.reason, step.targets, timings, step.labels, tuple(measured)))
    return out
