"""Prediction-guided detection: look for each expected ball in a small window round its predicted pixel.

Far balls are the ones a whole-frame threshold misses: the frame's threshold sits between its
bright background and its brightest blob (often a near ball or a lamp), far above a dim 2 px
ball. Given a pose prediction, each anchor's expected pixel and image radius are known; within a
window round it the threshold comes from the window's own statistics (its median and its peak),
and the blob nearest the prediction is taken if it is brighter than its surround by
``min_contrast`` and of about the expected size. Windows already holding a whole-frame detection
are skipped (no duplicates).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from minebl_ros.core.detection.classical import Detection, DetectionError, to_grey


@dataclass(frozen=True)
class GuidedParams:
    """Window size and acceptance of :func:`detect_near`; grey levels 0..255."""

    search_px: float = 6.0  # how far from the predicted pixel a ball may be (pose prediction error)
    threshold_fraction: float = 0.5  # window threshold = median + fraction * (peak - median)
    min_contrast: float = 25.0  # peak above the window's median
    min_peak: float = 60.0
    size_range: tuple[float, float] = (0.5, 1.8)  # blob radius / expected radius
    score: float = 0.5  # confidence given to a guided detection (below a whole-frame one's)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.search_px) and self.search_px >= 1.0):
            raise DetectionError(f"search_px must be >= 1, got {self.search_px}")
        if not 0.0 < self.threshold_fraction < 1.0:
            raise DetectionError(f"threshold_fraction must be in (0, 1), got {self.threshold_fraction}")
        lo, hi = self.size_range
        if not 0.0 < lo <= hi:
            raise DetectionError(f"size_range must be 0 < lo <= hi, got {self.size_range}")


def detect_near(
    rgb: np.ndarray,
    predictions: Sequence[tuple[float, float, float]],
    existing: Sequence[Detection] = (),
    params: GuidedParams = GuidedParams(),
) -> list[Detection]:
    """Detections found round each predicted (u, v, radius_px) that no ``existing`` detection covers."""
    grey = to_grey(rgb)
    h, w = grey.shape
    have = np.array([(d.u, d.v, d.radius) for d in existing], float).reshape(-1, 3)
    out: list[Detection] = []
    for u, v, r in predictions:
        if not (math.isfinite(u) and math.isfinite(v) and math.isfinite(r)) or r <= 0:
            continue
        if len(have) and np.any(np.hypot(have[:, 0] - u, have[:, 1] - v) <= have[:, 2] + params.search_px):
            continue
        half = int(math.ceil(params.search_px + 3.0 * max(r, 1.0)))
        u0, v0 = max(0, int(round(u)) - half), max(0, int(round(v)) - half)
        u1, v1 = min(w, int(round(u)) + half + 1), min(h, int(round(v)) + half + 1)
        if u1 - u0 < 3 or v1 - v0 < 3:
            continue
        patch = grey[v0:v1, u0:u1]
        med, peak = float(np.median(patch)), float(patch.max())
        if peak < params.min_peak or peak - med < params.min_contrast:
            continue
        thr = med + params.threshold_fraction * (peak - med)
        mask = (patch > thr).astype(np.uint8)
        n, labels, stats, cents = cv2.connectedComponentsWithStats(mask, connectivity=8)
        best, best_d = 0, math.inf
        for k in range(1, n):
            d = math.hypot(cents[k, 0] + u0 - u, cents[k, 1] + v0 - v)
            rad = math.sqrt(stats[k, cv2.CC_STAT_AREA] / math.pi)
            lo, hi = params.size_range
            if d <= params.search_px + r and lo * r <= max(rad, 0.75) <= hi * max(r, 1.0) and d < best_d:
                best, best_d = k, d
        if best == 0:
            continue
        ys, xs = np.nonzero(labels == best)
        wgt = patch[ys, xs].astype(float) - med
        cu, cv_ = float(np.sum(wgt * xs) / np.sum(wgt)) + u0, float(np.sum(wgt * ys) / np.sum(wgt)) + v0
        rad = max(math.sqrt(len(xs) / math.pi), 0.75)
        out.append(Detection(cu, cv_, rad, params.score))
    return out
