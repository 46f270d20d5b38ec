"""Self-calibration of the stereo camera's disparity offset from the identified anchors' surveyed geometry."""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from minebl_ros.core.pose import PoseError, rigid_align
from minebl_ros.core.stats import chi2_isf

_EYE3 = np.eye(3)


@dataclass(frozen=True)
class OffsetConfig:
    """Self-calibration of a constant disparity offset (a stereo camera's commonest calibration error).

    The offset biases depth by z^2 delta / (f B), which grows with range, so the anchors' surveyed
    geometry reveals it: each frame with at least ``min_anchors`` identified anchors gives one
    estimate from a joint fit of the camera pose and the offset; frames are fused by a Kalman
    filter whose offset may drift by ``drift_px_per_sqrt_s``. A frame whose fit is improbable
    (chi-square p below ``consistency_p``) or whose estimate disagrees with the running one by more
    than ``gate_sigma`` is ignored.
    """

    prior_sigma_px: float = 0.1
    drift_px_per_sqrt_s: float = 0.001
    min_anchors: int = 4
    consistency_p: float = 1e-4
    gate_sigma: float = 4.0
    iterations: int = 4


class OffsetUpdate(NamedTuple):
    """One frame's offset estimate (px) and its variance, and whether it was fused."""

    estimate: float
    variance: float
    used: bool
    reason: str


class DisparityOffsetEstimator:
    """Running estimate of the disparity offset (px) from identified anchors; see :class:`OffsetConfig`."""

    def __init__(self, config: OffsetConfig = OffsetConfig()) -> None:
        self.config = config
        self.value = 0.0
        self.variance = config.prior_sigma_px**2
        self._stamp: float | None = None

    def reset(self) -> None:
        self.value, self.variance, self._stamp = 0.0, self.config.prior_sigma_px**2, None

    def update(
        self,
        points: np.ndarray,
        covariances: np.ndarray,
        map_positions: np.ndarray,
        focal_baseline: float,
        stamp: float,
    ) -> OffsetUpdate:
        """Fuse one frame: anchors' centres in the camera (already corrected by the current value,
        with covariances that include its variance) against their map positions."""
        cfg = self.config
        p = np.asarray(points, float).reshape(-1, 3)
        m = np.asarray(map_positions, float).reshape(-1, 3)
        n = len(p)
        if self._stamp is not None and stamp > self._stamp:
            self.variance += cfg.drift_px_per_sqrt_s**2 * (stamp - self._stamp)
        self._stamp = stamp
        if n < cfg.min_anchors:
            return OffsetUpdate(float("nan"), float("nan"), False, f"{n} anchors, need {cfg.min_anchors}")
        g = p * (p[:, 2:3] / focal_baseline)  # d p / d offset, along each ray
        C = np.asarray(covariances, float).reshape(n, 3, 3) - self.variance * g[:, :, None] * g[:, None, :]
        try:
            W = np.linalg.inv(C + 1e-12 * _EYE3)
            T = rigid_align(m, p)  # map -> camera
        except (np.linalg.LinAlgError, PoseError) as exc:
            return OffsetUpdate(float("nan"), float("nan"), False, f"no fit: {exc}")
        A, b, delta = T.rotation.copy(), T.translation.copy(), 0.0
        J = np.zeros((n, 3, 7))  # the translation and offset columns stay; the rotation's follow q
        J[:, :, 3:6] = _EYE3
        J[:, :, 6] = -g
        for _ in range(cfg.iterations):
            q = m @ A.T + b
            e = q - p - g * delta
            J[:, 0, 1], J[:, 0, 2] = q[:, 2], -q[:, 1]
            J[:, 1, 0], J[:, 1, 2] = -q[:, 2], q[:, 0]
            J[:, 2, 0], J[:, 2, 1] = q[:, 1], -q[:, 0]
            H = np.einsum("nki,nkl,nlj->ij", J, W, J)
            r = np.einsum("nki,nkl,nl->i", J, W, e)
            try:
                step = -np.linalg.solve(H, r)
            except np.linalg.LinAlgError:
                return OffsetUpdate(float("nan"), float("nan"), False, "degenerate anchor geometry")
            w, beta = step[:3], step[3:6]
            K = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
            IK = _EYE3 + K
            U, _, Vt = np.linalg.svd(IK)
            A, b = U @ Vt @ A, IK @ b + beta
            delta += step[6]
        q = m @ A.T + b
        e = q - p - g * delta
        chi2 = float(np.einsum("ni,nij,nj->", e, W, e))
        dof = 3 * n - 7
        var = float(np.linalg.inv(H)[6, 6])
        if dof > 0 and chi2 > chi2_isf(cfg.consistency_p, dof):
            return OffsetUpdate(delta, var, False, f"anchor fit improbable (chi2 {chi2:.1f}, {dof} dof)")
        if delta * delta > cfg.gate_sigma**2 * (var + self.variance):
            return OffsetUpdate(delta, var, False, f"estimate {delta:+.3f} px disagrees with the running one")
        k = self.variance / (self.variance + var)
        self.value += k * delta
        self.variance *= 1.0 - k
        return OffsetUpdate(delta, var, True, "")
