"""Training targets of BallNet: heatmap, ignore regions and the hard-negative loss weight (needs torch)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("torch")

from minebl_ros.training import augment  # noqa: E402
from minebl_ros.training.train import TrainConfig, TrainError, main, make_targets  # noqa: E402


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


def test_crop_hard_negatives_are_bright_spots_away_from_balls() -> None:
    img = np.full((224, 320), 40, np.uint8)
    img[100, 200] = 250  # a dust mote
    img[50:53, 60:63] = 255  # a ball
    pts = augment.hard_negatives(img, np.array([[61.0, 51.0, 1.5]]))
    assert pts.tolist() == [[200.0, 100.0]]


def test_recipe_defaults_and_bad_settings() -> None:
    d = TrainConfig()
    assert d.width == 24 and d.negative_weight == 2.0 and d.iterations == 8000 and d.threads == 1
    with pytest.raises(TrainError, match="width"):
        main(["--width", "0", "--render-only"])
    with pytest.raises(TrainError, match="negative_weight"):
        main(["--negative-weight", "-1", "--render-only"])
