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

import functools
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from minebl_ros.core.anchors import AnchorMap
from minebl_ros.core.arrays import skew
from minebl_ros.core.camera_model import CameraIntrinsics, project
from minebl_ros.core.errors import MineblError
from minebl_ros.core.pose import PoseError, estimate_camera_pose, matrix_to_rotvec, rotvec_to_matrix
from minebl_ros.core.ranging import NodeMeasurement
from minebl_ros.core.transforms import Transform

TRACKED, GLOBAL, NONE = "tracked", "global", "none"

_BIG = 1e12
_NEAREST = 4
_DENSE_MAX = 400
"""Largest map for which the pose-free support check keeps a bit set per (measured pair, anchor)."""
"""Anchors (nearest in metres) scored per mapped point when screening global hypotheses."""


class AssociationError(MineblError, ValueError):
    """Inputs to anchor association that do not fit together."""


# Chi-square quantiles: scipy.stats.chi2.isf / .ppf evaluate these same special functions, but cost
# tens of microseconds a call (and scipy.stats half a second to import); the gates are per-config
# constants, so they are computed once per (probability, dof).


@functools.lru_cache(maxsize=256)
def chi2_isf(p: float, dof: int) -> float:
    """x with P(chi-square_dof > x) = p (scipy.stats.chi2.isf), cached."""
    from scipy.special import chdtri

    return float(chdtri(dof, p))


@functools.lru_cache(maxsize=256)
def chi2_ppf(q: float, dof: int) -> float:
    """x with P(chi-square_dof <= x) = q (scipy.stats.chi2.ppf), cached."""
    from scipy.special import gammaincinv

    return float(2.0 * gammaincinv(dof / 2, q))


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
    coincidences far from the truth (the clutter scenario: 6 frames, 11 and 28 m off, chi-square
    10-22); five leave 9.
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


class PosePrior(NamedTuple):
    """A camera pose in the map with its 6x6 covariance; ``age`` (s) since the pose it was predicted from."""

    camera_in_map: Transform
    covariance: np.ndarray
    age: float = 0.0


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


def _pose_difference(a: Transform, b: Transform) -> np.ndarray:
    """[t_a - t_b, rotvec(R_a R_b^T)]: a relative to b in the module's left-perturbation convention."""
    rot = matrix_to_rotvec(a.rotation @ b.rotation.T)
    return np.concatenate([a.translation - b.translation, rot])


def prior_distance(camera_in_map: Transform, covariance: np.ndarray, prior: PosePrior) -> float:
    """Squared Mahalanobis distance (6 dof) between a pose estimate and a prior, both covariances summed."""
    xi = _pose_difference(camera_in_map, prior.camera_in_map)
    S = np.asarray(prior.covariance, dtype=float) + np.asarray(covariance, dtype=float)
    return float(xi @ np.linalg.solve(S, xi))


def camera_prior_from_base(
    base_in_map: Transform, base_covariance: np.ndarray, camera_in_base: Transform, age: float = 0.0
) -> PosePrior:
    """The camera pose and its covariance from a base_link pose and covariance (inverse of compose_base_pose)."""
    cam = base_in_map @ camera_in_base
    lever = cam.translation - base_in_map.translation
    G = np.eye(6)
    G[:3, 3:] = -skew(lever)
    P = G @ np.asarray(base_covariance, dtype=float) @ G.T
    return PosePrior(cam, 0.5 * (P + P.T), age)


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
# Tracked identification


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


def identify_tracked(
    measurements: Sequence[NodeMeasurement],
    anchors: AnchorMap,
    prediction: PosePrior,
    config: IdentifierConfig = IdentifierConfig(),
    index: MapIndex | None = None,
) -> tuple[Identification, bool]:
    """Labels from a predicted camera pose; (identification, decisive).

    ``decisive`` is False when some gate holds more than one candidate, so that another
    assignment might fit the prediction as well: the caller should then run the global search
    with the prediction as prior (:class:`AnchorIdentifier` does). ``index`` (the map's k-d tree)
    limits the work to the anchors near the prediction.
    """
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
# Global identification


class MapIndex:
    """The anchor map's pairwise distances, sorted, for looking up anchor pairs by a measured distance.

    With ``max_distance`` only the pairs closer than that (from the k-d tree): O(N) pairs for a long
    mine instead of N^2/2 (10,000 anchors: 50 million pairs, 4 GB and 48 s to build).
    """

    def __init__(self, anchors: AnchorMap, max_distance: float | None = None) -> None:
        A = anchors.positions
        self.anchors = anchors
        self.size = len(A)
        self.max_distance = max_distance
        self.tree = cKDTree(A)
        if max_distance is None:
            i, j = np.triu_indices(self.size, 1)
        else:
            pairs = self.tree.query_pairs(max_distance, output_type="ndarray").reshape(-1, 2)
            i, j = pairs.min(axis=1), pairs.max(axis=1)
        d = np.linalg.norm(A[i] - A[j], axis=1)
        order = np.argsort(d)
        self.distance = d[order]
        self.first = i[order]
        self.second = j[order]

    def pairs(self, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Anchor pairs with lo[q] <= distance <= hi[q] per query q: (query index, anchor a, anchor b), a < b."""
        s0 = np.searchsorted(self.distance, lo, "left")
        s1 = np.searchsorted(self.distance, hi, "right")
        cnt = s1 - s0
        q = np.repeat(np.arange(len(lo)), cnt)
        k = np.repeat(s0, cnt) + _ranks(cnt)
        return q, self.first[k], self.second[k]


def _ranks(cnt: np.ndarray) -> np.ndarray:
    """0..c-1 for each count c, concatenated."""
    total = int(cnt.sum())
    return np.arange(total) - np.repeat(np.cumsum(cnt) - cnt, cnt)


def _triple_candidates(
    p: np.ndarray, C: np.ndarray, sel: np.ndarray, index: MapIndex, cfg: IdentifierConfig, need: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Measured triples (T, 3) of point indices, their anchor triples (T, 3) with consistent side lengths,
    and each one's support: the number of further balls whose distances to the triple fit some anchor.

    With ``need`` > 0 only hypotheses with at least that support are kept. The support needs a bit
    set per (measured pair, anchor): maps above _DENSE_MAX anchors skip it (support = all balls).
    """
    M = index.size
    ns = len(sel)
    li, lj = np.triu_indices(ns, 1)
    gi, gj = sel[li], sel[lj]
    diff = p[gj] - p[gi]
    d = np.linalg.norm(diff, axis=1)
    u = diff / np.maximum(d, 1e-9)[:, None]
    var = np.einsum("ni,nij,nj->n", u, C[gi] + C[gj], u)
    k = math.sqrt(chi2_ppf(cfg.pair_probability, 1))
    half = k * np.sqrt(var)
    q, a_pairs, b_pairs = index.pairs(d - half, d + half)
    M2 = M * M
    keys = np.sort(np.concatenate([q * M2 + a_pairs * M + b_pairs, q * M2 + b_pairs * M + a_pairs]))
    pair_id = np.full((ns, ns), -1)
    pair_id[li, lj] = np.arange(len(li))
    pair_id[lj, li] = pair_id[li, lj]
    # Measured triples i < j < k, skipping near-collinear ones (their alignment is ill-determined).
    ti, tj, tk = (x.ravel() for x in np.meshgrid(np.arange(ns), np.arange(ns), np.arange(ns), indexing="ij"))
    keep = (ti < tj) & (tj < tk)
    ti, tj, tk = ti[keep], tj[keep], tk[keep]
    P0, P1, P2 = p[sel[ti]], p[sel[tj]], p[sel[tk]]
    area2 = np.linalg.norm(np.cross(P1 - P0, P2 - P0), axis=1)
    longest = np.max(np.stack([d[pair_id[ti, tj]], d[pair_id[tj, tk]], d[pair_id[ti, tk]]]), axis=0)
    good = area2 / np.maximum(longest, 1e-9) >= cfg.min_triangle_height
    ti, tj, tk = ti[good], tj[good], tk[good]
    pij, pjk, pik = pair_id[ti, tj], pair_id[tj, tk], pair_id[ti, tk]
    # (a, b) for side ij ...
    s0 = np.searchsorted(keys, pij * M2)
    s1 = np.searchsorted(keys, (pij + 1) * M2)
    cnt = s1 - s0
    t = np.repeat(np.arange(len(ti)), cnt)
    kab = keys[np.repeat(s0, cnt) + _ranks(cnt)] - pij[t] * M2
    a, b = kab // M, kab % M
    # ... then c with (b, c) matching side jk ...
    base = pjk[t] * M2 + b * M
    s0 = np.searchsorted(keys, base)
    s1 = np.searchsorted(keys, base + M)
    cnt = s1 - s0
    r = np.repeat(np.arange(len(t)), cnt)
    c = keys[np.repeat(s0, cnt) + _ranks(cnt)] % M
    t, a, b = t[r], a[r], b[r]
    # ... and (a, c) matching side ik.
    k3 = pik[t] * M2 + a * M + c
    pos = np.minimum(np.searchsorted(keys, k3), len(keys) - 1) if len(keys) else np.zeros(len(k3), int)
    ok = (c != a) & (keys[pos] == k3) if len(keys) else np.zeros(len(k3), bool)
    t, a, b, c = t[ok], a[ok], b[ok], c[ok]
    ti, tj, tk = ti[t], tj[t], tk[t]
    if need > 0 and M <= _DENSE_MAX and len(t):
        # Pose-free support: a fourth ball l backs the hypothesis when some anchor d matches its three
        # distances to the triple (bit sets of anchors per (measured pair, anchor), ANDed).
        B = np.zeros((len(li), M, M), bool)
        B[q, a_pairs, b_pairs] = True
        B[q, b_pairs, a_pairs] = True
        Bp = np.packbits(B, axis=2)
        sup = np.zeros(len(t), int)
        for f in range(ns):
            hit = Bp[pair_id[ti, f], a] & Bp[pair_id[tj, f], b] & Bp[pair_id[tk, f], c]
            sup += np.any(hit != 0, axis=1) & (ti != f) & (tj != f) & (tk != f)
        keep = sup >= need
        ti, tj, tk, a, b, c, sup = ti[keep], tj[keep], tk[keep], a[keep], b[keep], c[keep], sup[keep]
    else:
        sup = np.full(len(ti), len(sel) - 3)
    pts = np.stack([sel[ti], sel[tj], sel[tk]], axis=1)
    return pts, np.stack([a, b, c], axis=1), sup


def _batch_align(src: np.ndarray, dst: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weighted Kabsch for stacks of point sets (H, K, 3) -> R (H, 3, 3), t (H, 3)."""
    ws = w / w.sum(axis=1, keepdims=True)
    cs = np.einsum("hk,hki->hi", ws, src)
    cd = np.einsum("hk,hki->hi", ws, dst)
    Hm = np.einsum("hk,hki,hkj->hij", ws, src - cs[:, None], dst - cd[:, None])
    U, _, Vt = np.linalg.svd(Hm)
    det = np.linalg.det(np.einsum("hji,hkj->hik", Vt, U))
    D = np.broadcast_to(np.eye(3), Hm.shape).copy()
    D[:, 2, 2] = np.sign(det)
    R = np.einsum("hji,hjk,hlk->hil", Vt, D, U)
    t = cd - np.einsum("hij,hj->hi", R, cs)
    return R, t


def _batch_refine(
    R: np.ndarray, t: np.ndarray, P: np.ndarray, Q: np.ndarray, Cinv: np.ndarray, iterations: int = 3
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gauss-Newton on the Mahalanobis residuals R p + t - a for stacks (H, K, 3) of point sets.

    The weighted Kabsch start ignores how anisotropic the depth noise is, which for distant balls
    leaves the pose well outside its own covariance; a few steps reach the maximum-likelihood pose.
    Returns R, t and the covariance (J^T W J)^-1 (H, 6, 6) at the result.
    """
    eye = np.broadcast_to(np.eye(3), P.shape[:2] + (3, 3))
    for it in range(iterations + 1):
        q = np.matmul(P, R.transpose(0, 2, 1))
        J = np.concatenate([eye, -skew(q)], axis=3)
        Rk = R[:, None]
        W = np.matmul(np.matmul(Rk, Cinv), Rk.transpose(0, 1, 3, 2))
        JtW = np.matmul(J.transpose(0, 1, 3, 2), W)
        info = np.matmul(JtW, J).sum(axis=1) + 1e-12 * np.eye(6)
        if it == iterations:
            break
        e = q + t[:, None, :] - Q
        g = np.matmul(JtW, e[..., None])[..., 0].sum(axis=1)
        delta = -np.linalg.solve(info, g[..., None])[..., 0]
        R = np.matmul(rotvec_to_matrix(delta[:, 3:]), R)
        t = t + delta[:, :3]
    return R, t, np.linalg.inv(info)


def _screen(
    p: np.ndarray,
    C: np.ndarray,
    index: MapIndex,
    pts: np.ndarray,
    anc: np.ndarray,
    cfg: IdentifierConfig,
    prior: PosePrior | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Align each triple hypothesis and count the balls it explains: (signature (H, N), d2 (H, N), count (H,)).

    The signature holds, per ball, the anchor inside its chi-square gate (the closest of the
    _NEAREST nearest in metres) or -1; count is the number of distinct anchors in it. Hypotheses
    outside the prior or workspace get count 0.
    """
    A = index.anchors.positions
    n, nh = len(p), len(pts)
    gate = cfg.gate
    sig = np.full((nh, n), -1)
    best_d2 = np.full((nh, n), np.inf)
    count = np.zeros(nh, int)
    if nh == 0:
        return sig, best_d2, count
    R, t = _batch_align(p[pts], A[anc], 1.0 / np.trace(C[pts], axis1=2, axis2=3))
    R, t, Ph = _batch_refine(R, t, p[pts], A[anc], np.linalg.inv(C)[pts])
    alive = np.ones(nh, bool)
    if prior is not None:
        # Cheap pre-screen on the camera position alone (3 dof of the prior's 6-dof gate).
        dt = t - prior.camera_in_map.translation
        St = Ph[:, :3, :3] + prior.covariance[:3, :3]
        d2t = np.einsum("hi,hi->h", dt, np.linalg.solve(St, dt[..., None])[..., 0])
        alive &= d2t <= chi2_ppf(cfg.prior_probability, 6)
    if cfg.workspace is not None:
        lo, hi = cfg.workspace
        alive &= np.all((t >= lo - cfg.workspace_margin) & (t <= hi + cfg.workspace_margin), axis=1)
    q = np.einsum("hij,nj->hni", R, p)
    m = q + t[:, None, :]
    # Pre-screen in metres: a point can only be an inlier if its nearest anchor lies within
    # sqrt(gate * trace(S)), with trace(S) bounded by the point's and the pose's uncertainty.
    dist, _ = index.tree.query(m.reshape(-1, 3), k=1)
    tr_t = np.trace(Ph[:, :3, :3], axis1=1, axis2=2)
    tr_r = np.trace(Ph[:, 3:, 3:], axis1=1, axis2=2)
    lever = np.linalg.norm(q, axis=2)
    bound = gate * (
        np.trace(C, axis1=1, axis2=2)[None, :] + (np.sqrt(tr_t)[:, None] + lever * np.sqrt(tr_r)[:, None]) ** 2
    )
    alive &= np.count_nonzero(dist.reshape(nh, n) ** 2 <= bound, axis=1) >= cfg.min_anchors
    live = np.flatnonzero(alive)
    if live.size == 0:
        return sig, best_d2, count
    R, t, Ph, q, m = R[live], t[live], Ph[live], q[live], m[live]
    J = np.concatenate([np.broadcast_to(np.eye(3), q.shape[:2] + (3, 3)), -skew(q)], axis=3)
    RC = np.matmul(R[:, None], C[None])
    S = np.matmul(RC, R[:, None].transpose(0, 1, 3, 2)) + np.matmul(np.matmul(J, Ph[:, None]), J.transpose(0, 1, 3, 2))
    Si = np.linalg.inv(S)
    kq = min(_NEAREST, index.size)
    _, nearest = index.tree.query(m.reshape(-1, 3), k=kq)
    nearest = nearest.reshape(len(live), n, kq)
    e = m[:, :, None, :] - A[nearest]
    d2 = np.sum(np.matmul(e, Si) * e, axis=3)
    best_k = np.argmin(d2, axis=2)
    bd2 = np.take_along_axis(d2, best_k[..., None], axis=2)[..., 0]
    sg = np.where(bd2 <= gate, np.take_along_axis(nearest, best_k[..., None], axis=2)[..., 0], -1)
    srt = np.sort(sg, axis=1)
    distinct = (srt >= 0) & np.concatenate([np.ones((len(live), 1), bool), srt[:, 1:] != srt[:, :-1]], axis=1)
    sig[live], best_d2[live], count[live] = sg, bd2, distinct.sum(axis=1)
    return sig, best_d2, count


def identify_global(
    measurements: Sequence[NodeMeasurement],
    anchors: AnchorMap,
    config: IdentifierConfig = IdentifierConfig(),
    prior: PosePrior | None = None,
    index: MapIndex | None = None,
    view: ViewModel | None = None,
) -> Identification:
    """Labels from the geometry alone (RANSAC over triples, chi-square verification, ambiguity check).

    ``prior`` (optional) discards hypotheses outside its probability region and adds its
    Mahalanobis term to their scores, which breaks symmetries it can resolve. ``view`` (optional)
    adds the cost of anchors a hypothesis expects in view that no ball matched. ``index`` caches
    the map's pairwise distances (built when None).

    Hypotheses are screened in order of their pose-free support (further balls whose distances to
    the triple fit some anchor): a hypothesis explaining c balls has support of at least c - 3, so
    once the best explains c, only those with support >= c - 4 can rival it. Without ``prior``,
    ``config.global_min_anchors`` anchors are needed (at least ``min_anchors``).
    """
    if prior is not None and len(anchors) > _DENSE_MAX:
        anchors, index = _near_prior(anchors, index, config, prior, view)
    if prior is None and config.global_min_anchors > config.min_anchors:
        strict = replace(config, min_anchors=config.global_min_anchors)
        out = _identify_global(measurements, anchors, strict, index, view)
        return out if out.ok else replace(out, reason=f"{out.reason} (no pose prior)")
    return _identify_global(measurements, anchors, config, index, view, prior)


def _near_prior(
    anchors: AnchorMap, index: MapIndex | None, cfg: IdentifierConfig, prior: PosePrior, view: ViewModel | None
) -> tuple[AnchorMap, MapIndex | None]:
    """The part of a large map the camera can see from anywhere in the prior's region (and its index).

    The camera lies within sqrt(chi2_6 * trace) of the prior's position; it sees no ball beyond the
    view's max depth (or half the max pair distance). Labels are ids, so the result needs no mapping back.
    """
    reach = view.max_depth if view is not None else (cfg.max_pair_distance or math.inf) / 2.0
    spread = math.sqrt(chi2_ppf(cfg.prior_probability, 6) * float(np.trace(prior.covariance[:3, :3])))
    if not math.isfinite(reach + spread):
        return anchors, index
    tree = index.tree if index is not None and index.anchors is anchors else cKDTree(anchors.positions)
    near = np.sort(np.asarray(tree.query_ball_point(prior.camera_in_map.translation, reach + spread), dtype=int))
    if len(near) >= len(anchors):
        return anchors, index
    if len(near) < cfg.min_anchors:
        near = np.arange(min(len(anchors), max(4, cfg.min_anchors)))  # too few to identify: fails with its reason
    sub = AnchorMap(tuple(anchors.ids[i] for i in near), anchors.positions[near], anchors.radius)
    return sub, MapIndex(sub, cfg.max_pair_distance)


def _identify_global(
    measurements: Sequence[NodeMeasurement],
    anchors: AnchorMap,
    config: IdentifierConfig,
    index: MapIndex | None,
    view: ViewModel | None,
    prior: PosePrior | None = None,
) -> Identification:
    cfg = config
    p, C = _measurement_arrays(measurements, cfg.anchor_sigma)
    n = len(p)
    if n < cfg.min_anchors:
        return _failure(n, GLOBAL, f"{n} balls measured, {cfg.min_anchors} anchors needed")
    index = index if index is not None and index.anchors is anchors else MapIndex(anchors, cfg.max_pair_distance)
    A = anchors.positions
    sel = np.argsort(np.trace(C, axis1=1, axis2=2))[: cfg.max_triple_points]
    pts, anc, sup = _triple_candidates(p, C, np.sort(sel), index, cfg, need=cfg.min_anchors - 3)
    nh = len(pts)
    if nh == 0:
        return _failure(n, GLOBAL, "no three measured balls match the side lengths of any anchor triangle")
    sig = np.full((nh, n), -1)
    best_d2 = np.full((nh, n), np.inf)
    count = np.zeros(nh, int)
    done = np.zeros(nh, bool)
    level = int(sup.max())
    while True:
        todo = np.flatnonzero(~done & (sup >= level))
        if todo.size:
            sig[todo], best_d2[todo], count[todo] = _screen(p, C, index, pts[todo], anc[todo], cfg, prior)
            done[todo] = True
        top = int(count.max())
        need = max(cfg.min_anchors, top - 1) - 3
        if level <= need or done.all():
            break
        level = max(need, level - 2)
    if top < cfg.min_anchors:
        # (hypotheses with too little pose-free support to reach min_anchors are not screened: top 0)
        best = f"best hypothesis explains {top} balls as anchors" if top else "no hypothesis explains enough balls"
        return _failure(n, GLOBAL, f"{best}, {cfg.min_anchors} needed", nhyp=nh)
    # Representatives: the best-scoring hypothesis of each group of mutually compatible signatures.
    cost = np.where(sig >= 0, best_d2, 0.0).sum(axis=1)
    cand = np.flatnonzero(count >= max(cfg.min_anchors, top - 1))
    cand = cand[np.lexsort((cost[cand], -count[cand]))]
    sigs = _unique_rows(sig[cand], best_d2[cand])
    _, first = np.unique(sigs, axis=0, return_index=True)
    sigs = sigs[np.sort(first)]  # distinct signatures, best first
    reps: list[np.ndarray] = []
    for s in sigs:
        if not reps or not _compatible_any(s, np.array(reps)):
            reps.append(s)
            if len(reps) >= cfg.max_refined:
                break
    hyps: list[_Hypothesis] = []
    reasons: list[str] = []
    for s in reps:
        hyp, why = _refine(p, C, A, s, cfg, prior, index.tree)
        if hyp is None:
            reasons.append(why)
        elif not any(np.array_equal(hyp.labels, h.labels) for h in hyps):
            if view is not None:
                seen = np.zeros(len(A), bool)
                seen[hyp.labels[hyp.labels >= 0]] = True
                if len(A) > _DENSE_MAX:  # only anchors within the depth range can be expected
                    near = np.asarray(index.tree.query_ball_point(hyp.pose.translation, view.max_depth), dtype=int)
                    hyp.missed = int(np.count_nonzero(view.expected(hyp.pose, A[near]) & ~seen[near]))
                else:
                    hyp.missed = int(np.count_nonzero(view.expected(hyp.pose, A) & ~seen))
                hyp.miss_cost = view.miss_cost
            hyps.append(hyp)
    if not hyps:
        return _failure(n, GLOBAL, f"no hypothesis verified ({reasons[0] if reasons else 'none'})", nhyp=nh)
    return _decide(hyps, anchors.ids, cfg, n, nh)


def _unique_rows(sig: np.ndarray, d2: np.ndarray) -> np.ndarray:
    """Signatures (H, N) with each anchor kept only on its closest point in each row."""
    h, n = sig.shape
    out = sig.copy()
    key = np.where(sig >= 0, np.arange(h)[:, None] * (int(sig.max(initial=0)) + 1) + sig, -1).ravel()
    order = np.lexsort((d2.ravel(), key))
    k = key[order]
    dup = np.zeros(k.size, bool)
    dup[1:] = (k[1:] == k[:-1]) & (k[1:] >= 0)
    out.ravel()[order[dup]] = -1
    return out


def _compatible_any(s: np.ndarray, reps: np.ndarray) -> bool:
    """Whether signature s agrees with some representative wherever both label a ball, on at least three balls."""
    both = (s >= 0)[None, :] & (reps >= 0)
    agree = np.all(~both | (reps == s[None, :]), axis=1)
    return bool(np.any(agree & (both.sum(axis=1) >= 3)))


def _decide(hyps: list[_Hypothesis], ids: Sequence[str], cfg: IdentifierConfig, n: int, nh: int) -> Identification:
    hyps.sort(key=lambda h: (-h.n, h.score))
    best = hyps[0]
    rivals = [h for h in hyps[1:] if h.n == best.n]
    margin = min((h.score - best.score for h in rivals), default=float("inf"))
    threshold = 2.0 * math.log(cfg.ambiguity_ratio)
    if margin < threshold:
        close = sum(h.score - best.score < threshold for h in rivals)
        rival = rivals[0]
        diff = [i for i in range(n) if best.labels[i] != rival.labels[i]]

        def names(h: _Hypothesis) -> str:
            return ",".join(ids[h.labels[i]] if h.labels[i] >= 0 else "-" for i in diff)

        ratio = math.exp(min(0.5 * margin, 700.0))
        reason = (
            f"ambiguous: {close + 1} assignments of {best.n} anchors fit comparably "
            f"(-2 log likelihood {best.score:.1f} vs {rival.score:.1f}, ratio {ratio:.3g} < {cfg.ambiguity_ratio:g}); "
            f"balls {diff} are {names(best)} or {names(rival)}"
        )
        return _failure(n, GLOBAL, reason, ambiguous=True, nhyp=nh)
    return _result(best, ids, GLOBAL, margin, nh, "")


# ----------------------------------------------------------------------------------------------
# Constant-velocity prediction of the camera pose


class MotionPredictor:
    """Constant-velocity error-state Kalman filter of the camera pose, for predicting anchors.

    State: position t, rotation R (map frame), linear velocity v and angular velocity w (map
    axes); covariance 12x12 over [dt, dtheta, dv, dw] (left perturbations). The velocity is a
    random walk (white-noise acceleration) of strength ``accel_sigma`` (m/s per sqrt(s)) and
    ``angular_accel_sigma`` (rad/s per sqrt(s)); a new track starts at rest with uncertainty
    ``speed_sigma`` and ``rate_sigma``. So the predicted covariance grows with the pose's age.
    """

    def __init__(
        self,
        accel_sigma: float = 0.5,
        angular_accel_sigma: float = 0.2,
        speed_sigma: float = 1.0,
        rate_sigma: float = 0.5,
        max_age: float = 2.0,
    ) -> None:
        self.accel_sigma = accel_sigma
        self.angular_accel_sigma = angular_accel_sigma
        self.speed_sigma = speed_sigma
        self.rate_sigma = rate_sigma
        self.max_age = max_age
        self._fq: dict[tuple[float, float, float], tuple[np.ndarray, np.ndarray]] = {}
        self.reset()

    def reset(self) -> None:
        self._stamp: float | None = None
        self._R = np.eye(3)
        self._t = np.zeros(3)
        self._v = np.zeros(3)
        self._w = np.zeros(3)
        self._P = np.zeros((12, 12))

    @property
    def stamp(self) -> float | None:
        """Stamp of the latest pose taken in, or None."""
        return self._stamp

    def _propagate(self, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        R = rotvec_to_matrix(self._w * dt) @ self._R
        t = self._t + self._v * dt
        F, Q = self._transition(dt)
        return R, t, F @ self._P @ F.T + Q

    def _transition(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Transition F and process noise Q over dt; the last few kept (a frame predicts the same dt
        several times: identification, the ranging node's motion compensation)."""
        key = (dt, self.accel_sigma, self.angular_accel_sigma)
        FQ = self._fq.get(key)
        if FQ is not None:
            return FQ
        F = np.eye(12)
        F[0:3, 6:9] = dt * np.eye(3)
        F[3:6, 9:12] = dt * np.eye(3)
        Q = np.zeros((12, 12))
        for off, sig in ((0, self.accel_sigma), (3, self.angular_accel_sigma)):
            q = sig**2
            Q[off : off + 3, off : off + 3] = q * dt**3 / 3.0 * np.eye(3)
            Q[off : off + 3, off + 6 : off + 9] = q * dt**2 / 2.0 * np.eye(3)
            Q[off + 6 : off + 9, off : off + 3] = q * dt**2 / 2.0 * np.eye(3)
            Q[off + 6 : off + 9, off + 6 : off + 9] = q * dt * np.eye(3)
        if len(self._fq) >= 8:
            self._fq.clear()
        self._fq[key] = (F, Q)
        return F, Q

    def _start(self, pose: Transform, cov: np.ndarray, stamp: float) -> None:
        self._R, self._t = pose.rotation.copy(), pose.translation.copy()
        self._v, self._w = np.zeros(3), np.zeros(3)
        self._P = np.zeros((12, 12))
        self._P[:6, :6] = cov
        self._P[6:9, 6:9] = self.speed_sigma**2 * np.eye(3)
        self._P[9:12, 9:12] = self.rate_sigma**2 * np.eye(3)
        self._stamp = stamp

    def update(self, camera_in_map: Transform, covariance: np.ndarray, stamp: float) -> bool:
        """Take in a camera pose with its 6x6 covariance; False (ignored) if not newer than the latest."""
        cov = np.asarray(covariance, dtype=float)
        if self._stamp is None or stamp - self._stamp > self.max_age:
            self._start(camera_in_map, cov, stamp)
            return True
        dt = stamp - self._stamp
        if dt <= 0.0:
            return False
        R, t, P = self._propagate(dt)
        y = _pose_difference(camera_in_map, Transform(R, t))
        S = P[:6, :6] + cov
        if y @ np.linalg.solve(S, y) > chi2_isf(1e-9, 6):
            self._start(camera_in_map, cov, stamp)  # a jump the motion model cannot explain: start over
            return True
        K = np.linalg.solve(S, P[:6, :]).T
        dx = K @ y
        P = P - K @ S @ K.T
        self._t = t + dx[0:3]
        self._R = rotvec_to_matrix(dx[3:6]) @ R
        self._v = self._v + dx[6:9]
        self._w = self._w + dx[9:12]
        self._P = 0.5 * (P + P.T)
        self._stamp = stamp
        return True

    def predict(self, stamp: float) -> PosePrior | None:
        """The camera pose expected at ``stamp`` with its covariance; None without a pose or when too old."""
        if self._stamp is None:
            return None
        age = stamp - self._stamp
        if age < -1e-6 or age > self.max_age:
            return None
        R, t, P = self._propagate(max(age, 0.0))
        return PosePrior(Transform(R, t), 0.5 * (P[:6, :6] + P[:6, :6].T), max(age, 0.0))

    @property
    def velocity(self) -> tuple[np.ndarray, np.ndarray]:
        """Linear (m/s) and angular (rad/s) velocity estimates, map axes."""
        return self._v.copy(), self._w.copy()


def camera_motion(identifier: AnchorIdentifier, last: float | None, now: float) -> Transform | None:
    """The camera's motion from stamp ``last`` to ``now`` (points p_now = T p_last) as the
    identifier's pose track predicts it; None without a track covering both stamps."""
    if last is None or now < last:
        return None
    a, b = identifier.predict(last), identifier.predict(now)
    if a is None or b is None:
        return None
    return b.camera_in_map.inverse() @ a.camera_in_map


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
        config: IdentifierConfig = IdentifierConfig(),
        initial_pose: Transform | None = None,
        predictor: MotionPredictor | None = None,
    ) -> None:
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
