"""Training targets of BallNet: heatmap, regression, ignore regions and the hard-negative loss weight."""

from __future__ import annotations

import numpy as np

from minebl_ros.training.targets import STRIDE, make_targets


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


def _full_grid(pos: np.ndarray, ign: np.ndarray, hc: int, wc: int) -> tuple[np.ndarray, np.ndarray]:
    """Heatmap and weight computed over every cell for every ball: what the windows must reproduce."""
    gy, gx = np.mgrid[0:hc, 0:wc].astype(np.float64)
    heat = np.zeros((hc, wc))
    weight = np.ones((hc, wc))
    for u, v, r in ign:
        cx, cy = (u - 1.5) / STRIDE, (v - 1.5) / STRIDE
        weight[np.hypot(gx - cx, gy - cy) <= r / STRIDE + 1.0] = 0.0
    for u, v, r in pos:
        cx, cy = (u - 1.5) / STRIDE, (v - 1.5) / STRIDE
        ix, iy = int(round(cx)), int(round(cy))
        if not (0 <= ix < wc and 0 <= iy < hc):
            continue
        sig = max(0.5, 0.1 * r)
        heat = np.maximum(heat, np.exp(-((gx - cx) ** 2 + (gy - cy) ** 2) / (2.0 * sig * sig)))
        heat[iy, ix] = 1.0
        weight[max(iy - 1, 0) : iy + 2, max(ix - 1, 0) : ix + 2] = 1.0
    return heat.astype(np.float32), weight.astype(np.float32)


def test_windowed_targets_equal_the_full_grid_ones() -> None:
    """Each ball touches only the cells near it; balls off the grid, huge or tiny change nothing else."""
    rng = np.random.default_rng(3)
    hc, wc = 56, 80
    for _ in range(300):
        n, m = int(rng.integers(0, 10)), int(rng.integers(0, 5))
        pos = np.c_[rng.uniform(-20, 340, n), rng.uniform(-20, 244, n), rng.uniform(0.8, 60, n)]
        ign = np.c_[rng.uniform(-60, 380, m), rng.uniform(-60, 280, m), rng.uniform(0.5, 60, m)]
        heat, reg, mask, weight = make_targets(pos, ign, hc, wc)
        want_heat, want_weight = _full_grid(pos, ign, hc, wc)
        assert heat.dtype == np.float32 and np.array_equal(heat, want_heat)
        assert np.array_equal(weight, want_weight)
        cells = {(int(round((v - 1.5) / STRIDE)), int(round((u - 1.5) / STRIDE))) for u, v, _ in pos}
        inside = {(iy, ix) for iy, ix in cells if 0 <= iy < hc and 0 <= ix < wc}
        assert set(zip(*np.nonzero(mask), strict=True)) == inside
        assert np.all(np.abs(reg[:2][:, mask > 0]) <= 0.5 + 1e-6)  # offsets stay inside the centre cell
