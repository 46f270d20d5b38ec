"""Per-frame labelling: anchors from an identification, targets tracked in the map frame, distractors skipped."""

from __future__ import annotations

import numpy as np
import pytest
from test_association import ANCHORS, camera, point_cov

from minebl_ros.core.identification import Identification
from minebl_ros.core.labelling import DistractorMap, LabelledNode, implied_size, label_frame, node_ranges
from minebl_ros.core.tracking import TargetTracker, TrackerConfig
from minebl_ros.core.types import NodeMeasurement

CAM = camera(-1.0, 0.0, 1.0, 0.0)
TARGET = np.array([4.5, 0.6, 1.4])


def noisy_frame(rng, target=TARGET, cam=CAM) -> tuple[list[LabelledNode], list]:
    """Labelled nodes of the five anchors and one target, measured with exactly their covariances."""
    nodes = []
    for aid, a in zip(ANCHORS.ids, ANCHORS.positions, strict=True):
        p = cam.inverse().apply(a)
        C = point_cov(p)
        nodes.append(LabelledNode(aid, NodeMeasurement(0.0, 0.0, rng.multivariate_normal(p, C), C, 20)))
    q = cam.inverse().apply(target)
    C = point_cov(q)
    nodes.append(LabelledNode("target_1", NodeMeasurement(0.0, 0.0, rng.multivariate_normal(q, C), C, 20)))
    return nodes, node_ranges(nodes, set(ANCHORS.ids))


def test_label_frame_publishes_anchors_and_confirmed_targets_only() -> None:
    nodes, _ = noisy_frame(np.random.default_rng(5))
    meas = [n.measurement for n in nodes]
    labels = [n.id for n in nodes[:-1]] + [None]
    ident = Identification(labels, "tracked", camera_in_map=CAM, covariance=np.eye(6) * 1e-6)
    tracker = TargetTracker(TrackerConfig(confirm_hits=2, confirm_window=3, require_evidence=False))
    first = label_frame(meas, ident, tracker, 0.0)
    assert [n.id for n in first.nodes] == list(ANCHORS.ids)  # the target's track is tentative
    assert first.target_indices == [5] and not first.tracks[0].confirmed
    assert np.linalg.norm(first.tracks[0].position - TARGET) < 0.1  # mapped through the pose
    second = label_frame(meas, ident, tracker, 0.1)
    assert [n.id for n in second.nodes] == [*ANCHORS.ids, "target_1"]
    refused = Identification([None] * 6, "global", ambiguous=True, reason="ambiguous: ...")
    out = label_frame(meas, refused, tracker, 0.2)
    assert out.nodes == [] and out.tracks == [] and len(tracker.tracks) == 1


def test_label_frame_does_not_track_a_ball_at_a_mapped_distractor() -> None:
    nodes, _ = noisy_frame(np.random.default_rng(6))
    meas = [n.measurement for n in nodes]
    labels = [n.id for n in nodes[:-1]] + [None]
    ident = Identification(labels, "tracked", camera_in_map=CAM, covariance=np.eye(6) * 1e-6)
    at_target = DistractorMap.from_flat([*TARGET.tolist(), 30.0, 0.0, 3.0])
    tracker = TargetTracker(TrackerConfig(confirm_hits=1, confirm_window=1, require_evidence=False))
    out = label_frame(meas, ident, tracker, 0.0, at_target)
    assert out.tracks == [] and out.target_indices == [] and [n.id for n in out.nodes] == list(ANCHORS.ids)
    elsewhere = DistractorMap.from_flat([30.0, 0.0, 3.0])
    out = label_frame(meas, ident, tracker, 0.1, elsewhere)
    assert out.target_indices == [5] and out.nodes[-1].id == "target_1"
    with pytest.raises(ValueError, match="x, y, z per distractor"):
        DistractorMap.from_flat([1.0, 2.0])
    with pytest.raises(ValueError, match="NaN"):
        DistractorMap.from_flat([1.0, 2.0, np.nan])


def test_implied_size_is_image_radius_times_range_over_fx_scaled_off_axis() -> None:
    fx, r = 400.0, 0.035
    on_axis = NodeMeasurement(0.0, 0.0, np.array([0.0, 0.0, 5.0]), np.eye(3), 20)
    off_axis = NodeMeasurement(0.0, 0.0, np.array([5.0, 0.0, 5.0]), np.eye(3), 20)  # 45 degrees
    sizes = implied_size([on_axis, off_axis, on_axis], [2.8 * 1.25, 2.8 * 1.25, np.nan], fx, r)
    assert sizes[0] == pytest.approx(np.log(1.25))  # 2.8 px is a 35 mm ball at 5 m
    assert sizes[1] == pytest.approx(np.log(1.25 * np.sqrt(2) * 0.5**0.75))
    assert np.isnan(sizes[2])


def test_label_frame_sizes_gate_targets_and_never_anchors() -> None:
    nodes, _ = noisy_frame(np.random.default_rng(7))
    meas = [n.measurement for n in nodes]
    labels = [n.id for n in nodes[:-1]] + [None]
    ident = Identification(labels, "tracked", camera_in_map=CAM, covariance=np.eye(6) * 1e-6)
    cfg = TrackerConfig(confirm_hits=1, confirm_window=1, require_evidence=False, size_gate=True)
    lamp = np.full(len(meas), np.log(0.5))  # every ball, anchors too, half a ball's size (a glint)
    out = label_frame(meas, ident, TargetTracker(cfg), 0.0, sizes=lamp)
    assert [n.id for n in out.nodes] == list(ANCHORS.ids) and not out.tracks[0].confirmed
    ball = np.full(len(meas), cfg.size_log_bias)
    out = label_frame(meas, ident, TargetTracker(cfg), 0.0, sizes=ball)
    assert [n.id for n in out.nodes] == [*ANCHORS.ids, "target_1"]
