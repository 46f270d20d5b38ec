"""Camera and robot 6-DoF pose from anchors measured in the camera frame, with covariance.

Pose covariances here are 6x6 over [x, y, z, rx, ry, rz]: a translation perturbation in the parent
(map) frame and a small-angle rotation about the parent's fixed X, Y, Z axes, applied on the left:
``R = Exp([rx, ry, rz]) @ R_hat``, ``t = t_hat + [x, y, z]``. That is the convention of a
geometry_msgs/PoseWithCovariance whose rotation covariance is about the fixed map axes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from minebl_ros.core.transforms import Transform

MIN_POINTS = 3
COLLINEAR_RCOND = 1e-4
"""Points whose second principal RMS extent is below this fraction of the first count as collinear."""

MIN_POINT_VARIANCE = 1e-3**2
"""Floor (m^2) on a point variance estimated from residuals, so exact data do not give a zero covariance."""

GN_MAX_ITERATIONS = 10
GN_TOLERANCE = 1e-10


class PoseError(ValueError):
    """Point sets or covariances from which no rigid pose can be estimated."""


@dataclass(frozen=True, eq=False)
class PoseEstimate:
    """Camera optical frame in the map, its 6x6 covariance (module convention) and fit quality.

    ``rms_residual`` is the RMS of |R p_i + t - a_i| over the points (m).
    """

    transform: Transform
    covariance: np.ndarray
    rms_residual: float
    num_points: int


def rigid_align(src: np.ndarray, dst: np.ndarray, weights: np.ndarray | None = None) -> Transform:
    """Rotation and translation (no scale) with dst ~ R @ src + t, by weighted Kabsch/Umeyama.

    Needs at least 3 points with positive weight, not collinear in either set; raises PoseError.
    """
    s, d = _points("src", src), _points("dst", dst)
    if s.shape != d.shape:
        raise PoseError(f"src has shape {s.shape} but dst has shape {d.shape}")
    w = _weights(weights, len(s))
    _check_spread("src", s, w)
    _check_spread("dst", d, w)
    ws = w / w.sum()
    cs, cd = ws @ s, ws @ d
    H = ((s - cs) * ws[:, None]).T @ (d - cd)
    u, _, vt = np.linalg.svd(H)
    fix = np.diag([1.0, 1.0, np.sign(np.linalg.det(vt.T @ u.T))])
    R = vt.T @ fix @ u.T
    return Transform(R, cd - R @ cs)


def estimate_camera_pose(
    points_cam: np.ndarray, anchors_map: np.ndarray, point_covariances: np.ndarray | None = None
) -> PoseEstimate:
    """Camera optical frame in the map from anchors seen at points_cam (N, 3) and known at anchors_map.

    Starts from :func:`rigid_align` and refines by Gauss-Newton on the Mahalanobis residuals
    R p_i + t - a_i with covariance R C_i R^T (C_i the point's covariance in the camera frame;
    anchor positions are taken as exact). The covariance is (J^T W J)^-1 at the solution. When
    ``point_covariances`` is None the points get one isotropic variance estimated from the
    residuals with 3N - 6 >= 3 degrees of freedom (floored at MIN_POINT_VARIANCE); the isotropic
    fit is already optimal, so no refinement runs then.
    """
    p, a = _points("points_cam", points_cam), _points("anchors_map", anchors_map)
    if p.shape != a.shape:
        raise PoseError(f"points_cam has shape {p.shape} but anchors_map has shape {a.shape}")
    n = len(p)
    C = None if point_covariances is None else _covariances(point_covariances, n)
    T = rigid_align(p, a, None if C is None else 1.0 / np.trace(C, axis1=1, axis2=2))
    R, t = T.rotation, T.translation
    if C is None:
        e = p @ R.T + t - a
        sigma2 = max(float(np.sum(e**2)) / (3 * n - 6), MIN_POINT_VARIANCE)
        C = np.broadcast_to(sigma2 * np.eye(3), (n, 3, 3))
    else:
        for _ in range(GN_MAX_ITERATIONS):
            J, e, cov_map = _linearise(R, t, p, a, C)
            H, g = _normal_equations(J, e, cov_map)
            delta = -np.linalg.solve(H, g)
            R = Rotation.from_rotvec(delta[3:]).as_matrix() @ R
            t = t + delta[:3]
            if np.linalg.norm(delta) < GN_TOLERANCE:
                break
    J, e, cov_map = _linearise(R, t, p, a, C)
    H, _ = _normal_equations(J, e, cov_map)
    cov = np.linalg.inv(H)
    rms = float(np.sqrt(np.mean(np.sum(e**2, axis=1))))
    return PoseEstimate(Transform(R, t), 0.5 * (cov + cov.T), rms, n)


def compose_base_pose(
    camera_in_map: Transform, camera_in_base: Transform, cov_camera: np.ndarray
) -> tuple[Transform, np.ndarray]:
    """base_link in map, map_T_base = map_T_cam @ inverse(base_T_cam), with its 6x6 covariance.

    The extrinsic is fixed, so the map-frame rotation perturbation carries over unchanged and the
    translation picks up the lever arm l (camera position minus base position, map frame):
    d t_base = d t_cam - [d theta]_x l = d t_cam + [l]_x d theta.
    """
    P = np.asarray(cov_camera, dtype=float)
    if P.shape != (6, 6):
        raise PoseError(f"cov_camera must have shape (6, 6), got {P.shape}")
    if not np.all(np.isfinite(P)):
        raise PoseError("cov_camera contains NaN or inf")
    base_in_map = camera_in_map @ camera_in_base.inverse()
    lever = camera_in_map.translation - base_in_map.translation
    G = np.eye(6)
    G[:3, 3:] = _skew(lever)
    cov = G @ P @ G.T
    return base_in_map, 0.5 * (cov + cov.T)


def pose_error(estimate: Transform, truth: Transform) -> np.ndarray:
    """6-vector [dx, dy, dz, rx, ry, rz] with estimate = Exp(r) @ truth, in the module convention."""
    rot = Rotation.from_matrix(estimate.rotation @ truth.rotation.T).as_rotvec()
    return np.concatenate([estimate.translation - truth.translation, rot])


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _linearise(
    R: np.ndarray, t: np.ndarray, p: np.ndarray, a: np.ndarray, C: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Residuals (N, 3), their Jacobians (N, 3, 6) in the module convention, and map-frame covariances."""
    q = p @ R.T
    e = q + t - a
    J = np.zeros((len(p), 3, 6))
    J[:, :, :3] = np.eye(3)
    J[:, 0, 4], J[:, 0, 5] = q[:, 2], -q[:, 1]
    J[:, 1, 3], J[:, 1, 5] = -q[:, 2], q[:, 0]
    J[:, 2, 3], J[:, 2, 4] = q[:, 1], -q[:, 0]
    return J, e, R @ C @ R.T


def _normal_equations(J: np.ndarray, e: np.ndarray, cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    W = np.linalg.inv(cov)
    JtW = np.einsum("nki,nkl->nil", J, W)
    return np.einsum("nil,nlj->ij", JtW, J), np.einsum("nil,nl->i", JtW, e)


def _points(name: str, value: np.ndarray) -> np.ndarray:
    try:
        p = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise PoseError(f"{name} must be numeric: {exc}") from None
    if p.ndim != 2 or p.shape[1] != 3:
        raise PoseError(f"{name} must have shape (N, 3), got {p.shape}")
    if len(p) < MIN_POINTS:
        raise PoseError(f"{name} has {len(p)} points; a rigid pose needs at least {MIN_POINTS}")
    bad = np.flatnonzero(~np.all(np.isfinite(p), axis=1))
    if bad.size:
        raise PoseError(f"{name}[{bad[0]}] = {p[bad[0]].tolist()} is not finite")
    return p


def _weights(weights: np.ndarray | None, n: int) -> np.ndarray:
    if weights is None:
        return np.ones(n)
    w = np.asarray(weights, dtype=float)
    if w.shape != (n,):
        raise PoseError(f"weights must have shape ({n},), got {w.shape}")
    if not np.all(np.isfinite(w)) or np.any(w < 0.0):
        raise PoseError(f"weights must be finite and non-negative, got {w.tolist()}")
    if np.count_nonzero(w) < MIN_POINTS:
        raise PoseError(f"only {np.count_nonzero(w)} points have positive weight; need at least {MIN_POINTS}")
    return w


def _check_spread(name: str, p: np.ndarray, w: np.ndarray) -> None:
    """Raise PoseError when the weighted points are collinear (or coincide): rotation undetermined."""
    ws = w / w.sum()
    centred = (p - ws @ p) * np.sqrt(ws)[:, None]
    s = np.linalg.svd(centred, compute_uv=False)
    if s[0] <= 1e-12 or s[1] < COLLINEAR_RCOND * s[0]:
        raise PoseError(
            f"{name} points are collinear or coincide (RMS extents {s[0]:.3g}, {s[1]:.3g} m): "
            "the rotation about their line is undetermined"
        )


def _covariances(value: np.ndarray, n: int) -> np.ndarray:
    try:
        C = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise PoseError(f"point_covariances must be numeric: {exc}") from None
    if C.shape != (n, 3, 3):
        raise PoseError(f"point_covariances must have shape ({n}, 3, 3), got {C.shape}")
    bad = np.flatnonzero(~np.all(np.isfinite(C), axis=(1, 2)))
    if bad.size:
        raise PoseError(f"point_covariances[{bad[0]}] is not finite")
    asym = np.flatnonzero(np.max(np.abs(C - C.transpose(0, 2, 1)), axis=(1, 2)) > 1e-9 * np.max(np.abs(C)))
    if asym.size:
        raise PoseError(f"point_covariances[{asym[0]}] is not symmetric")
    not_pd = np.flatnonzero(np.linalg.eigvalsh(C)[:, 0] <= 0.0)
    if not_pd.size:
        raise PoseError(f"point_covariances[{not_pd[0]}] is not positive definite")
    return C
