"""Pinhole camera intrinsics, projection and back-projection (the paper's Eq. 3 to 6)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


class CameraModelError(ValueError):
    """Intrinsics or pixel data that cannot describe a camera."""


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics with optional plumb-bob (Brown-Conrady) distortion k1, k2, p1, p2, k3."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, ...] = field(default=(0.0, 0.0, 0.0, 0.0, 0.0))

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise CameraModelError(f"image size must be positive, got {self.width}x{self.height}")
        vals = (self.fx, self.fy, self.cx, self.cy)
        if not all(np.isfinite(vals)) or self.fx <= 0 or self.fy <= 0:
            raise CameraModelError(
                f"focal lengths must be finite and positive, got fx={self.fx} fy={self.fy}"
            )

    @classmethod
    def d455(cls, width: int = 848, height: int = 480, hfov_deg: float = 90.0) -> CameraIntrinsics:
        """D455 colour stream defaults: about 90 degrees horizontal field of view."""
        fx = (width / 2.0) / np.tan(np.radians(hfov_deg) / 2.0)
        return cls(width, height, fx, fx, (width - 1) / 2.0, (height - 1) / 2.0)

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def has_distortion(self) -> bool:
        return any(abs(d) > 0.0 for d in self.distortion)


def project(points: np.ndarray, intr: CameraIntrinsics) -> np.ndarray:
    """Project optical-frame points (N, 3) to pixels (N, 2), Eq. 6 left; no distortion."""
    p = np.atleast_2d(np.asarray(points, dtype=float))
    z = p[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = intr.fx * p[:, 0] / z + intr.cx
        v = intr.fy * p[:, 1] / z + intr.cy
    return np.stack([u, v], axis=1)


def back_project(u: np.ndarray, v: np.ndarray, z: np.ndarray, intr: CameraIntrinsics) -> np.ndarray:
    """Pixels and depths to optical-frame points (N, 3), Eq. 6 right."""
    u = np.asarray(u, dtype=float)
    v = np.asarray(v, dtype=float)
    z = np.asarray(z, dtype=float)
    x = z * (u - intr.cx) / intr.fx
    y = z * (v - intr.cy) / intr.fy
    return np.stack([x, y, z], axis=-1)


def pixel_rays(intr: CameraIntrinsics) -> np.ndarray:
    """Unit-z ray directions (H, W, 3) for every pixel centre: (x/z, y/z, 1)."""
    us = (np.arange(intr.width, dtype=float) - intr.cx) / intr.fx
    vs = (np.arange(intr.height, dtype=float) - intr.cy) / intr.fy
    uu, vv = np.meshgrid(us, vs)
    return np.stack([uu, vv, np.ones_like(uu)], axis=-1)
