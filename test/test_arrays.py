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


def test_skew_is_the_cross_product_matrix_for_any_leading_shape() -> None:
    from minebl_ros.core.arrays import skew

    rng = np.random.default_rng(3)
    v, w = rng.normal(size=(4, 5, 3)), rng.normal(size=(4, 5, 3))
    np.testing.assert_allclose(np.einsum("...ij,...j->...i", skew(v), w), np.cross(v, w), atol=1e-15)
    S = skew(v[0, 0])
    assert S.shape == (3, 3) and np.array_equal(S, -S.T)
