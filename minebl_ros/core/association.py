"""Which measured ball is which anchor: identification without IDs, from a predicted pose or from geometry alone.

The balls carry no IDs. :class:`AnchorIdentifier` is the one entry point (run by the ranging node):

- **Tracked**: with a recent camera pose, a constant-velocity :class:`MotionPredictor` predicts the
  pose at the frame's stamp with a 6x6 covariance that grows with the pose's age. Each measured
  point is mapped into the map and compared with every anchor by the Mahalanobis distance under
  the point's covariance plus the pose uncertainty; assignment is gated minimum-cost matching
  (``linear_sum_assignment``) with a chi-square gate. The assignment is then verified: a
  covariance-weighted rigid alignment of the assigned points must have residuals consistent with
  their covariances (chi-square test) and a pose consistent with the prediction. When a point's
  gate holds more than one anchor (or an anchor's more than one point) the prediction cannot
  decide alone and the global search runs with the prediction as its prior.
- **Global** (start-up, after loss, or failed verification): hypotheses from triples of measured
  points whose three side lengths match an anchor triple within their uncertainty (the map's
  pairwise distances are indexed in a sorted array), each aligned rigidly, all anchors predicted
  and inliers counted with the chi-square gate (RANSAC); the best hypotheses are refined by
  re-association and Gauss-Newton alignment. The best has the most inliers, then the smallest
  chi-square (plus the prior's Mahalanobis term when a prior is given). When another assignment
  of as many anchors is not less likely by the factor ``ambiguity_ratio``, the frame is
  **ambiguous**: no labels are returned, with the reason.

Balls matching no anchor are targets (or clutter); :mod:`minebl_ros.core.tracking` gives them ids.
All gates are chi-square quantiles of the measurement covariances, not distances in metres.

Pose covariances follow :mod:`minebl_ros.core.pose`: 6x6 over [x, y, z, rx, ry, rz], a left
perturbation about the fixed map axes.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from minebl_ros.core.anchors import AnchorMap
from minebl_ros.core.global_search import MapIndex, identify_global
from minebl_ros.core.identification import (
    TRACKED,
    Identification,
    IdentifierConfig,
    ViewModel,
    _associate,
    _failure,
    _gated_d2,
    _measurement_arrays,
    _refine,
    _result,
    points_to_map,
)
from minebl_ros.core.motion import MotionPredictor, camera_prior_from_base
from minebl_ros.core.transforms import Transform
from minebl_ros.core.types import NodeMeasurement, PosePrior


def identify_tracked(
    measurements: Sequence[NodeMeasurement],
    anchors: AnchorMap,
    prediction: PosePrior,
    config: IdentifierConfig | None = None,
    index: MapIndex | None = None,
) -> tuple[Identification, bool]:
    """Labels from a predicted camera pose; (identification, decisive).

    ``decisive`` is False when some gate holds more than one candidate, so that another
    assignment might fit the prediction as well: the caller should then run the global search
    with the prediction as prior (:class:`AnchorIdentifier` does). ``index`` (the map's k-d tree)
    limits the work to the anchors near the prediction.
    """
    config = IdentifierConfig() if config is None else config
    p, C = _measurement_arrays(measurements, config.anchor_sigma)
    A = anchors.positions
    n = len(p)
    if n < config.min_anchors:
        return _failure(n, TRACKED, f"{n} balls measured, {config.min_anchors} anchors needed"), True
    m, S = points_to_map(p, C, prediction.camera_in_map, prediction.covariance)
    tree = index.tree if index is not None and index.anchors is anchors else None
    d2, cols = _gated_d2(m, S, A, config.gate, tree)
    inside = d2 <= config.gate
    decisive = not (np.any(inside.sum(axis=1) > 1) or np.any(inside.sum(axis=0) > 1))
    labels = _associate(d2, config.gate)
    if cols is not None:
        labels = np.where(labels >= 0, cols[np.maximum(labels, 0)], -1)
    if np.count_nonzero(labels >= 0) < config.min_anchors:
        k = int(np.count_nonzero(labels >= 0))
        return _failure(n, TRACKED, f"{k} measured balls within the gates of predicted anchors"), decisive
    hyp, why = _refine(p, C, A, labels, config, prediction, tree)
    if hyp is None:
        return _failure(n, TRACKED, why), decisive
    return _result(hyp, anchors.ids, TRACKED, float("inf"), 1, ""), decisive


# ----------------------------------------------------------------------------------------------
# Entry point for the ranging node


class AnchorIdentifier:
    """Identifies the anchors among a frame's measured balls, tracking the camera pose between frames.

    Construct with the anchor map, the camera-in-base extrinsic, a config and optionally the
    robot's initial base pose (a start-up prior with the config's initial sigmas). Per frame call
    :meth:`identify`; feed robot poses from /minebl/pose to :meth:`update_pose` (with
    ``self_update`` the identifier also takes in its own verified alignments, so poses of the same
    frame arriving later are ignored). Time going back (a bag looping) resets it to start-up.
    """

    def __init__(
        self,
        anchors: AnchorMap,
        camera_in_base: Transform,
        config: IdentifierConfig | None = None,
        initial_pose: Transform | None = None,
        predictor: MotionPredictor | None = None,
    ) -> None:
        config = IdentifierConfig() if config is None else config
        self.camera_in_base = camera_in_base
        self.initial_pose = initial_pose
        self.config = config
        # The prediction the gates use: the constant-velocity model, or the estimator's
        # (core.estimator.EstimatorPrediction: odometry, gyro and every anchor) when given.
        self.predictor = predictor if predictor is not None else MotionPredictor()
        self.set_config(config)
        self.set_anchors(anchors)
        self._last_stamp: float | None = None
        self._localized = False

    def set_anchors(self, anchors: AnchorMap) -> None:
        """A new anchor map, used from the next frame (the pose track is kept)."""
        self.anchors = anchors
        self.index = MapIndex(anchors, self.config.max_pair_distance)

    def set_config(self, config: IdentifierConfig) -> None:
        self.config = config
        pr = self.predictor
        if type(pr) is not MotionPredictor:
            return  # another prediction (the estimator's) has its own motion model
        pr.accel_sigma, pr.angular_accel_sigma = config.accel_sigma, config.angular_accel_sigma
        pr.speed_sigma, pr.rate_sigma, pr.max_age = config.speed_sigma, config.rate_sigma, config.max_pose_age

    def reset(self) -> None:
        """Forget the pose track: the next frame is identified as at start-up."""
        self.predictor.reset()
        self._last_stamp = None
        self._localized = False

    def update_pose(self, base_in_map: Transform, covariance: np.ndarray | None, stamp: float) -> bool:
        """Take in a base_link pose (with its 6x6 covariance, or None for the start-up sigmas); False if stale."""
        if covariance is None:
            covariance = self._initial_covariance()
        prior = camera_prior_from_base(base_in_map, covariance, self.camera_in_base)
        ok = self.predictor.update(prior.camera_in_map, prior.covariance, stamp)
        self._localized |= ok
        return ok

    def _initial_covariance(self) -> np.ndarray:
        cfg = self.config
        ps = cfg.initial_position_sigma if cfg.initial_position_sigma is not None else 1.0
        rs = cfg.initial_rotation_sigma if cfg.initial_rotation_sigma is not None else 0.35
        return np.diag([ps**2] * 3 + [rs**2] * 3)

    def startup_prior(self) -> PosePrior | None:
        """The prior used before the first fix: the initial pose with the configured sigmas, if both are set."""
        cfg = self.config
        if self.initial_pose is None or cfg.initial_position_sigma is None or cfg.initial_rotation_sigma is None:
            return None
        return camera_prior_from_base(self.initial_pose, self._initial_covariance(), self.camera_in_base)

    def predict(self, stamp: float) -> PosePrior | None:
        return self.predictor.predict(stamp)

    def identify(
        self,
        measurements: Sequence[NodeMeasurement],
        stamp: float,
        prior: PosePrior | None = None,
        view: ViewModel | None = None,
    ) -> Identification:
        """Label one frame's measurements (camera optical frame) taken at ``stamp`` (s).

        Tracked from the predicted pose when there is one; otherwise (or when that fails or cannot
        decide) the global search, with as prior the prediction, else ``prior`` if given, else the
        start-up prior until the first fix. ``view`` (the camera's intrinsics and depth range) lets
        the global search count anchors a hypothesis expects in view but nobody measured.
        """
        t0 = time.perf_counter()
        notes = []
        if self._last_stamp is not None and stamp < self._last_stamp - 1e-6:
            self.reset()
            notes.append("time went back: pose track reset")
        self._last_stamp = stamp
        cfg = self.config
        pred = self.predictor.predict(stamp)
        result: Identification | None = None
        if pred is not None:
            tracked, decisive = identify_tracked(measurements, self.anchors, pred, cfg, self.index)
            if tracked.ok and decisive:
                result = tracked
            else:
                notes.append(
                    f"tracked (pose age {pred.age:.2f} s): "
                    + (tracked.reason if not tracked.ok else "more than one anchor within a gate")
                )
        elif self.predictor.stamp is not None:
            notes.append("pose too old for prediction")
        if result is None:
            gprior = pred if pred is not None else prior
            if gprior is None and not self._localized:
                gprior = self.startup_prior()
            result = identify_global(measurements, self.anchors, cfg, gprior, self.index, view)
        if result.ok and cfg.self_update:
            self.predictor.update(result.camera_in_map, result.covariance, stamp)
            self._localized = True
        note = "; ".join(n for n in [*notes, result.notes] if n)
        return replace(result, notes=note, seconds=time.perf_counter() - t0)
