"""One frame of the pipeline after ranging: label the balls, form ranges, solve the pose and targets.

These are the functions the ranging and pose-solver nodes call between their message
conversions, and what an offline (no DDS) run calls directly, so both compute the same thing.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy import stats

from minebl_ros.core.anchors import AnchorMap
from minebl_ros.core.association import TargetTracker, associate_anchors
from minebl_ros.core.pose import compose_base_pose, estimate_camera_pose
from minebl_ros.core.ranging import NodeMeasurement, point_range
from minebl_ros.core.solver import locate
from minebl_ros.core.transforms import Transform

CAMERA_ID = "camera"
"""target_id of the ranges from the camera itself to the anchors."""

POSE_METHODS = ("rigid", "multilateration")

CONSISTENCY_P = 1e-4
"""A frame whose anchor residuals are this improbable under their covariances is refused: wrong labels."""


class LocalizerError(ValueError):
    """A frame from which no pose can be computed; the message says why."""


class LabelledNode(NamedTuple):
    id: str
    measurement: NodeMeasurement


class RangeRecord(NamedTuple):
    anchor_id: str
    target_id: str
    range: float
    variance: float


@dataclass(frozen=True, eq=False)
class PoseSolution:
    """base_link and camera in map, 6x6 covariance of base_link ([x y z rx ry rz], map axes)."""

    base_in_map: Transform
    camera_in_map: Transform
    covariance: np.ndarray
    num_anchors: int
    residual: float


@dataclass(frozen=True, eq=False)
class TargetSolution:
    id: str
    position: np.ndarray
    covariance: np.ndarray
    residual: float
    num_anchors: int


def label_nodes(
    measurements: Sequence[NodeMeasurement],
    camera_in_map: Transform,
    anchors: AnchorMap,
    gate: float,
    tracker: TargetTracker,
    stamp: float,
) -> list[LabelledNode]:
    """Anchor id for balls near a predicted anchor, a tracked target id for the others."""
    if not measurements:
        return []
    points = np.array([m.position for m in measurements])
    labels = associate_anchors(points, camera_in_map, anchors, gate).anchor_ids
    free = [i for i, lab in enumerate(labels) if lab is None]
    if free:
        for i, tid in zip(free, tracker.update(camera_in_map.apply(points[free]), stamp), strict=True):
            labels[i] = tid
    return [LabelledNode(lab, m) for lab, m in zip(labels, measurements, strict=True)]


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


def solve_pose(
    nodes: Sequence[LabelledNode],
    ranges: Sequence[RangeRecord],
    anchors: AnchorMap,
    camera_in_base: Transform,
    *,
    method: str = "wls",
    pose_method: str = "rigid",
    min_anchors: int = 4,
) -> PoseSolution:
    """Robot pose from the anchors seen in this frame; raises LocalizerError saying why not.

    "rigid": camera pose from a covariance-weighted rigid alignment of the measured anchor centres
    onto the map (uses range and bearing of every anchor). "multilateration": camera position from
    ``locate`` on the camera-to-anchor ranges (Eq. 8-11 for method "ls"), orientation from the
    rigid alignment.
    """
    if pose_method not in POSE_METHODS:
        raise LocalizerError(f"pose_method '{pose_method}' is unknown (known: {', '.join(POSE_METHODS)})")
    cam = {r.anchor_id: r for r in ranges if r.target_id == CAMERA_ID}
    seen = [n for n in nodes if n.id in cam and n.id in anchors.ids]
    if len(seen) < min_anchors:
        raise LocalizerError(f"{len(seen)} anchors identified, {min_anchors} needed")
    amap = np.array([anchors.position(n.id) for n in seen])
    points = np.array([n.measurement.position for n in seen])
    covs = np.array([n.measurement.covariance for n in seen])
    rigid = estimate_camera_pose(points, amap, covs)
    chi2, dof = _alignment_chi2(rigid.transform, points, amap, covs)
    if dof > 0 and chi2 > stats.chi2.isf(CONSISTENCY_P, dof):
        raise LocalizerError(
            f"anchor labels inconsistent with the map: chi2 {chi2:.1f} over {dof} dof "
            f"(RMS residual {rigid.rms_residual:.3f} m)"
        )
    if pose_method == "rigid":
        camera_in_map, cov6, residual = rigid.transform, rigid.covariance, rigid.rms_residual
    else:
        fix = locate(amap, [cam[n.id].range for n in seen], [cam[n.id].variance for n in seen], method=method)
        camera_in_map = Transform(rigid.transform.rotation, fix.position)
        cov6 = np.zeros((6, 6))
        cov6[:3, :3] = fix.covariance
        cov6[3:, 3:] = rigid.covariance[3:, 3:]
        residual = fix.residual
    base_in_map, cov_base = compose_base_pose(camera_in_map, camera_in_base, cov6)
    return PoseSolution(base_in_map, camera_in_map, cov_base, len(seen), residual)


def _alignment_chi2(
    camera_in_map: Transform, points: np.ndarray, amap: np.ndarray, covs: np.ndarray
) -> tuple[float, int]:
    """Sum of squared Mahalanobis residuals of the aligned anchor centres and its degrees of freedom."""
    R = camera_in_map.rotation
    e = camera_in_map.apply(points) - amap
    c = np.einsum("ij,njk,lk->nil", R, covs, R)
    chi2 = float(np.einsum("ni,ni->", e, np.linalg.solve(c, e[..., None])[..., 0]))
    return chi2, 3 * len(points) - 6


def solve_targets(
    ranges: Sequence[RangeRecord], anchors: AnchorMap, *, method: str = "wls", min_anchors: int = 4
) -> list[TargetSolution]:
    """Each target located by multilateration of its ranges to the anchors (targets with too few skipped)."""
    per_target: dict[str, list[RangeRecord]] = {}
    for r in ranges:
        if r.target_id != CAMERA_ID and r.anchor_id in anchors.ids:
            per_target.setdefault(r.target_id, []).append(r)
    out = []
    for tid, rs in sorted(per_target.items()):
        if len(rs) < min_anchors:
            continue
        pos = np.array([anchors.position(r.anchor_id) for r in rs])
        fix = locate(pos, [r.range for r in rs], [r.variance for r in rs], method=method)
        out.append(TargetSolution(tid, fix.position, fix.covariance, fix.residual, fix.num_anchors))
    return out
