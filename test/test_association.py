"""Anchor association from a predicted pose, and target ids that persist."""

from __future__ import annotations

import numpy as np

from minebl_ros.core.anchors import AnchorMap
from minebl_ros.core.association import TargetTracker, associate_anchors
from minebl_ros.core.transforms import Transform, yaw_to_rotation

ANCHORS = AnchorMap.from_flat(
    ["A1", "A2", "A3", "A4", "A5"],
    [3, 2, 1, 5, -2, 2, 7, 2, 2.5, 9, -2, 0.8, 4, 0, 2.9],
)


def test_assigns_each_point_to_its_anchor_and_leaves_others_free() -> None:
    cam = Transform(yaw_to_rotation(0.1), np.array([0.5, 0.1, 0.5]))
    rng = np.random.default_rng(0)
    order = [3, 0, 4, 1]
    pts = cam.inverse().apply(ANCHORS.positions[order]) + rng.normal(scale=0.05, size=(4, 3))
    target = cam.inverse().apply(np.array([[6.0, 0.0, 1.4]]))
    labels = associate_anchors(np.vstack([pts, target]), cam, ANCHORS, gate=0.6).anchor_ids
    assert labels == [ANCHORS.ids[i] for i in order] + [None]


def test_pose_error_beyond_gate_gives_no_label() -> None:
    cam = Transform.identity()
    pts = cam.apply(ANCHORS.positions) + np.array([1.0, 0.0, 0.0])
    labels = associate_anchors(pts, cam, ANCHORS, gate=0.3).anchor_ids
    assert all(lab is None for lab in labels)


def test_target_ids_persist_and_new_targets_get_new_ids() -> None:
    tr = TargetTracker(gate=0.5, prefix="target_")
    a = tr.update(np.array([[5.0, 0, 1.4], [8.0, 1, 1.4]]), 0.0)
    b = tr.update(np.array([[8.1, 1, 1.4], [5.05, 0, 1.4], [12.0, 0, 1.0]]), 0.1)
    assert a == ["target_1", "target_2"]
    assert b == ["target_2", "target_1", "target_3"]
    c = tr.update(np.array([[5.1, 0, 1.4]]), 5.0)
    assert c == ["target_4"]
