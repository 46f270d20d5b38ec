"""Training data for the ONNX detector: seeds, labels, small-target reorganization, matching rules."""

from __future__ import annotations

import numpy as np
import pytest

from minebl_ros.core.detection import Detection
from minebl_ros.core.detection.scoring import match_frame
from minebl_ros.sim.dataset import (
    BASES,
    LUX_LEVELS,
    SCENARIO_SEED_RANGE,
    DatasetError,
    render_scene,
    scene_dict,
)
from minebl_tools.training import augment


@pytest.fixture(scope="module")
def frames():
    return render_scene("train", 3, 1) + render_scene("train", 11, 1)


def test_splits_use_disjoint_seeds_and_heldout_covers_every_level() -> None:
    train = {scene_dict("train", i)[0]["seed"] for i in range(300)}
    held = [scene_dict("heldout", i)[0] for i in range(84)]
    lo, hi = SCENARIO_SEED_RANGE["train"]
    assert all(lo <= s < hi for s in train)
    assert not train & {d["seed"] for d in held}
    assert [d["lighting"]["lux"] for d in held[:7]] == list(LUX_LEVELS)
    assert {d["name"].split("_")[-1] for d in held[:42]} == set(BASES)
    assert scene_dict("heldout", 5)[0] == scene_dict("heldout", 5)[0]
    with pytest.raises(DatasetError, match="'test'"):
        scene_dict("test", 0)


def test_labels_are_the_simulator_truth(frames) -> None:
    for s in frames:
        assert s.grey.shape == (480, 848) and s.grey.dtype == np.uint8
        assert len(s.positives) >= 8
        u, v, r, rng = s.positives.T
        assert np.all((u > -1) & (u < 848) & (v > -1) & (v < 480) & (rng > 0.3) & (rng <= 11.6))
        # radius ~ fx * R / range for the 90 degree, 848 px camera (R from 28 to 42 mm)
        assert np.all((r * rng / 424.0 > 0.026) & (r * rng / 424.0 < 0.06))  # off-axis balls image larger
        # A visible ball is brighter than the frame's median.
        k = np.argmin(rng)
        assert s.grey[int(round(v[k])), int(round(u[k]))] > np.median(s.grey)


def test_reorganize_pastes_matched_balls(frames) -> None:
    dest, src = frames[0], frames[1]
    rng = np.random.default_rng(3)
    params = augment.PasteParams(min_pastes=6, max_pastes=6)
    img, labels = augment.reorganize(
        dest.grey, dest.positives, dest.others, [(src.grey, src.positives, src.visible_fraction)], rng, params
    )
    assert img.shape == dest.grey.shape and img.dtype == np.uint8
    n0 = len(dest.positives)
    assert len(labels) == n0 + 6
    assert np.allclose(labels[:n0], dest.positives[:, :3])
    for u, v, r in labels[n0:]:
        assert params.min_radius * 0.99 <= r <= params.max_radius
        # The pasted ball changed the image there, and nowhere near another ball.
        iu, iv = int(round(u)), int(round(v))
        assert img[iv, iu] != dest.grey[iv, iu] or r < 2.0
        d = np.hypot(dest.positives[:, 0] - u, dest.positives[:, 1] - v)
        assert np.all(d > r + dest.positives[:, 2])
    # Away from the pastes the image is untouched.
    mask = np.ones(img.shape, bool)
    for u, v, r in labels[n0:]:
        s = int(3 * r + 6)
        mask[max(int(v) - s, 0) : int(v) + s, max(int(u) - s, 0) : int(u) + s] = False
    assert np.array_equal(img[mask], dest.grey[mask])


def test_adjacent_pastes_lie_against_bright_things_and_only_lighten(frames) -> None:
    src = frames[1]
    dest = np.full((480, 848), 40, np.uint8)
    dest[100:106, 100:300] = 255  # a safety strip
    yy, xx = np.mgrid[:480, :848]
    dest[np.hypot(xx - 500, yy - 300) <= 4.0] = 255  # a ball
    ball = np.array([[500.0, 300.0, 4.0, 3.0]])
    params = augment.PasteParams(min_pastes=8, max_pastes=8, adjacent=1.0)
    src_in = [(src.grey, src.positives, src.visible_fraction)]
    img, labels = augment.reorganize(dest, ball, np.zeros((0, 3)), src_in, np.random.default_rng(5), params)
    assert len(labels) >= 6  # a paste that finds no room after 20 tries is skipped
    assert np.all(img >= dest)  # composited by lightening: no dark rim between two bright things
    bright = np.argwhere(dest >= 200)[:, ::-1]
    for k, (u, v, r) in enumerate(labels[1:], start=1):
        others = np.delete(labels, k, axis=0)
        gap = np.hypot(others[:, 0] - u, others[:, 1] - v) - others[:, 2] - r
        assert gap.min() > 0.0  # touching at most, never over another ball
        near_bright = np.hypot(bright[:, 0] - u, bright[:, 1] - v).min() <= 1.3 * r + 1.0
        assert near_bright or gap.min() <= 1.5 + 1e-6
    changed = np.argwhere(img != dest)[:, ::-1]
    reach = np.min([np.hypot(changed[:, 0] - u, changed[:, 1] - v) - r for u, v, r in labels[1:]], axis=0)
    assert reach.max() <= 1.0  # only inside each pasted disc and its edge pixel
    # Without bright spots or balls in the destination every paste goes anywhere, as before.
    flat = np.full((480, 848), 40, np.uint8)
    _, labels = augment.reorganize(flat, np.zeros((0, 4)), np.zeros((0, 3)), src_in, np.random.default_rng(5), params)
    assert len(labels) == 8


def test_histogram_matching_moves_the_source_to_the_destination(frames) -> None:
    a, b = frames[0].grey, frames[1].grey
    m = augment.matched_source(a, b)
    qs = [5, 25, 50, 75, 95]
    assert np.max(np.abs(np.percentile(m, qs) - np.percentile(b, qs))) <= 3.0
    assert np.max(np.abs(np.percentile(a, qs) - np.percentile(b, qs))) > 3.0 or np.array_equal(a, b)
    # Monotone: the brightest source pixels (the balls) stay the brightest.
    top = a >= np.percentile(a, 99.9)
    assert m[top].mean() >= np.percentile(m, 99)
    with pytest.raises(augment.AugmentError, match="float64"):
        augment.matched_source(a.astype(float), b)


def test_random_crop_moves_labels_with_the_pixels(frames) -> None:
    s = frames[0]
    rng = np.random.default_rng(0)
    for _ in range(10):
        seen = s.positives[s.visible_fraction > 0.9, :3]
        crop, pos, _ = augment.random_crop(s.grey, seen, s.others, (224, 320), rng)
        assert crop.shape == (224, 320)
        for u, v, r in pos:
            if r >= 2.5:  # a ball's centre is bright in the crop too
                assert crop[int(round(v)), int(round(u))] > np.median(crop)


def test_match_frame_counts_hits_false_and_ignored() -> None:
    pos = np.array([[100.0, 100.0, 5.0, 3.0], [300.0, 200.0, 2.0, 9.0], [50.0, 50.0, 4.0, 4.0]])
    frac = np.array([1.0, 1.0, 0.2])  # the third is mostly hidden: not counted
    others = np.array([[600.0, 100.0, 1.2]])  # a ball past 10 m
    dets = [
        Detection(101.0, 99.5, 5.0, 0.9),  # hit
        Detection(104.0, 100.0, 5.0, 0.8),  # a second on the first ball: on a ball, not false
        Detection(600.5, 100.0, 1.3, 0.7),  # on the far ball: not false
        Detection(400.0, 400.0, 3.0, 0.6),  # false
        Detection(50.0, 51.0, 4.0, 0.6),  # on the hidden ball
    ]
    m = match_frame(dets, pos, frac, others)
    assert m.n_truth == 2
    assert m.truth_hit.tolist() == [1, 0, -1]
    assert m.truth_det.tolist() == [0, -1, 4]  # the hidden ball keeps its match, not counted
    assert m.det_true.tolist() == [1, 1, 1, 0, 1]
    assert m.det_range[0] == 3.0
    # centre errors of found balls only
    np.testing.assert_array_equal(m.centre_error[0], [1.0, -0.5])
    assert np.isnan(m.centre_error[1:]).all()


def test_crop_hard_negatives_are_bright_spots_away_from_balls() -> None:
    img = np.full((224, 320), 40, np.uint8)
    img[100, 200] = 250  # a dust mote
    img[50:53, 60:63] = 255  # a ball
    pts = augment.hard_negatives(img, np.array([[61.0, 51.0, 1.5]]))
    assert pts.tolist() == [[200.0, 100.0]]
