"""The paper's multi-filter cooperative depth denoising (section 3.2), in the disparity domain.

Stereo noise is constant in disparity d = f B / z (sigma_d px at every range) but grows as z^2
in depth, so the filters work on disparity, as librealsense's do, and convert back at the end:

1. :func:`spatial_filter`: edge-preserving smoothing with librealsense's parameters (alpha 0.5,
   delta 20 in its 1/32-px units = 0.625 px, two passes by default). ``method="recursive"`` is
   librealsense's filter itself: along rows and columns, both directions per pass, y_n = alpha
   x_n + (1 - alpha) y_(n-1) while neighbouring disparities differ by at most delta, y_n = x_n
   across an edge or a hole; the recursion is evaluated as a truncated parallel prefix
   (doubling) scan over whole images, exact up to a weight of ``SCAN_TOLERANCE``, but numpy
   needs about 30 array passes per sweep for it. ``method="bilateral"`` (the default) is the
   same smoothing as one OpenCV bilateral filter per pass: its spatial sigma is the standard
   deviation of the recursive filter's forward-backward kernel, sqrt(2 (1 - alpha)) / alpha
   (2 px at alpha 0.5), and its range sigma delta / 2, so disparities a delta apart weigh e^-2
   and a hole (disparity 0) or a depth edge weighs nothing. It runs several times faster.
2. :func:`fill_holes`: a hole takes the farthest (smallest-disparity) valid pixel among its 8
   neighbours, as the paper's Figure 4; ``fill_iterations`` rounds, so a hole wider than twice
   that stays a hole (denoising never invents depth where a whole region has none).
3. :class:`TemporalFilter`: the paper's Eq. 2 exponential moving average, s_t = alpha x_t +
   (1 - alpha) s_(t-1) where |x_t - s_(t-1)| <= delta, restarted at x_t across an edge in time;
   a pixel with no reading keeps its last value only while it was valid in at least
   ``persistence`` of the last 8 frames (0: never). It also tracks, per pixel, the variance factor
   of its average relative to one frame, so the ranging can propagate it.

:class:`DenoiseChain` runs the chain over a full frame; :class:`NodeDenoiser` runs the same
filters over small windows around each detection, with temporal state kept per tracked node
and, given the camera's motion, moved by each node's expected disparity change (an average of a
moving scene otherwise lags by (1 - alpha) / alpha frames of motion).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import cv2
import numpy as np

from minebl_ros.core.errors import MineblError

SCAN_TOLERANCE = 1e-4
"""Largest weight the truncated spatial scan leaves out, relative to the exact recursion."""

HISTORY_BITS = 8
_POPCOUNT = np.array([bin(i).count("1") for i in range(256)], np.uint8)


class DenoiseError(MineblError, ValueError):
    """Parameters or images the denoising chain cannot use."""


SPATIAL_METHODS = ("bilateral", "recursive")


@dataclass(frozen=True)
class DenoiseParams:
    """Filter settings; disparities are in px (librealsense's spatial/temporal delta 20 = 0.625 px)."""

    spatial: bool = True
    spatial_method: str = "bilateral"
    spatial_alpha: float = 0.5
    spatial_delta_px: float = 0.625
    spatial_passes: int = 2
    fill: bool = True
    fill_iterations: int = 2
    temporal: bool = True
    temporal_alpha: float = 0.4
    temporal_delta_px: float = 0.625
    persistence: int = 3

    def __post_init__(self) -> None:
        for name in ("spatial_alpha", "temporal_alpha"):
            a = getattr(self, name)
            if not (math.isfinite(a) and 0.0 < a <= 1.0):
                raise DenoiseError(f"{name} must be in (0, 1], got {a}")
        for name in ("spatial_delta_px", "temporal_delta_px"):
            d = getattr(self, name)
            if not (math.isfinite(d) and d > 0.0):
                raise DenoiseError(f"{name} must be a positive number of px, got {d}")
        if self.spatial_method not in SPATIAL_METHODS:
            raise DenoiseError(f"spatial_method must be one of {SPATIAL_METHODS}, got {self.spatial_method!r}")
        if not 0 <= self.spatial_passes <= 10:
            raise DenoiseError(f"spatial_passes must be in [0, 10], got {self.spatial_passes}")
        if not 0 <= self.fill_iterations <= 50:
            raise DenoiseError(f"fill_iterations must be in [0, 50], got {self.fill_iterations}")
        if not 0 <= self.persistence <= HISTORY_BITS:
            raise DenoiseError(f"persistence must be in [0, {HISTORY_BITS}] frames, got {self.persistence}")


def _reciprocal(scale: float, x: np.ndarray) -> np.ndarray:
    """scale / x (float32) with 0 wherever x is 0, negative, NaN or infinite (OpenCV, vectorised)."""
    out = cv2.divide(float(scale), np.ascontiguousarray(x, dtype=np.float32))
    cv2.patchNaNs(out, 0.0)
    cv2.threshold(out, 0.0, 0.0, cv2.THRESH_TOZERO, dst=out)  # negatives
    cv2.threshold(out, 3.0e38, 0.0, cv2.THRESH_TOZERO_INV, dst=out)  # x = 0 gave inf
    return out


def depth_to_disparity(depth_m: np.ndarray, focal_baseline: float) -> np.ndarray:
    """Disparity (px, float32) of depth in metres; 0 where there is no valid reading."""
    if not (math.isfinite(focal_baseline) and focal_baseline > 0):
        raise DenoiseError(f"focal length x baseline must be positive, got {focal_baseline}")
    z = np.asarray(depth_m, dtype=np.float32)
    if z.ndim != 2 or z.size == 0:
        out = np.zeros(z.shape, np.float32)
        ok = np.isfinite(z) & (z > 0)
        np.divide(np.float32(focal_baseline), z, out=out, where=ok)
        return out
    return _reciprocal(focal_baseline, z)


def disparity_to_depth(disp: np.ndarray, focal_baseline: float) -> np.ndarray:
    """Depth (m, float32) of disparity in px; 0 where the disparity is 0."""
    d = np.asarray(disp, dtype=np.float32)
    if d.ndim != 2 or d.size == 0:
        out = np.zeros(d.shape, np.float32)
        np.divide(np.float32(focal_baseline), d, out=out, where=d > 0)
        return out
    return _reciprocal(focal_baseline, d)


def _scan_steps(alpha: float) -> int:
    """Doubling steps k so that (1 - alpha)^(2^k) <= SCAN_TOLERANCE."""
    if alpha >= 1.0:
        return 0
    need = math.log(SCAN_TOLERANCE) / math.log(1.0 - alpha)
    return max(0, math.ceil(math.log2(max(need, 1.0))))


def _recursive_rows(x: np.ndarray, alpha: float, delta: float, steps: int) -> np.ndarray:
    """Left-to-right edge-stopped recursion along axis 1 of a C-contiguous float32 array."""
    valid = x > 0
    a = np.zeros_like(x)
    link = valid[:, 1:] & valid[:, :-1] & (np.abs(x[:, 1:] - x[:, :-1]) <= np.float32(delta))
    a[:, 1:][link] = np.float32(1.0 - alpha)
    b = (np.float32(1.0) - a) * x
    s = 1
    for _ in range(steps):
        if s >= x.shape[1]:
            break
        b[:, s:] += a[:, s:] * b[:, :-s]
        a[:, s:] *= a[:, :-s]
        s *= 2
    # What the truncated scan leaves out (weight a) would have come from pixels that, being
    # linked, are within a few deltas of this one: renormalising by 1 - a is exact for flat input.
    b /= np.float32(1.0) - a
    b[~valid] = 0.0
    return b


def spatial_filter(disp: np.ndarray, params: DenoiseParams = DenoiseParams()) -> np.ndarray:
    """Edge-preserving recursive smoothing of a disparity image (0 = hole, left untouched)."""
    x = np.ascontiguousarray(disp, dtype=np.float32)
    if x.ndim != 2:
        raise DenoiseError(f"disparity must be a 2-D image, got shape {x.shape}")
    if x.size == 0 or params.spatial_passes == 0:
        return x.copy()
    al, de = params.spatial_alpha, params.spatial_delta_px
    if params.spatial_method == "bilateral":
        sigma_s = math.sqrt(2.0 * (1.0 - al)) / al
        diameter = 2 * max(1, math.ceil(sigma_s)) + 1
        holes = x <= 0
        for _ in range(params.spatial_passes):
            x = cv2.bilateralFilter(x, diameter, 0.5 * de, sigma_s, borderType=cv2.BORDER_REPLICATE)
        np.copyto(x, np.float32(0.0), where=holes)
        return x
    x = x.copy()
    steps = _scan_steps(al)
    for _ in range(params.spatial_passes):
        x = _recursive_rows(x, al, de, steps)
        x = np.ascontiguousarray(_recursive_rows(np.ascontiguousarray(x[:, ::-1]), al, de, steps)[:, ::-1])
        xt = np.ascontiguousarray(x.T)
        xt = _recursive_rows(xt, al, de, steps)
        xt = _recursive_rows(np.ascontiguousarray(xt[:, ::-1]), al, de, steps)[:, ::-1]
        x = np.ascontiguousarray(xt.T)
    return x


_NEIGHBOURS = np.ones((3, 3), np.uint8)


def fill_holes(disp: np.ndarray, iterations: int = 2, inplace: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Fill holes with the farthest valid 8-neighbour, `iterations` rounds; returns (disparity, filled mask).

    ``inplace``: fill a float32 C-contiguous ``disp`` itself instead of a copy.
    """
    d = disp if inplace and disp.dtype == np.float32 and disp.flags.c_contiguous else np.array(disp, np.float32)
    if d.ndim != 2:
        raise DenoiseError(f"disparity must be a 2-D image, got shape {d.shape}")
    filled = np.zeros(d.shape, bool)
    if d.size == 0:
        return d, filled
    # Farthest = largest 1 / d; with 1 / d = 0 on holes, a dilation finds the farthest valid
    # neighbour and a hole never wins. Masks are OpenCV's 8-bit ones (0 / 255) for speed.
    holes = cv2.compare(d, 0.0, cv2.CMP_LE)
    n_holes = cv2.countNonZero(holes)
    if n_holes == 0 or n_holes == d.size or iterations == 0:
        return d, filled
    inv = np.zeros_like(d)
    np.divide(np.float32(1.0), d, out=inv, where=d > 0)
    filled_u8 = np.zeros(d.shape, np.uint8)
    for _ in range(iterations):
        far = cv2.dilate(inv, _NEIGHBOURS, borderType=cv2.BORDER_CONSTANT, borderValue=0.0)
        new = cv2.bitwise_and(cv2.compare(far, 0.0, cv2.CMP_GT), holes)
        if cv2.countNonZero(new) == 0:
            break
        cv2.copyTo(far, new, inv)
        cv2.copyTo(cv2.divide(1.0, far), new, d)
        cv2.bitwise_or(filled_u8, new, dst=filled_u8)
        cv2.bitwise_xor(holes, new, dst=holes)
        if cv2.countNonZero(holes) == 0:
            break
    filled = filled_u8 > 0
    return d, filled


class TemporalFilter:
    """Eq. 2 per pixel with an edge test in time and a persistence rule; keeps its state between frames.

    ``variance_factor`` after each update: per pixel, the variance of the filtered value relative
    to a single frame's, assuming independent frames (1 right after a restart, tending to
    alpha / (2 - alpha) for a long unbroken run).
    """

    def __init__(self, params: DenoiseParams = DenoiseParams()) -> None:
        self.params = params
        self.state: np.ndarray | None = None
        self.history: np.ndarray | None = None
        self.variance_factor: np.ndarray | None = None
        self._ones: np.ndarray | None = None

    def reset(self) -> None:
        self.state = self.history = self.variance_factor = None
        self._ones: np.ndarray | None = None

    def update(self, disp: np.ndarray, copy: bool = True) -> np.ndarray:
        """The filtered frame (a copy of the new state unless ``copy`` is False: then do not modify it)."""
        x = np.asarray(disp, dtype=np.float32)
        if x.ndim != 2:
            raise DenoiseError(f"disparity must be a 2-D image, got shape {x.shape}")
        valid = x > 0
        if self.state is None or self.state.shape != x.shape:
            self.state = np.where(valid, x, np.float32(0.0)).astype(np.float32)
            self.history = valid.astype(np.uint8)
            self.variance_factor = np.ones(x.shape, np.float32)
            return self.state.copy()
        if self._ones is None or self._ones.shape != x.shape:
            self._ones = np.ones(x.shape, np.float32)
        out, hist, f = _temporal_step(x, valid, self.state, self.history, self.variance_factor, self.params, self._ones)
        self.state, self.history, self.variance_factor = out, hist, f
        return out.copy() if copy else out


def _temporal_step(
    x: np.ndarray, valid: np.ndarray, s: np.ndarray, history: np.ndarray, f: np.ndarray, p: DenoiseParams, ones
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One Eq. 2 update of state s (new arrays: filtered frame, validity history, variance factor).

    Pixel by pixel, so several nodes' windows can be updated at once, laid end to end."""
    al = p.temporal_alpha
    valid_u8 = cv2.compare(x, 0.0, cv2.CMP_GT)
    close = cv2.compare(cv2.absdiff(x, s), float(p.temporal_delta_px), cv2.CMP_LE)
    cv2.bitwise_and(close, valid_u8, dst=close)
    cv2.bitwise_and(close, cv2.compare(s, 0.0, cv2.CMP_GT), dst=close)
    out = cv2.addWeighted(x, al, s, 1.0 - al, 0.0)
    not_close = cv2.bitwise_not(close)
    cv2.copyTo(x, not_close, out)
    hist = np.left_shift(history, 1, dtype=np.uint8)
    hist |= valid
    if p.persistence > 0:
        hold = cv2.compare(cv2.LUT(hist, _POPCOUNT), float(p.persistence), cv2.CMP_GE)
        cv2.bitwise_and(hold, cv2.bitwise_not(valid_u8), dst=hold)
        cv2.copyTo(s, hold, out)
    f = cv2.addWeighted(f, (1.0 - al) ** 2, f, 0.0, al * al)
    cv2.copyTo(ones, not_close, f)
    return out, hist, f


class DenoisedFrame(NamedTuple):
    """Output of the chain: disparity (px) and depth (m), the mask of filled pixels, and the
    temporal variance factor per pixel (1 where temporal filtering is off)."""

    disparity: np.ndarray
    depth_m: np.ndarray
    filled: np.ndarray
    variance_factor: np.ndarray


@dataclass
class DenoiseChain:
    """Full-frame chain: disparity -> spatial -> fill -> temporal -> depth (stateful in time)."""

    focal_baseline: float
    params: DenoiseParams = field(default_factory=DenoiseParams)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.focal_baseline) and self.focal_baseline > 0):
            raise DenoiseError(f"focal length x baseline must be positive, got {self.focal_baseline}")
        self._temporal = TemporalFilter(self.params)

    def reset(self) -> None:
        self._temporal.reset()

    def process(self, depth_m: np.ndarray) -> DenoisedFrame:
        d = depth_to_disparity(depth_m, self.focal_baseline)
        return self.process_disparity(d)

    def process_disparity(self, disp: np.ndarray) -> DenoisedFrame:
        p = self.params
        d = spatial_filter(disp, p) if p.spatial else np.asarray(disp, np.float32)
        filled = np.zeros(d.shape, bool)
        if p.fill:
            d, filled = fill_holes(d, p.fill_iterations, inplace=d is not disp)
        if p.temporal:
            d = self._temporal.update(d, copy=False)  # never changed in place: a new array each frame
            factor = self._temporal.variance_factor
        else:
            factor = np.ones(d.shape, np.float32)
        return DenoisedFrame(d, disparity_to_depth(d, self.focal_baseline), filled, factor)


class NodeWindow(NamedTuple):
    """Denoised window around one detection: rows v0.. and columns u0.. of the image."""

    u0: int
    v0: int
    disparity: np.ndarray
    valid_raw: np.ndarray
    filled: np.ndarray
    variance_factor: np.ndarray
    track: int


@dataclass
class _Track:
    u: float
    v: float
    u0: int
    v0: int
    shape: tuple[int, int]
    temporal: TemporalFilter
    seen: int


class NodeDenoiser:
    """The chain over a window around each detection, temporal state per node tracked in the image.

    Detections are associated with the previous frame's windows by nearest centre (gated by the
    ball's radius plus ``gate_px``); a matched window's temporal state is shifted by the integer
    displacement of its centre, so each node keeps its own running average while it moves.
    Unmatched tracks are dropped; window sizes follow the radius (a change of size restarts).

    ``silhouette``: only pixels inside each detection's disc (centre and radius) are filtered and
    kept, the rest of the window reads as holes, so neither filter can mix the ball with the wall
    behind it however small the disparity step between them.
    """

    def __init__(
        self,
        focal_baseline: float,
        params: DenoiseParams = DenoiseParams(),
        margin_px: int = 3,
        gate_px: float = 3.0,
        silhouette: bool = False,
    ) -> None:
        if not (math.isfinite(focal_baseline) and focal_baseline > 0):
            raise DenoiseError(f"focal length x baseline must be positive, got {focal_baseline}")
        self.focal_baseline = focal_baseline
        self.params = params
        self.margin_px = int(margin_px)
        self.gate_px = float(gate_px)
        self.silhouette = bool(silhouette)
        self._tracks: dict[int, _Track] = {}
        self._next = 0

    def reset(self) -> None:
        self._tracks.clear()

    def _associate(self, dets: Sequence[tuple[float, float, float]]) -> list[int | None]:
        out: list[int | None] = [None] * len(dets)
        if not self._tracks:
            return out
        ids = list(self._tracks)
        pairs = []
        for i, (u, v, r) in enumerate(dets):
            for tid in ids:
                t = self._tracks[tid]
                dist = math.hypot(u - t.u, v - t.v)
                if dist <= self.gate_px + 0.5 * r:
                    pairs.append((dist, i, tid))
        used: set[int] = set()
        for _, i, tid in sorted(pairs):
            if out[i] is None and tid not in used:
                out[i] = tid
                used.add(tid)
        return out

    def process(
        self,
        dets: Sequence[tuple[float, float, float]],
        depth_m: np.ndarray,
        state_shift: Callable[[int], float | None] | None = None,
    ) -> list[NodeWindow | None]:
        """Denoised windows for each (u, v, radius_px) detection (None when it lies off the image).

        state_shift(track): the disparity change (px) expected for that node since the last frame
        (from the camera's motion), added to its temporal state so the average does not lag; None
        when it cannot be known (the track's average restarts at this frame).

        The same filters as the full-frame chain, window by window; the pixel-wise steps (disparity,
        hole filling, temporal filter) run once over all windows laid side by side (a dozen small
        windows a frame: numpy's and OpenCV's per-call cost, not the pixels, was the time), the
        spatial filter window by window (its range kernel depends on each image's value range).
        """
        depth_m = np.asarray(depth_m)
        if depth_m.ndim != 2:
            raise DenoiseError(f"depth must be a 2-D image, got shape {depth_m.shape}")
        h, w = depth_m.shape
        p = self.params
        match = self._associate(dets)
        boxes: list[tuple[int, int, int, int] | None] = []
        for u, v, r in dets:
            if not (math.isfinite(u) and math.isfinite(v) and math.isfinite(r)) or not (0 <= u < w and 0 <= v < h):
                boxes.append(None)
                continue
            half = int(math.ceil(max(1.0, r))) + self.margin_px
            uc, vc = int(round(u)), int(round(v))
            boxes.append((max(0, uc - half), max(0, vc - half), min(w, uc + half + 1), min(h, vc + half + 1)))
        raws = _windows_disparity(depth_m, boxes, self.focal_baseline)
        if self.silhouette:
            raws = [None if raw is None else _inside_disc(raw, boxes[i], dets[i]) for i, raw in enumerate(raws)]
        valids = [None if raw is None else raw > 0 for raw in raws]
        live = [i for i, ok in enumerate(valids) if ok is not None and ok.any()]
        # Spatial filter per window, then hole filling over all windows at once.
        ds: dict[int, np.ndarray] = {i: spatial_filter(raws[i], p) if p.spatial else raws[i] for i in live}
        filled: dict[int, np.ndarray] = {}
        if p.fill and live:
            for i, (d, f) in zip(live, _fill_windows([ds[i] for i in live], p.fill_iterations), strict=True):
                ds[i], filled[i] = d, f
        # Temporal state: moved with each node, then one update over the windows that continue a track.
        temporals: dict[int, TemporalFilter] = {}
        if p.temporal:
            for i in live:
                tid = match[i]
                prev = self._tracks.get(tid) if tid is not None else None
                temporals[i] = _carried_temporal(prev, ds[i].shape, boxes[i][0], boxes[i][1], tid, state_shift, p)
            factors = _update_temporal(temporals, ds, p)
        out: list[NodeWindow | None] = []
        tracks: dict[int, _Track] = {}
        for i, ((u, v, _), tid) in enumerate(zip(dets, match, strict=True)):
            if boxes[i] is None:
                out.append(None)
                continue
            u0, v0 = boxes[i][0], boxes[i][1]
            raw, valid = raws[i], valids[i]
            prev = self._tracks.get(tid) if tid is not None else None
            if i not in ds:
                # No reading at all (a saturated or out-of-range ball): nothing to filter, and the
                # node's temporal state waits for its next reading instead of ageing on nothing.
                if tid is None or tid in tracks:
                    tid = self._next
                    self._next += 1
                if prev is not None:
                    tracks[tid] = replace(prev, u=u, v=v)
                ones = np.ones(raw.shape, np.float32)
                out.append(NodeWindow(u0, v0, raw, valid, np.zeros(raw.shape, bool), ones, tid))
                continue
            d = ds[i]
            fill = filled[i] if i in filled else np.zeros(d.shape, bool)
            if p.temporal:
                temporal, factor = temporals[i], factors[i]
            else:
                temporal, factor = TemporalFilter(p), np.ones(d.shape, np.float32)
            if tid is None or tid in tracks:
                tid = self._next
                self._next += 1
            tracks[tid] = _Track(u, v, u0, v0, d.shape, temporal, (prev.seen + 1) if prev else 1)
            out.append(NodeWindow(u0, v0, d, valid, fill, factor, tid))
        self._tracks = tracks
        return out


def _inside_disc(raw: np.ndarray, box: tuple[int, int, int, int], det: tuple[float, float, float]) -> np.ndarray:
    """A copy of the window ``raw`` (top-left pixel box[:2]) with 0 outside the detection's disc."""
    u, v, r = det
    yy, xx = np.ogrid[box[1] : box[1] + raw.shape[0], box[0] : box[0] + raw.shape[1]]
    out = np.array(raw, np.float32)
    out[(xx - u) ** 2 + (yy - v) ** 2 > max(1.0, r) ** 2] = 0.0
    return out


def _carried_temporal(
    prev: _Track | None,
    shape: tuple[int, ...],
    u0: int,
    v0: int,
    tid: int | None,
    state_shift: Callable[[int], float | None] | None,
    p: DenoiseParams,
) -> TemporalFilter:
    """The node's temporal filter carried into this frame's window (moved with the window, its
    state shifted by the disparity change expected for the node), or a new one when the window's
    size changed or the node is new."""
    if prev is None or prev.shape != shape:
        return TemporalFilter(p)
    shift = state_shift(tid) if state_shift is not None and tid is not None else 0.0
    if shift is None:  # the node's motion is unknown: its past frames cannot be aligned, start over
        return TemporalFilter(p)
    temporal = prev.temporal
    _shift_state(temporal, prev.u0 - u0, prev.v0 - v0)
    if shift and temporal.state is not None:
        held = temporal.state > 0
        temporal.state[held] += np.float32(shift)
    return temporal


def _windows_disparity(
    depth_m: np.ndarray, boxes: Sequence[tuple[int, int, int, int] | None], focal_baseline: float
) -> list[np.ndarray | None]:
    """depth_to_disparity of each window (u0, v0, u1, v1) of depth_m, by one conversion over all of them."""
    wins = [None if b is None else depth_m[b[1] : b[3], b[0] : b[2]] for b in boxes]
    parts = [np.asarray(x, dtype=np.float32).reshape(-1) for x in wins if x is not None]
    if not parts:
        return wins
    flat = depth_to_disparity(np.concatenate(parts)[None, :], focal_baseline)[0]
    split = iter(_unstack(flat, [x.shape for x in wins if x is not None]))
    return [None if x is None else next(split) for x in wins]


def _unstack(flat: np.ndarray, shapes: Sequence[tuple[int, ...]]) -> list[np.ndarray]:
    """Windows of these shapes laid end to end in the 1-D ``flat``, as views."""
    out, at = [], 0
    for shape in shapes:
        n = math.prod(shape)
        out.append(flat[at : at + n].reshape(shape))
        at += n
    return out


def _fill_windows(ds: Sequence[np.ndarray], iterations: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """fill_holes of each window, by one run over a strip of them with one-pixel gaps between.

    A gap holds +inf disparity: never a hole (so never filled) and, as 1 / inf = 0, never a donor;
    a window's edge sees 0 beyond it either way, as fill_holes's constant border."""
    height = max(d.shape[0] for d in ds)
    width = sum(d.shape[1] + 1 for d in ds) - 1
    strip = np.full((height, width), np.inf, np.float32)
    at = []
    x = 0
    for d in ds:
        strip[: d.shape[0], x : x + d.shape[1]] = d
        at.append(x)
        x += d.shape[1] + 1
    strip, filled = fill_holes(strip, iterations, inplace=True)
    return [
        (np.ascontiguousarray(strip[: d.shape[0], x : x + d.shape[1]]), filled[: d.shape[0], x : x + d.shape[1]])
        for d, x in zip(ds, at, strict=True)
    ]


def _update_temporal(
    temporals: dict[int, TemporalFilter], ds: dict[int, np.ndarray], p: DenoiseParams
) -> dict[int, np.ndarray]:
    """Update each window's temporal filter with its frame ds[i] (replaced by the filtered one) and
    return each one's variance factor (copies, as TemporalFilter.update's); windows continuing a
    state are updated together, laid end to end."""
    factors: dict[int, np.ndarray] = {}
    cont = []
    for i, tf in temporals.items():
        if tf.state is None or tf.state.shape != ds[i].shape:
            ds[i] = tf.update(ds[i])
            factors[i] = tf.variance_factor.copy()
        else:
            cont.append(i)
    if not cont:
        return factors
    x = np.concatenate([ds[i].reshape(-1) for i in cont])[None, :]
    s = np.concatenate([temporals[i].state.reshape(-1) for i in cont])[None, :]
    hist = np.concatenate([temporals[i].history.reshape(-1) for i in cont])[None, :]
    f = np.concatenate([temporals[i].variance_factor.reshape(-1) for i in cont])[None, :]
    out, hist, f = _temporal_step(x, x > 0, s, hist, f, p, np.ones(x.shape, np.float32))
    shapes = [ds[i].shape for i in cont]
    parts = zip(*(_unstack(a, shapes) for a in (out[0], hist[0], f[0], out[0].copy(), f[0].copy())), strict=True)
    for i, (state, history, factor, d, factor_copy) in zip(cont, parts, strict=True):
        tf = temporals[i]
        tf.state, tf.history, tf.variance_factor = state, history, factor
        ds[i], factors[i] = d, factor_copy
    return factors


def _shift_state(tf: TemporalFilter, du: int, dv: int) -> None:
    """Move a window's temporal state by (du, dv) px: the old origin minus the new one."""
    if tf.state is None or (du == 0 and dv == 0):
        return
    tf.state = _shifted(tf.state, du, dv, 0.0)
    tf.history = _shifted(tf.history, du, dv, 0)
    tf.variance_factor = _shifted(tf.variance_factor, du, dv, 1.0)


def _shifted(a: np.ndarray, du: int, dv: int, fill: float) -> np.ndarray:
    """out[y, x] = a[y - dv, x - du] where that lies inside, else fill."""
    h, w = a.shape
    out = np.full_like(a, fill)
    ys, yd = (slice(0, h - dv), slice(dv, h)) if dv >= 0 else (slice(-dv, h), slice(0, h + dv))
    xs, xd = (slice(0, w - du), slice(du, w)) if du >= 0 else (slice(-du, w), slice(0, w + du))
    if abs(du) < w and abs(dv) < h:
        out[yd, xd] = a[ys, xs]
    return out
