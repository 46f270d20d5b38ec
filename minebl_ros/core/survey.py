"""Survey from a drive: map the static balls that are not yet anchors, and the static bright things that are not balls.

Input is what the pipeline already computes per frame (:class:`SurveyFrame`): the camera pose in
the map with its 6x6 covariance, and every measured ball centre in the camera frame with its 3x3
covariance, labelled with its anchor id or unlabelled. :func:`survey`

1. associates the unlabelled centres across frames in the map frame with the target tracker
   (:class:`~minebl_ros.core.tracking.TargetTracker`: a constant-velocity Kalman filter per
   track, so a moving ball stays one track and its motion shows);
2. calibrates itself on the identified anchors of the same drive: how strongly the errors of
   successive frames are correlated (the depth's temporal filter, the pose), which scales every
   chi-square below and the final covariances, and what apparent size a ball has;
3. classifies each track: *moving* when a velocity fits significantly better than a fixed point
   (likelihood ratio, chi-square 3 dof) at a speed no static object shows; *ball* when a fixed
   point explains its centres within their covariances and its apparent size is the anchors';
   otherwise a *distractor* (a lamp: static, but its measured centre moves with the viewpoint, or
   it is larger than a ball);
4. merges the tracks of the same ball (it left the view and came back, or a second drive saw it)
   and solves jointly a sparse least squares over the camera poses of the frames that saw them and
   the new points: every anchor and new-ball centre a residual R_k p + t_k - X whitened by its
   covariance, the anchors fixed at their map positions (or free with their survey sigma). The new
   points' covariance is the Schur complement of the poses in the Fisher information, scaled by
   the drive's error correlation.

Pose convention as :mod:`minebl_ros.core.pose`: ``R = Exp(w) R0``, ``t = t0 + dt``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy.optimize import least_squares

from minebl_ros.core.anchors import AnchorMap
from minebl_ros.core.errors import MineblError
from minebl_ros.core.identification import points_to_map
from minebl_ros.core.pose import rotvec_to_matrix
from minebl_ros.core.stats import chi2_isf
from minebl_ros.core.tracking import TargetTracker, TrackerConfig
from minebl_ros.core.transforms import Transform


class SurveyError(MineblError, ValueError):
    """Survey input that cannot be used; the message names the fault."""


@dataclass(frozen=True, eq=False)
class BallObservation:
    """One measured ball centre in the camera optical frame (m), its 3x3 covariance and label.

    ``label``: the anchor id the pipeline identified, or None. ``radius_m``: the apparent radius
    (detected image radius times range over focal length), NaN when unknown.
    """

    position: np.ndarray
    covariance: np.ndarray
    label: str | None = None
    radius_m: float = float("nan")


@dataclass(frozen=True, eq=False)
class SurveyFrame:
    """One frame of a drive: camera in map, its 6x6 covariance ([x y z rx ry rz]) and the balls measured.

    ``drive``: which drive (bag) the frame belongs to; each drive's stamps only need to increase
    within it.
    """

    stamp: float
    camera_in_map: Transform
    camera_covariance: np.ndarray
    balls: tuple[BallObservation, ...]
    drive: int = 0


@dataclass(frozen=True)
class SurveyConfig:
    """Parameters of :func:`survey`.

    ``max_sigma`` (m): a new ball is well determined when the standard deviation along its worst
    axis is below this. ``min_frames``: a track seen in fewer frames is not classified.
    ``static_p``: a fixed point must explain a ball's centres at this significance (chi-square).
    ``motion_p``: significance of the velocity test; ``max_static_speed`` (m/s): the apparent speed
    a static object's viewpoint-dependent error can show (a lamp's measured centre slides by a few cm
    as the robot passes), above which a significant velocity means a moving ball. ``size_sigmas``:
    how far (robust sigmas of the anchors' apparent radii, log scale) a ball's apparent radius may
    lie from the anchors' at the same range (a lamp is larger; a real ball fails this about once in 80).
    ``outlier_p``: an observation whose residual is this improbable after
    the first solve is dropped. ``known_distance`` (m): a track this close to a map anchor is that
    anchor (a frame where it was not labelled). ``conflict_distance`` (m): a ball this close to a
    distractor is not written as an anchor. ``max_lag``: frames over which the error correlation
    is measured. ``motion_window_s``: a ball walking to and fro has no mean velocity, so its
    position is also compared from one window of this length to the next.
    """

    max_sigma: float = 0.02
    min_frames: int = 10
    static_p: float = 1e-3
    motion_p: float = 1e-3
    max_static_speed: float = 0.05
    size_sigmas: float = 2.5
    size_floor: float = 0.05
    outlier_p: float = 1e-4
    known_distance: float = 0.1
    conflict_distance: float = 0.15
    max_lag: int = 30
    motion_window_s: float = 1.0
    tracker: TrackerConfig = field(
        default_factory=lambda: TrackerConfig(confirm_hits=1, confirm_window=1, require_evidence=False)
    )

    def __post_init__(self) -> None:
        for name in (
            "max_sigma",
            "max_static_speed",
            "size_sigmas",
            "known_distance",
            "conflict_distance",
            "motion_window_s",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise SurveyError(f"{name} must be finite and positive, got {v}")
        for name in ("static_p", "motion_p", "outlier_p"):
            v = getattr(self, name)
            if not 0.0 < v < 1.0:
                raise SurveyError(f"{name} must lie in (0, 1), got {v}")
        if self.min_frames < 3:
            raise SurveyError(f"min_frames must be at least 3, got {self.min_frames}")


@dataclass(frozen=True, eq=False)
class SurveyedBall:
    """A new ball: map position, 3x3 covariance, frames seen, camera baseline (m) and view-angle spread (deg)."""

    id: str
    position: np.ndarray
    covariance: np.ndarray
    frames: int
    baseline_m: float
    view_angle_deg: float
    well_determined: bool

    @property
    def sigma(self) -> float:
        """Standard deviation along the worst-determined axis (m)."""
        return float(math.sqrt(max(np.linalg.eigvalsh(self.covariance)[-1], 0.0)))


@dataclass(frozen=True, eq=False)
class Distractor:
    """A static bright detection that is not a ball: where the ranging places it, its spread, and why."""

    position: np.ndarray
    covariance: np.ndarray
    frames: int
    reason: str


@dataclass(frozen=True, eq=False)
class MovingTrack:
    """A track excluded by its motion (a target): its mean speed (m/s) and frames."""

    speed: float
    frames: int


@dataclass(frozen=True, eq=False)
class SurveyResult:
    balls: list[SurveyedBall]
    distractors: list[Distractor]
    moving: list[MovingTrack]
    known: int
    """Tracks that were a map anchor left unlabelled in some frames."""
    correlation: float
    """Variance inflation from the correlation of successive frames' errors, measured on the anchors
    (each drive its own; the largest)."""
    frames: int
    camera_poses: dict[int, Transform]
    """Refined camera poses (frame index in the input) of the frames the joint solve used."""

    def extended_map(self, anchors: AnchorMap, only_well_determined: bool = True) -> AnchorMap:
        """The map with the new balls appended (old anchors unchanged)."""
        new = [b for b in self.balls if b.well_determined or not only_well_determined]
        ids = list(anchors.ids) + [b.id for b in new]
        pos = np.vstack([anchors.positions, *[b.position[None] for b in new]])
        return AnchorMap.from_flat(ids, pos.ravel().tolist(), radius=anchors.radius)


# ---------------------------------------------------------------------------------------------


@dataclass(eq=False)
class _Track:
    key: tuple[int, str]
    obs: list[tuple[int, int]]  # (frame, ball) indices
    x: np.ndarray  # (n, 3) map positions
    S: np.ndarray  # (n, 3, 3)
    t: np.ndarray  # (n,) stamps
    radius: np.ndarray  # (n,)
    range: np.ndarray  # (n,) camera to centre (m)
    mean: np.ndarray | None = None
    cov: np.ndarray | None = None


def _check_frames(frames: Sequence[SurveyFrame]) -> None:
    for k, f in enumerate(frames):
        P = np.asarray(f.camera_covariance, dtype=float)
        if P.shape != (6, 6) or not np.all(np.isfinite(P)):
            raise SurveyError(f"frame {k}: camera_covariance must be a finite 6x6 matrix, got shape {P.shape}")
        if not math.isfinite(f.stamp):
            raise SurveyError(f"frame {k}: stamp is not finite")
        for j, b in enumerate(f.balls):
            p, C = np.asarray(b.position, dtype=float), np.asarray(b.covariance, dtype=float)
            if p.shape != (3,) or C.shape != (3, 3) or not (np.all(np.isfinite(p)) and np.all(np.isfinite(C))):
                raise SurveyError(f"frame {k}, ball {j}: position (3,) and covariance (3, 3) must be finite")
            if np.linalg.eigvalsh(0.5 * (C + C.T))[0] <= 0:
                raise SurveyError(f"frame {k}, ball {j}: covariance is not positive definite")


def _associate(frames: Sequence[SurveyFrame], config: SurveyConfig) -> list[_Track]:
    """Tracks of the unlabelled balls, per drive, in stamp order."""
    tracks: dict[tuple[int, str], list] = {}
    for drive in sorted({f.drive for f in frames}):
        tracker = TargetTracker(config.tracker)
        ks = sorted((k for k, f in enumerate(frames) if f.drive == drive), key=lambda k: frames[k].stamp)
        for k in ks:
            f = frames[k]
            free = [j for j, b in enumerate(f.balls) if b.label is None]
            if not free:
                continue
            pts = np.array([f.balls[j].position for j in free], dtype=float)
            covs = np.array([f.balls[j].covariance for j in free], dtype=float)
            x, S = points_to_map(pts, covs, f.camera_in_map, f.camera_covariance)
            for j, st, xi, Si in zip(free, tracker.update(x, f.stamp, S), x, S, strict=True):
                b = f.balls[j]
                tracks.setdefault((drive, st.id), []).append(
                    (k, j, xi, Si, f.stamp, b.radius_m, float(np.linalg.norm(b.position)))
                )
    out = []
    for key, rows in tracks.items():
        out.append(
            _Track(
                key,
                [(r[0], r[1]) for r in rows],
                np.array([r[2] for r in rows]),
                np.array([r[3] for r in rows]),
                np.array([r[4] for r in rows]),
                np.array([r[5] for r in rows], dtype=float),
                np.array([r[6] for r in rows], dtype=float),
            )
        )
    return out


def _whiten(S: np.ndarray) -> np.ndarray:
    """L (n, 3, 3) with L^T L = S^-1, so that L e is a whitened residual."""
    Li = np.linalg.cholesky(np.linalg.inv(S))
    return np.transpose(Li, (0, 2, 1))


def _static_fit(x: np.ndarray, S: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    W = np.linalg.inv(S)
    H = W.sum(axis=0)
    m = np.linalg.solve(H, np.einsum("nij,nj->i", W, x))
    e = x - m
    return m, np.linalg.inv(H), float(np.einsum("ni,nij,nj->", e, W, e))


def _velocity_fit(x: np.ndarray, S: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, float]:
    """Constant-velocity fit x_i = m + v (t_i - tbar) weighted by S_i^-1: velocity and chi-square."""
    W = np.linalg.inv(S)
    dt = t - t.mean()
    A = np.zeros((len(x), 3, 6))
    A[:, :, :3] = np.eye(3)
    A[:, :, 3:] = dt[:, None, None] * np.eye(3)
    H = np.einsum("nki,nkl,nlj->ij", A, W, A)
    g = np.einsum("nki,nkl,nl->i", A, W, x)
    try:
        theta = np.linalg.solve(H, g)
    except np.linalg.LinAlgError:
        return np.zeros(3), float("inf")
    e = x - np.einsum("nki,i->nk", A, theta)
    return theta[3:], float(np.einsum("ni,nij,nj->", e, W, e))


def _correlation(frames: Sequence[SurveyFrame], anchors: AnchorMap, max_lag: int) -> float:
    """Variance inflation 1 + 2 sum_k rho_k of successive frames' errors, from the anchors' map residuals.

    Each identified anchor's centre mapped through its frame's pose, minus its map position,
    whitened by its covariance; rho_k the correlation of residuals k frames apart in the same drive,
    summed while positive (initial positive sequence).
    """
    ids = set(anchors.ids)
    series: dict[tuple[int, str], dict[int, np.ndarray]] = {}
    order: dict[int, int] = {}
    for drive in sorted({f.drive for f in frames}):
        ks = sorted((k for k, f in enumerate(frames) if f.drive == drive), key=lambda k: frames[k].stamp)
        for i, k in enumerate(ks):
            order[k] = i
    for k, f in enumerate(frames):
        lab = [j for j, b in enumerate(f.balls) if b.label in ids]
        if not lab:
            continue
        pts = np.array([f.balls[j].position for j in lab])
        covs = np.array([f.balls[j].covariance for j in lab])
        x, S = points_to_map(pts, covs, f.camera_in_map, f.camera_covariance)
        r = np.einsum("nij,nj->ni", _whiten(S), x - np.array([anchors.position(f.balls[j].label) for j in lab]))
        for j, rj in zip(lab, r, strict=True):
            series.setdefault((f.drive, f.balls[j].label), {})[order[k]] = rj
    num = np.zeros(max_lag + 1)
    den = np.zeros(max_lag + 1)
    for s in series.values():
        if len(s) < 4:
            continue
        idx = np.array(sorted(s))
        R = np.array([s[i] for i in idx])
        R = R - R.mean(axis=0)  # the pose's own fit leaves a per-anchor mean; correlation is about the rest
        pos = {int(i): n for n, i in enumerate(idx)}
        for lag in range(max_lag + 1):
            a = [pos[i] for i in idx if i + lag in pos]
            if not a:
                continue
            b = [pos[int(idx[n]) + lag] for n in a]
            num[lag] += float(np.einsum("ni,ni->", R[a], R[b]))
            den[lag] += float(np.einsum("ni,ni->", R[a], R[a]) * 0.5 + np.einsum("ni,ni->", R[b], R[b]) * 0.5)
    if den[0] <= 0:
        return 1.0
    kappa = 1.0
    for lag in range(1, max_lag + 1):
        if den[lag] <= 0:
            break
        rho = num[lag] / den[lag]
        if rho <= 0.0:
            break
        kappa += 2.0 * rho
    return kappa


def _size_trend(z: np.ndarray) -> np.ndarray:
    return np.column_stack([np.ones_like(z), z, z * z])


def _size_reference(
    frames: Sequence[SurveyFrame], anchors: AnchorMap, min_frames: int
) -> tuple[np.ndarray, float, float] | None:
    """What size a ball looks, learnt from the identified anchors: log apparent radius against range
    (a quadratic: blooming grows a close ball, the detector's threshold shrinks a far one), the median
    of each anchor's residuals, and the robust spread of those medians. None with fewer than 3 anchors."""
    ids = set(anchors.ids)
    z, lr, who = [], [], []
    for f in frames:
        for b in f.balls:
            if b.label in ids and math.isfinite(b.radius_m) and b.radius_m > 0:
                z.append(float(np.linalg.norm(b.position)))
                lr.append(math.log(b.radius_m))
                who.append(b.label)
    if len(set(who)) < 3:
        return None
    z, lr = np.array(z), np.array(lr)
    coef = np.linalg.lstsq(_size_trend(z), lr, rcond=None)[0]
    res = lr - _size_trend(z) @ coef
    per: dict[str, list[float]] = {}
    for w, r in zip(who, res, strict=True):
        per.setdefault(w, []).append(float(r))
    med = np.array([np.median(v) for v in per.values() if len(v) >= min_frames])
    if len(med) < 3:
        return None
    c = float(np.median(med))
    return coef, c, float(1.4826 * np.median(np.abs(med - c)))


class _UnionFind:
    def __init__(self, n: int) -> None:
        self.p = list(range(n))

    def find(self, i: int) -> int:
        while self.p[i] != i:
            self.p[i] = self.p[self.p[i]]
            i = self.p[i]
        return i

    def union(self, i: int, j: int) -> None:
        self.p[self.find(i)] = self.find(j)


def _groups(tracks: list[_Track], gate: float, distance: float) -> list[list[_Track]]:
    """Tracks whose means agree within their covariances (chi-square 3 dof) and ``distance``: one object."""
    uf = _UnionFind(len(tracks))
    for i in range(len(tracks)):
        for j in range(i + 1, len(tracks)):
            d = tracks[i].mean - tracks[j].mean
            if d @ d > distance * distance:
                continue
            if d @ np.linalg.solve(tracks[i].cov + tracks[j].cov, d) <= gate:
                uf.union(i, j)
    out: dict[int, list[_Track]] = {}
    for i, tr in enumerate(tracks):
        out.setdefault(uf.find(i), []).append(tr)
    return list(out.values())


def survey(
    frames: Sequence[SurveyFrame],
    anchors: AnchorMap,
    config: SurveyConfig = SurveyConfig(),
    anchor_sigmas: Mapping[str, float] | None = None,
    id_prefix: str = "S",
) -> SurveyResult:
    """New balls (ids ``S001``...), distractors and excluded moving tracks from one or more drives.

    ``anchor_sigmas``: survey standard deviation (m) of some anchors; those are free in the joint
    solve with that prior, the others fixed. Raises SurveyError on unusable input.
    """
    frames = list(frames)
    if not frames:
        raise SurveyError("no frames with a camera pose to survey from")
    _check_frames(frames)
    if anchor_sigmas:
        for aid, s in anchor_sigmas.items():
            if aid not in anchors.ids:
                raise SurveyError(f"anchor_sigmas names {aid!r}, which is not in the anchor map")
            if not (math.isfinite(s) and s > 0):
                raise SurveyError(f"anchor_sigmas[{aid!r}] must be finite and positive, got {s}")
    cfg = config
    drives = sorted({f.drive for f in frames})
    kappas = {d: _correlation([f for f in frames if f.drive == d], anchors, cfg.max_lag) for d in drives}
    gate = chi2_isf(cfg.outlier_p, 3)
    size_ref = _size_reference(frames, anchors, cfg.min_frames)
    balls: list[_Track] = []
    others: list[tuple[_Track, str]] = []
    moving: list[MovingTrack] = []
    known = 0
    for tr in _associate(frames, cfg):
        if len(tr.obs) < cfg.min_frames:
            continue
        kappa = kappas[tr.key[0]]
        tr = _trim(tr, gate * kappa)
        n = len(tr.obs)
        m, P, chi_s = _static_fit(tr.x, tr.S)
        tr.mean, tr.cov = m, P * kappa
        if np.min(np.linalg.norm(anchors.positions - m, axis=1)) < cfg.known_distance:
            known += 1
            continue
        v, chi_v = _velocity_fit(tr.x, tr.S, tr.t)
        speed = float(np.linalg.norm(v))
        if (chi_s - chi_v) / kappa > chi2_isf(cfg.motion_p, 3) and speed > cfg.max_static_speed:
            moving.append(MovingTrack(speed, n))
            continue
        hop = _window_speed(tr, kappa, cfg)
        if hop is not None:  # to and fro: no mean velocity, but it moves from one second to the next
            moving.append(MovingTrack(hop, n))
            continue
        dof = 3 * (n - 1)
        consistent = chi_s / kappa <= chi2_isf(cfg.static_p, max(1, round(dof / kappa)))
        reason = "" if consistent else f"inconsistent ranging (chi2/dof {chi_s / dof:.1f})"
        ok = np.isfinite(tr.radius) & (tr.radius > 0)
        if size_ref is not None and ok.sum() >= cfg.min_frames // 2:
            coef, c, s = size_ref
            r = float(np.median(np.log(tr.radius[ok]) - _size_trend(tr.range[ok]) @ coef))
            if abs(r - c) > cfg.size_sigmas * max(s, cfg.size_floor):
                reason = (reason + "; " if reason else "") + (
                    f"apparent radius {math.exp(r - c):.2f} times an anchor's at the same range"
                )
        if reason:
            others.append((tr, reason))
        else:
            balls.append(tr)
    ball_groups = _groups(balls, gate, 2.0 * anchors.radius)
    distractor_groups = _groups([t for t, _ in others], gate, cfg.conflict_distance)
    why = {id(t): r for t, r in others}
    distractors = []
    for g in distractor_groups:
        distractors.append(_distractor(g, [why[id(t)] for t in g]))
    # A ball group near a distractor that is unlike a ball in size, or seen more often than the ball,
    # is not trusted as an anchor: it joins the distractors. (An inconsistent stretch of a ball's own
    # track, a partly hidden view, does not demote it.)
    kept = []
    for g in ball_groups:
        m = _group_mean(g)
        frames_seen = sum(len(t.obs) for t in g)
        if any(
            np.linalg.norm(m - d.position) < cfg.conflict_distance
            and ("apparent radius" in d.reason or d.frames > frames_seen)
            for d in distractors
        ):
            distractors.append(_distractor(g, ["near a distractor"]))
        else:
            kept.append(g)
    new, poses = _solve(frames, anchors, kept, cfg, kappas, anchor_sigmas or {}, id_prefix)
    return SurveyResult(new, distractors, moving, known, max(kappas.values()), len(frames), poses)


def _window_speed(tr: _Track, kappa: float, cfg: SurveyConfig) -> float | None:
    """The fastest significant move between consecutive windows of ``motion_window_s`` (m/s), or None.

    Each window's fixed-point fit against the next one's, chi-square 3 dof scaled by the error
    correlation, at ``motion_p`` shared over the pairs (Bonferroni); a move counts when it is also
    faster than ``max_static_speed``.
    """
    order = np.argsort(tr.t)
    t = tr.t[order]
    w = np.floor((t - t[0]) / cfg.motion_window_s).astype(int)
    fits = []
    for k in np.unique(w):
        sel = order[w == k]
        if len(sel) >= 3:
            m, P, _ = _static_fit(tr.x[sel], tr.S[sel])
            fits.append((float(tr.t[sel].mean()), m, P * kappa))
    pairs = list(zip(fits, fits[1:], strict=False))
    if not pairs:
        return None
    gate = chi2_isf(cfg.motion_p / len(pairs), 3)
    best = None
    for (ta, ma, Pa), (tb, mb, Pb) in pairs:
        d = mb - ma
        speed = float(np.linalg.norm(d)) / max(tb - ta, 1e-9)
        if speed > cfg.max_static_speed and float(d @ np.linalg.solve(Pa + Pb, d)) > gate:
            best = speed if best is None else max(best, speed)
    return best


def _trim(tr: _Track, gate: float) -> _Track:
    """The track's observations consistent with one fixed point, when they are most of it.

    A tracker may carry a static object's track on to something nearby once the object leaves the
    view (a lamp's track sliding to the next thing on the wall); the fixed point is found from the
    median and the observations within ``gate`` (squared Mahalanobis) of it kept if at least half.
    A moving ball's observations are mostly far from any one point and stay whole.
    """
    m = np.median(tr.x, axis=0)
    inl = np.ones(len(tr.x), bool)
    for _ in range(3):
        e = tr.x - m
        inl = np.einsum("ni,nij,nj->n", e, np.linalg.inv(tr.S), e) <= gate
        if inl.sum() < 3:
            return tr
        m, _, _ = _static_fit(tr.x[inl], tr.S[inl])
    if inl.all() or inl.sum() < 0.5 * len(inl):
        return tr
    idx = np.flatnonzero(inl)
    return _Track(tr.key, [tr.obs[i] for i in idx], tr.x[idx], tr.S[idx], tr.t[idx], tr.radius[idx], tr.range[idx])


def _group_mean(g: list[_Track]) -> np.ndarray:
    m, _, _ = _static_fit(np.concatenate([t.x for t in g]), np.concatenate([t.S for t in g]))
    return m


def _distractor(g: list[_Track], reasons: list[str]) -> Distractor:
    x = np.concatenate([t.x for t in g])
    m = np.median(x, axis=0)
    cov = np.cov(x.T) if len(x) > 1 else np.zeros((3, 3))
    return Distractor(m, cov, len(x), "; ".join(sorted(set(reasons))))


def _solve(
    frames: Sequence[SurveyFrame],
    anchors: AnchorMap,
    groups: list[list[_Track]],
    cfg: SurveyConfig,
    kappas: Mapping[int, float],
    anchor_sigmas: Mapping[str, float],
    id_prefix: str,
) -> tuple[list[SurveyedBall], dict[int, Transform]]:
    """The joint sparse least squares over the poses of the frames that saw new balls and the new points."""
    if not groups:
        return [], {}
    # Observations of new points: (frame, ball, point index).
    new_obs = [(k, j, g) for g, grp in enumerate(groups) for t in grp for k, j in t.obs]
    fidx = sorted({k for k, _, _ in new_obs})
    fpos = {k: i for i, k in enumerate(fidx)}
    aid = list(anchors.ids)
    free_anchor = {a: i for i, a in enumerate(sorted(anchor_sigmas))}
    known_ids = set(aid)
    anc_obs = [(k, j, b.label) for k in fidx for j, b in enumerate(frames[k].balls) if b.label in known_ids]
    M, A, K = len(groups), len(free_anchor), len(fidx)
    R0 = np.array([frames[k].camera_in_map.rotation for k in fidx])
    t0 = np.array([frames[k].camera_in_map.translation for k in fidx])
    X0 = np.array([_group_mean(g) for g in groups])
    Aprior = np.array([anchors.position(a) for a in sorted(anchor_sigmas)]).reshape(-1, 3)
    Asig = np.array([anchor_sigmas[a] for a in sorted(anchor_sigmas)], dtype=float)

    def build(obs_new, obs_anc):
        rows = []
        for k, j, g in obs_new:
            rows.append((fpos[k], frames[k].balls[j], 0, g))
        for k, j, a in obs_anc:
            if a in free_anchor:
                rows.append((fpos[k], frames[k].balls[j], 1, free_anchor[a]))
            else:
                rows.append((fpos[k], frames[k].balls[j], 2, aid.index(a)))
        fi = np.array([r[0] for r in rows], dtype=int)
        kind = np.array([r[2] for r in rows], dtype=int)
        ref = np.array([r[3] for r in rows], dtype=int)
        p = np.array([r[1].position for r in rows], dtype=float)
        C = np.array([r[1].covariance for r in rows], dtype=float)
        S = np.einsum("nij,njk,nlk->nil", R0[fi], C, R0[fi])
        return fi, kind, ref, p, _whiten(S)

    n_pose, n_pt = 6 * K, 3 * M

    def unpack(theta):
        d = theta[:n_pose].reshape(K, 6)
        X = theta[n_pose : n_pose + n_pt].reshape(M, 3)
        Xa = theta[n_pose + n_pt :].reshape(A, 3)
        return d, X, Xa

    def residuals(theta, fi, kind, ref, p, L):
        d, X, Xa = unpack(theta)
        R = np.matmul(rotvec_to_matrix(d[:, 3:]), R0)
        t = t0 + d[:, :3]
        target = np.empty((len(fi), 3))
        target[kind == 0] = X[ref[kind == 0]]
        target[kind == 1] = Xa[ref[kind == 1]]
        target[kind == 2] = anchors.positions[ref[kind == 2]]
        e = np.einsum("nij,nj->ni", R[fi], p) + t[fi] - target
        r = np.einsum("nij,nj->ni", L, e).ravel()
        if A:
            r = np.concatenate([r, ((Xa - Aprior) / Asig[:, None]).ravel()])
        return r

    def sparsity(fi, kind, ref):
        n = len(fi)
        S = sp.lil_matrix((3 * n + 3 * A, n_pose + n_pt + 3 * A), dtype=np.int8)
        for i in range(n):
            r = slice(3 * i, 3 * i + 3)
            S[r, 6 * fi[i] : 6 * fi[i] + 6] = 1
            if kind[i] == 0:
                S[r, n_pose + 3 * ref[i] : n_pose + 3 * ref[i] + 3] = 1
            elif kind[i] == 1:
                S[r, n_pose + n_pt + 3 * ref[i] : n_pose + n_pt + 3 * ref[i] + 3] = 1
        for a in range(A):
            c = n_pose + n_pt + 3 * a
            S[3 * n + 3 * a : 3 * n + 3 * a + 3, c : c + 3] = np.eye(3, dtype=np.int8)
        return S.tocsr()

    theta = np.concatenate([np.zeros(n_pose), X0.ravel(), Aprior.ravel()])
    obs_new, obs_anc = new_obs, anc_obs
    res = None
    for _ in range(2):  # solve, drop improbable observations, solve again
        fi, kind, ref, p, L = build(obs_new, obs_anc)
        res = least_squares(
            residuals,
            theta,
            jac_sparsity=sparsity(fi, kind, ref),
            args=(fi, kind, ref, p, L),
            method="trf",
            x_scale="jac",
            tr_solver="lsmr",
            xtol=1e-10,
            ftol=1e-10,
        )
        theta = res.x
        e2 = res.fun[: 3 * len(fi)].reshape(-1, 3)
        kap = np.array(
            [kappas[frames[k].drive] for k, _, _ in obs_new] + [kappas[frames[k].drive] for k, _, _ in obs_anc]
        )
        bad = np.einsum("ni,ni->n", e2, e2) > chi2_isf(cfg.outlier_p, 3) * kap
        if not bad.any():
            break
        n_new = len(obs_new)
        obs_new = [o for o, b in zip(obs_new, bad[:n_new], strict=True) if not b]
        obs_anc = [o for o, b in zip(obs_anc, bad[n_new:], strict=True) if not b]
    d, X, _ = unpack(theta)
    cov = _point_covariance(sp.csr_matrix(res.jac), K, M, A)
    R = np.matmul(rotvec_to_matrix(d[:, 3:]), R0)
    t = t0 + d[:, :3]
    poses = {k: Transform(R[i], t[i]) for k, i in fpos.items()}
    out = []
    for g in range(M):
        cams = np.array(sorted({fpos[k] for k, _, gg in obs_new if gg == g}))
        # The correlation of successive frames' errors, of the drives that saw it, scales its covariance.
        scale = float(np.mean([kappas[frames[k].drive] for k, _, gg in obs_new if gg == g] or [1.0]))
        C = cov[3 * g : 3 * g + 3, 3 * g : 3 * g + 3] * scale
        C = 0.5 * (C + C.T)
        centres = t[cams] if len(cams) else np.zeros((0, 3))
        sigma = math.sqrt(max(np.linalg.eigvalsh(C)[-1], 0.0))
        out.append(
            SurveyedBall(
                "",
                X[g].copy(),
                C,
                len([1 for _, _, gg in obs_new if gg == g]),
                _spread(centres),
                _view_angle(centres, X[g]),
                sigma < cfg.max_sigma,
            )
        )
    # Ids in map order (along the drive), so a rerun over the same data names them alike.
    out.sort(key=lambda b: tuple(b.position))
    out = [
        SurveyedBall(
            f"{id_prefix}{i + 1:03d}",
            b.position,
            b.covariance,
            b.frames,
            b.baseline_m,
            b.view_angle_deg,
            b.well_determined,
        )
        for i, b in enumerate(out)
    ]
    return out, poses


def _point_covariance(J: sp.csr_matrix, K: int, M: int, A: int) -> np.ndarray:
    """Marginal covariance of the points (and free anchors) from the whitened Jacobian (poses Schur-eliminated)."""
    n_pose = 6 * K
    H = (J.T @ J).tocsr()
    Hpp = H[:n_pose, :n_pose]
    Hpx = H[:n_pose, n_pose:]
    Hxx = H[n_pose:, n_pose:].toarray()
    blocks = []
    for k in range(K):
        B = Hpp[6 * k : 6 * k + 6, 6 * k : 6 * k + 6].toarray()
        blocks.append(np.linalg.pinv(B))
    Binv = sp.block_diag(blocks, format="csr")
    Sx = Hxx - (Hpx.T @ (Binv @ Hpx)).toarray()
    return np.linalg.pinv(0.5 * (Sx + Sx.T))


def _subsample(x: np.ndarray, n: int = 200) -> np.ndarray:
    return x if len(x) <= n else x[np.linspace(0, len(x) - 1, n).astype(int)]


def _spread(centres: np.ndarray) -> float:
    """Largest distance between two camera positions (m)."""
    c = _subsample(centres)
    if len(c) < 2:
        return 0.0
    d = c[:, None, :] - c[None, :, :]
    return float(np.sqrt(np.max(np.einsum("ijk,ijk->ij", d, d))))


def _view_angle(centres: np.ndarray, point: np.ndarray) -> float:
    """Largest angle (deg) between two lines of sight to the point."""
    c = _subsample(centres)
    if len(c) < 2:
        return 0.0
    u = point - c
    u = u / np.linalg.norm(u, axis=1, keepdims=True)
    cos = np.clip(u @ u.T, -1.0, 1.0)
    return float(np.degrees(np.arccos(np.min(cos))))
