"""One frame of the pipeline after ranging: label the balls, form ranges, solve the pose and targets.

These are the functions the ranging and pose-solver nodes call between their message
conversions, and what an offline (no DDS) run calls directly, so both compute the same thing.

- Ranging node: :func:`label_frame` turns an :class:`~minebl_ros.core.association.Identification`
  and a :class:`~minebl_ros.core.tracking.TargetTracker` into labelled nodes (anchors and confirmed
  targets), :func:`node_ranges` into Eq. 7 ranges.
- Pose-solver node: :func:`solve_pose` (6-DoF robot pose) and :func:`solve_targets`: each target
  by multilateration of its anchor ranges (the paper's route) and, given the labelled nodes, also
  through the camera pose, the two fused by their joint covariance (they share measurements).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from minebl_ros.core.anchors import AnchorMap
from minebl_ros.core.arrays import skew
from minebl_ros.core.errors import MineblError
from minebl_ros.core.identification import Identification, points_to_map
from minebl_ros.core.pose import PoseError, PoseEstimate, compose_base_pose, estimate_camera_pose
from minebl_ros.core.ranging import point_range
from minebl_ros.core.solver import locate, locate_batch, range_sensitivity
from minebl_ros.core.stats import chi2_isf
from minebl_ros.core.transforms import Transform
from minebl_ros.core.types import NodeMeasurement

if TYPE_CHECKING:  # the pose solver does not track, so it does not import the tracker (nor scipy.optimize)
    from minebl_ros.core.tracking import TargetTracker, TrackState

CAMERA_ID = "camera"
"""target_id of the ranges from the camera itself to the anchors."""

POSE_METHODS = ("rigid", "multilateration")

CONSISTENCY_P = 1e-4
"""A frame whose anchor residuals are this improbable under their covariances is refused: wrong labels."""


class LocalizerError(MineblError, ValueError):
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
    """base_link and camera in map, 6x6 covariance of base_link ([x y z rx ry rz], map axes).

    ``camera_covariance``: the 6x6 covariance of ``camera_in_map`` (same convention).
    """

    base_in_map: Transform
    camera_in_map: Transform
    covariance: np.ndarray
    num_anchors: int
    residual: float
    camera_covariance: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class TargetSolution:
    """A located target (map frame).

    ``source``: "fused" (both routes), "ranges" (multilateration only) or "pose" (through the
    camera pose only, when the ranges' fix was unusable or disagreed with it). The per-route
    estimates are kept in ``ranges_fix`` / ``pose_fix`` as (position, covariance) or None.
    ``covariance`` is the reported one: for "fused" and "pose" it accounts for the measurements
    the routes share; for "ranges" without nodes it is the multilateration's own.
    """

    id: str
    position: np.ndarray
    covariance: np.ndarray
    residual: float
    num_anchors: int
    source: str = "ranges"
    ranges_fix: tuple[np.ndarray, np.ndarray] | None = None
    pose_fix: tuple[np.ndarray, np.ndarray] | None = None
    consistency: float = float("nan")
    """Chi-square (3 dof) of the difference between the two routes, under its covariance."""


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
            raise ValueError(f"distractor_positions needs x, y, z per distractor, got {v.size} values")
        if not np.all(np.isfinite(v)):
            raise ValueError("distractor_positions contain NaN or inf")
        if not (np.isfinite(sigma) and sigma > 0):
            raise ValueError(f"distractor sigma must be finite and positive, got {sigma}")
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


def label_frame(
    measurements: Sequence[NodeMeasurement],
    identification: Identification,
    tracker: TargetTracker,
    stamp: float,
    distractors: DistractorMap | None = None,
) -> FrameLabels:
    """Anchor labels from the identification; balls that are not anchors tracked in the map frame.

    Target positions are mapped through the identification's camera pose, with its uncertainty
    added to each point's covariance, and tracked with the camera position as their viewpoint (the
    tracker's evidence of a static ball). A ball at a mapped distractor (``distractors``) is no
    target: it is neither tracked nor labelled. Only confirmed tracks become labelled nodes. When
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
        tracks = tracker.update(pos, stamp, cov, viewpoints=identification.camera_in_map.translation)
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


class _RigidFit(NamedTuple):
    """The rigid alignment of a frame's anchors (ids in node order) and the arrays it was fitted to."""

    ids: list[str]
    points: np.ndarray
    covs: np.ndarray
    estimate: PoseEstimate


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
    return _solve_pose(
        nodes, ranges, anchors, camera_in_base, method=method, pose_method=pose_method, min_anchors=min_anchors
    )[0]


def _solve_pose(
    nodes: Sequence[LabelledNode],
    ranges: Sequence[RangeRecord],
    anchors: AnchorMap,
    camera_in_base: Transform,
    *,
    method: str,
    pose_method: str,
    min_anchors: int,
) -> tuple[PoseSolution, _RigidFit]:
    """:func:`solve_pose`, and the rigid alignment it made (for :func:`solve_frame` to reuse)."""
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
    if dof > 0 and chi2 > chi2_isf(CONSISTENCY_P, dof):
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
    solution = PoseSolution(base_in_map, camera_in_map, cov_base, len(seen), residual, cov6)
    return solution, _RigidFit([n.id for n in seen], points, covs, rigid)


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
    ranges: Sequence[RangeRecord],
    anchors: AnchorMap,
    *,
    method: str = "wls",
    min_anchors: int = 4,
    nodes: Sequence[LabelledNode] | None = None,
    workspace: tuple[np.ndarray, np.ndarray] | None = None,
    _rigid: _RigidFit | None = None,
) -> list[TargetSolution]:
    """Each target located from its ranges to the anchors and, given ``nodes``, through the camera pose.

    Without ``nodes``: multilateration of the target's anchor ranges with ``locate(..., method)``
    (targets with fewer than ``min_anchors`` ranges skipped), as before. With ``nodes`` (the frame's
    labelled nodes, anchors and targets, as the pose solver receives them) and at least
    ``min_anchors`` anchors among them, each target is also mapped through the camera pose of a
    covariance-weighted rigid alignment of the anchors, and the two estimates are fused by their
    joint covariance: both are linearised in the measured points (the target's and the anchors',
    independent with their 3x3 covariances), which gives each route's covariance and the
    cross-covariance between them, then the best linear unbiased combination. A ranges' fix that
    disagrees with the pose route beyond chi-square (3 dof, p = CONSISTENCY_P) or leaves a direction
    unobserved is dropped and the pose route reported alone. (``_rigid``: :func:`solve_frame`'s
    alignment of the same anchors, used instead of fitting them again.)
    """
    per_target: dict[str, list[RangeRecord]] = {}
    for r in ranges:
        if r.target_id != CAMERA_ID and r.anchor_id in anchors.ids:
            per_target.setdefault(r.target_id, []).append(r)
    frame = _FrameGeometry.build(nodes, anchors, min_anchors, _rigid) if nodes is not None else None
    targets = {n.id: n.measurement for n in nodes or () if n.id not in anchors.ids and n.id != CAMERA_ID}
    out = []
    for tid in sorted(set(per_target) | (set(targets) if frame is not None else set())):
        rs = per_target.get(tid, [])
        fix = None
        if len(rs) >= min_anchors:
            pos = np.array([anchors.position(r.anchor_id) for r in rs])
            try:
                fix = locate(pos, [r.range for r in rs], [r.variance for r in rs], method=method, workspace=workspace)
            except ValueError:
                fix = None
        if frame is None or tid not in targets:
            if fix is not None:
                out.append(TargetSolution(tid, fix.position, fix.covariance, fix.residual, fix.num_anchors, "ranges"))
            continue
        out.append(frame.fuse(tid, targets[tid], fix, rs, anchors, method, workspace))
    return out


@dataclass(frozen=True, eq=False)
class _FrameGeometry:
    """The camera pose of one frame's anchors and its sensitivity to each anchor point."""

    points: np.ndarray  # (K, 3) anchor centres, camera frame
    covs: np.ndarray  # (K, 3, 3)
    ids: list[str]
    camera_in_map: Transform
    pose_cov: np.ndarray  # (6, 6)
    gains: np.ndarray  # (K, 6, 3): d pose / d point_k

    @classmethod
    def build(
        cls, nodes: Sequence[LabelledNode], anchors: AnchorMap, min_anchors: int, rigid: _RigidFit | None = None
    ) -> _FrameGeometry | None:
        """None with too few anchors or no alignment; ``rigid``: an alignment of the same anchors to reuse."""
        seen = [n for n in nodes if n.id in anchors.ids]
        if len(seen) < max(min_anchors, 3):
            return None
        if rigid is not None and rigid.ids == [n.id for n in seen]:
            p, C, est = rigid.points, rigid.covs, rigid.estimate
        else:
            p = np.array([n.measurement.position for n in seen])
            C = np.array([n.measurement.covariance for n in seen])
            a = np.array([anchors.position(n.id) for n in seen])
            try:
                est = estimate_camera_pose(p, a, C)
            except PoseError:
                return None
        R = est.transform.rotation
        q = p @ R.T
        J = np.zeros((len(p), 3, 6))
        J[:, :, :3] = np.eye(3)
        J[:, :, 3:] = -skew(q)
        W = np.linalg.inv(np.einsum("ij,njk,lk->nil", R, C, R))
        # Optimality sum_k J_k^T W_k r_k = 0 with r_k = R p_k + t - a_k: d pose = -Lambda^-1 J_k^T W_k R d p_k.
        gains = -np.einsum("ij,njk,nkl,lm->nim", est.covariance, J.transpose(0, 2, 1), W, R)
        return cls(p, C, [n.id for n in seen], est.transform, est.covariance, gains)

    def fuse(
        self,
        tid: str,
        target: NodeMeasurement,
        fix,
        rs: Sequence[RangeRecord],
        anchors: AnchorMap,
        method: str,
        workspace: tuple[np.ndarray, np.ndarray] | None,
    ) -> TargetSolution:
        R, t = self.camera_in_map.rotation, self.camera_in_map.translation
        k_of = {aid: k for k, aid in enumerate(self.ids)}
        K = len(self.ids)
        Cq = np.asarray(target.covariance, dtype=float)
        # Measurement vector z = [q, p_1 .. p_K] (camera frame), block-diagonal covariance.
        blocks = np.arange(K + 1)
        Sz = np.zeros((K + 1, 3, K + 1, 3))
        Sz[blocks, :, blocks, :] = np.concatenate([Cq[None], self.covs])
        Sz = Sz.reshape(3 * (K + 1), 3 * (K + 1))
        # Route B: x = R q + t, pose from the anchors.
        rq = R @ target.position
        Jq = np.hstack([np.eye(3), -skew(rq)])
        JB = np.empty((3, 3 * (K + 1)))
        JB[:, :3] = R
        JB[:, 3:] = np.matmul(Jq, self.gains).transpose(1, 0, 2).reshape(3, 3 * K)
        xB = rq + t
        PB = _sym(JB @ Sz @ JB.T)
        usable = [r for r in rs if r.anchor_id in k_of]
        if fix is None or getattr(fix, "rank", 3) < 3 or not getattr(fix, "in_workspace", True) or len(usable) < 3:
            return TargetSolution(tid, xB, PB, 0.0, K, "pose", None, (xB, PB))
        # Route A: multilateration; its sensitivity to each range by finite differences of the same
        # ``locate`` call, so the linearisation is that of the method actually used.
        xA = np.asarray(fix.position, dtype=float)
        L = _range_jacobian(fix, rs, usable, anchors, method, workspace)
        if L is None:
            return TargetSolution(tid, xB, PB, fix.residual, K, "pose", None, (xB, PB))
        ks = np.array([k_of[r.anchor_id] for r in usable])
        v = target.position - self.points[ks]
        v = v / np.sqrt(np.einsum("ij,ij->i", v, v))[:, None]
        outer = L.T[:, :, None] * v[:, None, :]  # (usable, 3, 3): d x_A / d q through each range
        JA = np.zeros((3, K + 1, 3))
        JA[:, 0] = outer.sum(axis=0)
        np.subtract.at(JA.transpose(1, 0, 2), ks + 1, outer)  # and through each anchor point
        JA = JA.reshape(3, 3 * (K + 1))
        PA = _sym(JA @ Sz @ JA.T)
        PAB = JA @ Sz @ JB.T
        D = _sym(PA + PB - PAB - PAB.T)
        d = xB - xA
        try:
            chi = float(d @ np.linalg.solve(D, d))
            gain = np.linalg.solve(D, (PA - PAB).T).T
        except np.linalg.LinAlgError:
            chi, gain = float("inf"), None
        if gain is None or chi > chi2_isf(CONSISTENCY_P, 3):
            return TargetSolution(tid, xB, PB, fix.residual, K, "pose", (xA, PA), (xB, PB), chi)
        x = xA + gain @ d
        P = _sym(PA - gain @ (PA - PAB.T))
        return TargetSolution(tid, x, P, fix.residual, fix.num_anchors, "fused", (xA, PA), (xB, PB), chi)


FD_STEP = 1e-5
"""Range step (m) of the finite differences through ``locate``: far below any range noise."""


def _range_jacobian(
    fix,
    rs: Sequence[RangeRecord],
    usable: Sequence[RangeRecord],
    anchors: AnchorMap,
    method: str,
    workspace: tuple[np.ndarray, np.ndarray] | None,
) -> np.ndarray | None:
    """d position / d range (3, len(usable)) of ``locate`` at the target's ranges ``rs``; None if unstable.

    Analytic for "robust" (:func:`~minebl_ros.core.solver.range_sensitivity`: exact at its optimum,
    which its stopping tolerance leaves too loose for finite differences), finite differences
    through the same ``locate`` call for the other methods.
    """
    pos = np.array([anchors.position(r.anchor_id) for r in rs])
    rho = np.array([r.range for r in rs])
    var = np.array([r.variance for r in rs])
    col = {id(r): i for i, r in enumerate(rs)}
    if fix.method == "robust":
        try:
            full = range_sensitivity(pos, rho, var, fix)
        except ValueError:
            return None
        if full is None or not np.all(np.isfinite(full)):
            return None
        return full[:, [col[id(r)] for r in usable]]
    # One row of ranges per usable range, that one stepped; re-solved with the anchors' geometry shared.
    bumped = np.tile(rho, (len(usable), 1))
    for j, r in enumerate(usable):
        bumped[j, col[id(r)]] += FD_STEP
    try:
        x1 = np.array([f.position for f in locate_batch(pos, bumped, var, method=method, workspace=workspace)])
    except ValueError:
        return None
    L = ((x1 - np.asarray(fix.position, dtype=float)) / FD_STEP).T
    if not np.all(np.isfinite(L)) or np.max(np.abs(L)) > 1e3:
        return None
    return L


def _sym(P: np.ndarray) -> np.ndarray:
    return 0.5 * (P + P.T)


def solve_frame(
    nodes: Sequence[LabelledNode],
    ranges: Sequence[RangeRecord],
    anchors: AnchorMap,
    camera_in_base: Transform,
    *,
    method: str = "robust",
    pose_method: str = "rigid",
    min_anchors: int = 4,
    fuse_targets: bool = True,
    workspace: tuple[np.ndarray, np.ndarray] | None = None,
    on_pose: Callable[[PoseSolution], None] | None = None,
) -> tuple[PoseSolution, list[TargetSolution]]:
    """The pose solver's work on one frame: the robot pose, then the targets (fused through it).

    The targets' pose route reuses the robot pose's rigid alignment when it is of the same anchors
    (always, for nodes and ranges from :func:`node_ranges`), so the anchors are fitted once.
    ``on_pose`` is called with the pose before the targets are solved (a node publishes it then,
    so the targets' work does not delay it).
    """
    pose, rigid = _solve_pose(
        nodes, ranges, anchors, camera_in_base, method=method, pose_method=pose_method, min_anchors=min_anchors
    )
    if on_pose is not None:
        on_pose(pose)
    targets = solve_targets(
        ranges,
        anchors,
        method=method,
        min_anchors=min_anchors,
        nodes=nodes if fuse_targets else None,
        workspace=workspace,
        _rigid=rigid,
    )
    return pose, targets
