"""Training targets of BallNet: heatmap, regression, ignore regions and the hard-negative loss weight."""

from __future__ import annotations

import numpy as np
import pytest

from minebl_tools.training import targets
from minebl_tools.training.targets import STRIDE, make_targets


def test_hard_negative_cells_weigh_more_unless_ignored_or_on_a_ball() -> None:
    pos = np.array([[41.5, 21.5, 3.0]])  # cell (10, 5)
    ign = np.array([[121.5, 61.5, 2.0]])  # cell (30, 15)
    negs = np.array([[81.5, 41.5], [121.5, 61.5], [45.5, 21.5]])  # cells (20, 10), (30, 15), (11, 5)
    heat, reg, mask, weight = make_targets(pos, ign, 40, 56, negs, 2.5)
    assert heat[5, 10] == 1.0 and mask[5, 10] == 1.0 and mask.sum() == 1.0
    assert np.all(weight[9:12, 19:22] == 2.5)  # the free spot: its 3 x 3 cells
    assert weight[15, 30] == 0.0  # ignored stays ignored
    assert np.all(weight[4:7, 9:12] == 1.0)  # a spot beside a ball does not outweigh the ball's cells
    assert int((weight == 2.5).sum()) == 9 + 3  # the free spot, and the spot beside the ball past the ball's 3 x 3
    # Without negatives (or at weight 1) the targets are the plain CenterNet ones.
    plain = make_targets(pos, ign, 40, 56)
    for a, b in zip(plain, make_targets(pos, ign, 40, 56, negs, 1.0), strict=True):
        assert np.array_equal(a, b)
    assert set(np.unique(plain[3])) == {0.0, 1.0}


def test_windowed_targets_equal_the_full_grid_ones(monkeypatch: pytest.MonkeyPatch) -> None:
    """Each ball's Gaussian is computed only near it: the same targets as over every cell of the grid."""
    rng = np.random.default_rng(3)
    hc, wc = 56, 80
    for _ in range(300):
        n, m = int(rng.integers(0, 10)), int(rng.integers(0, 5))
        pos = np.c_[rng.uniform(-20, 340, n), rng.uniform(-20, 244, n), rng.uniform(0.8, 60, n)]
        ign = np.c_[rng.uniform(-60, 380, m), rng.uniform(-60, 280, m), rng.uniform(0.5, 60, m)]
        heat, reg, mask, weight = make_targets(pos, ign, hc, wc)
        with monkeypatch.context() as mp:
            mp.setattr(targets, "GAUSS_REACH", 1e6)  # every window is the whole grid
            full = make_targets(pos, ign, hc, wc)
        assert heat.dtype == np.float32
        for a, b in zip((heat, reg, mask, weight), full, strict=True):
            assert np.array_equal(a, b)
        cells = {(int(round((v - 1.5) / STRIDE)), int(round((u - 1.5) / STRIDE))) for u, v, _ in pos}
        inside = {(iy, ix) for iy, ix in cells if 0 <= iy < hc and 0 <= ix < wc}
        assert set(zip(*np.nonzero(mask), strict=True)) == inside
        assert np.all(np.abs(reg[:2][:, mask > 0]) <= 0.5 + 1e-6)  # offsets stay inside the centre cell
