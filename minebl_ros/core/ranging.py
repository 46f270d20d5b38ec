"""Ball centres from aligned depth, their covariances, and ranges between nodes (Eq. 6 and 7).

A retroreflective ball's depth pixels lie on its front surface, and its saturated centre often has
no depth at all. Each valid pixel on the ball at lateral offset rho from the centre ray sees the
surface at depth z_c - sqrt(r^2 - rho^2), so adding that offset back gives one estimate of the
centre depth z_c per pixel; a robust median over the pixels rejects background at the depth edge.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from minebl_ros.core.camera_model import CameraIntrinsics, back_project

D455_BASELINE_M = 0.095


class RangingError(ValueError):
    """Depth or detection input that cannot be ranged."""


@dataclass(frozen=True)
class RangingParams:
    """Physical and robustness parameters of ball-centre estimation."""

    ball_radius: float = 0.035
    baseline: float = D455_BASELINE_M
    disparity_sigma_px: float = 0.08
    centre_sigma_px: float = 0.35
    min_depth: float = 0.3
    max_depth: float = 10.0
    min_pixels: int = 3
    window_scale: float = 1.0


class NodeMeasurement(NamedTuple):
    """One ball centre in the camera optical frame."""

    u: float
    v: float
    position: np.ndarray
    covariance: np.ndarray
    num_pixels: int


class Range(NamedTuple):
    """Distance between two measured nodes and its variance."""

    range: float
    variance: float


def stereo_depth_sigma(z: np.ndarray | float, fx: float, params: RangingParams) -> np.ndarray:
    """Per-pixel depth noise of a stereo camera: sigma_z = z^2 sigma_d / (f B)."""
    return np.asarray(z, dtype=float) ** 2 * params.disparity_sigma_px / (fx * params.baseline)


def measure_node(
    u: float,
    v: float,
    radius_px: float,
    depth_m: np.ndarray,
    intr: CameraIntrinsics,
    params: RangingParams = RangingParams(),
) -> NodeMeasurement | None:
    """Estimate the centre of the ball detected at (u, v); None when too few valid depth pixels."""
    h, w = depth_m.shape
    if not (np.isfinite(u) and np.isfinite(v) and np.isfinite(radius_px)) or radius_px <= 0:
        raise RangingError(f"detection must have finite centre and positive radius, got ({u}, {v}, {radius_px})")
    if not (0 <= u < w and 0 <= v < h):
        raise RangingError(f"detection centre ({u:.1f}, {v:.1f}) lies outside the {w}x{h} depth image")
    rwin = max(1.0, radius_px * params.window_scale)
    u0, u1 = max(0, int(np.floor(u - rwin))), min(w, int(np.ceil(u + rwin)) + 1)
    v0, v1 = max(0, int(np.floor(v - rwin))), min(h, int(np.ceil(v + rwin)) + 1)
    patch = depth_m[v0:v1, u0:u1]
    vv, uu = np.mgrid[v0:v1, u0:u1]
    d_px = np.hypot(uu - u, vv - v)
    valid = (d_px <= rwin) & np.isfinite(patch) & (patch >= params.min_depth) & (patch <= params.max_depth)
    if np.count_nonzero(valid) < params.min_pixels:
        return None
    z = patch[valid]
    rho = d_px[valid] * z / intr.fx
    r = params.ball_radius
    zc = z + np.sqrt(np.clip(r * r - rho * rho, 0.0, None))
    zc = _front_cluster(zc, r, params, intr.fx)
    if zc.size < params.min_pixels:
        return None
    med = float(np.median(zc))
    sigma_pix = float(stereo_depth_sigma(med, intr.fx, params))
    mad = 1.4826 * float(np.median(np.abs(zc - med)))
    gate = 3.0 * max(mad, sigma_pix) + 0.5 * r
    keep = np.abs(zc - med) <= gate
    n = int(np.count_nonzero(keep))
    if n < params.min_pixels:
        return None
    zk = zc[keep]
    zc_hat = float(np.median(zk))
    spread = float(np.std(zk, ddof=1)) if n > 1 else sigma_pix
    # Neighbouring stereo pixels share matching windows, so noise is correlated; count at most
    # one independent sample per ~3x3 block and never trust the estimate beyond the model noise.
    n_eff = max(1.0, n / 9.0)
    var_z = (1.2533**2) * max(spread, sigma_pix) ** 2 / n_eff + (0.1 * r) ** 2
    position = back_project(np.array(u), np.array(v), np.array(zc_hat), intr)
    cov = _point_covariance(u, v, zc_hat, var_z, params.centre_sigma_px**2, intr)
    return NodeMeasurement(float(u), float(v), position, cov, n)


def _front_cluster(zc: np.ndarray, r: float, params: RangingParams, fx: float) -> np.ndarray:
    """Centre-depth samples of the nearest surface: split at depth gaps wider than the ball or the noise.

    A window around a ball also catches the wall behind it; those samples sit a depth
    discontinuity further away, so the ball is the nearest cluster holding a fair share of pixels.
    """
    order = np.sort(zc)
    gap = np.maximum(2.0 * r, 3.0 * stereo_depth_sigma(order[:-1], fx, params))
    cuts = np.flatnonzero(np.diff(order) > gap) + 1
    need = max(params.min_pixels, int(0.15 * order.size))
    for seg in np.split(order, cuts):
        if seg.size >= need:
            return seg
    return order[:0]


def _point_covariance(u: float, v: float, z: float, var_z: float, var_px: float, intr: CameraIntrinsics):
    """First-order covariance of back_project(u, v, z) for independent pixel and depth errors."""
    jac = np.array(
        [
            [z / intr.fx, 0.0, (u - intr.cx) / intr.fx],
            [0.0, z / intr.fy, (v - intr.cy) / intr.fy],
            [0.0, 0.0, 1.0],
        ]
    )
    return jac @ np.diag([var_px, var_px, var_z]) @ jac.T


def measure_nodes(
    detections: Sequence[tuple[float, float, float]],
    depth_m: np.ndarray,
    intr: CameraIntrinsics,
    params: RangingParams = RangingParams(),
) -> list[NodeMeasurement | None]:
    """Measure each (u, v, radius_px) detection; entries without enough depth are None."""
    depth_m = np.asarray(depth_m)
    if depth_m.ndim != 2:
        raise RangingError(f"depth must be a 2-D image, got shape {depth_m.shape}")
    if depth_m.shape != (intr.height, intr.width):
        h, w = depth_m.shape
        raise RangingError(f"depth image is {w}x{h} but camera_info says {intr.width}x{intr.height}")
    return [measure_node(u, v, r, depth_m, intr, params) for (u, v, r) in detections]


def point_range(
    p: np.ndarray, cov_p: np.ndarray, q: np.ndarray | None = None, cov_q: np.ndarray | None = None
) -> Range:
    """Eq. 7 distance between two points (or a point and the camera origin) with propagated variance."""
    q = np.zeros(3) if q is None else np.asarray(q, dtype=float)
    cov = np.asarray(cov_p, dtype=float) + (np.zeros((3, 3)) if cov_q is None else np.asarray(cov_q, dtype=float))
    diff = np.asarray(p, dtype=float) - q
    dist = float(np.linalg.norm(diff))
    if dist < 1e-9:
        return Range(0.0, float(np.trace(cov)))
    g = diff / dist
    return Range(dist, float(g @ cov @ g))
