"""Sensor noise models for the simulated D455: stereo depth noise and colour noise."""

from __future__ import annotations

import cv2
import numpy as np
from scipy.special import ndtri

D455_BASELINE_M = 0.095
D455_MIN_DEPTH_M = 0.4
D455_MAX_DEPTH_M = 10.0

# Inverse normal CDF at the 65536 mid-quantiles: indexing it with uniform uint16 values gives
# standard normal samples (tails cut at +-4.3 sigma) about 8x faster than Generator.standard_normal.
_NORMAL_LUT = ndtri((np.arange(65536) + 0.5) / 65536.0).astype(np.float32)


def standard_normal(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """Fast float32 standard normal samples of `shape` drawn from `rng` (16-bit quantile lookup)."""
    return _NORMAL_LUT.take(rng.integers(0, 65536, size=shape, dtype=np.uint16))


def stereo_depth_sigma(
    z: np.ndarray | float, fx: float, sigma_d_px: float, baseline_m: float = D455_BASELINE_M
) -> np.ndarray:
    """Depth standard deviation (m) of an active stereo camera: z^2 sigma_d / (f B)."""
    z = np.asarray(z, dtype=np.float32)
    return z * z * np.float32(sigma_d_px / (fx * baseline_m))


def noisy_depth_mm(
    depth_m: np.ndarray,
    fx: float,
    sigma_d_px: float,
    rng: np.random.Generator,
    *,
    dropout: float = 0.0,
    holes: np.ndarray | None = None,
    min_depth_m: float = D455_MIN_DEPTH_M,
    max_depth_m: float = D455_MAX_DEPTH_M,
) -> np.ndarray:
    """Add stereo noise to true optical-z depth (m) and encode as uint16 millimetres, 0 = no reading.

    Pixels outside [min_depth_m, max_depth_m] (judged on the true depth), pixels in `holes` and a
    random `dropout` fraction of pixels read 0. Draws exactly two arrays from `rng`.
    """
    z = np.asarray(depth_m, dtype=np.float32)
    noise = standard_normal(rng, z.shape)
    drop = rng.random(z.shape, dtype=np.float32) < dropout
    mm = z * np.float32(1000.0)
    noise *= stereo_depth_sigma(z, fx, sigma_d_px * 1000.0)
    mm += noise
    invalid = ~((z >= min_depth_m) & (z <= max_depth_m)) | drop
    if holes is not None:
        invalid |= holes
    mm[invalid] = 0.0
    np.clip(mm, 0.0, 65535.0, out=mm)
    return (mm + np.float32(0.5)).astype(np.uint16)


def color_noise_sigma(color_sigma: float, lux: float) -> float:
    """Colour noise std (0..255 levels): sensor gain rises in low light, so sigma grows as sqrt(250/lux)."""
    return float(color_sigma * np.sqrt(250.0 / max(lux, 2.5)))


def noisy_color(radiance: np.ndarray, sigma_levels: float, rng: np.random.Generator) -> np.ndarray:
    """Map linear radiance (H, W, 3) in [0, 1] to uint8 RGB (rounded, saturated) plus Gaussian noise."""
    rad = np.asarray(radiance, dtype=np.float32)
    if sigma_levels <= 0.0:
        return cv2.convertScaleAbs(np.maximum(rad, 0.0), alpha=255.0)
    noise = standard_normal(rng, rad.shape)
    return cv2.addWeighted(rad, 255.0, noise, float(sigma_levels), 0.0, dtype=cv2.CV_8U)
