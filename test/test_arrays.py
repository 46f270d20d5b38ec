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


def test_segment_coordinates_name_each_windows_row_and_column() -> None:
    from minebl_ros.core.arrays import segment_coordinates

    wins = [np.arange(6).reshape(2, 3), np.arange(4).reshape(4, 1), np.arange(10).reshape(2, 5)]
    sizes, widths = np.array([w.size for w in wins]), np.array([w.shape[1] for w in wins])
    flat = np.concatenate([w.reshape(-1) for w in wins])
    seg, rows, cols = segment_coordinates(sizes, widths)
    assert [wins[s][r, c] for s, r, c in zip(seg, rows, cols, strict=True)] == flat.tolist()
    idx = np.array([1, 6, 9, 19])
    seg, rows, cols = segment_coordinates(sizes, widths, idx)
    assert seg.tolist() == [0, 1, 1, 2] and rows.tolist() == [0, 0, 3, 1] and cols.tolist() == [1, 0, 0, 4]
