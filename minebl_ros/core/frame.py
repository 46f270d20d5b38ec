"""One frame of the ranging node's work, in one place: detections and depth in, labelled nodes and ranges out.

:class:`RangingStep` is the only code that sequences the per-frame calls (camera motion from the pose
track, ball measurement, anchor identification, labelling and target tracking, target velocities
back to the denoiser, Eq. 7 ranges, disparity-offset self-calibration); the ranging node converts
messages and publishes its result, the offline pipeline feeds its result to the pose solver.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from minebl_ros.core.anchors import AnchorMap
from minebl_ros.core.association import AnchorIdentifier
from minebl_ros.core.camera_model import CameraIntrinsics
from minebl_ros.core.denoise import DenoiseChain
from minebl_ros.core.detection import CentreErrorModel
from minebl_ros.core.identification import Identification, IdentifierConfig, ViewModel
from minebl_ros.core.labelling import (
    DistractorMap,
    FrameLabels,
    RangeRecord,
    implied_size,
    label_frame,
    labelled_anchors,
    node_ranges,
    target_velocities,
)
from minebl_ros.core.motion import MotionPredictor, camera_motion
from minebl_ros.core.ranging import NodeRanger, RangingParams
from minebl_ros.core.tracking import TargetTracker, TrackerConfig
from minebl_ros.core.transforms import Transform
from minebl_ros.core.types import NodeMeasurement

FUTURE_TRACK_S = 1.0
"""A pose track this far (s) ahead of a frame's stamp predicts nothing (time went back): reset."""

Fallback = Callable[[Sequence[NodeMeasurement], float, Identification], Identification]
"""Labels for a frame identification could not label (the offline estimator's prediction)."""


@dataclass(frozen=True, eq=False)
class RangingResult:
    """One frame's outcome: the measured balls, their identification and labels, the ranges.

    ``denoised_depth``: the full-frame chain's depth (m) when asked for; ``reset``: why the temporal
    state was dropped before this frame ("" when it was not); ``timings``: seconds per stage.
    """

    measurements: list[NodeMeasurement]
    labels: FrameLabels
    ranges: list[RangeRecord]
    detections: int
    denoised_depth: np.ndarray | None = None
    reset: str = ""
    timings: dict[str, float] | None = None

    @property
    def identification(self) -> Identification:
        return self.labels.identification


class RangingStep:
    """The ranging node's per-frame state and sequence: ranger, identifier (pose track) and tracker.

    ``predictor``: the identifier's pose prediction (default: constant velocity); ``fallback``:
    called when identification fails, may label the frame otherwise; ``centre_model``: the
    detector's centre-error model (None: the ranging params' centre_sigma_*).
    """

    def __init__(
        self,
        anchors: AnchorMap,
        camera_in_base: Transform,
        ranging: RangingParams,
        identifier: IdentifierConfig,
        tracker: TrackerConfig,
        initial_pose: Transform | None = None,
        *,
        predictor: MotionPredictor | None = None,
        distractors: DistractorMap | None = None,
        centre_model: CentreErrorModel | None = None,
        fallback: Fallback | None = None,
    ) -> None:
        self.anchors = anchors
        self.distractors = distractors
        self.centre_model = centre_model
        self.fallback = fallback
        self.identifier = AnchorIdentifier(anchors, camera_in_base, identifier, initial_pose, predictor)
        self.tracker = TargetTracker(tracker)
        self.ranger = NodeRanger(ranging)
        self.last_stamp: float | None = None
        self._anchor_ids = set(anchors.ids)
        self._chain: DenoiseChain | None = None
        self._view: tuple[CameraIntrinsics, float, ViewModel] | None = None
        self._fx = float("nan")

    def set_anchors(self, anchors: AnchorMap) -> None:
        """A new anchor map from the next frame on (the pose track and the calibration are kept)."""
        self.anchors = anchors
        self._anchor_ids = set(anchors.ids)
        self.identifier.set_anchors(anchors)

    def reset(self) -> None:
        """Drop every state predicted over time (a bag loop, a time jump): tracks, denoising, pose track.

        The disparity-offset estimate stays: the camera is the same.
        """
        self.tracker.reset()
        self.ranger.reset()
        self.identifier.reset()

    def view(self, intr: CameraIntrinsics, detection_probability: float = 0.5) -> ViewModel:
        """The camera's view for global identification (kept while the intrinsics stay the same)."""
        v = self._view
        if v is None or v[0] != intr or v[1] != detection_probability:
            r = self.ranger.params
            model = ViewModel(intr, r.min_depth, r.max_depth, detection_probability, self.anchors.radius)
            v = self._view = (intr, detection_probability, model)
        return v[2]

    def measure(
        self, detections: Sequence[tuple[float, float, float]] | np.ndarray, depth_m: np.ndarray,
        intr: CameraIntrinsics, stamp: float,
    ) -> list[NodeMeasurement]:  # fmt: skip
        """Ball centres of a frame's (u, v, radius_px) detections (those with enough depth), the
        denoiser's state moved by the camera's motion the pose track predicts since the last frame."""
        motion = camera_motion(self.identifier, self.last_stamp, stamp)
        measured = self.ranger.measure(detections, depth_m, intr, stamp, motion, self.centre_model)
        self.last_stamp = stamp
        out = [m for m in measured if m is not None]
        self._fx = intr.fx
        return out

    def label(
        self, measurements: Sequence[NodeMeasurement], stamp: float, view: ViewModel | None = None
    ) -> tuple[FrameLabels, list[RangeRecord], dict[str, float]]:
        """Identify, label and track a frame's measured balls, range them, and self-calibrate."""
        t0 = time.perf_counter()
        ident = self.identifier.identify(measurements, stamp, view=view)
        if not ident.ok and self.fallback is not None and measurements:
            ident = self.fallback(measurements, stamp, ident)
        t1 = time.perf_counter()
        sizes = None
        if self.tracker.config.size_gate and ident.ok and ident.target_indices:
            radii = [m.radius_px for m in measurements]
            sizes = implied_size(measurements, radii, self._fx, self.ranger.params.ball_radius)
        labels = label_frame(measurements, ident, self.tracker, stamp, self.distractors, sizes)
        self.ranger.set_velocities(target_velocities(labels, measurements))
        ranges = node_ranges(labels.nodes, self._anchor_ids)
        if labels.nodes:
            self.ranger.update_offset(*labelled_anchors(labels.nodes, self.anchors), stamp)
        return labels, ranges, {"identify": t1 - t0, "label": time.perf_counter() - t1}

    def step(
        self,
        detections: Sequence[tuple[float, float, float]] | np.ndarray,
        depth_m: np.ndarray,
        intr: CameraIntrinsics,
        stamp: float,
        view: ViewModel | None = None,
        *,
        denoised: bool = False,
    ) -> RangingResult:
        """One frame: :meth:`measure` then :meth:`label`; ``denoised``: also the full-frame denoised depth.

        A pose track more than FUTURE_TRACK_S ahead of the frame resets the step first (``reset``
        says so). Raises RangingError (a ValueError) for depth or detections that cannot be ranged.
        """
        t0 = time.perf_counter()
        why = ""
        track = self.identifier.predictor.stamp
        if track is not None and track > stamp + FUTURE_TRACK_S:
            why = f"pose track {track - stamp:.3f} s ahead of the frame: reset"
            self.reset()
        measured = self.measure(detections, depth_m, intr, stamp)
        t1 = time.perf_counter()
        depth = self._denoised(depth_m, intr) if denoised else None
        labels, ranges, timings = self.label(measured, stamp, view)
        timings["measure"] = t1 - t0
        return RangingResult(measured, labels, ranges, len(detections), depth, why, timings)

    def _denoised(self, depth_m: np.ndarray, intr: CameraIntrinsics) -> np.ndarray:
        """The full-frame chain's depth: the ranger's own in full_frame mode, else a chain kept here."""
        frame = self.ranger.last_frame
        if frame is None:
            fb = intr.fx * self.ranger.params.baseline
            if self._chain is None or self._chain.focal_baseline != fb:
                self._chain = DenoiseChain(fb, self.ranger.params.denoise)
            frame = self._chain.process(depth_m)
        return frame.depth_m
