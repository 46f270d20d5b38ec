"""Prediction-guided detection on synthetic frames: a dim far ball the whole-frame threshold misses."""

from __future__ import annotations

import numpy as np
import pytest

from minebl_ros.core.detection.classical import Detection, DetectionError, detect_nodes
from minebl_ros.core.detection.guided import GuidedParams, detect_near


def _frame(dim_centre=(300.3, 200.6), dim_level=110.0) -> np.ndarray:
    rng = np.random.default_rng(0)
    img = rng.normal(40.0, 4.0, (480, 848))
    yy, xx = np.mgrid[0:480, 0:848]
    img[(xx - 600) ** 2 + (yy - 100) ** 2 <= 12**2] = 255.0  # a near ball (or lamp) sets the frame's threshold
    d2 = (xx - dim_centre[0]) ** 2 + (yy - dim_centre[1]) ** 2
    img += (dim_level - 40.0) * np.clip(2.2 - np.sqrt(d2), 0.0, 1.0)  # a 2 px radius dim ball
    grey = np.clip(img, 0, 255).astype(np.uint8)
    return np.repeat(grey[:, :, None], 3, axis=2)


def test_guided_finds_the_dim_ball_the_frame_threshold_misses() -> None:
    rgb = _frame()
    base = detect_nodes(rgb)
    assert not any(abs(d.u - 300.3) < 2 and abs(d.v - 200.6) < 2 for d in base)
    found = detect_near(rgb, [(302.0, 199.0, 2.0)], base)
    assert len(found) == 1
    assert found[0].u == pytest.approx(300.3, abs=0.35) and found[0].v == pytest.approx(200.6, abs=0.35)
    assert found[0].score == GuidedParams().score


def test_guided_finds_nothing_where_there_is_nothing_and_skips_covered_windows() -> None:
    rgb = _frame()
    assert detect_near(rgb, [(100.0, 400.0, 2.0)]) == []  # plain background
    covered = [Detection(300.3, 200.6, 2.0, 0.9)]
    assert detect_near(rgb, [(301.0, 200.0, 2.0)], covered) == []  # already detected
    assert detect_near(rgb, [(float("nan"), 1.0, 2.0), (-50.0, -50.0, 2.0)]) == []


def test_guided_params_are_validated() -> None:
    with pytest.raises(DetectionError, match="search_px"):
        GuidedParams(search_px=0.0)
    with pytest.raises(DetectionError, match="size_range"):
        GuidedParams(size_range=(2.0, 1.0))
