"""Small array reductions for the per-node hot paths, without numpy's Python-level wrappers.

``ndarray.mean`` costs about 5 microseconds per call through ``numpy._core._methods`` whatever the
size; the detector and the ranging take a dozen means per ball, so for the ~20-pixel arrays they
reduce the wrapper costs more than the arithmetic.
"""

from __future__ import annotations

import numpy as np

_ADD = np.add.reduce


def mean(x: np.ndarray) -> float:
    """Arithmetic mean of all elements of a non-empty array (booleans count as 0 and 1)."""
    return float(_ADD(x, axis=None)) / x.size


def median(x: np.ndarray) -> float:
    """Median of a non-empty 1-D array without NaNs, as np.median (the mean of the two middle values
    of an even count), by one partial sort."""
    n = x.size
    h = n // 2
    if n % 2:
        return float(np.partition(x, h)[h])
    lo, hi = np.partition(x, (h - 1, h))[h - 1 : h + 1]
    return 0.5 * (float(lo) + float(hi))


def upper_median(x: np.ndarray) -> float:
    """The upper of the two middle values for an even count (the middle one for odd), by one partial
    sort: a robust centre where averaging the middle pair does not matter."""
    k = x.size // 2
    return float(np.partition(x, k)[k])


def skew(v: np.ndarray) -> np.ndarray:
    """[v]_x, the cross-product matrix, for v (..., 3) -> (..., 3, 3); by slice assignment (one
    allocation, six copies) rather than stacking, which costs several times more for a few rows."""
    v = np.asarray(v, dtype=float)
    S = np.zeros(v.shape + (3,))
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    S[..., 0, 1], S[..., 0, 2], S[..., 1, 2] = -z, y, -x
    S[..., 1, 0], S[..., 2, 0], S[..., 2, 1] = z, -y, x
    return S


def segment_coordinates(
    sizes: np.ndarray, widths: np.ndarray, idx: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Windows of ``sizes`` pixels, rows ``widths`` wide, laid end to end in one flat array: the
    window, row and column of each element (or of the elements at ``idx``), so that a frame's small
    windows can be processed in one pass."""
    seg = np.repeat(np.arange(len(sizes)), sizes)
    start = np.cumsum(sizes) - sizes
    if idx is None:
        idx = np.arange(seg.size)
    else:
        seg = seg[idx]
    local = idx - start[seg]
    return seg, local // widths[seg], local % widths[seg]
