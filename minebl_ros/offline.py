"""The whole pipeline in one process, without DDS: simulator frame -> detection -> ranging -> pose.

Runs the same core calls the nodes make, in the same order: the ranging node's
:class:`~minebl_ros.core.association.AnchorIdentifier` (tracked identification from its own
poses, global identification at start-up and after loss), target tracking and
:func:`~minebl_ros.core.labelling.label_frame`, then the pose solver's :func:`solve_pose` and
:func:`solve_targets`, whose pose is fed back as /minebl/pose feeds the ranging node.
Deterministic; used by the benchmarks and for checking the live pipeline against.
:class:`OfflinePipeline` is the part after ranging, for feeding measurements from elsewhere.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import cv2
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
from minebl_ros.core.estimator import (
    AnchorObservation,
    Estimator,
    EstimatorConfig,
    EstimatorPrediction,
    FrameCloud,
    identify_over_frames,
    label_by_prediction,
    step_frame,
)
from minebl_ros.core.frame_solver import NoPose, PoseSolution, TargetSolution, solve_frame
from minebl_ros.core.labelling import (
    DistractorMap,
    FrameLabels,
    label_frame,
    labelled_anchors,
    node_ranges,
    target_velocities,
)
from minebl_ros.core.pose import compose_base_pose
from minebl_ros.core.ranging import NodeMeasurement, NodeRanger, RangingParams
from minebl_ros.core.solver import DEFAULT_METHOD
from minebl_ros.core.tracking import TargetTracker, TrackerConfig
from minebl_ros.core.transforms import Transform
from minebl_ros.sim.render import SimFrame, TunnelSimulator

if TYPE_CHECKING:
    from minebl_ros.sim.odometry import SimRobotData


MULTI_FRAME_WINDOW = 1.0
"""Seconds of frames the first fix may combine through the odometry (issue 19: 3 anchors over 2+ frames)."""

PREDICTED = "predicted"
"""Identification method of frames labelled from the estimator's prediction alone."""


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
    method: str = DEFAULT_METHOD
    pose_method: str = "rigid"
    min_anchors: int = 4
    estimator: EstimatorConfig | None = None
    """Run the estimator (issue 19): the pose of every frame from it, identification gated by its
    prediction, frames with fewer anchors than a fix needs labelled from it; None: per-frame fixes."""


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
        self.estimator = None if config.estimator is None else Estimator(camera_in_base, config.estimator)
        predictor = None if self.estimator is None else EstimatorPrediction(self.estimator)
        self.identifier = AnchorIdentifier(anchors, camera_in_base, idc, initial_pose, predictor)
        self.tracker = TargetTracker(config.tracker)
        self.ranger = NodeRanger(config.ranging)
        self._last_stamp: float | None = None
        self._fed = -float("inf")
        self._clouds: list[FrameCloud] = []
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
        if not ident.ok and self.estimator is not None and self.estimator.initialized and measurements:
            ident = self._predicted_labels(measurements, stamp, ident)
        t1 = time.perf_counter()
        labels = label_frame(measurements, ident, self.tracker, stamp, self.distractors)
        self.ranger.set_velocities(target_velocities(labels, measurements))
        ranges = node_ranges(labels.nodes, set(self.anchors.ids))
        if labels.nodes:
            self.ranger.update_offset(*labelled_anchors(labels.nodes, self.anchors), stamp)
        t2 = time.perf_counter()
        pose, reason, targets = None, ident.reason, []
        if ident.ok and ident.method != PREDICTED:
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
            except (NoPose, ValueError) as exc:
                reason = str(exc)
        if self.estimator is not None:
            if pose is None and not self.estimator.initialized:
                reason = self._multi_frame_fix(stamp, measurements) or reason
            pose, reason = self._estimate(stamp, labels, pose, reason)
        t3 = time.perf_counter()
        timings = {"identify": t1 - t0, "label": t2 - t1, "solve": t3 - t2}
        return StepResult(labels, pose, reason, targets, timings)

    def _multi_frame_fix(self, stamp: float, measurements: Sequence[NodeMeasurement]) -> str:
        """Start the estimator from this and the last second's frames together (needs odometry);
        "" when it started (or there is no odometry), else why not."""
        odom = self.estimator.odometry_at(stamp)
        if odom is None:
            self._clouds.clear()
            return ""
        if measurements:
            p = np.array([m.position for m in measurements])
            C = np.array([m.covariance for m in measurements])
            self._clouds.append(FrameCloud(stamp, p, C, odom))
        self._clouds = [c for c in self._clouds if stamp - c.stamp <= MULTI_FRAME_WINDOW]
        if len(self._clouds) < 2:
            return ""
        ident, n = identify_over_frames(
            self._clouds, self.anchors, self.camera_in_base, self.identifier.config, self.identifier.index
        )
        if not ident.ok:
            return f"{ident.reason} (over {len(self._clouds)} frames, {n} balls)"
        base, cov = compose_base_pose(ident.camera_in_map, self.camera_in_base, ident.covariance)
        self.estimator.initialize(stamp, base, cov)
        self._clouds.clear()
        return ""

    def _predicted_labels(
        self, measurements: Sequence[NodeMeasurement], stamp: float, failed: Identification
    ) -> Identification:
        """Labels from the estimator's prediction for a frame identification could not label (too few
        anchors): each ball whose gate holds one anchor only and no other ball."""
        prior = self.estimator.camera_prior(stamp)
        p = np.array([m.position for m in measurements])
        C = np.array([m.covariance for m in measurements])
        idx = label_by_prediction(p, C, self.anchors.positions, prior, self.identifier.config.gate)
        if all(j < 0 for j in idx):
            return failed
        labels = [self.anchors.ids[j] if j >= 0 else None for j in idx]
        return Identification(
            labels, PREDICTED, camera_in_map=prior.camera_in_map, covariance=prior.covariance, notes=failed.reason
        )

    def _estimate(
        self, stamp: float, labels: FrameLabels, fix: PoseSolution | None, reason: str
    ) -> tuple[PoseSolution | None, str]:
        """The estimator's pose at the frame (started by a fix, then corrected by each labelled anchor)."""
        ids = set(self.anchors.ids)
        obs = [
            AnchorObservation(n.id, self.anchors.position(n.id), n.measurement.position, n.measurement.covariance)
            for n in labels.nodes
            if n.id in ids
        ]
        step = step_frame(self.estimator, stamp, obs, None if fix is None else (fix.base_in_map, fix.covariance))
        if step.state is None:
            return None, step.reason or reason
        st = step.state
        cam = st.base_in_map @ self.camera_in_base
        residual = fix.residual if fix is not None else float("nan")
        sol = PoseSolution(st.base_in_map, cam, st.covariance, len(obs), residual)
        return sol, reason if fix is None else ""

    def feed(self, data: SimRobotData, until: float) -> None:
        """The robot's odometry and IMU samples up to ``until`` not fed yet (nothing without an estimator)."""
        if self.estimator is None:
            return
        t0 = self._fed
        for s in data.odometry_between(t0, until):
            if s.t > t0:
                self.estimator.add_odometry(s.t, s.pose, s.twist_covariance)
        R = data.imu_in_base.rotation
        for s in data.imu_between(t0, until):
            if s.t > t0:
                var = float(np.mean(np.diag(s.angular_velocity_covariance)))
                self.estimator.add_imu(s.t, R @ s.angular_velocity, var)
        self._fed = until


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
    sc = sim.scenario
    robot = None
    if config.estimator is not None and (sc.odometry is not None or sc.imu is not None):
        from minebl_ros.sim.odometry import SimRobotData

        robot = SimRobotData(sc)
    out = []
    for k in range(sim.num_frames) if frames is None else frames:
        t0 = time.perf_counter()
        f = sim.frame(k)
        if robot is not None:
            pipe.feed(robot, f.stamp)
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


def pnp_errors(results, sim: TunnelSimulator, amap: AnchorMap) -> tuple[np.ndarray, np.ndarray]:
    """solvePnPRansac on the same frames: identified anchors' pixel centres against their map positions.

    What an AprilTag-style localizer does with 2-D points only; returns (pnp errors, ours) on the
    frames both solved.
    """
    intr = sim.intrinsics
    K, dist = intr.K, np.asarray(intr.distortion, dtype=float)
    ours, pnp = [], []
    for r in results:
        if r.pose is None or r.labels is None:
            continue
        anchors = [n for n in r.labels.nodes if n.id in amap.ids]
        if len(anchors) < 4:
            continue
        obj = np.array([amap.position(n.id) for n in anchors], dtype=np.float64)
        img = np.array([[n.measurement.u, n.measurement.v] for n in anchors], dtype=np.float64)
        ok, rvec, tvec, _ = cv2.solvePnPRansac(obj, img, K, dist, flags=cv2.SOLVEPNP_ITERATIVE)
        if not ok:
            continue
        R_cm = cv2.Rodrigues(rvec)[0]
        cam_in_map = Transform(R_cm.T, -R_cm.T @ tvec.reshape(3))
        base = cam_in_map @ sim.camera_in_base.inverse()
        truth = r.frame.base_in_map.translation
        pnp.append(np.linalg.norm(base.translation - truth))
        ours.append(np.linalg.norm(r.pose.base_in_map.translation - truth))
    return np.array(pnp), np.array(ours)


MEASURED_WITHIN_M = 0.15


def labels_verdict(r, amap: AnchorMap) -> str | None:
    """For a frame in which four or more anchors were measured (a measured centre within
    MEASURED_WITHIN_M of the true one): "correct" when at least four anchors are labelled and each
    is the true anchor nearest its measured centre, "wrong" when any is another, "none" when fewer
    than four were labelled; None for frames with fewer measured."""
    truth = [t for t in r.frame.visible if t.kind == "anchor"]
    meas = np.array([m.position for m in r.measurements]).reshape(-1, 3)
    measured = [
        t for t in truth if len(meas) and np.min(np.linalg.norm(meas - t.position_cam, axis=1)) < MEASURED_WITHIN_M
    ]
    if len(measured) < 4:
        return None
    anchors = [n for n in (r.labels.nodes if r.labels is not None else ()) if n.id in amap.ids]
    if len(anchors) < 4:
        return "none"
    # every map anchor in the camera frame (one whose centre ray is hidden is still a candidate)
    pts = r.frame.camera_in_map.inverse().apply(amap.positions)
    for n in anchors:
        if amap.ids[int(np.argmin(np.linalg.norm(pts - n.measurement.position, axis=1)))] != n.id:
            return "wrong"
    return "correct"
