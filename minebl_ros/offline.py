"""The whole pipeline in one process, without DDS: simulator frame -> detection -> ranging -> pose.

Runs what the nodes run: the ranging node's :class:`~minebl_ros.core.frame.RangingStep`
(measurement, identification, labelling and tracking, ranges, self-calibration), then the pose
solver's :func:`~minebl_ros.core.frame_solver.solve_frame`, whose pose is fed back as /minebl/pose
feeds the ranging node.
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
from minebl_ros.core.frame import RangingResult, RangingStep
from minebl_ros.core.frame_solver import NoPose, PoseSolution, TargetSolution, solve_frame
from minebl_ros.core.identification import Identification, IdentifierConfig, ViewModel
from minebl_ros.core.labelling import DistractorMap, FrameLabels, RangeRecord
from minebl_ros.core.pose import compose_base_pose
from minebl_ros.core.ranging import RangingParams
from minebl_ros.core.solver import DEFAULT_METHOD
from minebl_ros.core.tracking import TrackerConfig
from minebl_ros.core.transforms import Transform
from minebl_ros.core.types import NodeMeasurement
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
    """The ranging node's step (:attr:`ranging`, with its ranger, identifier and tracker) and the pose solver.

    :meth:`step` runs a frame's detections through both; :meth:`measure` and :meth:`process` are
    its two halves, :meth:`process` for measured balls from anywhere.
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
        self.ranging = RangingStep(
            anchors,
            camera_in_base,
            config.ranging,
            idc,
            config.tracker,
            initial_pose,
            predictor=predictor,
            distractors=distractors,
            fallback=None if self.estimator is None else self._predicted_labels,
        )
        self.identifier = self.ranging.identifier
        self.tracker = self.ranging.tracker
        self.ranger = self.ranging.ranger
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
        return self.ranging.measure(detections, depth_m, intr, stamp)

    def step(
        self,
        detections: Sequence[tuple[float, float, float]],
        depth_m: np.ndarray,
        intr: CameraIntrinsics,
        stamp: float,
    ) -> tuple[RangingResult, StepResult]:
        """One frame as the two nodes process it: the ranging node's step, then the pose solver."""
        ranged = self.ranging.step(detections, depth_m, intr, stamp, self.view)
        return ranged, self._solve(stamp, ranged.measurements, ranged.labels, ranged.ranges, ranged.timings)

    def process(self, stamp: float, measurements: Sequence[NodeMeasurement]) -> StepResult:
        """The frame's measured balls (from anywhere) labelled as the ranging node does, then solved."""
        labels, ranges, timings = self.ranging.label(measurements, stamp, self.view)
        return self._solve(stamp, measurements, labels, ranges, timings)

    def _solve(
        self,
        stamp: float,
        measurements: Sequence[NodeMeasurement],
        labels: FrameLabels,
        ranges: list[RangeRecord],
        timings: dict[str, float],
    ) -> StepResult:
        cfg = self.config
        ident = labels.identification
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
        timings = {**timings, "solve": time.perf_counter() - t2}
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
        anchors): each ball whose gate holds one anchor only and no other ball (none before the estimator started)."""
        if not self.estimator.initialized:
            return failed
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
        ranged, step = pipe.step([(d.u, d.v, d.radius) for d in dets], depth_mm_to_m(f.depth_mm), intr, f.stamp)
        tm = step.timings
        # "range" is the ranging node's share (measure, identify, label); "solve" the pose solver's.
        timings = {
            "render": t1 - t0,
            "detect": t2 - t1,
            "range": tm["measure"] + tm["identify"] + tm["label"],
            "identify": tm["identify"],
            "solve": tm["solve"],
        }
        measured = tuple(ranged.measurements)
        out.append(FrameResult(f, step.pose, step.reason, step.targets, timings, step.labels, measured))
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
