"""Camera and robot 6-DoF pose from anchors measured in the camera frame, with covariance.

Pose covariances here are 6x6 over [x, y, z, rx, ry, rz]: a translation perturbation in the parent
(map) frame and a small-angle rotation about the parent's fixed X, Y, Z axes, applied on the left:
``R = Exp([rx, ry, rz]) @ R_hat``, ``t = t_hat + [x, y, z]``. That is the convention of a
geometry_msgs/PoseWithCovariance whose rotation covariance is about the fixed map axes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from minebl_ros.core.arrays import skew
from minebl_ros.core.errors import MineblError
from minebl_ros.core.transforms import Transform

MIN_POINTS = 3
COLLINEAR_RCOND = 1e-4
"""Points whose second principal RMS extent is below this fraction of the first count as collinear."""

MIN_POINT_VARIANCE = 1e-3**2
"""Floor (m^2) on a point variance estimated from residuals, so exact data do not give a zero covariance."""

GN_MAX_ITERATIONS = 10
GN_TOLERANCE = 1e-10
GN_STEP_CHI2 = 1e-6
"""The refinement stops when a step is shorter than GN_TOLERANCE or its length in the estimate's own
uncertainty (delta^T H delta) falls below this: a thousandth of a sigma, far below what it can matter."""


class PoseError(MineblError, ValueError):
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
        C_inv = np.broadcast_to(np.eye(3) / sigma2, (n, 3, 3))
    else:
        # Whitened residuals: with C_i^-1 = L_i L_i^T, the map-frame weight (R C_i R^T)^-1 is
        # (R L_i)(R L_i)^T, and as [R p]_x = R [p]_x R^T the whitened Jacobian L_i^T R^T J_i is
        # [M_i R^T, K_i R^T] with M_i = L_i^T and K_i = -M_i [p_i]_x fixed over the iterations. Each
        # step is then two (3N, 3) x (3, 3) products and H = A^T A, g = A^T r (the same normal
        # equations as sum J^T W J, without building the (N, 3, 6) Jacobians every iteration).
        M = np.linalg.cholesky(np.linalg.inv(C)).transpose(0, 2, 1)
        K = -np.matmul(M, skew(p)).reshape(3 * n, 3)
        for _ in range(GN_MAX_ITERATIONS):
            H, g = _whitened_normal_equations(M, K, R, t, p, a)
            delta = -np.linalg.solve(H, g)
            R = rotvec_to_matrix(delta[3:]) @ R
            t = t + delta[:3]
            if float(delta @ H @ delta) < GN_STEP_CHI2 or float(delta @ delta) < GN_TOLERANCE**2:
                break
    e = p @ R.T + t - a
    if C is None:
        J, _ = _linearise(R, t, p, a)
        H, _ = _normal_equations(J, e, R @ C_inv @ R.T)
    else:
        H, _ = _whitened_normal_equations(M, K, R, t, p, a)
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
    G[:3, 3:] = skew(lever)
    cov = G @ P @ G.T
    return base_in_map, 0.5 * (cov + cov.T)


def pose_error(estimate: Transform, truth: Transform) -> np.ndarray:
    """6-vector [dx, dy, dz, rx, ry, rz] with estimate = Exp(r) @ truth, in the module convention."""
    rot = matrix_to_rotvec(estimate.rotation @ truth.rotation.T)
    return np.concatenate([estimate.translation - truth.translation, rot])


# Rotation vector <-> matrix for single 3-vectors and stacks, with scipy's Rotation formulas (through the
# unit quaternion, Taylor series below 1e-3 rad) but without building Rotation objects, which cost
# tens of microseconds each in the per-frame Gauss-Newton loops.


def _quaternion_matrix(x, y, z, w):
    x2, y2, z2, w2 = x * x, y * y, z * z, w * w
    xy, zw, xz, yw, yz, xw = x * y, z * w, x * z, y * w, y * z, x * w
    return (
        (x2 - y2 - z2 + w2, 2 * (xy - zw), 2 * (xz + yw)),
        (2 * (xy + zw), -x2 + y2 - z2 + w2, 2 * (yz - xw)),
        (2 * (xz - yw), 2 * (yz + xw), -x2 - y2 + z2 + w2),
    )


def rotvec_to_matrix(rotvec: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of a rotation vector (3,), or (H, 3, 3) of a stack (H, 3): Exp([w]_x)."""
    v = np.asarray(rotvec, dtype=float)
    if v.ndim == 1:
        x, y, z = float(v[0]), float(v[1]), float(v[2])
        angle = math.sqrt(x * x + y * y + z * z)
        if angle <= 1e-3:
            a2 = angle * angle
            s = 0.5 - a2 / 48 + a2 * a2 / 3840
        else:
            s = math.sin(angle / 2) / angle
        return np.array(_quaternion_matrix(x * s, y * s, z * s, math.cos(angle / 2)))
    angle = np.sqrt(np.einsum("hi,hi->h", v, v))
    small = angle <= 1e-3
    a2 = angle * angle
    s = np.where(small, 0.5 - a2 / 48 + a2 * a2 / 3840, np.sin(angle / 2) / np.where(small, 1.0, angle))
    rows = _quaternion_matrix(v[:, 0] * s, v[:, 1] * s, v[:, 2] * s, np.cos(angle / 2))
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def matrix_to_quaternion(matrix: np.ndarray) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w) of a rotation matrix (3, 3) by Shepperd's method, either sign."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = np.asarray(matrix, dtype=float).tolist()
    tr = m00 + m11 + m22
    choice = max(range(4), key=(m00, m11, m22, tr).__getitem__)
    if choice == 0:
        q = [1 - tr + 2 * m00, m10 + m01, m20 + m02, m21 - m12]
    elif choice == 1:
        q = [m10 + m01, 1 - tr + 2 * m11, m21 + m12, m02 - m20]
    elif choice == 2:
        q = [m20 + m02, m21 + m12, 1 - tr + 2 * m22, m10 - m01]
    else:
        q = [m21 - m12, m02 - m20, m10 - m01, 1 + tr]
    norm = math.sqrt(sum(c * c for c in q))
    x, y, z, w = (c / norm for c in q)
    return x, y, z, w


def matrix_to_rotvec(matrix: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) of a rotation matrix (3, 3): Log, angle in [0, pi]."""
    x, y, z, w = matrix_to_quaternion(matrix)
    if w < 0 or (w == 0 and next((c for c in (x, y, z) if c != 0), 0.0) < 0):
        x, y, z, w = -x, -y, -z, -w
    angle = 2 * math.atan2(math.sqrt(x * x + y * y + z * z), w)
    if angle <= 1e-3:
        a2 = angle * angle
        scale = 2 + a2 / 12 + 7 * a2 * a2 / 2880
    else:
        scale = angle / math.sin(angle / 2)
    return np.array([scale * x, scale * y, scale * z])


def _linearise(R: np.ndarray, t: np.ndarray, p: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Jacobians (N, 3, 6) of the residuals in the module convention, and the residuals (N, 3)."""
    q = p @ R.T
    e = q + t - a
    J = np.zeros((len(p), 3, 6))
    J[:, :, :3] = np.eye(3)
    J[:, 0, 4], J[:, 0, 5] = q[:, 2], -q[:, 1]
    J[:, 1, 3], J[:, 1, 5] = -q[:, 2], q[:, 0]
    J[:, 2, 3], J[:, 2, 4] = q[:, 1], -q[:, 0]
    return J, e


def _whitened_normal_equations(
    M: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray, p: np.ndarray, a: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """J^T W J and J^T W e from the whitened Jacobian [M_i R^T, K_i R^T] (M (N, 3, 3), K stacked
    (3N, 3)) and residuals M_i (p_i + R^T (t - a_i))."""
    Rt = R.T
    A = np.hstack((M.reshape(-1, 3) @ Rt, K @ Rt))
    r = np.matmul(M, (p + (t - a) @ R)[:, :, None]).reshape(-1)
    return A.T @ A, A.T @ r


def _normal_equations(J: np.ndarray, e: np.ndarray, W: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """J^T W J and J^T W e, W (N, 3, 3) the residuals' map-frame weights (inverse covariances)."""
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
