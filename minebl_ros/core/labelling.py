"""Label one frame's balls and form its ranges: the ranging node's half of the per-frame work.

:func:`label_frame` turns an :class:`~minebl_ros.core.association.Identification` and a
:class:`~minebl_ros.core.tracking.TargetTracker` into labelled nodes (anchors and confirmed
targets), :func:`node_ranges` into the paper's Eq. 7 ranges (camera and targets to each anchor);
:class:`LabelledNode` and :class:`RangeRecord` are what the ranging node publishes and the pose
solver (:mod:`minebl_ros.core.frame_solver`) consumes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from minebl_ros.core.anchors import AnchorMap
from minebl_ros.core.errors import MineblError
from minebl_ros.core.identification import Identification, points_to_map
from minebl_ros.core.ranging import point_range
from minebl_ros.core.stats import chi2_isf
from minebl_ros.core.types import NodeMeasurement

if TYPE_CHECKING:  # the pose solver does not track, so it does not import the tracker (nor scipy.optimize)
    from minebl_ros.core.tracking import TargetTracker, TrackState

CAMERA_ID = "camera"
"""target_id of the ranges from the camera itself to the anchors."""


class LabellingError(MineblError, ValueError):
    """A labelling input that cannot be used (a malformed distractor map); the message says why."""


class LabelledNode(NamedTuple):
    """A ball's measurement in the camera frame under its label (an anchor id or a target track id)."""

    id: str
    measurement: NodeMeasurement


class RangeRecord(NamedTuple):
    """An Eq. 7 range (m) and its variance (m^2) from a target (or CAMERA_ID) to an anchor."""

    anchor_id: str
    target_id: str
    range: float
    variance: float


class FrameLabels(NamedTuple):
    """What the ranging node publishes for one frame, and the tracks behind it.

    ``nodes``: anchors and *confirmed* targets (empty when the identification failed);
    ``tracks``: one TrackState per target measurement, confirmed or tentative, with
    ``target_indices`` the measurement index of each.
    """

    nodes: list[LabelledNode]
    identification: Identification
    tracks: list[TrackState]
    target_indices: list[int]


@dataclass(frozen=True, eq=False)
class DistractorMap:
    """Static bright things that are not balls (lamps), where the ranging places them (map frame, (N, 3)).

    A measured ball matches one when their difference is within the chi-square gate (3 dof,
    ``gate_probability``) of the measurement's covariance plus ``sigma`` squared per axis (how far
    a distractor's measured centre slides with the viewpoint).
    """

    positions: np.ndarray
    sigma: float = 0.05
    gate_probability: float = 0.9999

    @classmethod
    def from_flat(cls, flat: Sequence[float], sigma: float = 0.05) -> DistractorMap:
        v = np.asarray(flat, dtype=float).reshape(-1)
        if v.size % 3:
            raise LabellingError(f"distractor_positions needs x, y, z per distractor, got {v.size} values")
        if not np.all(np.isfinite(v)):
            raise LabellingError("distractor_positions contain NaN or inf")
        if not (np.isfinite(sigma) and sigma > 0):
            raise LabellingError(f"distractor sigma must be finite and positive, got {sigma}")
        return cls(v.reshape(-1, 3), float(sigma))

    def matches(self, positions: np.ndarray, covariances: np.ndarray) -> np.ndarray:
        """Which points (M, 3) with covariances (M, 3, 3) lie at a distractor (M,) bool."""
        p = np.asarray(positions, dtype=float).reshape(-1, 3)
        if not len(self.positions) or not len(p):
            return np.zeros(len(p), bool)
        S = np.asarray(covariances, dtype=float).reshape(-1, 3, 3) + self.sigma**2 * np.eye(3)
        e = p[:, None, :] - self.positions[None, :, :]
        d2 = np.einsum("nmi,nij,nmj->nm", e, np.linalg.inv(S), e)
        return np.any(d2 <= chi2_isf(1.0 - self.gate_probability, 3), axis=1)


def target_velocities(
    labels: FrameLabels, measurements: Sequence[NodeMeasurement]
) -> list[tuple[NodeMeasurement, np.ndarray]]:
    """Each tracked target measurement with its track's velocity in the camera frame (m/s), for
    :meth:`~minebl_ros.core.ranging.NodeRanger.set_velocities`; empty without an identified pose."""
    cam = labels.identification.camera_in_map
    if not labels.identification.ok or cam is None:
        return []
    Rt = cam.rotation.T
    pairs = zip(labels.tracks, labels.target_indices, strict=True)
    return [(measurements[i], Rt @ t.velocity) for t, i in pairs if t.confirmed]


class SizeModel(NamedTuple):
    """A detector's implied-size error (log of implied over true radius): the centre of a ball's mean,
    its spread from ball to ball, and the frame-to-frame spread about a ball's own mean."""

    log_bias: float
    log_sigma: float
    frame_sigma: float


SIZE_MODELS: dict[str, SizeModel] = {
    # benchmarks/survey.py's tuning drives (drive 2 of tunnel and clutter), true balls within 11 m:
    # classical, the track means of 5 hits span 0.07 to 0.74 (0.5 to 99.5 %), single frames 0.21 sd,
    # 20-hit means 0.19 sd; onnx's radius is 0.14 smaller (8 % over the sphere's image, classical 25 %).
    "classical": SizeModel(0.40, 0.17, 0.11),
    "onnx": SizeModel(0.26, 0.17, 0.11),
}
"""Measured implied-size model per detector name (TrackerConfig.size_log_bias, size_log_sigma, size_frame_sigma)."""


def implied_size(
    measurements: Sequence[NodeMeasurement], radii_px: Sequence[float], fx: float, ball_radius: float
) -> np.ndarray:
    """Log of each ball's implied over true radius (M,): image radius (px) times range over fx, NaN when unknown.

    The image of a sphere off the optical axis stretches by 1/cos^2 radially and 1/cos tangentially;
    the detector's radius is taken as their geometric mean, so the range is scaled by cos^1.5 of the
    angle between the centre's ray and the axis (a pinhole model, no distortion).
    """
    out = np.full(len(measurements), np.nan)
    for k, (m, r) in enumerate(zip(measurements, radii_px, strict=True)):
        d = float(np.linalg.norm(m.position))
        if math.isfinite(r) and r > 0 and d > 0 and m.position[2] > 0:
            out[k] = math.log(r * d * (float(m.position[2]) / d) ** 1.5 / (fx * ball_radius))
    return out


def label_frame(
    measurements: Sequence[NodeMeasurement],
    identification: Identification,
    tracker: TargetTracker,
    stamp: float,
    distractors: DistractorMap | None = None,
    sizes: np.ndarray | None = None,
) -> FrameLabels:
    """Anchor labels from the identification; balls that are not anchors tracked in the map frame.

    Target positions are mapped through the identification's camera pose, with its uncertainty
    added to each point's covariance, and tracked with the camera position as their viewpoint (the
    tracker's evidence of a static ball). A ball at a mapped distractor (``distractors``) is no
    target: it is neither tracked nor labelled. ``sizes`` (:func:`implied_size`, one per
    measurement) go to the tracker's size test of the targets (never of anchors). Only confirmed
    tracks become labelled nodes. When
    the identification failed (or was ambiguous) nothing is labelled and the tracker is not updated.
    """
    if not identification.ok or not measurements:
        return FrameLabels([], identification, [], [])
    nodes = [
        LabelledNode(lab, m) for lab, m in zip(identification.labels, measurements, strict=True) if lab is not None
    ]
    free = identification.target_indices
    tracks: list[TrackState] = []
    if free:
        pts = np.array([measurements[i].position for i in free])
        covs = np.array([measurements[i].covariance for i in free])
        pos, cov = points_to_map(pts, covs, identification.camera_in_map, identification.covariance)
        if distractors is not None and len(distractors.positions):
            keep = ~distractors.matches(pos, cov)
            free, pos, cov = [i for i, k in zip(free, keep, strict=True) if k], pos[keep], cov[keep]
        sz = None if sizes is None else np.asarray(sizes, dtype=float)[free]
        tracks = tracker.update(pos, stamp, cov, viewpoints=identification.camera_in_map.translation, sizes=sz)
        nodes += [LabelledNode(t.id, measurements[i]) for i, t in zip(free, tracks, strict=True) if t.confirmed]
    return FrameLabels(nodes, identification, tracks, free)


def labelled_anchors(nodes: Sequence[LabelledNode], anchors: AnchorMap) -> tuple[list[NodeMeasurement], np.ndarray]:
    """The anchors among labelled nodes: their measurements and map positions (N, 3), for self-calibration."""
    ids = set(anchors.ids)
    sel = [n for n in nodes if n.id in ids]
    pos = np.array([anchors.position(n.id) for n in sel], dtype=float).reshape(-1, 3)
    return [n.measurement for n in sel], pos


def node_ranges(nodes: Sequence[LabelledNode], anchor_ids: set[str]) -> list[RangeRecord]:
    """Eq. 7 ranges from the camera and from each target to each anchor, with variances."""
    anchors = [n for n in nodes if n.id in anchor_ids]
    targets = [n for n in nodes if n.id not in anchor_ids]
    out = []
    for a in anchors:
        r = point_range(a.measurement.position, a.measurement.covariance)
        out.append(RangeRecord(a.id, CAMERA_ID, r.range, r.variance))
    for t in targets:
        for a in anchors:
            m, q = a.measurement, t.measurement
            r = point_range(m.position, m.covariance, q.position, q.covariance)
            out.append(RangeRecord(a.id, t.id, r.range, r.variance))
    return out
