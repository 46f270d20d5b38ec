"""The camera's pose between fixes: a constant-velocity prediction, priors and the motion between two stamps.

Pose covariances follow :mod:`minebl_ros.core.pose`: 6x6 over [x, y, z, rx, ry, rz], a left
perturbation about the fixed map axes.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from minebl_ros.core.arrays import skew
from minebl_ros.core.pose import matrix_to_rotvec, rotvec_to_matrix
from minebl_ros.core.stats import chi2_isf
from minebl_ros.core.transforms import Transform
from minebl_ros.core.types import PosePrior


class PosePredictor(Protocol):
    """Anything that predicts the camera pose at a stamp (an AnchorIdentifier, a MotionPredictor)."""

    def predict(self, stamp: float) -> PosePrior | None: ...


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


def camera_motion(identifier: PosePredictor, last: float | None, now: float) -> Transform | None:
    """The camera's motion from stamp ``last`` to ``now`` (points p_now = T p_last) as the
    identifier's pose track predicts it; None without a track covering both stamps."""
    if last is None or now < last:
        return None
    a, b = identifier.predict(last), identifier.predict(now)
    if a is None or b is None:
        return None
    return b.camera_in_map.inverse() @ a.camera_in_map
