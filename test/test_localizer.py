"""Per-frame localizer: labelling from an identification, and targets fused from ranges and the camera pose."""

from __future__ import annotations

import numpy as np
import pytest
from test_association import ANCHORS, camera, default_run, point_cov

from minebl_ros.core.identification import Identification
from minebl_ros.core.localizer import (
    CAMERA_ID,
    DistractorMap,
    LabelledNode,
    label_frame,
    node_ranges,
    solve_frame,
    solve_pose,
    solve_targets,
)
from minebl_ros.core.solver import locate
from minebl_ros.core.tracking import TargetTracker, TrackerConfig
from minebl_ros.core.transforms import Transform
from minebl_ros.core.types import NodeMeasurement
from minebl_ros.offline import OfflineConfig, OfflinePipeline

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


def nees(x: np.ndarray, P: np.ndarray, truth: np.ndarray) -> float:
    e = x - truth
    return float(e @ np.linalg.solve(P, e))


def test_fused_target_covariance_is_calibrated_on_gaussian_measurements() -> None:
    rng = np.random.default_rng(0)
    got = {"fused": [], "ranges": [], "pose": []}
    err = {"fused": [], "ranges": [], "pose": []}
    for _ in range(300):
        nodes, ranges = noisy_frame(rng)
        (t,) = solve_targets(ranges, ANCHORS, nodes=nodes)
        assert t.source == "fused" and t.id == "target_1"
        for name, (x, P) in (("fused", (t.position, t.covariance)), ("ranges", t.ranges_fix), ("pose", t.pose_fix)):
            got[name].append(nees(x, P, TARGET) / 3.0)
            err[name].append(np.sum((x - TARGET) ** 2))
    for name, v in got.items():
        # Mean NEES per axis of 300 draws: 1 +- 0.05 (1 sigma) when the covariance is right.
        assert 0.85 < np.mean(v) < 1.15, (name, np.mean(v))
    rms = {k: np.sqrt(np.mean(v)) for k, v in err.items()}
    assert rms["fused"] <= 1.02 * min(rms["ranges"], rms["pose"]), rms
    assert rms["ranges"] > 1.2 * rms["pose"], rms  # the bearing makes the pose route the stronger one here


def test_fusion_uses_the_shared_measurements_not_independence() -> None:
    """Both routes carry the target ball's own error in full: naive independent fusion would halve it."""
    nodes, ranges = noisy_frame(np.random.default_rng(1))
    (t,) = solve_targets(ranges, ANCHORS, nodes=nodes)
    Pa, Pb = t.ranges_fix[1], t.pose_fix[1]
    naive = np.linalg.inv(np.linalg.inv(Pa) + np.linalg.inv(Pb))
    assert np.trace(t.covariance) <= np.trace(Pb) + 1e-12
    assert np.trace(t.covariance) > 1.2 * np.trace(naive)


def test_without_nodes_targets_are_multilaterated_as_before() -> None:
    nodes, ranges = noisy_frame(np.random.default_rng(2))
    (t,) = solve_targets(ranges, ANCHORS, method="wls")
    rs = [r for r in ranges if r.target_id == "target_1"]
    fix = locate(
        np.array([ANCHORS.position(r.anchor_id) for r in rs]),
        [r.range for r in rs],
        [r.variance for r in rs],
        method="wls",
    )
    assert t.source == "ranges" and np.allclose(t.position, fix.position) and np.allclose(t.covariance, fix.covariance)
    assert t.num_anchors == 5 and all(r.target_id in ("target_1", CAMERA_ID) for r in ranges)


def test_a_ranges_fix_that_contradicts_the_pose_is_dropped() -> None:
    nodes, ranges = noisy_frame(np.random.default_rng(3))
    bad = [r._replace(range=r.range + 0.8) if r.target_id == "target_1" and r.anchor_id == "A2" else r for r in ranges]
    (t,) = solve_targets(bad, ANCHORS, method="ls", nodes=nodes)
    assert t.source == "pose" and t.consistency > 16.0
    assert np.linalg.norm(t.position - TARGET) < 0.1


def test_solve_pose_reports_the_camera_covariance() -> None:
    nodes, ranges = noisy_frame(np.random.default_rng(4))
    pose = solve_pose(nodes, ranges, ANCHORS, Transform.identity())
    assert pose.camera_covariance.shape == (6, 6) and np.allclose(pose.camera_covariance, pose.covariance)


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


def test_fused_targets_on_the_default_run() -> None:
    """Simulated frames: the fused covariance is conservative by as much as the ranging covariance is."""
    run = default_run()
    pipe = OfflinePipeline(run.anchors, run.camera_in_base, run.start, OfflineConfig(), run.intrinsics)
    fused, pose_route, point = [], [], []
    errors = []
    for s in run.shots:
        step = pipe.process(s.stamp, s.measurements)
        truth_of = {tr.id: s.truth[i].id for i, tr in zip(step.labels.target_indices, step.labels.tracks, strict=True)}
        for t in step.targets:
            tid = truth_of.get(t.id)
            if tid not in s.targets:
                continue
            x = s.targets[tid]
            fused.append(nees(t.position, t.covariance, x) / 3.0)
            errors.append(np.linalg.norm(t.position - x))
            if t.pose_fix is not None:
                pose_route.append(nees(*t.pose_fix, x) / 3.0)
        for m, tr in zip(s.measurements, s.truth, strict=True):
            if tr.kind == "anchor":
                e = m.position - s.camera_in_map.inverse().apply(run.anchors.position(tr.id))
                point.append(e @ np.linalg.solve(m.covariance, e) / 3.0)
    assert len(fused) > 120
    assert np.median(errors) < 0.05
    # The ranging's point covariances are conservative here (mean NEES per axis about 0.4); the fused
    # target covariance inherits that and must not be overconfident.
    assert np.mean(point) < 1.0
    assert 0.1 < np.mean(fused) < 2.0, (np.mean(fused), np.mean(pose_route), np.mean(point))


def test_solve_frame_hands_over_the_pose_before_the_targets(monkeypatch) -> None:
    """on_pose gets the frame's pose before any target is solved (the node publishes it then)."""
    import minebl_ros.core.localizer as loc

    nodes, ranges = noisy_frame(np.random.default_rng(2))
    events = []
    solve = loc.solve_targets
    monkeypatch.setattr(loc, "solve_targets", lambda *a, **k: events.append("targets") or solve(*a, **k))
    pose, targets = solve_frame(nodes, ranges, ANCHORS, Transform.identity(), on_pose=lambda p: events.append(p))
    assert events == [pose, "targets"]
    assert [t.id for t in targets] == ["target_1"]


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
