"""Pinhole camera with optional Brown-Conrady (plumb-bob) distortion (the paper's Eq. 3 to 6).

Pixel (u, v) and optical-frame point (X, Y, Z) are related through the normalised image
coordinates x = X / Z, y = Y / Z: the lens distorts them to (x_d, y_d) (`distort`), and the
intrinsics map those to pixels, u = fx x_d + cx, v = fy y_d + cy. With zero coefficients (the
default) this is the plain pinhole of Eq. 6. The model and its coefficient order k1, k2, p1, p2, k3
are OpenCV's and ROS camera_info's "plumb_bob".
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from minebl_ros.core.errors import MineblError


class CameraModelError(MineblError, ValueError):
    """Intrinsics or pixel data that cannot describe a camera."""


NO_DISTORTION = (0.0, 0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics with optional plumb-bob (Brown-Conrady) distortion k1, k2, p1, p2, k3."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, ...] = field(default=NO_DISTORTION)

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise CameraModelError(f"image size must be positive, got {self.width}x{self.height}")
        vals = (self.fx, self.fy, self.cx, self.cy)
        if not all(np.isfinite(vals)) or self.fx <= 0 or self.fy <= 0:
            raise CameraModelError(f"focal lengths must be finite and positive, got fx={self.fx} fy={self.fy}")
        dist = tuple(float(d) for d in self.distortion)
        if len(dist) != 5 or not all(np.isfinite(dist)):
            raise CameraModelError(f"distortion must be 5 finite numbers k1, k2, p1, p2, k3, got {self.distortion!r}")
        object.__setattr__(self, "distortion", dist)

    @classmethod
    def d455(
        cls,
        width: int = 848,
        height: int = 480,
        hfov_deg: float = 90.0,
        distortion: tuple[float, ...] = NO_DISTORTION,
    ) -> CameraIntrinsics:
        """D455 colour stream defaults: about 90 degrees horizontal field of view."""
        fx = (width / 2.0) / np.tan(np.radians(hfov_deg) / 2.0)
        return cls(width, height, fx, fx, (width - 1) / 2.0, (height - 1) / 2.0, tuple(distortion))

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def has_distortion(self) -> bool:
        return any(abs(d) > 0.0 for d in self.distortion)

    def pinhole(self) -> CameraIntrinsics:
        """The same camera without distortion."""
        return CameraIntrinsics(self.width, self.height, self.fx, self.fy, self.cx, self.cy)


# ---------------------------------------------------------------------------------------------
# Distortion of normalised coordinates


def distort(x: np.ndarray, y: np.ndarray, dist: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Brown-Conrady distortion of normalised coordinates: (x, y) -> (x_d, y_d)."""
    k1, k2, p1, p2, k3 = dist
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return xd, yd


def distortion_jacobian(x: np.ndarray, y: np.ndarray, dist: tuple[float, ...]) -> np.ndarray:
    """d(x_d, y_d) / d(x, y), shape (..., 2, 2)."""
    k1, k2, p1, p2, k3 = dist
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    d_radial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)  # d radial / d r2
    jxx = radial + 2.0 * x * x * d_radial + 2.0 * p1 * y + 6.0 * p2 * x
    jxy = 2.0 * x * y * d_radial + 2.0 * p1 * x + 2.0 * p2 * y
    jyx = 2.0 * x * y * d_radial + 2.0 * p1 * x + 2.0 * p2 * y
    jyy = radial + 2.0 * y * y * d_radial + 6.0 * p1 * y + 2.0 * p2 * x
    return np.stack([np.stack([jxx, jxy], -1), np.stack([jyx, jyy], -1)], -2)


def undistort(
    xd: np.ndarray, yd: np.ndarray, dist: tuple[float, ...], iterations: int = 30, tol: float = 1e-13
) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`distort` by Newton iterations (vectorised); ~1e-12 for lens-like coefficients."""
    xd = np.asarray(xd, dtype=float)
    yd = np.asarray(yd, dtype=float)
    if not any(dist):
        return xd.copy(), yd.copy()
    x, y = xd.copy(), yd.copy()
    for _ in range(iterations):
        fx_, fy_ = distort(x, y, dist)
        ex, ey = fx_ - xd, fy_ - yd
        if float(np.max(np.abs(ex), initial=0.0)) < tol and float(np.max(np.abs(ey), initial=0.0)) < tol:
            break
        j = distortion_jacobian(x, y, dist)
        det = j[..., 0, 0] * j[..., 1, 1] - j[..., 0, 1] * j[..., 1, 0]
        det = np.where(np.abs(det) < 1e-12, 1e-12, det)
        x = x - (j[..., 1, 1] * ex - j[..., 0, 1] * ey) / det
        y = y - (-j[..., 1, 0] * ex + j[..., 0, 0] * ey) / det
    return x, y


# ---------------------------------------------------------------------------------------------
# Pixels <-> normalised coordinates <-> points


def normalized_to_pixels(
    x: np.ndarray, y: np.ndarray, intr: CameraIntrinsics, *, apply_distortion: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """Undistorted normalised coordinates to pixels, through the lens distortion unless told not to."""
    if apply_distortion and intr.has_distortion:
        x, y = distort(x, y, intr.distortion)
    return intr.fx * np.asarray(x, dtype=float) + intr.cx, intr.fy * np.asarray(y, dtype=float) + intr.cy


def pixels_to_normalized(
    u: np.ndarray, v: np.ndarray, intr: CameraIntrinsics, *, remove_distortion: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """Pixels to undistorted normalised coordinates (the ray through the pixel has direction (x, y, 1))."""
    xd = (np.asarray(u, dtype=float) - intr.cx) / intr.fx
    yd = (np.asarray(v, dtype=float) - intr.cy) / intr.fy
    if remove_distortion and intr.has_distortion:
        return undistort(xd, yd, intr.distortion)
    return xd, yd


def undistort_pixels(u: np.ndarray, v: np.ndarray, intr: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Where pixels (u, v) of the distorted image land in the same camera without distortion."""
    x, y = pixels_to_normalized(u, v, intr)
    return intr.fx * x + intr.cx, intr.fy * y + intr.cy


def project(points: np.ndarray, intr: CameraIntrinsics, *, apply_distortion: bool = True) -> np.ndarray:
    """Project optical-frame points (N, 3) to pixels (N, 2): Eq. 6 left, then the intrinsics' distortion."""
    p = np.atleast_2d(np.asarray(points, dtype=float))
    z = p[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        x, y = p[:, 0] / z, p[:, 1] / z
    u, v = normalized_to_pixels(x, y, intr, apply_distortion=apply_distortion)
    return np.stack([u, v], axis=1)


def back_project(
    u: np.ndarray, v: np.ndarray, z: np.ndarray, intr: CameraIntrinsics, *, remove_distortion: bool = True
) -> np.ndarray:
    """Pixels and depths to optical-frame points (N, 3): Eq. 6 right, after removing the distortion."""
    x, y = pixels_to_normalized(u, v, intr, remove_distortion=remove_distortion)
    z = np.asarray(z, dtype=float)
    return np.stack([z * x, z * y, z * np.ones_like(x)], axis=-1)


def pixel_rays(intr: CameraIntrinsics) -> np.ndarray:
    """Unit-z ray directions (H, W, 3) for every pixel centre: (x/z, y/z, 1), distortion removed."""
    uu, vv = np.meshgrid(np.arange(intr.width, dtype=float), np.arange(intr.height, dtype=float))
    x, y = pixels_to_normalized(uu, vv, intr)
    return np.stack([x, y, np.ones_like(x)], axis=-1)
