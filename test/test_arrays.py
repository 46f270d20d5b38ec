"""The hot-path mean agrees with numpy's for the dtypes and shapes the detector and ranging pass."""

from __future__ import annotations

import numpy as np

from minebl_ros.core.arrays import mean, median


def test_mean_matches_numpy() -> None:
    rng = np.random.default_rng(0)
    for x in (
        rng.normal(size=17),
        rng.normal(size=(4, 5)).astype(np.float32),
        rng.integers(0, 848, size=31),
        rng.random(23) > 0.3,
    ):
        assert abs(mean(x) - float(np.mean(x))) <= 1e-6 * max(1.0, abs(float(np.mean(x))))
        assert isinstance(mean(x), float)


def test_median_matches_numpy_for_odd_and_even_counts() -> None:
    rng = np.random.default_rng(1)
    for n in (1, 2, 3, 8, 31):
        for x in (rng.normal(size=n), rng.integers(0, 255, size=n).astype(np.float32)):
            assert median(x) == float(np.median(x))
