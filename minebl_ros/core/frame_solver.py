"""Solve one frame of labelled ranges: the robot pose and the targets, the pose solver's work.

:func:`solve_frame` is what the pose-solver node (and the offline pipeline) calls per frame: the
robot pose (:func:`solve_pose`, 6-DoF) and then each target (:func:`solve_targets`), by
multilateration of its anchor ranges (the paper's route) and, given the labelled nodes, also
through the camera pose, the two fused by their joint covariance (they share measurements).
A frame without a pose (too few anchors identified, labels the map refutes) raises
:class:`NoPose`, an expected outcome (:class:`~minebl_ros.core.errors.NoResult`), not an error.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from minebl_ros.core.anchors import AnchorMap
from minebl_ros.core.arrays import skew
from minebl_ros.core.errors import MineblError, NoResult
from minebl_ros.core.labelling import CAMERA_ID, LabelledNode, RangeRecord
from minebl_ros.core.pose import PoseError, PoseEstimate, compose_base_pose, estimate_camera_pose
from minebl_ros.core.solver import DEFAULT_METHOD, LocateResult, locate, locate_batch, range_sensitivity
from minebl_ros.core.stats import chi2_isf
from minebl_ros.core.transforms import Transform
from minebl_ros.core.types import NodeMeasurement

POSE_METHODS = ("rigid", "multilateration")

CONSISTENCY_P = 1e-4
"""A frame whose anchor residuals are this improbable under their covariances is refused: wrong labels."""


class FrameSolverError(MineblError, ValueError):
    """A request the frame solver cannot serve (an unknown pose method); the message says why."""


class NoPose(NoResult):
    """No pose this frame, for a reason of normal operation: ``reason`` "too_few_anchors" or
    "inconsistent_labels"; ``anchors_seen`` the map anchors among the frame's labelled nodes."""

    def __init__(self, message: str, reason: str, anchors_seen: int) -> None:
        super().__init__(message, reason)
        self.anchors_seen = anchors_seen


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
    method: str = DEFAULT_METHOD,
    pose_method: str = "rigid",
    min_anchors: int = 4,
) -> PoseSolution:
    """Robot pose from the anchors seen in this frame; raises NoPose saying why not.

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
        raise FrameSolverError(f"pose_method '{pose_method}' is unknown (known: {', '.join(POSE_METHODS)})")
    cam = {r.anchor_id: r for r in ranges if r.target_id == CAMERA_ID}
    identified = sum(1 for n in nodes if n.id in anchors.ids)
    seen = [n for n in nodes if n.id in cam and n.id in anchors.ids]
    if len(seen) < min_anchors:
        raise NoPose(f"{len(seen)} anchors identified, {min_anchors} needed", "too_few_anchors", identified)
    amap = np.array([anchors.position(n.id) for n in seen])
    points = np.array([n.measurement.position for n in seen])
    covs = np.array([n.measurement.covariance for n in seen])
    rigid = estimate_camera_pose(points, amap, covs)
    chi2, dof = _alignment_chi2(rigid.transform, points, amap, covs)
    if dof > 0 and chi2 > chi2_isf(CONSISTENCY_P, dof):
        raise NoPose(
            f"anchor labels inconsistent with the map: chi2 {chi2:.1f} over {dof} dof "
            f"(RMS residual {rigid.rms_residual:.3f} m)",
            "inconsistent_labels",
            identified,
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
    method: str = DEFAULT_METHOD,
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
        fix: LocateResult | None,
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
        if fix is None or fix.rank < 3 or not fix.in_workspace or len(usable) < 3:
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
    fix: LocateResult,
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
    method: str = DEFAULT_METHOD,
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
    so the targets' work does not delay it). Raises :class:`NoPose` when the frame gives no pose;
    any ValueError (a MineblError) is a real failure of the inputs.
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
