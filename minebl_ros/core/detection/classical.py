"""Classical detector of retroreflective balls: bright, compact, round blobs on a darker surround.

Pipeline: grey image -> adaptive global threshold (between a high background percentile and the
image maximum) -> 8-connected components -> shape tests (area, bbox aspect and fill, second-moment
elongation and ellipse fill) -> local-contrast test against a ring around the blob -> sub-pixel
centre by background-subtracted intensity-weighted centroid, radius from the blob's flux.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import cv2
import numpy as np

from minebl_ros.core.arrays import segment_coordinates
from minebl_ros.core.errors import MineblError


class DetectionError(MineblError, ValueError):
    """The image or the parameters given to the detector are unusable."""


class Detection(NamedTuple):
    """A detected ball: centre (u, v) in px (pixel centres at integers), radius in px, score in [0, 1]."""

    u: float
    v: float
    radius: float
    score: float
    label: str = "node"


@dataclass(frozen=True)
class ClassicalParams:
    """Tuning of :func:`detect_nodes`; grey levels are 0..255."""

    background_percentile: float = 90.0  # "background" level of the scene ...
    background_cap: float = 60.0  # ... but at most this far above the median (a huge ball can pass p90)
    threshold_fraction: float = 0.45  # threshold = bg + fraction * (max - bg) ...
    min_threshold: float = 110.0  # ... but never below this level
    min_contrast: float = 45.0  # blob mean minus the median of its surrounding ring
    min_area: int = 3  # px; a 2 px radius ball covers about 12 px
    max_area: int = 6500  # px; a 45 px radius disc
    max_aspect: float = 2.2  # bounding-box long side / short side
    min_fill: float = 0.45  # area / bounding-box area (a disc is 0.785)
    max_fill: float = 0.9  # rejects squares ...
    max_fill_min_area: int = 40  # ... from this area up (small discs threshold to near-squares)
    max_elongation: float = 1.9  # sqrt of the ratio of the second-moment eigenvalues
    ellipse_fill_range: tuple[float, float] = (0.75, 1.25)  # area / area of the moment ellipse
    shape_min_area: int = 16  # moment-based shape tests only from this area up (tiny blobs are blocky)
    ring_gap_px: float = 2.0  # gap between the blob radius and the inner edge of the ring
    ring_width_px: float = 3.0
    max_ring_bright_fraction: float = 0.25  # ring pixels above threshold: a blob must be isolated
    max_components: int = 2000  # only the largest blobs are examined beyond this
    min_score: float = 0.1

    def __post_init__(self) -> None:
        if not 0.0 <= self.background_percentile <= 100.0:
            raise DetectionError(f"background_percentile must be in [0, 100], got {self.background_percentile}")
        if not 0.0 < self.threshold_fraction < 1.0:
            raise DetectionError(f"threshold_fraction must be in (0, 1), got {self.threshold_fraction}")
        if self.min_area < 1 or self.max_area < self.min_area:
            raise DetectionError(f"need 1 <= min_area <= max_area, got {self.min_area}, {self.max_area}")
        lo, hi = self.ellipse_fill_range
        if not 0.0 < lo <= hi:
            raise DetectionError(f"ellipse_fill_range must be 0 < lo <= hi, got {self.ellipse_fill_range}")


def to_grey(image: np.ndarray) -> np.ndarray:
    """Validate an RGB (H, W, 3) or grey (H, W) uint8 image and return its grey version."""
    if not isinstance(image, np.ndarray):
        raise DetectionError(f"image must be a numpy array, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise DetectionError(f"image dtype must be uint8, got {image.dtype}")
    if image.ndim == 2:
        grey = image
    elif image.ndim == 3 and image.shape[2] == 3:
        grey = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY)
    else:
        raise DetectionError(f"image shape must be (H, W, 3) RGB or (H, W) grey, got {image.shape}")
    if grey.shape[0] < 3 or grey.shape[1] < 3:
        raise DetectionError(f"image shape {image.shape} is too small")
    return grey


def adaptive_threshold(grey: np.ndarray, params: ClassicalParams) -> float:
    """Global brightness threshold between the background percentile and the image maximum."""
    step = max(1, min(grey.shape) // 120)
    p_med, p_hi = _percentiles_u8(grey[::step, ::step], (50.0, params.background_percentile))
    bg = min(p_hi, p_med + params.background_cap)
    peak = float(grey.max())
    return max(params.min_threshold, bg + params.threshold_fraction * (peak - bg))


def _percentiles_u8(values: np.ndarray, qs: tuple[float, ...]) -> list[float]:
    """np.percentile(values, qs) (its default, linear method) of a uint8 array from its 256-bin histogram,
    with numpy's own index and interpolation arithmetic, so the results are the same floats. The
    histogram is one pass over the pixels; np.percentile's partition cost as much as examining a blob."""
    hist = cv2.calcHist([np.ascontiguousarray(values)], [0], None, [256], [0, 256]).ravel()
    upper = np.cumsum(hist)  # upper[k]: how many values are <= k
    n = values.size
    out = []
    for q in qs:
        f = q / 100.0
        virtual = (n - 1) * f  # numpy's virtual index for "linear"
        prev = max(math.floor(virtual), 0)
        nxt = prev + 1
        if virtual >= n - 1:
            prev = nxt = n - 1
        a, b = (float(v) for v in np.searchsorted(upper, [prev + 1, nxt + 1]))  # sorted values at those ranks
        t = virtual - prev
        d = b - a
        out.append(b - d * (1.0 - t) if t >= 0.5 else a + d * t)  # numpy's _lerp
    return out


def detect_nodes(rgb: np.ndarray, params: ClassicalParams = ClassicalParams()) -> list[Detection]:
    """Detect retroreflective balls (radius about 2 to 40 px) in an RGB uint8 image, best score first."""
    grey = to_grey(rgb)
    thr = adaptive_threshold(grey, params)
    if thr >= 255.0:
        return []
    mask = cv2.threshold(grey, thr, 1, cv2.THRESH_BINARY)[1]  # grey > thr (uint8 compares to floor(thr))
    n, labels, stats = _components(mask)
    if n <= 1:
        return []
    areas = stats[1:, cv2.CC_STAT_AREA]
    cand = 1 + np.flatnonzero((areas >= params.min_area) & (areas <= params.max_area))
    if len(cand) > params.max_components:
        cand = cand[np.argsort(-stats[cand, cv2.CC_STAT_AREA], kind="stable")[: params.max_components]]
    out = [d for d in _examine_all(grey, labels, cand, stats, thr, params) if d.score >= params.min_score]
    out.sort(key=lambda d: (-d.score, d.v, d.u))
    return out


def _components(mask: np.ndarray) -> tuple[int, np.ndarray, np.ndarray]:
    """cv2.connectedComponentsWithStats (8-connected) for a sparse mask: count, labels and the
    (x, y, w, h, area) rows, from the labels of the set pixels alone. OpenCV's stats pass visits
    every pixel (1.8 ms at 848x480); bright pixels are a fraction of a percent (0.35 ms)."""
    n, labels = cv2.connectedComponents(mask, connectivity=8)
    stats = np.zeros((n, 5), np.int32)
    pts = cv2.findNonZero(mask)
    if n <= 1 or pts is None:
        return n, labels, stats
    pts = pts.reshape(-1, 2)
    lab = labels[pts[:, 1], pts[:, 0]]
    order = np.argsort(lab, kind="stable")
    lab, xs, ys = lab[order], pts[order, 0], pts[order, 1]
    starts = np.flatnonzero(np.r_[True, lab[1:] != lab[:-1]])
    rows = lab[starts]
    x0, y0 = np.minimum.reduceat(xs, starts), np.minimum.reduceat(ys, starts)
    stats[rows, 0], stats[rows, 1] = x0, y0
    stats[rows, 2] = np.maximum.reduceat(xs, starts) - x0 + 1
    stats[rows, 3] = np.maximum.reduceat(ys, starts) - y0 + 1
    stats[rows, 4] = np.diff(np.r_[starts, len(lab)])
    return n, labels, stats


def _examine_all(
    grey: np.ndarray, labels: np.ndarray, cand: np.ndarray, stats: np.ndarray, thr: float, params: ClassicalParams
) -> list[Detection]:
    """Shape and contrast tests of the candidate components, and the refined detections of those that
    pass: each component's crop (its box plus the ring's margin) laid end to end with the others and
    tested at once (a frame's dozen small blobs: numpy's per-call cost, not the pixels, was the time).

    Per blob: bounding-box aspect and fill; from shape_min_area up, second-moment elongation and the
    fill of the moment ellipse; then a ring round it must be dark (few pixels above the threshold)
    and its median background the blob's mean exceeds by min_contrast. The centre is the
    background-subtracted intensity-weighted centroid inside the ring, the radius that of a disc of
    the blob's flux at its peak (the mean of its brightest quarter).
    """
    x, y, w, h, area = (stats[cand, i].astype(int) for i in range(5))
    aspect = np.maximum(w, h) / np.minimum(w, h)
    fill = area / (w * h).astype(float)
    ok = (aspect <= params.max_aspect) & (fill >= params.min_fill)
    cand, x, y, w, h, area, fill = (a[ok] for a in (cand, x, y, w, h, area, fill))
    nb = cand.size
    if nb == 0:
        return []
    margin = int(math.ceil(params.ring_gap_px + params.ring_width_px)) + 1
    hh, ww = grey.shape
    x0, y0 = np.maximum(x - margin, 0), np.maximum(y - margin, 0)
    x1, y1 = np.minimum(x + w + margin, ww), np.minimum(y + h + margin, hh)
    cw, size = x1 - x0, (x1 - x0) * (y1 - y0)
    crops = [(slice(a, b), slice(c, d)) for a, b, c, d in zip(y0, y1, x0, x1, strict=True)]
    g = np.concatenate([grey[c].reshape(-1) for c in crops]).astype(np.float32)
    lab = np.concatenate([labels[c].reshape(-1) for c in crops])
    seg, gy, gx = segment_coordinates(size, cw)
    own = lab == cand[seg]
    so = seg[own]
    area_f = area.astype(float)
    mx = np.bincount(so, gx[own], minlength=nb) / area_f
    my = np.bincount(so, gy[own], minlength=nb) / area_f
    # Moment shape tests (tiny blobs are blocky: only from shape_min_area up).
    dx, dy = gx[own] - mx[so], gy[own] - my[so]
    cxx = np.bincount(so, dx * dx, minlength=nb) / area_f
    cyy = np.bincount(so, dy * dy, minlength=nb) / area_f
    cxy = np.bincount(so, dx * dy, minlength=nb) / area_f
    tr, det = cxx + cyy, cxx * cyy - cxy * cxy
    disc = np.sqrt(np.maximum(tr * tr / 4.0 - det, 0.0))
    l1, l2 = tr / 2.0 + disc, tr / 2.0 - disc
    shaped = area >= params.shape_min_area
    with np.errstate(divide="ignore", invalid="ignore"):
        elong = np.where(shaped, np.sqrt(l1 / l2), 1.0)
        ell_fill = area / (4.0 * math.pi * np.sqrt(det))  # 1 for a filled ellipse
    lo, hi = params.ellipse_fill_range
    bad_shape = shaped & (
        (l2 <= 0.0)
        | (elong > params.max_elongation)
        | ~((ell_fill >= lo) & (ell_fill <= hi))
        | ((area >= params.max_fill_min_area) & (fill > params.max_fill))
    )
    # The ring round the blob: dark, and the background its contrast is measured against.
    dist = np.hypot(gx - mx[seg], gy - my[seg])
    r_in = np.sqrt(area / math.pi) + params.ring_gap_px
    ring = (dist >= r_in[seg]) & (dist < (r_in + params.ring_width_px)[seg]) & ~own
    sr, ring_vals = seg[ring], g[ring]
    n_ring = np.bincount(sr, minlength=nb)
    bright = np.bincount(sr, ring_vals > thr, minlength=nb) / np.maximum(n_ring, 1)
    bg = _segment_medians(ring_vals, sr, n_ring)
    vals = g[own]
    contrast = np.bincount(so, vals, minlength=nb) / area_f - bg
    others = (lab != 0) & ~own
    weights = np.where((dist < r_in[seg]) & ~others, np.maximum(g - bg[seg], 0.0), 0.0)
    total = np.bincount(seg, weights, minlength=nb)
    passed = (
        ~bad_shape
        & (n_ring >= 4)
        & (bright <= params.max_ring_bright_fraction)
        & (contrast >= params.min_contrast)
        & (total > 0.0)
    )
    if not passed.any():
        return []
    safe = np.where(total > 0.0, total, 1.0)
    u = x0 + np.bincount(seg, weights * gx, minlength=nb) / safe
    v = y0 + np.bincount(seg, weights * gy, minlength=nb) / safe
    k = np.maximum(1, area // 4)
    peak = _segment_top_means(vals, so, area, k) - bg
    radius = np.sqrt(total / np.maximum(peak, 1.0) / math.pi)
    roundness = np.minimum(fill / (math.pi / 4.0), 1.0) / elong
    score = np.minimum(contrast / 128.0, 1.0) * roundness
    return [Detection(float(u[j]), float(v[j]), float(radius[j]), float(score[j])) for j in np.flatnonzero(passed)]


def _segment_medians(x: np.ndarray, seg: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """np.median of x over each segment (0 for an empty one)."""
    s = x[np.lexsort((x, seg))].astype(float)
    start = np.cumsum(counts) - counts
    out = np.zeros(counts.size)
    have = counts > 0
    c, st = counts[have], start[have]
    hi = s[st + c // 2]
    lo = s[st + (c - 1) // 2]
    out[have] = 0.5 * (lo + hi)
    return out


def _segment_top_means(x: np.ndarray, seg: np.ndarray, counts: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Mean of the k[j] largest values of x over each segment j (counts[j] >= k[j] >= 1)."""
    order = np.lexsort((-x, seg))
    start = np.cumsum(counts) - counts
    rank = np.arange(x.size) - np.repeat(start, counts)
    top = rank < np.repeat(k, counts)
    return np.bincount(seg[order][top], x[order][top].astype(float), minlength=counts.size) / k
