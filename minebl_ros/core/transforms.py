"""Rigid transforms between the map, base_link and camera optical frames."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from minebl_ros.core.errors import MineblError


class TransformError(MineblError, ValueError):
    """A transform given as numbers is malformed."""


@dataclass(frozen=True)
class Transform:
    """Pose of a child frame in a parent frame: p_parent = R @ p_child + t."""

    rotation: np.ndarray
    translation: np.ndarray

    @classmethod
    def identity(cls) -> Transform:
        return cls(np.eye(3), np.zeros(3))

    @classmethod
    def from_xyzquat(cls, values: Sequence[float]) -> Transform:
        """Build from (x, y, z, qx, qy, qz, qw); the quaternion is normalised."""
        v = np.asarray(values, dtype=float).reshape(-1)
        if v.shape != (7,):
            raise TransformError(f"expected 7 values (x, y, z, qx, qy, qz, qw), got {v.size}")
        if not np.all(np.isfinite(v)):
            raise TransformError(f"transform contains NaN or inf: {v.tolist()}")
        q = v[3:]
        n = np.linalg.norm(q)
        if n < 1e-9:
            raise TransformError(f"quaternion has zero norm: {q.tolist()}")
        return cls(Rotation.from_quat(q / n).as_matrix(), v[:3].copy())

    def quaternion(self) -> np.ndarray:
        """Rotation as (qx, qy, qz, qw) with qw >= 0."""
        q = Rotation.from_matrix(self.rotation).as_quat()
        return -q if q[3] < 0 else q

    def to_xyzquat(self) -> np.ndarray:
        return np.concatenate([self.translation, self.quaternion()])

    def inverse(self) -> Transform:
        rt = self.rotation.T
        return Transform(rt, -rt @ self.translation)

    def __matmul__(self, other: Transform) -> Transform:
        """Compose: (a @ b) maps b's child frame into a's parent frame."""
        return Transform(
            self.rotation @ other.rotation,
            self.rotation @ other.translation + self.translation,
        )

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Map points (N, 3) or (3,) from the child frame to the parent frame."""
        p = np.asarray(points, dtype=float)
        return p @ self.rotation.T + self.translation

    def yaw(self) -> float:
        """Heading about the parent z axis (rad)."""
        return float(np.arctan2(self.rotation[1, 0], self.rotation[0, 0]))


def yaw_to_rotation(yaw: float, pitch: float = 0.0, roll: float = 0.0) -> np.ndarray:
    """Rotation matrix from intrinsic z-y-x (yaw, pitch, roll) angles."""
    return Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_matrix()


# Camera optical frame (z forward, x right, y down) expressed in a body frame
# (x forward, y left, z up): optical z -> body x, optical x -> body -y, optical y -> body -z.
OPTICAL_IN_BODY = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
