"""Identification's configuration, result and the hypothesis refinement both paths share.

:class:`IdentifierConfig` and :class:`Identification` (what :class:`~minebl_ros.core.association.AnchorIdentifier`
takes and returns), :class:`ViewModel` (anchors a hypothesis expects in view), mapping of measured
points into the map, and the alignment, re-association and chi-square verification a hypothesis
(tracked or global) goes through before it is accepted. All gates are chi-square quantiles of the
measurement covariances, not distances in metres.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from minebl_ros.core.arrays import skew
from minebl_ros.core.camera_model import CameraIntrinsics, project
from minebl_ros.core.errors import MineblError
from minebl_ros.core.motion import prior_distance
from minebl_ros.core.pose import PoseError, estimate_camera_pose
from minebl_ros.core.stats import chi2_isf, chi2_ppf
from minebl_ros.core.transforms import Transform
from minebl_ros.core.types import NodeMeasurement, PosePrior

TRACKED, GLOBAL, NONE = "tracked", "global", "none"

_BIG = 1e12
_DENSE_MAX = 400
"""Largest map for which the pose-free support check keeps a bit set per (measured pair, anchor)."""


class AssociationError(MineblError, ValueError):
    """Inputs to anchor association that do not fit together."""


# ----------------------------------------------------------------------------------------------
# Configuration and results


@dataclass(frozen=True)
class IdentifierConfig:
    """Parameters of :class:`AnchorIdentifier` (the ranging node's parameters of the same names).

    Probabilities set chi-square gates from the measurement covariances:

    - ``gate_probability``: a measured anchor falls inside its gate with this probability
      (chi-square, 3 dof, of point covariance plus pose uncertainty).
    - ``pair_probability``: a measured distance between two anchors lies within this two-sided
      probability of the map's distance (1 dof); used to form triples in the global search.
    - ``consistency_p``: an alignment whose residual chi-square (3n - 6 dof) is less probable than
      this is rejected (mislabelled), the worst point dropped and the rest tried again.
    - ``prior_probability``: a hypothesis whose pose lies outside this probability region of the
      prior (chi-square, 6 dof) is discarded.
    - ``ambiguity_ratio``: the best assignment must be at least this many times more likely than
      any different assignment of as many anchors (likelihood ratio, exp of half the chi-square
      difference); otherwise the frame is ambiguous.

    Motion model of the prediction (constant velocity, white-noise acceleration):
    ``accel_sigma`` (m/s^2 per sqrt(s): velocity random walk), ``angular_accel_sigma`` (rad/s^2 per
    sqrt(s)), ``speed_sigma`` (m/s) and ``rate_sigma`` (rad/s) for the velocity before two poses
    are known; a pose older than ``max_pose_age`` s is not used at all.

    ``initial_position_sigma`` / ``initial_rotation_sigma``: uncertainty of the initial pose given
    to the identifier, used as a prior for global identification until the first fix (None: no
    start-up prior). ``workspace``: (lo, hi) box the camera lies in (map frame), with
    ``workspace_margin`` m slack; hypotheses outside it are discarded. ``anchor_sigma``: survey
    uncertainty of the anchor positions (m, isotropic), added to every point covariance.

    ``global_min_anchors``: anchors the global search needs when no pose prior narrows it (start-up
    without an initial pose, re-acquisition after ``max_pose_age``). Four points leave only 6 dof
    of residual, and a map of regularly spaced anchors lit by regularly spaced lamps has four-point
    coincidences far from the truth (BENCHMARKS.md, Notes); five leave 9.
    """

    gate_probability: float = 0.9999
    pair_probability: float = 0.99999
    consistency_p: float = 1e-4
    prior_probability: float = 0.9999
    ambiguity_ratio: float = 1000.0
    min_anchors: int = 4
    global_min_anchors: int = 5
    anchor_sigma: float = 0.0
    accel_sigma: float = 0.5
    angular_accel_sigma: float = 0.2
    speed_sigma: float = 1.0
    rate_sigma: float = 0.5
    max_pose_age: float = 2.0
    initial_position_sigma: float | None = 1.0
    initial_rotation_sigma: float | None = 0.35
    workspace: tuple[np.ndarray, np.ndarray] | None = None
    workspace_margin: float = 0.5
    self_update: bool = True
    max_triple_points: int = 20
    max_refined: int = 16
    min_triangle_height: float = 0.15
    max_pair_distance: float | None = None
    """Anchor pairs farther apart than this (m) are never looked up (no two balls in one view are):
    the map index then holds O(N) pairs, not N^2/2 (a 10,000-anchor mine). None: every pair."""

    def __post_init__(self) -> None:
        for name in ("gate_probability", "pair_probability", "prior_probability"):
            v = getattr(self, name)
            if not 0.0 < v < 1.0:
                raise AssociationError(f"{name} must lie in (0, 1), got {v}")
        if not 0.0 < self.consistency_p < 1.0:
            raise AssociationError(f"consistency_p must lie in (0, 1), got {self.consistency_p}")
        if not self.ambiguity_ratio >= 1.0:
            raise AssociationError(f"ambiguity_ratio must be >= 1, got {self.ambiguity_ratio}")
        for name in ("min_anchors", "global_min_anchors"):
            if getattr(self, name) < 3:
                raise AssociationError(f"{name} must be at least 3, got {getattr(self, name)}")
        for name in ("anchor_sigma", "accel_sigma", "angular_accel_sigma", "speed_sigma", "rate_sigma"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise AssociationError(f"{name} must be finite and >= 0, got {v}")
        if not self.max_pose_age > 0.0:
            raise AssociationError(f"max_pose_age must be positive, got {self.max_pose_age}")
        if self.max_pair_distance is not None and not (
            math.isfinite(self.max_pair_distance) and self.max_pair_distance > 0.0
        ):
            raise AssociationError(f"max_pair_distance must be finite and positive, got {self.max_pair_distance}")
        if self.workspace is not None:
            lo, hi = (np.asarray(b, dtype=float).reshape(3) for b in self.workspace)
            if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo <= hi)):
                raise AssociationError(f"workspace must be (lo, hi) with lo <= hi, got {lo.tolist()}, {hi.tolist()}")
            object.__setattr__(self, "workspace", (lo, hi))

    @property
    def gate(self) -> float:
        """Chi-square gate (3 dof) on a point's squared Mahalanobis distance to its anchor."""
        return chi2_ppf(self.gate_probability, 3)


@dataclass(frozen=True)
class ViewModel:
    """Where the camera sees balls, for scoring anchors a hypothesis expects but nobody measured.

    An anchor whose whole ball image lies inside the frame at ``min_depth`` to ``max_depth`` is
    expected; each expected anchor left unmatched multiplies a hypothesis's likelihood by
    ``1 - detection_probability`` (occlusion by people and machines included, so keep it modest).
    This breaks near-symmetries of real maps: a wrong placement usually expects anchors that are not there.
    """

    intrinsics: CameraIntrinsics
    min_depth: float = 0.4
    max_depth: float = 10.0
    detection_probability: float = 0.5
    ball_radius: float = 0.035

    def __post_init__(self) -> None:
        if not 0.0 <= self.detection_probability < 1.0:
            raise AssociationError(f"detection_probability must lie in [0, 1), got {self.detection_probability}")
        if not 0.0 <= self.min_depth < self.max_depth:
            raise AssociationError(f"need 0 <= min_depth < max_depth, got {self.min_depth}, {self.max_depth}")

    @property
    def miss_cost(self) -> float:
        """-2 log(1 - P_D): chi-square units added per expected but unmatched anchor."""
        return -2.0 * math.log1p(-self.detection_probability)

    def expected(self, camera_in_map: Transform, anchors: np.ndarray) -> np.ndarray:
        """Mask (M,) of anchors whose ball the camera at ``camera_in_map`` should see in full."""
        pc = camera_in_map.inverse().apply(anchors)
        z = pc[:, 2]
        ok = (z >= self.min_depth) & (z <= self.max_depth)
        out = np.zeros(len(anchors), bool)
        if not np.any(ok):
            return out
        uv = project(pc[ok], self.intrinsics)
        r = self.intrinsics.fx * self.ball_radius / z[ok] + 1.0
        w, h = self.intrinsics.width, self.intrinsics.height
        out[ok] = (uv[:, 0] >= r) & (uv[:, 0] <= w - 1 - r) & (uv[:, 1] >= r) & (uv[:, 1] <= h - 1 - r)
        return out


@dataclass(frozen=True, eq=False)
class Identification:
    """Outcome of identifying one frame's measured balls.

    ``labels``: one entry per measurement, the anchor id or None (a target, clutter, or an anchor
    measurement too far off to use). When ``ok`` is False (too few anchors, no consistent
    hypothesis, or ``ambiguous``) every label is None and nothing should be published as anchors
    or targets; ``reason`` says why. ``method``: "tracked", "global" or "none".
    ``camera_in_map`` / ``covariance`` (6x6, module convention): the verified alignment.
    ``chi2`` / ``dof``: its residual chi-square. ``margin``: chi-square (plus prior) difference to
    the best different assignment of as many anchors (inf if none). ``notes``: how it got there
    (e.g. why the tracked path fell back to the global search).
    """

    labels: list[str | None]
    method: str
    ambiguous: bool = False
    reason: str = ""
    camera_in_map: Transform | None = None
    covariance: np.ndarray | None = None
    chi2: float = float("nan")
    dof: int = 0
    margin: float = float("inf")
    num_hypotheses: int = 0
    notes: str = ""
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        return self.camera_in_map is not None

    @property
    def num_anchors(self) -> int:
        return sum(lab is not None for lab in self.labels)

    @property
    def anchor_indices(self) -> list[int]:
        return [i for i, lab in enumerate(self.labels) if lab is not None]

    @property
    def target_indices(self) -> list[int]:
        """Measurements that are not anchors (only meaningful when ``ok``)."""
        return [i for i, lab in enumerate(self.labels) if lab is None] if self.ok else []


# ----------------------------------------------------------------------------------------------
# Geometry helpers


def points_to_map(
    points_cam: np.ndarray,
    covariances_cam: np.ndarray,
    camera_in_map: Transform,
    pose_covariance: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Points (N, 3) and covariances (N, 3, 3) from the camera frame into the map.

    The map covariance is R C R^T plus J P J^T with J = [I, -[R p]_x] the Jacobian of R p + t
    in the pose convention of :mod:`minebl_ros.core.pose` (P the 6x6 pose covariance, optional).
    """
    p = np.asarray(points_cam, dtype=float).reshape(-1, 3)
    C = np.asarray(covariances_cam, dtype=float).reshape(-1, 3, 3)
    R = camera_in_map.rotation
    q = p @ R.T
    S = np.einsum("ij,njk,lk->nil", R, C, R)
    if pose_covariance is not None:
        J = np.concatenate([np.broadcast_to(np.eye(3), (len(p), 3, 3)), -skew(q)], axis=2)
        S = S + np.einsum("nij,jk,nlk->nil", J, np.asarray(pose_covariance, dtype=float), J)
    return q + camera_in_map.translation, S


def _mahalanobis(m: np.ndarray, S: np.ndarray, anchors: np.ndarray) -> np.ndarray:
    """Squared Mahalanobis distances (N, M) of mapped points (N, 3) with covariances S to anchors (M, 3)."""
    e = m[:, None, :] - anchors[None, :, :]
    Si = np.linalg.inv(S)
    return np.einsum("nmi,nij,nmj->nm", e, Si, e)


def _measurement_arrays(measurements: Sequence[NodeMeasurement], anchor_sigma: float) -> tuple[np.ndarray, np.ndarray]:
    if not measurements:
        return np.zeros((0, 3)), np.zeros((0, 3, 3))
    p = np.array([m.position for m in measurements], dtype=float).reshape(-1, 3)
    C = np.array([m.covariance for m in measurements], dtype=float).reshape(-1, 3, 3)
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(C))):
        raise AssociationError("measured points or covariances contain NaN or inf")
    C = 0.5 * (C + C.transpose(0, 2, 1))
    if anchor_sigma > 0.0:
        C = C + anchor_sigma**2 * np.eye(3)
    if np.any(np.linalg.eigvalsh(C)[:, 0] <= 0.0):
        raise AssociationError("a measured point covariance is not positive definite")
    return p, C


# ----------------------------------------------------------------------------------------------
# Hypotheses: refinement and verification shared by both paths


@dataclass(eq=False)
class _Hypothesis:
    labels: np.ndarray  # (N,) anchor index per measured point, -1 for none
    pose: Transform
    covariance: np.ndarray
    chi2: float
    dof: int
    prior_d2: float = 0.0
    missed: int = 0
    miss_cost: float = 0.0

    @property
    def n(self) -> int:
        return int(np.count_nonzero(self.labels >= 0))

    @property
    def score(self) -> float:
        """-2 log likelihood up to a constant shared by hypotheses with the same number of anchors."""
        return self.chi2 + self.prior_d2 + self.missed * self.miss_cost


def _fit(p: np.ndarray, C: np.ndarray, A: np.ndarray, labels: np.ndarray):
    idx = np.flatnonzero(labels >= 0)
    return estimate_camera_pose(p[idx], A[labels[idx]], C[idx])


def _point_chi2(p: np.ndarray, C: np.ndarray, A: np.ndarray, labels: np.ndarray, pose: Transform) -> np.ndarray:
    """Residual chi-square of each labelled point under its own covariance (zeros elsewhere)."""
    out = np.zeros(len(p))
    idx = np.flatnonzero(labels >= 0)
    m, S = points_to_map(p[idx], C[idx], pose)
    e = m - A[labels[idx]]
    out[idx] = np.einsum("ni,ni->n", e, np.linalg.solve(S, e[..., None])[..., 0])
    return out


def _associate(d2: np.ndarray, gate: float) -> np.ndarray:
    """Gated minimum-cost assignment of points (rows) to anchors (columns); -1 where unassigned."""
    labels = np.full(d2.shape[0], -1)
    ok = d2 <= gate
    rows_any = np.flatnonzero(ok.any(axis=1))
    if rows_any.size == 0:
        return labels
    sub = d2[rows_any]
    cols_any = np.flatnonzero(ok[rows_any].any(axis=0))
    sub = sub[:, cols_any]
    cost = np.where(sub <= gate, sub, _BIG)
    # Imported here: the pose solver imports this module for its geometry but never assigns, and
    # scipy.optimize costs it a tenth of a second to start (the ranging node has it from tracking).
    from scipy.optimize import linear_sum_assignment

    r, c = linear_sum_assignment(cost)
    keep = cost[r, c] <= gate
    labels[rows_any[r[keep]]] = cols_any[c[keep]]
    return labels


def _predictive(p: np.ndarray, C: np.ndarray, A: np.ndarray, labels: np.ndarray, est) -> tuple[np.ndarray, np.ndarray]:
    """Every point mapped by the pose fitted to the *other* labelled points, with that prediction's covariance.

    Unlabelled points use the fit as it is; labelled ones its leave-one-out update (one Gauss-Newton
    step from the full fit without the point, exact for the linearised problem), so a point that
    pulls the fit towards itself is judged without its own pull.
    """
    m, S = points_to_map(p, C, est.transform, est.covariance)
    idx = np.flatnonzero(labels >= 0)
    if len(idx) <= 3:
        return m, S
    R = est.transform.rotation
    q = p[idx] @ R.T
    J = np.concatenate([np.broadcast_to(np.eye(3), (len(idx), 3, 3)), -skew(q)], axis=2)
    Ci = np.einsum("ij,njk,lk->nil", R, C[idx], R)
    W = np.linalg.inv(Ci)
    JtW = np.einsum("nji,njk->nik", J, W)
    info = np.linalg.inv(est.covariance)
    info_loo = info[None] - np.einsum("nij,njk->nik", JtW, J)
    e = m[idx] - A[labels[idx]]
    delta = np.linalg.solve(info_loo, np.einsum("nij,nj->ni", JtW, e)[..., None])[..., 0]
    m[idx] = m[idx] + np.einsum("nij,nj->ni", J, delta)
    S[idx] = Ci + np.einsum("nij,njk,nlk->nil", J, np.linalg.inv(info_loo), J)
    return m, S


def _refine(
    p: np.ndarray,
    C: np.ndarray,
    A: np.ndarray,
    labels: np.ndarray,
    cfg: IdentifierConfig,
    prior: PosePrior | None,
    tree: cKDTree | None = None,
) -> tuple[_Hypothesis | None, str]:
    """Align, re-associate every point against the pose of the others, until the labels settle; then verify.

    Returns (hypothesis, "") or (None, reason).
    """
    gate = cfg.gate
    lab = labels.copy()
    seen = {lab.tobytes()}
    fits: dict[bytes, object] = {}

    def fit(lab: np.ndarray):
        # The same labels give the same alignment: the verification below usually refits the labels
        # the re-association settled on, which the pruning loop has just fitted.
        key = lab.tobytes()
        if key not in fits:
            fits[key] = _fit(p, C, A, lab)
        return fits[key]

    try:
        for _ in range(8):
            # Prune: drop the point least consistent with the others while one lies outside its gate
            # (a single wrong match pulls the fit far enough to push every other point out) ...
            while True:
                if np.count_nonzero(lab >= 0) < 3:
                    return None, "fewer than 3 points left to align"
                est = fit(lab)
                mp, Sp = _predictive(p, C, A, lab, est)
                idx = np.flatnonzero(lab >= 0)
                e = mp[idx] - A[lab[idx]]
                loo = np.einsum("ni,ni->n", e, np.linalg.solve(Sp[idx], e[..., None])[..., 0])
                if len(idx) <= 3 or loo.max() <= gate:
                    break
                lab[idx[int(np.argmax(loo))]] = -1
            # ... then re-associate every point against the pose of the others.
            new = _gated_associate(mp, Sp, A, gate, tree)
            if np.array_equal(new, lab) or new.tobytes() in seen:
                lab = new
                break
            seen.add(new.tobytes())
            lab = new
        # Verification: residuals consistent with their covariances (chi-square over 3n - 6 dof);
        # otherwise drop the point least consistent with the others and try again.
        while True:
            n = int(np.count_nonzero(lab >= 0))
            if n < cfg.min_anchors:
                return None, f"{n} anchors consistent with the map, {cfg.min_anchors} needed"
            est = fit(lab)
            dof = 3 * n - 6
            total = float(_point_chi2(p, C, A, lab, est.transform).sum())
            if total <= chi2_isf(cfg.consistency_p, dof):
                break
            mp, Sp = _predictive(p, C, A, lab, est)
            idx = np.flatnonzero(lab >= 0)
            e = mp[idx] - A[lab[idx]]
            loo = np.einsum("ni,ni->n", e, np.linalg.solve(Sp[idx], e[..., None])[..., 0])
            lab[idx[int(np.argmax(loo))]] = -1
    except PoseError as exc:
        return None, f"alignment failed: {exc}"
    hyp = _Hypothesis(lab, est.transform, est.covariance, total, dof)
    if cfg.workspace is not None:
        lo, hi = cfg.workspace
        c = est.transform.translation
        if np.any(c < lo - cfg.workspace_margin) or np.any(c > hi + cfg.workspace_margin):
            return None, f"camera at {np.round(c, 2).tolist()} outside the workspace"
    if prior is not None:
        hyp.prior_d2 = prior_distance(est.transform, est.covariance, prior)
        if hyp.prior_d2 > chi2_ppf(cfg.prior_probability, 6):
            return None, f"pose inconsistent with the prior (chi2 {hyp.prior_d2:.1f}, 6 dof)"
        # The prior is six more measurements of the pose: the fit must agree with both at once
        # (a lamp-and-anchor coincidence 4 m off a 1 m start-up prior passes each test alone).
        if total + hyp.prior_d2 > chi2_isf(cfg.consistency_p, dof + 6):
            return None, (
                f"alignment and prior jointly improbable (chi2 {total:.1f} + {hyp.prior_d2:.1f}, {dof + 6} dof)"
            )
    return hyp, ""


def _result(hyp: _Hypothesis, ids: Sequence[str], method: str, margin: float, nhyp: int, notes: str) -> Identification:
    labels = [ids[j] if j >= 0 else None for j in hyp.labels]
    return Identification(
        labels=labels,
        method=method,
        camera_in_map=hyp.pose,
        covariance=hyp.covariance,
        chi2=hyp.chi2,
        dof=hyp.dof,
        margin=margin,
        num_hypotheses=nhyp,
        notes=notes,
    )


def _failure(
    n: int, method: str, reason: str, ambiguous: bool = False, nhyp: int = 0, notes: str = ""
) -> Identification:
    return Identification([None] * n, method, ambiguous=ambiguous, reason=reason, num_hypotheses=nhyp, notes=notes)


# ----------------------------------------------------------------------------------------------
# Gated association (the k-d tree limits it to the anchors near the points)


def _gated_d2(
    m: np.ndarray, S: np.ndarray, A: np.ndarray, gate: float, tree: cKDTree | None
) -> tuple[np.ndarray, np.ndarray | None]:
    """Squared Mahalanobis distances of mapped points to the anchors that can lie inside their gates.

    Returns (d2 (N, K), columns (K,) of A) or, for small maps or without a tree, (d2 (N, M), None).
    The gate's ellipsoid lies inside the ball of radius sqrt(gate * trace(S)), so the k-d tree's
    ball query finds every candidate: the same labels as the dense matrix, in O(N log M).
    """
    if tree is None or len(A) <= _DENSE_MAX:
        return _mahalanobis(m, S, A), None
    r = np.sqrt(gate * np.trace(S, axis1=1, axis2=2))
    near = tree.query_ball_point(m, r)
    cols = np.unique(np.concatenate([np.asarray(c, dtype=int) for c in near] + [np.zeros(0, int)]))
    return _mahalanobis(m, S, A[cols]), cols


def _gated_associate(m: np.ndarray, S: np.ndarray, A: np.ndarray, gate: float, tree: cKDTree | None) -> np.ndarray:
    d2, cols = _gated_d2(m, S, A, gate, tree)
    labels = _associate(d2, gate)
    if cols is not None:
        labels = np.where(labels >= 0, cols[np.maximum(labels, 0)], -1)
    return labels
