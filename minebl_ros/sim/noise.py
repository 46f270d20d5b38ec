"""Sensor physics of the simulated D455: stereo depth, the colour sensor and the infrared imager.

Depth (:func:`stereo_depth_mm`) works in disparity d = f B / z (px), as the camera does: mixed
disparities where the matching window straddles a depth edge (flying pixels), sub-pixel noise of
sigma_d correlated over the matching window, 1/subpixel quantisation, then no reading where the
right imager cannot see the point (occlusion shadow), where the infrared is saturated over the
whole window (retroreflectors), outside 0.4..10 m, and at random dropouts. The per-pixel depth
sigma is therefore z^2 sigma_d / (f B) to first order, independent of ambient light.

Colour (:func:`auto_exposure`, :func:`color_sensor`): scene luminance in nits is exposed for the
auto-exposure time and gain, collected as electrons on an RGGB Bayer mosaic (full well, shot
noise, read noise), amplified, white balanced grey-world, quantised by a 10-bit ADC, sRGB gamma
encoded and demosaiced. The infrared imager (:func:`infra_sensor`) is linear, mono8.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.special import ndtri

from minebl_ros.sim.scenario import NoiseSpec, SensorSpec

D455_BASELINE_M = 0.095
D455_MIN_DEPTH_M = 0.4
D455_MAX_DEPTH_M = 10.0

# Inverse normal CDF at the 65536 mid-quantiles: indexing it with uniform uint16 values gives
# standard normal samples (tails cut at +-4.3 sigma) about 8x faster than Generator.standard_normal.
_NORMAL_LUT = ndtri((np.arange(65536) + 0.5) / 65536.0).astype(np.float32)
_NORMAL_LUT /= np.float32(np.sqrt(np.mean(_NORMAL_LUT.astype(np.float64) ** 2)))  # unit variance exactly


def standard_normal(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """Fast float32 standard normal samples of `shape` drawn from `rng` (16-bit quantile lookup)."""
    return _NORMAL_LUT.take(rng.integers(0, 65536, size=shape, dtype=np.uint16))


_NORMAL_LUT8 = ndtri((np.arange(256) + 0.5) / 256.0).astype(np.float32)
_NORMAL_LUT8 /= np.float32(np.sqrt(np.mean(_NORMAL_LUT8.astype(np.float64) ** 2)))
_NORMAL_LUT8 = _NORMAL_LUT8.reshape(256, 1)


def coarse_normal(rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    """Unit-variance float32 normal samples from 256 quantiles (tails cut at 2.9 sigma), for sensor
    noise where only the variance matters; twice as fast as :func:`standard_normal`."""
    u8 = np.frombuffer(rng.bytes(shape[0] * shape[1]), np.uint8).reshape(shape)
    return cv2.LUT(u8, _NORMAL_LUT8)


def stereo_depth_sigma(
    z: np.ndarray | float, fx: float, sigma_d_px: float, baseline_m: float = D455_BASELINE_M
) -> np.ndarray:
    """Depth standard deviation (m) of an active stereo camera: z^2 sigma_d / (f B)."""
    z = np.asarray(z, dtype=np.float32)
    return z * z * np.float32(sigma_d_px / (fx * baseline_m))


def _gaussian_kernel(sigma_px: float) -> np.ndarray:
    half = max(1, int(math.ceil(3.0 * sigma_px)))
    return cv2.getGaussianKernel(2 * half + 1, sigma_px, cv2.CV_32F)


def correlated_normal(rng: np.random.Generator, shape: tuple[int, int], sigma_px: float) -> np.ndarray:
    """Unit-variance Gaussian noise (H, W) correlated by a Gaussian of sigma_px.

    White noise filtered by a normalised separable Gaussian k has per-pixel variance
    (sum k^2)^2; dividing by sum k^2 restores exactly 1 (away from the image border).
    """
    white = standard_normal(rng, shape)
    if sigma_px <= 0.0:
        return white
    k = _gaussian_kernel(sigma_px)
    out = cv2.sepFilter2D(white, cv2.CV_32F, k, k, borderType=cv2.BORDER_REFLECT_101)
    out *= np.float32(1.0 / float(np.sum(k.astype(np.float64) ** 2)))
    return out


def occlusion_shadow(z: np.ndarray, rx: np.ndarray, baseline_m: float) -> np.ndarray:
    """Pixels the left imager sees but the right one (baseline_m to its right, along x) cannot.

    A point at normalised x and depth z appears at x_R = x - B / z in the right imager; along an
    image row it is hidden when some point further right maps at or left of it there (nearer
    things cover it), or when x_R falls off the right imager's left edge. At a depth step from
    z_near to z_far this leaves a strip of f B (1/z_near - 1/z_far) px left of the near object.
    Only rows where x_R folds back somewhere need the running minimum.
    """
    with np.errstate(divide="ignore"):
        xr = rx - np.float32(baseline_m) / z
    shadow = xr < rx[:, :1]
    rows = np.flatnonzero((xr[:, 1:] <= xr[:, :-1]).any(axis=1))
    if rows.size:
        sub = xr[rows]
        rmin = np.minimum.accumulate(sub[:, ::-1], axis=1)[:, ::-1]  # min over this pixel and the right
        nxt = np.empty_like(sub)
        nxt[:, :-1] = rmin[:, 1:]
        nxt[:, -1] = np.inf
        shadow[rows] |= sub >= nxt
    return shadow


NOISE_DOMAINS = ("disparity", "depth")
NOISE_KERNELS = ("white", "gaussian", "block")


@dataclass(frozen=True)
class DepthNoiseModel:
    """An alternative to :class:`NoiseSpec`'s noise model, for scene families (opt-in).

    domain "disparity": Gaussian noise of NoiseSpec.sigma_d_px in disparity (depth sigma grows as
    z^2); "depth": Gaussian noise of constant ``depth_sigma_m`` in depth (as a time-of-flight or a
    post-processed camera reports it). kernel: "white" (independent pixels), "gaussian" (a
    Gaussian of sigma ``kernel_px``) or "block" (a ``kernel_px`` square box), the noise normalised
    to unit variance either way.
    """

    domain: str = "disparity"
    depth_sigma_m: float = 0.0
    kernel: str = "gaussian"
    kernel_px: float = 1.0

    def __post_init__(self) -> None:
        if self.domain not in NOISE_DOMAINS:
            raise ValueError(f"noise domain must be one of {NOISE_DOMAINS}, got {self.domain!r}")
        if self.kernel not in NOISE_KERNELS:
            raise ValueError(f"noise kernel must be one of {NOISE_KERNELS}, got {self.kernel!r}")
        if not (math.isfinite(self.kernel_px) and 0.0 <= self.kernel_px <= 20.0):
            raise ValueError(f"kernel_px must be in [0, 20], got {self.kernel_px}")
        if not (math.isfinite(self.depth_sigma_m) and self.depth_sigma_m >= 0.0):
            raise ValueError(f"depth_sigma_m must be >= 0, got {self.depth_sigma_m}")


def block_correlated_normal(rng: np.random.Generator, shape: tuple[int, int], size_px: int) -> np.ndarray:
    """Unit-variance Gaussian noise (H, W) averaged over size_px x size_px squares (a box matcher)."""
    white = standard_normal(rng, shape)
    k = int(size_px)
    if k <= 1:
        return white
    out = cv2.blur(white, (k, k), borderType=cv2.BORDER_REFLECT_101)
    out *= np.float32(k)  # the mean of k^2 unit variances has variance 1 / k^2
    return out


def model_noise(rng: np.random.Generator, shape: tuple[int, int], model: DepthNoiseModel) -> np.ndarray:
    """Unit-variance noise (H, W) with the spatial correlation of ``model``."""
    if model.kernel == "white" or model.kernel_px <= 0.0:
        return standard_normal(rng, shape)
    if model.kernel == "block":
        return block_correlated_normal(rng, shape, max(1, int(round(model.kernel_px))))
    return correlated_normal(rng, shape, model.kernel_px)


@dataclass(frozen=True)
class DepthDiagnostics:
    """Masks of what the depth model did to a frame (for tests and ground truth)."""

    shadow: np.ndarray  # left-camera occlusion shadow (no reading)
    flying: np.ndarray  # mixed depth across an edge
    saturated: np.ndarray  # infrared saturated (retroreflectors, lamps)
    holes: np.ndarray  # no reading because the whole matching window was saturated


def stereo_depth_mm(
    z: np.ndarray,
    rx: np.ndarray,
    fx: float,
    spec: NoiseSpec,
    rng: np.random.Generator,
    *,
    baseline_m: float = D455_BASELINE_M,
    saturated: np.ndarray | None = None,
    invalid: np.ndarray | None = None,
    min_depth_m: float = D455_MIN_DEPTH_M,
    max_depth_m: float = D455_MAX_DEPTH_M,
    model: DepthNoiseModel | None = None,
) -> tuple[np.ndarray, DepthDiagnostics]:
    """D455 depth (uint16 mm, 0 = no reading) of true optical depth z (m) seen through rays rx.

    saturated: infrared-saturated pixels (no texture: no depth where the whole matching window is
    saturated); invalid: other pixels with no reading (e.g. specular water). Pixels outside
    [min_depth_m, max_depth_m] (judged on the true depth) read 0. model: another noise domain or
    kernel (:class:`DepthNoiseModel`; None: spec's Gaussian-correlated disparity noise, as before).
    """
    z = np.asarray(z, dtype=np.float32)
    h, w = z.shape
    fb = np.float32(fx * baseline_m)
    with np.errstate(divide="ignore"):
        disp = fb / z
    # Flying pixels: a 3x3 window across a disparity step matches somewhere in between.
    kernel = np.ones((3, 3), np.uint8)
    dmax = cv2.dilate(disp, kernel)
    dmin = cv2.erode(disp, kernel)
    edge_thr = np.float32(max(0.5, 6.0 * spec.sigma_d_px))
    edge = (dmax - dmin) > edge_thr
    flying = np.zeros((h, w), dtype=bool)
    out_of_range = None
    idx = np.flatnonzero(edge)
    if idx.size and spec.flying_pixel_prob > 0.0:
        pick = idx[rng.random(idx.size) < spec.flying_pixel_prob]
        mix = rng.random(pick.size).astype(np.float32)
        flat = disp.reshape(-1)
        flat[pick] = dmin.reshape(-1)[pick] + mix * (dmax.reshape(-1)[pick] - dmin.reshape(-1)[pick])
        flying.reshape(-1)[pick] = True
        z_mix = fb / flat[pick]  # a mixed reading beyond the working range is dropped like any other
        out_of_range = pick[(z_mix < min_depth_m) | (z_mix > max_depth_m)]
    if spec.disparity_offset_px != 0.0:  # calibration error: every disparity off by the same amount
        disp += np.float32(spec.disparity_offset_px)
    noise = None
    if model is None:
        if spec.sigma_d_px > 0.0:
            noise = correlated_normal(rng, (h, w), spec.disparity_corr_px)
    elif model.domain == "disparity" and spec.sigma_d_px > 0.0:
        noise = model_noise(rng, (h, w), model)
        noise *= np.float32(spec.sigma_d_px)
    elif model.domain == "depth" and model.depth_sigma_m > 0.0:
        # Constant sigma_z in depth is sigma_z d^2 / (f B) in disparity (first order in sigma_z / z).
        noise = model_noise(rng, (h, w), model)
        with np.errstate(invalid="ignore", over="ignore"):
            scale = np.where(np.isfinite(disp), disp * disp * np.float32(model.depth_sigma_m / fb), 0.0)
        noise *= scale.astype(np.float32)
    unit_sigma = model is None
    shadow = occlusion_shadow(z, rx, baseline_m) if spec.shadows else np.zeros((h, w), dtype=bool)
    bad_all = shadow.copy()
    if out_of_range is not None:
        bad_all.reshape(-1)[out_of_range] = True
    sat_holes = np.zeros((h, w), dtype=bool)
    if saturated is not None and saturated.any():
        half = spec.stereo_window_px // 2
        win = np.ones((2 * half + 1, 2 * half + 1), np.uint8)
        sat_holes = cv2.erode(saturated.view(np.uint8), win, borderType=cv2.BORDER_REPLICATE).view(bool)
        bad_all |= sat_holes
    if invalid is not None:
        bad_all |= invalid
    n_drop = rng.binomial(h * w, spec.depth_dropout) if spec.depth_dropout > 0 else 0
    if n_drop:
        bad_all.reshape(-1)[rng.integers(0, h * w, n_drop)] = True
    out = np.empty((h, w), np.uint16)
    fbk = fb * np.float32(1000.0)
    q = np.float32(spec.disparity_subpixel)
    step = max(8, 40_000 // w)
    for r0 in range(0, h, step):  # pointwise tail in cache-sized row bands
        sl = slice(r0, min(r0 + step, h))
        dsl = disp[sl]
        if noise is not None:
            nsl = noise[sl]
            if unit_sigma:
                nsl *= np.float32(spec.sigma_d_px)
            dsl += nsl
        if spec.disparity_subpixel > 0:
            dsl *= q
            np.rint(dsl, out=dsl)
            dsl /= q
        with np.errstate(divide="ignore"):
            mm = fbk / dsl
        zs = z[sl]
        bad = bad_all[sl] | ~(dsl > 0) | ~(zs >= np.float32(min_depth_m)) | ~(zs <= np.float32(max_depth_m))
        mm[bad] = 0.0
        np.minimum(mm, np.float32(65535.0), out=mm)
        mm += np.float32(0.5)
        out[sl] = mm
    sat = np.zeros((h, w), dtype=bool) if saturated is None else saturated
    return out, DepthDiagnostics(shadow & ~(z > max_depth_m), flying, sat, sat_holes)


# ---------------------------------------------------------------------------------------------
# Colour


@dataclass(frozen=True)
class Exposure:
    """Auto-exposure and white-balance state of one colour frame."""

    time_s: float
    gain: float
    wb: tuple[float, float, float]
    mean_luminance: float


def auto_exposure(
    radiance: np.ndarray, spec: SensorSpec, max_exposure_s: float, *, planar: bool = False, subsample: int = 4
) -> Exposure:
    """Exposure time first, then gain, so the mean linear level reaches ae_target (saturation-aware).

    Metering is the mean of a 1/subsample (default 1/4) grid with highlights clipped at the sensor's
    saturation for the current guess (a lamp does not black the picture out). White balance is
    grey world over the same subsample, gains normalised to green and limited to [0.25, 4].
    """
    st = subsample
    if planar:  # (3, H, W)
        sub = radiance[:, ::st, ::st].reshape(3, -1).T.astype(np.float64)
    else:
        sub = radiance[::st, ::st].reshape(-1, 3).astype(np.float64)
    lum = sub @ np.array([0.2126, 0.7152, 0.0722])
    hsat = spec.saturation_nit_s
    tg = spec.ae_target * hsat / max(float(lum.mean()), 1e-9)
    for _ in range(3):
        clip = hsat / tg
        tg = spec.ae_target * hsat / max(float(np.minimum(lum, clip).mean()), 1e-9)
    t = min(max(tg, spec.min_exposure_s), max_exposure_s)
    g = min(max(tg / t, 1.0), spec.max_gain)
    wb = (1.0, 1.0, 1.0)
    if spec.awb:
        clip = hsat / (t * g)
        means = np.minimum(sub, clip).mean(axis=0) + 1e-12
        wb = tuple(float(np.clip(means[1] / m, 0.25, 4.0)) for m in means)
    return Exposure(float(t), float(g), wb, float(lum.mean()))


def auto_exposure_mosaic(raw: np.ndarray, spec: SensorSpec, max_exposure_s: float) -> Exposure:
    """:func:`auto_exposure` metered on an RGGB luminance mosaic (one R, G, B site per 4 x 4 block)."""
    r, g, b = raw[0::4, 0::4], raw[0::4, 1::4], raw[1::4, 1::4]
    hh, ww = min(r.shape[0], g.shape[0], b.shape[0]), min(r.shape[1], g.shape[1], b.shape[1])
    sub = np.stack([r[:hh, :ww], g[:hh, :ww], b[:hh, :ww]])  # (3, h, w)
    return auto_exposure(sub, spec, max_exposure_s, planar=True, subsample=1)


def _srgb_lut(levels: int) -> np.ndarray:
    x = np.arange(levels, dtype=np.float64) / (levels - 1)
    y = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)
    return np.clip(np.round(255.0 * y), 0, 255).astype(np.uint8)


ADC_LEVELS = 1024
_SRGB_LUT = _srgb_lut(ADC_LEVELS)


def bayer_mosaic(rgb: np.ndarray, *, planar: bool = False) -> np.ndarray:
    """RGGB mosaic (H, W) of an (H, W, 3) image (or (3, H, W) if planar): what each sensor pixel sees."""
    r, g, b = (rgb[0], rgb[1], rgb[2]) if planar else (rgb[..., 0], rgb[..., 1], rgb[..., 2])
    raw = np.empty(r.shape, dtype=np.float32)
    raw[0::2, 0::2] = r[0::2, 0::2]
    raw[0::2, 1::2] = g[0::2, 1::2]
    raw[1::2, 0::2] = g[1::2, 0::2]
    raw[1::2, 1::2] = b[1::2, 1::2]
    return raw


def _bayer_scale(raw: np.ndarray, gains: tuple[float, float, float]) -> None:
    raw[0::2, 0::2] *= np.float32(gains[0])
    raw[0::2, 1::2] *= np.float32(gains[1])
    raw[1::2, 0::2] *= np.float32(gains[1])
    raw[1::2, 1::2] *= np.float32(gains[2])


def color_sensor(
    radiance: np.ndarray, exp: Exposure, spec: SensorSpec, rng: np.random.Generator, *, noise: bool = True
) -> np.ndarray:
    """Scene luminance (H, W, 3) nits -> RGB uint8 through exposure, Bayer, noise, AWB, ADC, gamma."""
    return color_sensor_raw(bayer_mosaic(radiance), exp, spec, rng, noise=noise)


def color_sensor_raw(
    raw: np.ndarray, exp: Exposure, spec: SensorSpec, rng: np.random.Generator, *, noise: bool = True
) -> np.ndarray:
    """RGGB mosaic of luminance (nits, modified in place) -> RGB uint8 (see :func:`color_sensor`)."""
    e = raw
    e *= np.float32(exp.time_s * spec.full_well_e / spec.saturation_nit_s)
    if noise:  # shot noise on the collected charge, read noise
        fw = np.float32(spec.full_well_e)
        sd = np.minimum(e, fw)
        sd += np.float32(spec.read_noise_e**2)
        cv2.sqrt(sd, sd)
        sd *= coarse_normal(rng, e.shape)
        e += sd
    np.minimum(e, np.float32(spec.full_well_e), out=e)  # the full well clips
    level = e
    level *= np.float32(exp.gain / spec.full_well_e)
    clipped = level >= np.float32(1.0)
    _bayer_scale(level, exp.wb)
    level[clipped] = 1.0  # saturated sites stay white after white balance
    np.clip(level, 0.0, 1.0, out=level)
    level *= np.float32(ADC_LEVELS - 1)
    level += np.float32(0.5)
    mosaic = _SRGB_LUT.take(level.astype(np.uint16))
    return cv2.cvtColor(mosaic, cv2.COLOR_BayerBG2RGB)  # OpenCV's name for an RGGB mosaic


def infra_sensor(level: np.ndarray, spec: SensorSpec, rng: np.random.Generator) -> np.ndarray:
    """Infrared level (H, W), 1.0 = full scale, to mono8 with shot and read noise (linear, no gamma)."""
    fw = np.float32(spec.infra_full_well_e)
    e = level * fw
    sd = np.minimum(e, fw)
    sd += np.float32(spec.infra_read_noise_e**2)
    cv2.sqrt(sd, sd)
    sd *= coarse_normal(rng, e.shape)
    e += sd
    return cv2.convertScaleAbs(e, alpha=255.0 / spec.infra_full_well_e)  # saturates at full well


# ---------------------------------------------------------------------------------------------
# Motion blur


def motion_blur_mosaic(
    raw: np.ndarray, flow_half: np.ndarray, max_samples: int = 5, tile: tuple[int, int] = (60, 106)
) -> np.ndarray:
    """Blur an RGGB mosaic (H, W) along its per-pixel image motion over the exposure.

    flow_half (H//2, W//2, 2): image motion (sensor px) from mid-exposure to its end, so the
    exposure spans -flow_half .. +flow_half. Per tile of 2 x 2 Bayer cells, the four sites of each
    cell (with a margin the motion can reach) are stacked as a 4-channel half-resolution image and
    resampled together with n ~ the blur length samples; tiles blurred by less than a sensor pixel
    are left alone.
    """
    h2, w2 = raw.shape[0] // 2, raw.shape[1] // 2
    fp = flow_half[:h2, :w2] * np.float32(0.5)  # in half-resolution (plane) pixels
    mag = np.maximum(np.abs(fp[..., 0]), np.abs(fp[..., 1]))
    if float(mag.max(initial=0.0)) < 0.25:
        return raw
    blurred = None
    th, tw = tile
    for r0 in range(0, h2, th):
        for c0 in range(0, w2, tw):
            r1, c1 = min(r0 + th, h2), min(c0 + tw, w2)
            peak = float(mag[r0:r1, c0:c1].max())
            length = 2.0 * peak
            if length < 0.5:
                continue
            n = int(min(max_samples, math.ceil(length) + 1))
            m = int(math.ceil(peak)) + 2  # margin the samples can reach
            a0, a1, b0, b1 = max(r0 - m, 0), min(r1 + m, h2), max(c0 - m, 0), min(c1 + m, w2)
            src = raw[2 * a0 : 2 * a1, 2 * b0 : 2 * b1]
            cells = np.ascontiguousarray(src.reshape(a1 - a0, 2, b1 - b0, 2).transpose(0, 2, 1, 3)).reshape(
                a1 - a0, b1 - b0, 4
            )
            gx, gy = np.meshgrid(
                np.arange(c0 - b0, c1 - b0, dtype=np.float32), np.arange(r0 - a0, r1 - a0, dtype=np.float32)
            )
            fu, fv = fp[r0:r1, c0:c1, 0], fp[r0:r1, c0:c1, 1]
            acc = np.zeros((r1 - r0, c1 - c0, 4), np.float32)
            for k in range(n):
                s = np.float32(2.0 * k / (n - 1) - 1.0)
                acc += cv2.remap(cells, gx - s * fu, gy - s * fv, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            acc *= np.float32(1.0 / n)
            if blurred is None:
                blurred = raw.copy()
            blurred[2 * r0 : 2 * r1, 2 * c0 : 2 * c1] = (
                acc.reshape(r1 - r0, c1 - c0, 2, 2).transpose(0, 2, 1, 3).reshape(2 * (r1 - r0), 2 * (c1 - c0))
            )
    return raw if blurred is None else blurred
