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
