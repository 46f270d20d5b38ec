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
