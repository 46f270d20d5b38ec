"""Ball centres from aligned depth, their covariances, and ranges between nodes (Eq. 6 and 7).

A retroreflective ball's depth pixels lie on its front surface, and its saturated centre often has
no depth at all. Each valid pixel on the ball at lateral offset rho from the centre ray sees the
surface at depth z_c - sqrt(r^2 - rho^2), so adding that offset back gives one estimate of the
centre depth z_c per pixel; the nearest depth cluster (the wall behind is a discontinuity away) is
kept, gated robustly, and averaged. Only pixels that had a reading count: a hole filled from its
farthest neighbour (the paper's fill filter) inside a saturated ball holds the wall's depth.

Variance (calibrated, not tuned): stereo disparity noise sigma_d is constant in disparity, so a
pixel's depth sigma is z^2 sigma_d / (f B); neighbouring pixels share matching windows, so their
errors are correlated (a Gaussian of ``disparity_corr_px``), and the variance of the mean over N
pixels is sigma^2 / N^2 * sum_ij rho_ij rather than sigma^2 / N. The temporal filter scales it by
its variance factor; a calibration offset of the disparity (:class:`DisparityOffsetEstimator`)
adds its own uncertainty, common to all nodes; the detector's centre error gives the lateral part,
grown along the direction of a nearer surface that hides part of the ball (:func:`occluder_direction`).

:class:`NodeRanger` is the stateful front end the ranging node and the offline pipeline use: it
denoises (per node by default, or full frame, or not at all), corrects the estimated disparity
offset and measures every detection.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np

from minebl_ros.core.arrays import segment_coordinates
from minebl_ros.core.camera_model import CameraIntrinsics, pixel_rays
from minebl_ros.core.denoise import DenoiseChain, DenoisedFrame, DenoiseParams, NodeDenoiser, depth_to_disparity
from minebl_ros.core.detection import CentreErrorModel
from minebl_ros.core.errors import MineblError
from minebl_ros.core.offset import DisparityOffsetEstimator, OffsetConfig, OffsetUpdate
from minebl_ros.core.transforms import Transform
from minebl_ros.core.types import NodeMeasurement, Range

D455_BASELINE_M = 0.095
DENOISE_MODES = ("per_node", "full_frame", "raw", "guarded")
BORDER_CUT_MAX = 0.0
"""A detection whose disc extends beyond the image by more than this fraction of its radius is not
ranged: the centroid of a truncated disc is not the ball's centre (0: any cut)."""


TRUNCATION_SIGMAS = 4.0
"""Pixels are kept up to this many disparity sigmas beyond ``max_depth`` (see :func:`measure_windows`)."""


class RangingError(MineblError, ValueError):
    """Depth or detection input that cannot be ranged."""


@dataclass(frozen=True)
class RangingParams:
    """Physical and robustness parameters of ball-centre estimation.

    ``disparity_sigma_px``, ``disparity_corr_px`` and ``disparity_subpixel`` describe the stereo
    matcher (D455: about 0.08 px, correlated over about 1 px, 1/32 px steps); ``centre_sigma_px``
    is the detector's centre error per image axis, growing by ``centre_sigma_growth`` px per px of
    radius beyond ``centre_sigma_knee_px`` (large, close balls: uneven lighting and blooming across
    the disc pull the centroid); ``radius_sigma`` the error of the sphere model of a node's depth pixels (m);
    ``node_disparity_sigma_px`` a per-node disparity error that neither pixels nor frames average
    out (the matcher's bias on a small, curved, saturated target).

    ``denoise_mode``: "raw" (none), "per_node" and "full_frame" (the paper's chain, windowed or
    over the whole frame; ``silhouette`` limits the windowed chain to each detection's disc) or
    "guarded": raw depth per frame, then each node's range averaged over frames only when the
    camera's motion since the last frame is known (a pose), the prediction moved by it and the
    new range taken alone where it differs by more than ``innovation_gate_sigmas`` (see
    :class:`NodeRanger`); ``fusion_process_sigma_m`` is the prediction's error per frame.
    """

    ball_radius: float = 0.035
    baseline: float = D455_BASELINE_M
    disparity_sigma_px: float = 0.08
    disparity_corr_px: float = 1.0
    disparity_subpixel: int = 32
    centre_sigma_px: float = 0.12
    centre_sigma_growth: float = 0.065
    centre_sigma_knee_px: float = 6.0
    radius_sigma: float = 0.005
    node_disparity_sigma_px: float = 0.0
    min_depth: float = 0.3
    max_depth: float = 10.0
    min_pixels: int = 3
    window_scale: float = 1.0
    denoise_mode: str = "guarded"
    denoise: DenoiseParams = field(default_factory=DenoiseParams)
    estimate_offset: bool = True
    temporal_variance: bool = True
    innovation_gate_sigmas: float = 3.0
    fusion_process_sigma_m: float = 0.005
    silhouette: bool = False

    def __post_init__(self) -> None:
        if self.denoise_mode not in DENOISE_MODES:
            raise RangingError(f"denoise_mode must be one of {DENOISE_MODES}, got {self.denoise_mode!r}")
        if not (math.isfinite(self.innovation_gate_sigmas) and self.innovation_gate_sigmas > 0):
            raise RangingError(f"innovation_gate_sigmas must be positive, got {self.innovation_gate_sigmas}")
        if not (math.isfinite(self.fusion_process_sigma_m) and self.fusion_process_sigma_m >= 0):
            raise RangingError(f"fusion_process_sigma_m must be >= 0, got {self.fusion_process_sigma_m}")
        for name in ("ball_radius", "baseline", "disparity_sigma_px"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise RangingError(f"{name} must be positive, got {getattr(self, name)}")

    def centre_variance_px(self, radius_px: float) -> float:
        """The detector's centre error variance (px^2, per image axis) for a ball of this image radius."""
        grow = self.centre_sigma_growth * max(radius_px - self.centre_sigma_knee_px, 0.0)
        return self.centre_sigma_px**2 + grow * grow

    def pixel_disparity_variance(self) -> float:
        """One pixel's disparity variance (px^2): matcher noise plus quantisation."""
        q = 1.0 / self.disparity_subpixel if self.disparity_subpixel > 0 else 0.0
        return self.disparity_sigma_px**2 + q * q / 12.0


def stereo_depth_sigma(z: np.ndarray | float, fx: float, params: RangingParams) -> np.ndarray:
    """Per-pixel depth noise of a stereo camera: sigma_z = z^2 sigma_d / (f B)."""
    return np.asarray(z, dtype=float) ** 2 * params.disparity_sigma_px / (fx * params.baseline)


def _check_detection(u: float, v: float, radius_px: float, w: int, h: int) -> None:
    if not (np.isfinite(u) and np.isfinite(v) and np.isfinite(radius_px)) or radius_px <= 0:
        raise RangingError(f"detection must have finite centre and positive radius, got ({u}, {v}, {radius_px})")
    if not (0 <= u < w and 0 <= v < h):
        raise RangingError(f"detection centre ({u:.1f}, {v:.1f}) lies outside the {w}x{h} depth image")


def measure_node(
    u: float,
    v: float,
    radius_px: float,
    depth_m: np.ndarray,
    intr: CameraIntrinsics,
    params: RangingParams = RangingParams(),
) -> NodeMeasurement | None:
    """Centre of the ball detected at (u, v) from raw depth (no denoising); None when too few pixels."""
    h, w = depth_m.shape
    _check_detection(u, v, radius_px, w, h)
    return measure_node_offset(u, v, radius_px, depth_m, intr, params, 0.0, 0.0)


class BallWindow(NamedTuple):
    """One detection and the disparity window around it, as :func:`measure_windows` takes them.

    disparity: (h, w) px, top-left pixel (u0, v0) of the image; usable: pixels that had a reading
    (filled ones excluded), None for all; variance_factor: the temporal filter's per-pixel factor,
    None for 1.
    """

    u: float
    v: float
    radius_px: float
    disparity: np.ndarray
    u0: int
    v0: int
    usable: np.ndarray | None = None
    variance_factor: np.ndarray | None = None


def measure_window(
    u: float,
    v: float,
    radius_px: float,
    disparity: np.ndarray,
    u0: int,
    v0: int,
    intr: CameraIntrinsics,
    params: RangingParams = RangingParams(),
    *,
    usable: np.ndarray | None = None,
    variance_factor: np.ndarray | None = None,
    offset_px: float = 0.0,
    offset_var: float = 0.0,
    depth_m: np.ndarray | None = None,
) -> NodeMeasurement | None:
    """Centre of the ball at (u, v) from a disparity window whose top-left pixel is (u0, v0);
    :func:`measure_windows` for one window."""
    win = BallWindow(u, v, radius_px, disparity, u0, v0, usable, variance_factor)
    return measure_windows([win], intr, params, offset_px=offset_px, offset_var=offset_var, depth_m=depth_m)[0]


def measure_windows(
    windows: Sequence[BallWindow],
    intr: CameraIntrinsics,
    params: RangingParams = RangingParams(),
    *,
    offset_px: float = 0.0,
    offset_var: float = 0.0,
    depth_m: np.ndarray | None = None,
) -> list[NodeMeasurement | None]:
    """Centre and covariance of each window's ball (None where it has too little depth or is cut
    by the image border), the windows' pixels processed together (a frame's dozen windows of 20-60
    pixels each: numpy's per-call cost, not the arithmetic, is the time).

    offset_px / offset_var: the disparity offset to remove and its variance; depth_m: the frame's
    raw depth (m), searched round each ball for a nearer surface that hides part of it
    (see :func:`occluder_direction`).

    Per ball: pixels in depth range inside the detected radius give one estimate each of the
    centre's range along the centre ray (the module docstring); the nearest cluster of those
    (:func:`_front_clusters`) is gated at 3 robust sigmas, then cut to the disc a ball subtends at
    the range found; their mean is the range, with the variance of the module docstring.
    """
    out: list[NodeMeasurement | None] = [None] * len(windows)
    r = params.ball_radius
    fb = intr.fx * params.baseline
    f2 = intr.fx * intr.fx
    # A ball cut by the image border has no reliable centre (the detector sees part of the disc):
    # refused beyond BORDER_CUT_MAX of its radius, its centre error grown by half the cut below.
    live, centre_var = [], []
    for k, w in enumerate(windows):
        cut = w.radius_px - min(w.u + 0.5, w.v + 0.5, intr.width - 0.5 - w.u, intr.height - 0.5 - w.v)
        if cut <= BORDER_CUT_MAX * w.radius_px and w.disparity.size:
            live.append(k)
            centre_var.append(params.centre_variance_px(w.radius_px) + (0.5 * max(cut, 0.0)) ** 2)
    if not live:
        return out
    wins = [windows[k] for k in live]
    nw = len(wins)
    cvar = np.array(centre_var)
    uc = np.array([w.u for w in wins], dtype=float)
    vc = np.array([w.v for w in wins], dtype=float)
    rpx = np.array([w.radius_px for w in wins], dtype=float)
    u0 = np.array([w.u0 for w in wins])
    v0 = np.array([w.v0 for w in wins])
    width = np.array([w.disparity.shape[1] for w in wins])
    size = np.array([w.disparity.size for w in wins])
    disp = np.concatenate([w.disparity.reshape(-1) for w in wins]).astype(np.float32, copy=False)
    d = disp - np.float32(offset_px)
    # Depth in range, in disparity; also excludes holes (0). The far limit gives way by
    # TRUNCATION_SIGMAS of the matcher's noise: cutting a ball near max_depth at its noisy pixels'
    # readings would keep those read too near (a D455 pixel at 9.8 m reads beyond 10 m 15 % of the
    # time) and bias its centre near.
    zmin, zmax = params.min_depth, params.max_depth
    ok = (d >= fb / zmax - TRUNCATION_SIGMAS * params.disparity_sigma_px) & (d <= fb / zmin) & (disp > 0)
    if any(w.usable is not None for w in wins):
        ok &= np.concatenate(
            [np.ones(w.disparity.size, bool) if w.usable is None else w.usable.reshape(-1) for w in wins]
        )
    idx = np.flatnonzero(ok)
    seg, ys, xs = segment_coordinates(size, width, idx)
    du, dv = xs + (u0 - uc)[seg], ys + (v0 - vc)[seg]
    d_px = np.sqrt(du * du + dv * dv)
    inside = d_px <= np.maximum(1.0, rpx * params.window_scale)[seg]
    idx, seg, xs, ys, du, dv, d_px = (a[inside] for a in (idx, seg, xs, ys, du, dv, d_px))
    count = np.bincount(seg, minlength=nw)
    z = fb / d[idx].astype(float)
    # Along each pixel's ray n_i (unit), the surface is at range s_i = z_i / n_iz; at angle a from
    # the centre ray n_c, the centre's range is s_i cos a + sqrt(r^2 - (s_i sin a)^2).
    n_i = unit_rays(intr)[ys + v0[seg], xs + u0[seg]]
    n_c = _unit_rays_at(uc, vc, intr)
    s_i = z / n_i[:, 2]
    cos_a = np.minimum(np.einsum("ij,ij->i", n_i, n_c[seg]), 1.0)
    rc = s_i * cos_a + np.sqrt(np.maximum(r * r - s_i * s_i * (1.0 - cos_a * cos_a), 0.0))
    front, med, mad = _front_clusters(rc, seg, count, nw, r, params, intr.fx, MIN_VISIBLE_RADIUS * intr.fx * r / rpx)
    sigma_pix = stereo_depth_sigma(med, intr.fx, params)
    keep = front & (np.abs(rc - med[seg]) <= (3.0 * np.maximum(mad, sigma_pix) + 0.5 * r)[seg])
    n = np.bincount(seg[keep], minlength=nw)
    # The window follows the detector's radius, which can exceed the ball (blooming, blur): keep
    # only pixels inside the disc a ball of this size subtends at the range found, where the
    # wall the anchor is mounted on cannot pass for the ball.
    # (in angle from the centre ray, so the lens's distortion and the stretch of off-axis images
    # do not matter; at least the central pixel's worth)
    mean_rc = np.bincount(seg[keep], rc[keep], minlength=nw) / np.maximum(n, 1)
    sin_disc = np.minimum(0.9 * r / np.maximum(mean_rc, r), 1.0)
    sin_a2 = 1.0 - cos_a * cos_a
    inner = keep & ((sin_a2 <= (sin_disc * sin_disc)[seg]) | (d_px <= 1.0))
    n_inner = np.bincount(seg[inner], minlength=nw)
    use_inner = n_inner >= params.min_pixels
    keep = np.where(use_inner[seg], inner, keep)
    n = np.where(use_inner, n_inner, n)
    good = n >= params.min_pixels
    ks, sk = np.flatnonzero(keep), seg[keep]
    nn_ = np.maximum(n, 1)
    range_hat = np.bincount(sk, rc[ks], minlength=nw) / nn_
    factor = np.ones(nw)
    if params.temporal_variance and any(w.variance_factor is not None for w in wins):
        vf = np.concatenate(
            [
                np.ones(w.disparity.size, np.float32) if w.variance_factor is None else w.variance_factor.reshape(-1)
                for w in wins
            ]
        )
        factor = np.bincount(sk, vf[idx[ks]].astype(float), minlength=nw) / nn_
    ray_z = n_c[:, 2]
    dr_dd = range_hat * range_hat * ray_z / fb
    bounds = np.cumsum(n)[:-1]
    corr = np.array(
        [
            _correlation_sum(x, y, params.disparity_corr_px) if good[j] else 1.0
            for j, (x, y) in enumerate(zip(np.split(xs[ks], bounds), np.split(ys[ks], bounds), strict=True))
        ]
    )
    var_mean_d = params.pixel_disparity_variance() * factor * corr / nn_.astype(float) ** 2
    var_d = var_mean_d + params.node_disparity_sigma_px**2 + offset_var
    gx, gy = _centre_ray_gradients(s_i[ks], cos_a[ks], du[ks], dv[ks], d_px[ks], sk, nn_, r)
    var_r = dr_dd**2 * var_d + params.radius_sigma**2 + (gx * gx + gy * gy) * cvar / f2
    var_lat = range_hat * range_hat * cvar / f2
    nn = n_c[:, :, None] * n_c[:, None, :]
    cov = var_r[:, None, None] * nn + var_lat[:, None, None] * (np.eye(3) - nn)
    position = n_c * range_hat[:, None]
    for j in np.flatnonzero(good):
        w, c = wins[j], cov[j]
        if depth_m is not None:
            occluder = occluder_direction(w.u, w.v, w.radius_px, depth_m, range_hat[j], ray_z[j], intr.fx, params)
            if occluder is not None:
                c = c + _occluder_covariance(occluder, n_c[j], nn[j], float(range_hat[j]), gx[j], gy[j], f2)
        indep = float(dr_dd[j] ** 2 * var_mean_d[j])
        out[live[j]] = NodeMeasurement(float(w.u), float(w.v), position[j], c, int(n[j]), indep, float(w.radius_px))
    return out


def _occluder_covariance(
    occluder: tuple[float, float, float],
    n_c: np.ndarray,
    nn: np.ndarray,
    range_m: float,
    gx: float,
    gy: float,
    f2: float,
) -> np.ndarray:
    """Covariance added by a surface that hides part of the ball: the visible part's centroid lies
    off the ball's centre, away from the occluder, by up to about the disc's radius (a sliver left),
    so half the radius is the sigma along that direction."""
    ou, ov, radius_exp = occluder
    var_o = (0.5 * radius_exp) ** 2 / f2
    if ou == 0.0 and ov == 0.0:
        return ((gx * gx + gy * gy) * var_o) * nn + (range_m * range_m * var_o) * (np.eye(3) - nn)
    g = gx * ou + gy * ov
    lateral = np.array([ou, ov, 0.0]) - n_c * (n_c[0] * ou + n_c[1] * ov)
    lateral /= np.linalg.norm(lateral)
    return (g * g * var_o) * nn + (range_m * range_m * var_o) * np.outer(lateral, lateral)


def _centre_ray_gradients(
    s: np.ndarray,
    cos_a: np.ndarray,
    du: np.ndarray,
    dv: np.ndarray,
    d_px: np.ndarray,
    seg: np.ndarray,
    n: np.ndarray,
    r: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Derivative of each ball's range estimate by the centre ray's angle along the image axes (m/rad).

    Each pixel's centre estimate moves with the angle a between its ray and the centre's,
    d rc / d a = -s sin a (1 + s cos a / sqrt(r^2 - s^2 sin^2 a)); a centre error shifts every
    pixel's angle along its direction from the centre, so pixels all round the disc cancel and
    pixels on one side (a limb, a half-hidden ball) add up. seg: each pixel's ball, n: pixels per ball.
    """
    sin_a = np.sqrt(np.maximum(1.0 - cos_a * cos_a, 0.0))
    root = np.sqrt(np.maximum(r * r - (s * sin_a) ** 2, (0.05 * r) ** 2))
    slope = -s * sin_a * (1.0 + s * cos_a / root)
    inv = 1.0 / np.maximum(d_px, 1e-6)
    m = len(n)
    return np.bincount(seg, slope * du * inv, minlength=m) / n, np.bincount(seg, slope * dv * inv, minlength=m) / n


OCCLUDER_REACH_PX = 0.5
"""How far beyond the disc (px) a nearer surface counts as hiding part of it, besides the centroid's
own displacement (half the radius): the half pixel of the depth edge's position."""

OCCLUDER_SIGMAS = 4.0
"""How many disparity sigmas nearer than the ball's front a reading must be to be an occluder."""


def occluder_direction(
    u: float,
    v: float,
    radius_px: float,
    depth_m: np.ndarray,
    range_m: float,
    ray_z: float,
    fx: float,
    params: RangingParams,
) -> tuple[float, float, float] | None:
    """Image direction (unit du, dv) from the detected centre toward a nearer surface that reaches
    into the ball's disc, and that disc's radius (px); None when nothing nearer is there, (0, 0)
    for the direction when the surface lies all round.

    A ball half behind a pipe or a person is still detected, but the detector's centroid is that of
    the visible part. The disc is the larger of the detected one and the one a ball of this size
    subtends at the measured range. The detected centre sits off the true one, away from the
    occluder, so the occluder's edge is looked for up to 1.5 radii (plus OCCLUDER_REACH_PX) from it;
    nearer means a reading OCCLUDER_SIGMAS of the matcher's disparity noise in front of the ball's
    front surface (a wall the ball is mounted on cannot hide it: a sphere is convex).
    """
    r = params.ball_radius
    radius_exp = max(radius_px, fx * r / max(range_m, r))
    reach = 1.5 * radius_exp + OCCLUDER_REACH_PX
    rows, cols = ball_window(u, v, reach, depth_m.shape)
    z = depth_m[rows, cols]
    fb = fx * params.baseline
    front = max((range_m - r) * ray_z, params.min_depth)
    limit = fb / (fb / front + OCCLUDER_SIGMAS * params.disparity_sigma_px)
    nearer = z < limit  # (no reading: NaN compares false; 0 is dropped below)
    if not nearer.any():
        return None
    ys, xs = np.nonzero(nearer & (z > 0))
    if ys.size == 0:
        return None
    du, dv = xs + (cols.start - u), ys + (rows.start - v)
    d2 = du * du + dv * dv
    near = d2 <= reach * reach
    if not near.any():
        return None
    inv = 1.0 / np.sqrt(np.maximum(d2[near], 1e-12))
    ou, ov = float((du[near] * inv).sum()), float((dv[near] * inv).sum())
    norm = math.hypot(ou, ov)
    if norm < 0.5 * np.count_nonzero(near):
        return 0.0, 0.0, radius_exp
    return ou / norm, ov / norm, radius_exp


_RAYS: list = [None, None]  # the last camera's (intrinsics, unit rays)


def unit_rays(intr: CameraIntrinsics) -> np.ndarray:
    """Unit ray directions (H, W, 3) of every pixel centre, distortion removed (cached for the last
    camera; checked by identity first, as comparing the intrinsics dataclass costs microseconds)."""
    last, rays = _RAYS
    if last is intr:
        return rays
    if last is None or last != intr:
        rays = pixel_rays(intr)
        rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
    _RAYS[:] = [intr, rays]
    return rays


def _unit_rays_at(u: np.ndarray, v: np.ndarray, intr: CameraIntrinsics) -> np.ndarray:
    """Unit rays (n, 3) through sub-pixel points (u, v), bilinear in the cached per-pixel rays."""
    rays = unit_rays(intr)
    h, w = rays.shape[:2]
    iu = np.clip(u.astype(int), 0, w - 2)
    iv = np.clip(v.astype(int), 0, h - 2)
    fu, fv = (u - iu)[:, None], (v - iv)[:, None]
    top = (1 - fu) * rays[iv, iu] + fu * rays[iv, iu + 1]
    bot = (1 - fu) * rays[iv + 1, iu] + fu * rays[iv + 1, iu + 1]
    n = (1 - fv) * top + fv * bot
    return n / np.linalg.norm(n, axis=1, keepdims=True)


EXACT_CORRELATION_MAX = 64


def _correlation_sum(xs: np.ndarray, ys: np.ndarray, corr_px: float) -> float:
    """sum_ij rho(|p_i - p_j|) for noise correlated by a Gaussian of corr_px (rho = exp(-r^2 / (4 s^2))).

    Exact for up to EXACT_CORRELATION_MAX pixels; beyond, each pixel's row sums to the plane's
    integral 4 pi s^2 (capped at N), which slightly overstates it at the region's edge.
    """
    n = xs.size
    if corr_px <= 0:
        return float(n)
    if n <= EXACT_CORRELATION_MAX:
        dx = xs[:, None] - xs[None, :]
        dy = ys[:, None] - ys[None, :]
        return float(np.exp(-(dx * dx + dy * dy) / (4.0 * corr_px**2)).sum())
    return float(n * min(n, max(1.0, 4.0 * math.pi * corr_px**2)))


MIN_VISIBLE_RADIUS = 0.5
"""The smallest share of a ball's image radius that its detection shows (a quarter of the disc):
depth nearer than a ball of the detected size could be is something in front of it."""


def _front_clusters(
    rc: np.ndarray,
    seg: np.ndarray,
    count: np.ndarray,
    nw: int,
    r: float,
    params: RangingParams,
    fx: float,
    min_range: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each ball's samples of its nearest surface: split at gaps wider than the ball or the noise.

    rc: centre-range samples, seg: their ball (0..nw-1), count: samples per ball. A window around a
    ball also catches the wall behind it; those samples sit a depth discontinuity further away, so
    the ball is the nearest cluster holding a fair share of its pixels whose range fits the
    detection's size (beyond min_range: a pipe or a person in front of a half-hidden ball is nearer
    than that). Returns the mask of the chosen clusters' samples, and per ball their upper median and
    the 1.4826-scaled upper median of the absolute deviations from it (0 for a ball without one).
    """
    front = np.zeros(rc.size, bool)
    med, mad = np.zeros(nw), np.zeros(nw)
    if rc.size == 0:
        return front, med, mad
    order = np.lexsort((rc, seg))
    srt, sseg = rc[order], seg[order]
    gap = np.maximum(2.0 * r, 3.0 * stereo_depth_sigma(srt[:-1], fx, params))
    brk = (np.diff(srt) > gap) | (sseg[1:] != sseg[:-1])
    cid = np.concatenate(([0], np.cumsum(brk)))
    starts = np.concatenate(([0], np.flatnonzero(brk) + 1))
    ends = np.concatenate((starts[1:], [srt.size]))
    cseg = sseg[starts]
    need = np.maximum(params.min_pixels, (0.15 * count).astype(int))
    fit = np.flatnonzero((ends - starts >= need[cseg]) & (srt[ends - 1] >= min_range[cseg]))
    balls, first = np.unique(cseg[fit], return_index=True)
    chosen = fit[first]
    if chosen.size == 0:
        return front, med, mad
    lo, size = starts[chosen], ends[chosen] - starts[chosen]
    med[balls] = srt[lo + size // 2]
    pos = np.flatnonzero(np.isin(cid, chosen))
    front[order[pos]] = True
    dev = np.abs(srt[pos] - med[sseg[pos]])
    dev = dev[np.lexsort((dev, sseg[pos]))]
    at = np.concatenate(([0], np.cumsum(size)[:-1]))
    mad[balls] = 1.4826 * dev[at + size // 2]
    return front, med, mad


def measure_nodes(
    detections: Sequence[tuple[float, float, float]],
    depth_m: np.ndarray,
    intr: CameraIntrinsics,
    params: RangingParams = RangingParams(),
) -> list[NodeMeasurement | None]:
    """Measure each (u, v, radius_px) detection from raw depth (stateless); None without enough depth."""
    depth_m = _check_depth(depth_m, intr)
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


class NodeRanger:
    """Stateful ball-centre measurement: denoising (``params.denoise_mode``), offset correction, ranging.

    Temporal state restarts when the stamp goes backwards (a bag looping) or jumps by more than
    ``max_gap_s``. ``last_frame``: the full-frame chain's output of the last call (full_frame mode).
    """

    def __init__(
        self, params: RangingParams = RangingParams(), offset: OffsetConfig | None = None, max_gap_s: float = 0.5
    ) -> None:
        self.params = params
        self.offset = DisparityOffsetEstimator(OffsetConfig() if offset is None else offset)
        self.max_gap_s = max_gap_s
        self.last_frame: DenoisedFrame | None = None
        self._fb: float | None = None
        self._stamp: float | None = None
        self._nodes: NodeDenoiser | None = None
        self._chain: DenoiseChain | None = None
        self._last_points: dict[int, np.ndarray] = {}
        self._track_of: dict[int, int] = {}  # id(measurement) -> denoiser track, last frame
        self._velocity: dict[int, np.ndarray] = {}  # denoiser track -> velocity (m/s), last camera frame
        self._last_var: dict[int, float] = {}  # guarded mode: track -> fused frame-independent range variance
        self._fused_offset = 0.0  # guarded mode: the disparity offset removed from the fused ranges
        self._next_track = 0

    def reset(self) -> None:
        """Forget temporal state (not the offset estimate: the camera is the same)."""
        self._nodes = self._chain = self._fb = None
        self.last_frame = None
        self._last_points, self._track_of, self._velocity, self._last_var = {}, {}, {}, {}

    def set_velocities(self, velocities: Iterable[tuple[NodeMeasurement, np.ndarray]]) -> None:
        """Velocities (m/s, in the camera frame of the last :meth:`measure`) of nodes it measured that
        move on their own (targets, from their tracks): their temporal state then follows that
        motion as well as the camera's, so a walking person's average does not lag either."""
        for m, v in velocities:
            track = self._track_of.get(id(m))
            if track is not None and np.all(np.isfinite(v)):
                self._velocity[track] = np.asarray(v, dtype=float).reshape(3)

    def measure(
        self,
        detections: Sequence[tuple[float, float, float]] | np.ndarray,
        depth_m: np.ndarray,
        intr: CameraIntrinsics,
        stamp: float | None = None,
        camera_motion: Transform | None = None,
        centre_model: CentreErrorModel | None = None,
    ) -> list[NodeMeasurement | None]:
        """Measure each (u, v, radius_px) detection; entries without enough depth are None.

        centre_model: the centre-error model of the detector that found these detections (its
        ``CENTRE_ERROR_MODELS`` entry); None: the params' centre_sigma_* values.

        camera_motion: the last frame's camera to this frame's (points p_now = T p_last), e.g.
        from the pose prediction; the per-node temporal state then follows each node's motion as
        a static point's, which removes the lag of the average for anchors.
        """
        p = self.params
        if centre_model is not None:
            p = replace(
                p,
                centre_sigma_px=centre_model.sigma_px,
                centre_sigma_growth=centre_model.growth,
                centre_sigma_knee_px=centre_model.knee_px,
            )
        depth_m = _check_depth(depth_m, intr)
        arr = np.asarray(detections, dtype=float)
        dets = [tuple(d) for d in arr.reshape(len(arr), -1)[:, :3].tolist()] if len(arr) else []
        h, w = depth_m.shape
        for u, v, r in dets:
            _check_detection(u, v, r, w, h)
        dt = 0.0
        if stamp is not None and self._stamp is not None:
            if stamp < self._stamp or stamp - self._stamp > self.max_gap_s:
                self.reset()
            else:
                dt = stamp - self._stamp
        if stamp is not None:
            self._stamp = stamp
        fb = intr.fx * p.baseline
        if self._fb != fb:
            self._fb = fb
            self._nodes = NodeDenoiser(fb, p.denoise, silhouette=p.silhouette)
            self._chain = DenoiseChain(fb, p.denoise)
        off, off_var = (self.offset.value, self.offset.variance) if p.estimate_offset else (0.0, 0.0)
        kw = {"offset_px": off, "offset_var": off_var}
        if p.denoise_mode in ("raw", "guarded"):
            ms = measure_windows(_raw_windows(dets, depth_m, intr, p), intr, p, depth_m=depth_m, **kw)
            return ms if p.denoise_mode == "raw" else self._fuse(ms, dets, intr, camera_motion, dt)
        if p.denoise_mode == "full_frame":
            fr = self._chain.process(depth_m)
            self.last_frame = fr
            usable = np.isfinite(depth_m) & (depth_m > 0)
            wins = []
            for u, v, r in dets:
                rows, cols = ball_window(u, v, r, depth_m.shape, p.window_scale)
                wins.append(
                    BallWindow(u, v, r, fr.disparity[rows, cols], cols.start, rows.start, usable[rows, cols],
                               fr.variance_factor[rows, cols])
                )  # fmt: skip
            return measure_windows(wins, intr, p, depth_m=depth_m, **kw)
        last, velocity = self._last_points, self._velocity

        def shift(track: int) -> float:
            q = last.get(track)
            if q is None:
                return 0.0
            v = velocity.get(track)
            moved = q if v is None else q + v * dt
            if camera_motion is not None:
                moved = camera_motion.apply(moved)
            return fb / moved[2] - fb / q[2] if moved[2] > 0 and q[2] > 0 else 0.0

        self._last_points, self._track_of, self._velocity = {}, {}, {}
        nodes = self._nodes.process(dets, depth_m, shift)
        wins = [
            None if w is None else BallWindow(u, v, r, w.disparity, w.u0, w.v0, w.valid_raw, w.variance_factor)
            for (u, v, r), w in zip(dets, nodes, strict=True)
        ]
        live = [w for w in wins if w is not None]
        measured = iter(measure_windows(live, intr, p, depth_m=depth_m, **kw))
        out = []
        for w, node in zip(wins, nodes, strict=True):
            m = None if w is None else next(measured)
            if m is not None:
                self._last_points[node.track] = m.position
                self._track_of[id(m)] = node.track
            out.append(m)
        return out

    def _fuse(
        self,
        ms: list[NodeMeasurement | None],
        dets: Sequence[tuple[float, float, float]],
        intr: CameraIntrinsics,
        camera_motion: Transform | None,
        dt: float,
    ) -> list[NodeMeasurement | None]:
        """The "guarded" mode's temporal step: each node's range averaged with its prediction.

        Without the camera's motion nothing can be aligned, so every node is this frame's alone.
        With it, last frame's fused nodes are moved into this frame (by their velocity too, where
        :meth:`set_velocities` gave one), matched to detections within half a radius plus 2 px of
        their predicted pixel, and fused along the new centre ray by inverse variance of the
        frame-independent parts; a range farther from its prediction than the innovation gate
        restarts the node. The covariance's radial part shrinks by what the fusion removed.
        """
        p = self.params
        last, var_last, velocity = self._last_points, self._last_var, self._velocity
        self._last_points, self._last_var, self._track_of, self._velocity = {}, {}, {}, {}
        preds: list[tuple[int, np.ndarray, float, float]] = []
        off = self.offset.value if p.estimate_offset else 0.0
        d_off, self._fused_offset = off - self._fused_offset, off
        fb = intr.fx * p.baseline
        if camera_motion is not None:
            for track, q in last.items():
                v = velocity.get(track)
                # Last frame's range had last frame's offset removed: z = fb / (d - offset).
                grow = 1.0 - d_off * q[2] / fb
                q = q / grow if grow > 0.5 else q
                moved = camera_motion.apply(q if v is None else q + v * dt)
                if moved[2] > 0:
                    preds.append(
                        (track, moved, intr.fx * moved[0] / moved[2] + intr.cx, intr.fy * moved[1] / moved[2] + intr.cy)
                    )
        pairs: list[tuple[float, int, int]] = []
        live = [i for i, m in enumerate(ms) if m is not None]
        if preds and live:  # every (detection, prediction) pair within reach, nearest first
            uvr = np.array([dets[i] for i in live], dtype=float)
            pu = np.array([q[2] for q in preds])
            pv = np.array([q[3] for q in preds])
            dist = np.hypot(uvr[:, 0:1] - pu[None, :], uvr[:, 1:2] - pv[None, :])
            rows, cols = np.nonzero(dist <= 0.5 * uvr[:, 2:3] + 2.0)
            pairs = list(zip(dist[rows, cols].tolist(), [live[j] for j in rows.tolist()], cols.tolist(), strict=True))
        match: dict[int, int] = {}
        used: set[int] = set()
        for _, i, k in sorted(pairs):
            if i not in match and k not in used:
                match[i] = k
                used.add(k)
        gate2 = p.innovation_gate_sigmas**2
        q2 = p.fusion_process_sigma_m**2
        out: list[NodeMeasurement | None] = []
        for i, m in enumerate(ms):
            if m is None:
                out.append(None)
                continue
            r_new = float(np.linalg.norm(m.position))
            n = m.position / r_new
            var_tot = float(n @ m.covariance @ n)
            var_ind = m.independent_variance if math.isfinite(m.independent_variance) else var_tot
            fused = m
            if i in match:
                track, q = preds[match[i]][0], preds[match[i]][1]
                var_pred = var_last[track] + q2
                r_pred = float(np.linalg.norm(q))
                s = var_pred + var_ind
                if (r_new - r_pred) ** 2 <= gate2 * (var_pred + var_tot):
                    r_f = (var_ind * r_pred + var_pred * r_new) / s
                    var_f = var_pred * var_ind / s
                    cov = m.covariance + (var_f - var_ind) * np.outer(n, n)
                    fused = m._replace(position=n * r_f, covariance=cov, independent_variance=var_f)
            else:
                track = self._next_track
                self._next_track += 1
            if track in self._last_points:  # two detections took one prediction: the second starts anew
                track = self._next_track
                self._next_track += 1
                fused = m
            self._last_points[track] = fused.position
            self._last_var[track] = fused.independent_variance if math.isfinite(fused.independent_variance) else var_ind
            self._track_of[id(fused)] = track
            out.append(fused)
        return out

    def update_offset(
        self, measurements: Sequence[NodeMeasurement], map_positions: np.ndarray, stamp: float
    ) -> OffsetUpdate | None:
        """Fuse the identified anchors of the last frame into the offset estimate (None when disabled)."""
        if not self.params.estimate_offset or self._fb is None or not measurements:
            return None
        pts = np.array([mm.position for mm in measurements])
        covs = np.array([mm.covariance for mm in measurements])
        return self.offset.update(pts, covs, map_positions, self._fb, stamp)


def measure_node_offset(
    u: float,
    v: float,
    radius_px: float,
    depth_m: np.ndarray,
    intr: CameraIntrinsics,
    params: RangingParams,
    offset_px: float,
    offset_var: float,
) -> NodeMeasurement | None:
    """:func:`measure_node` with a disparity offset removed."""
    win = _raw_window(u, v, radius_px, depth_m, intr, params)
    return measure_windows([win], intr, params, offset_px=offset_px, offset_var=offset_var, depth_m=depth_m)[0]


def _raw_window(
    u: float, v: float, radius_px: float, depth_m: np.ndarray, intr: CameraIntrinsics, params: RangingParams
) -> BallWindow:
    """The undenoised disparity window of a detection."""
    rows, cols = ball_window(u, v, radius_px, depth_m.shape, params.window_scale)
    disp = depth_to_disparity(depth_m[rows, cols], intr.fx * params.baseline)
    return BallWindow(u, v, radius_px, disp, cols.start, rows.start)


def _raw_windows(
    dets: Sequence[tuple[float, float, float]], depth_m: np.ndarray, intr: CameraIntrinsics, params: RangingParams
) -> list[BallWindow]:
    """:func:`_raw_window` of every detection, their pixels converted to disparity in one call (the
    conversion is per pixel, so the same values; a dozen calls on 20-60 pixels cost ten times more)."""
    boxes = [ball_window(u, v, r, depth_m.shape, params.window_scale) for u, v, r in dets]
    pieces = [depth_m[rows, cols] for rows, cols in boxes]
    if not pieces:
        return []
    flat = np.concatenate([z.reshape(-1) for z in pieces]).reshape(1, -1)
    disp = depth_to_disparity(flat, intr.fx * params.baseline).reshape(-1)
    parts = np.split(disp, np.cumsum([z.size for z in pieces])[:-1])
    return [
        BallWindow(u, v, r, d.reshape(z.shape), cols.start, rows.start)
        for (u, v, r), (rows, cols), z, d in zip(dets, boxes, pieces, parts, strict=True)
    ]


def ball_window(u: float, v: float, radius_px: float, shape: tuple[int, ...], scale: float = 1.0) -> tuple[slice, ...]:
    """(rows, columns) of the square around a detection's disc (radius times scale, at least 1 px), clipped."""
    h, w = shape[:2]
    rwin = max(1.0, radius_px * scale)
    u0, u1 = max(0, math.floor(u - rwin)), min(w, math.ceil(u + rwin) + 1)
    v0, v1 = max(0, math.floor(v - rwin)), min(h, math.ceil(v + rwin) + 1)
    return slice(v0, v1), slice(u0, u1)


def _check_depth(depth_m: np.ndarray, intr: CameraIntrinsics) -> np.ndarray:
    depth_m = np.asarray(depth_m)
    if depth_m.ndim != 2:
        raise RangingError(f"depth must be a 2-D image, got shape {depth_m.shape}")
    if depth_m.shape != (intr.height, intr.width):
        h, w = depth_m.shape
        raise RangingError(f"depth image is {w}x{h} but camera_info says {intr.width}x{intr.height}")
    return depth_m
