"""BallNet's training targets: the centre heatmap, offset and log-radius regression, and the loss weights.

CenterNet-style, at the network's stride: a Gaussian of sigma max(0.5, 0.1 r) cells round each ball's
centre cell (1 at the cell), the sub-cell offset and log radius at that cell, weight 0 over ignored
balls (hidden, cut, too far: neither ball nor background), and a heavier background weight round
bright non-ball spots (hard negatives). numpy only, so it is tested without torch.
"""

from __future__ import annotations

import math

import numpy as np

from minebl_ros.core.detection.onnx_detector import STRIDE

GAUSS_REACH = 15.0  # exp(-15**2 / 2) = 1e-49 underflows float32 (smallest subnormal 1.4e-45) to 0


def _window(cx: float, cy: float, reach: float, hc: int, wc: int) -> tuple[slice, slice]:
    """The cells within reach (cells) of (cx, cy), as slices clipped to the (hc, wc) grid."""
    return (
        slice(max(int(math.floor(cy - reach)), 0), max(int(math.ceil(cy + reach)) + 1, 0)),
        slice(max(int(math.floor(cx - reach)), 0), max(int(math.ceil(cx + reach)) + 1, 0)),
    )


def make_targets(
    pos: np.ndarray,
    ign: np.ndarray,
    hc: int,
    wc: int,
    negatives: np.ndarray | None = None,
    negative_weight: float = 1.0,
) -> tuple[np.ndarray, ...]:
    """Heatmap (hc, wc), regression (3, hc, wc), regression mask and loss weight (hc, wc).

    negatives (K, 2): bright non-ball spots (u, v); the background cells round each (3 x 3, unless
    ignored) weigh negative_weight in the loss instead of 1.
    """
    heat = np.zeros((hc, wc), np.float32)
    reg = np.zeros((3, hc, wc), np.float32)
    mask = np.zeros((hc, wc), np.float32)
    weight = np.ones((hc, wc), np.float32)
    gy, gx = np.mgrid[0:hc, 0:wc].astype(np.float32)
    for u, v, r in ign:
        cx, cy = (u - 1.5) / STRIDE, (v - 1.5) / STRIDE
        win = _window(cx, cy, r / STRIDE + 1.0, hc, wc)
        weight[win][np.hypot(gx[win] - cx, gy[win] - cy) <= r / STRIDE + 1.0] = 0.0
    if negatives is not None and negative_weight != 1.0:
        for u, v in np.asarray(negatives, dtype=float).reshape(-1, 2):
            ix, iy = int(round((u - 1.5) / STRIDE)), int(round((v - 1.5) / STRIDE))
            if 0 <= ix < wc and 0 <= iy < hc:
                cell = weight[max(iy - 1, 0) : iy + 2, max(ix - 1, 0) : ix + 2]
                cell[cell > 0.0] = negative_weight
    for u, v, r in pos:
        cx, cy = (u - 1.5) / STRIDE, (v - 1.5) / STRIDE
        ix, iy = int(round(cx)), int(round(cy))
        if not (0 <= ix < wc and 0 <= iy < hc):
            continue
        sig = max(0.5, 0.1 * r)
        # Past GAUSS_REACH sigmas the float32 Gaussian is exactly 0, so the window changes no cell.
        win = _window(cx, cy, GAUSS_REACH * sig, hc, wc)
        np.maximum(heat[win], np.exp(-((gx[win] - cx) ** 2 + (gy[win] - cy) ** 2) / (2.0 * sig * sig)), out=heat[win])
        heat[iy, ix] = 1.0
        weight[max(iy - 1, 0) : iy + 2, max(ix - 1, 0) : ix + 2] = 1.0
        reg[:, iy, ix] = (cx - ix, cy - iy, math.log(max(r, 0.5)))
        mask[iy, ix] = 1.0
    return heat, reg, mask, weight
