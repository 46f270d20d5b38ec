"""Small-target reorganization (the paper's Sec. 3.1.2) and the per-crop training augmentation.

Reorganization: balls are cut out of a source frame and pasted into a destination frame at other
positions and scales, after the source frame has been histogram-matched to the destination frame
(scikit-image's ``match_histograms``), so that a ball taken from a bright scene keeps its place in
the destination's grey-level distribution instead of standing out as a foreign patch. Each paste
is blended through a feathered disc mask that covers the ball and a little of its surround, and
the destination's labels grow by the pasted ball. Scales are drawn log-uniformly with a bias to
small radii, which is where the real frames hold the fewest examples.

Augmentation of a training crop: random scale, flips, gain, gamma, offset, blur and noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from skimage.exposure import match_histograms

from minebl_ros.core.errors import MineblError


class AugmentError(MineblError, ValueError):
    """Images or labels that the augmentation cannot use."""


@dataclass(frozen=True)
class PasteParams:
    """How many balls to paste into a frame and at which radii (px)."""

    min_pastes: int = 4
    max_pastes: int = 10
    min_radius: float = 1.3
    max_radius: float = 14.0
    min_source_radius: float = 1.8
    max_source_radius: float = 30.0
    min_source_visible: float = 0.97
    context: float = 1.8  # crop half-size in ball radii (plus 2 px)
    mask_scale: float = 1.35  # pasted disc radius in ball radii (the soft surround of the ball)
    adjacent: float = 0.0  # share of pastes set against a bright spot or a ball of the destination


def matched_source(source: np.ndarray, dest: np.ndarray) -> np.ndarray:
    """The source frame histogram-matched to the destination frame (uint8)."""
    if source.dtype != np.uint8 or dest.dtype != np.uint8 or source.ndim != 2 or dest.ndim != 2:
        raise AugmentError(f"need two grey uint8 images, got {source.dtype}{source.shape}, {dest.dtype}{dest.shape}")
    out = match_histograms(source, dest)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def _free(u: float, v: float, r: float, taken: list[tuple[float, float, float]], gap: float = 4.0) -> bool:
    return all(math.hypot(u - a, v - b) > r + c + gap for a, b, c in taken)


def _beside(
    r: float, bright: np.ndarray, taken: list[tuple[float, float, float]], rng: np.random.Generator
) -> tuple[float, float]:
    """A centre for a ball of radius r against a bright spot (overlapping it: the ball in front of a
    lamp or strip) or touching a ball (up to 1.5 px apart)."""
    n = len(bright) + len(taken)
    k = int(rng.integers(n))
    a = rng.uniform(0.0, 2.0 * math.pi)
    if k < len(bright):
        (u0, v0), d = bright[k], rng.uniform(0.3, 1.3) * r
    else:
        u0, v0, c = taken[k - len(bright)]
        d = c + r + rng.uniform(0.0, 1.5)
    return u0 + d * math.cos(a), v0 + d * math.sin(a)


def reorganize(
    dest: np.ndarray,
    dest_positives: np.ndarray,
    dest_others: np.ndarray,
    sources: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
    rng: np.random.Generator,
    params: PasteParams = PasteParams(),
    use_histogram_matching: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Paste balls from `sources` [(grey, positives (K, 4), visible_fraction (K,))] into dest.

    Returns the new image and its positives (K', 3): u, v, radius_px (pasted balls appended).
    A share ``params.adjacent`` of the pastes is set against a bright spot of dest (a
    :func:`hard_negatives` point: lamp, strip, highlight) or touching one of its balls, where the
    single-frame misses are, and is composited by lightening inside the ball's own disc, so that no
    dark rim from the source separates two bright things that the camera would see merged.
    """
    h, w = dest.shape
    out = dest.astype(np.float32)
    labels = [tuple(p[:3]) for p in np.asarray(dest_positives).reshape(-1, 4)]
    taken = list(labels) + [tuple(o) for o in np.asarray(dest_others).reshape(-1, 3)]
    pool = []
    for si, (img, pos, frac) in enumerate(sources):
        for j, (u, v, r, _) in enumerate(np.asarray(pos).reshape(-1, 4)):
            hs = int(math.ceil(params.context * r)) + 2
            ok = params.min_source_radius <= r <= params.max_source_radius and frac[j] >= params.min_source_visible
            if ok and hs <= u < img.shape[1] - hs - 1 and hs <= v < img.shape[0] - hs - 1:
                pool.append((si, u, v, r))
    n = int(rng.integers(params.min_pastes, params.max_pastes + 1))
    if not pool or n == 0:
        return dest.copy(), np.array(labels, dtype=float).reshape(-1, 3)
    matched: dict[int, np.ndarray] = {}
    yy, xx = np.mgrid[0:h, 0:w]
    bright = np.zeros((0, 2))
    if params.adjacent > 0.0:
        bright = hard_negatives(dest, np.array(taken, dtype=float).reshape(-1, 3), rng=rng)
    for _ in range(n):
        si, u, v, r = pool[int(rng.integers(len(pool)))]
        if si not in matched:
            src = sources[si][0]
            matched[si] = matched_source(src, dest) if use_histogram_matching else src
        img = matched[si]
        r_new = math.exp(rng.uniform(math.log(params.min_radius), math.log(min(params.max_radius, 2.0 * r))))
        s = r_new / r
        iu, iv = int(round(u)), int(round(v))
        hs = int(math.ceil(params.context * r)) + 2
        crop = img[iv - hs : iv + hs + 1, iu - hs : iu + hs + 1].astype(np.float32)
        size = max(3, int(round((2 * hs + 1) * s)))
        sf = size / (2 * hs + 1)
        crop = cv2.resize(crop, (size, size), interpolation=cv2.INTER_AREA if sf < 1 else cv2.INTER_LINEAR)
        cu, cv_ = (u - (iu - hs) + 0.5) * sf - 0.5, (v - (iv - hs) + 0.5) * sf - 0.5
        against = params.adjacent > 0.0 and (len(bright) + len(taken)) > 0 and rng.random() < params.adjacent
        for _try in range(20):
            if against:
                bu, bv = _beside(r_new, bright, taken, rng)
                px, py = int(round(bu - cu)), int(round(bv - cv_))
                if not (0 <= px < w - size and 0 <= py < h - size):
                    continue
            else:
                px, py = int(rng.integers(0, w - size)), int(rng.integers(0, h - size))
            nu, nv = px + cu, py + cv_
            if _free(nu, nv, r_new, taken, 0.0 if against else 4.0):
                break
        else:
            continue
        gy, gx = yy[py : py + size, px : px + size], xx[py : py + size, px : px + size]
        dist = np.hypot(gx - nu, gy - nv)
        if against:  # the ball's disc alone, its anti-aliased edge a pixel wide
            alpha = np.clip(r_new + 0.5 - dist, 0.0, 1.0)
        else:
            alpha = np.clip((params.mask_scale * r_new + 1.5 - dist) / 1.5, 0.0, 1.0)
        region = out[py : py + size, px : px + size]
        region[...] = region * (1.0 - alpha) + (np.maximum(region, crop) if against else crop) * alpha
        labels.append((nu, nv, r_new))
        taken.append((nu, nv, r_new))
    return np.clip(np.rint(out), 0, 255).astype(np.uint8), np.array(labels, dtype=float).reshape(-1, 3)


def random_crop(
    img: np.ndarray,
    positives: np.ndarray,
    ignore: np.ndarray,
    out_hw: tuple[int, int],
    rng: np.random.Generator,
    scale_range: tuple[float, float] = (0.75, 1.35),
    centre_on_ball: float = 0.4,
    hard_negatives: np.ndarray | None = None,
    centre_on_negative: float = 0.3,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A rescaled, flipped crop of out_hw and its positives / ignore (u, v, r) in crop pixels.

    The crop holds a random ball with probability centre_on_ball, else one of the hard_negatives
    (u, v) with probability centre_on_negative, else it lies anywhere.
    """
    oh, ow = out_hw
    h, w = img.shape
    s = float(np.exp(rng.uniform(*np.log(scale_range))))
    ch, cw = min(h, int(round(oh / s))), min(w, int(round(ow / s)))
    pick = rng.random()
    centre = None
    if len(positives) and pick < centre_on_ball:
        centre = positives[int(rng.integers(len(positives)))][:2]
    elif hard_negatives is not None and len(hard_negatives) and pick < centre_on_ball + centre_on_negative:
        centre = hard_negatives[int(rng.integers(len(hard_negatives)))][:2]
    if centre is not None:
        u, v = centre
        x0 = int(np.clip(u - rng.uniform(0.1, 0.9) * cw, 0, w - cw))
        y0 = int(np.clip(v - rng.uniform(0.1, 0.9) * ch, 0, h - ch))
    else:
        x0, y0 = int(rng.integers(0, w - cw + 1)), int(rng.integers(0, h - ch + 1))
    crop = img[y0 : y0 + ch, x0 : x0 + cw]
    sx, sy = ow / cw, oh / ch
    interp = cv2.INTER_AREA if sx < 1 else cv2.INTER_LINEAR
    crop = cv2.resize(crop, (ow, oh), interpolation=interp)

    def move(a: np.ndarray) -> np.ndarray:
        a = np.asarray(a, dtype=float).reshape(-1, 3).copy()
        a[:, 0] = (a[:, 0] - x0 + 0.5) * sx - 0.5
        a[:, 1] = (a[:, 1] - y0 + 0.5) * sy - 0.5
        a[:, 2] *= math.sqrt(sx * sy)
        return a

    pos, ign = move(positives), move(ignore)
    if rng.random() < 0.5:
        crop = crop[:, ::-1]
        pos[:, 0], ign[:, 0] = ow - 1 - pos[:, 0], ow - 1 - ign[:, 0]
    if rng.random() < 0.2:
        crop = crop[::-1]
        pos[:, 1], ign[:, 1] = oh - 1 - pos[:, 1], oh - 1 - ign[:, 1]
    inside = (pos[:, 0] >= -0.5) & (pos[:, 0] < ow - 0.5) & (pos[:, 1] >= -0.5) & (pos[:, 1] < oh - 0.5)
    # A ball cut by the crop's border is neither taught as a ball nor as background.
    cut = (pos[:, 0] < pos[:, 2]) | (pos[:, 0] > ow - 1 - pos[:, 2]) | (pos[:, 1] < pos[:, 2])
    cut |= pos[:, 1] > oh - 1 - pos[:, 2]
    keep = inside & ~(cut & (pos[:, 2] > 3.0))
    ign = np.vstack([ign, pos[~keep]])
    return np.ascontiguousarray(crop), pos[keep], ign


def hard_negatives(img: np.ndarray, balls: np.ndarray, limit: int = 64, rng: np.random.Generator | None = None):
    """Bright local maxima (u, v) that are no ball: lamps, strips, dust, highlights, for crop centring."""
    grey = img.astype(np.float32)
    peak = (grey >= cv2.dilate(grey, np.ones((5, 5), np.uint8))) & (grey >= 120.0)
    peak &= grey - cv2.blur(grey, (21, 21)) > 25.0
    ys, xs = np.nonzero(peak)
    pts = np.c_[xs, ys].astype(float)
    b = np.asarray(balls, dtype=float).reshape(-1, 3)
    if len(pts) and len(b):
        d = np.hypot(pts[:, None, 0] - b[None, :, 0], pts[:, None, 1] - b[None, :, 1])
        pts = pts[(d > 2.0 * b[None, :, 2] + 4.0).all(axis=1)]
    if len(pts):  # one point per 8 px cell, so a saturated strip does not outnumber the dust motes
        _, first = np.unique((pts // 8.0).astype(np.int64) @ np.array([1, 1 << 20]), return_index=True)
        pts = pts[np.sort(first)]
    if len(pts) > limit:
        pts = pts[(rng or np.random.default_rng(0)).choice(len(pts), limit, replace=False)]
    return pts


def photometric(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Gain, gamma, offset, optional blur and sensor noise on a uint8 crop; float32 in [0, 1]."""
    x = img.astype(np.float32) / 255.0
    # Mild gain (mostly >= 1) and gamma, which keep saturated pixels saturated: saturation is what
    # tells a retroreflector lit by the robot's lamp from a dimmer dust mote or wet highlight.
    x = np.clip(x * rng.uniform(0.9, 1.25) + rng.uniform(-0.02, 0.02), 0.0, 1.0) ** rng.uniform(0.8, 1.25)
    if rng.random() < 0.3:
        x = cv2.GaussianBlur(x, (0, 0), rng.uniform(0.3, 1.0))
    if rng.random() < 0.7:
        x = x + rng.normal(0.0, rng.uniform(0.0, 0.02), x.shape).astype(np.float32)
    return np.clip(x, 0.0, 1.0).astype(np.float32)
