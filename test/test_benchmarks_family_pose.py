"""The family_pose benchmark's counting on tiny cases: hand-made frames with a known pose error and
known labels, pooled counts, and its loop against run_offline on three frames of a tuning seed."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from minebl_ros.core.anchors import AnchorMap
from minebl_ros.core.labelling import LabelledNode
from minebl_ros.core.pose import rotvec_to_matrix
from minebl_ros.core.transforms import Transform
from minebl_ros.offline import run_offline
from minebl_ros.sim.family import HELD_OUT_SEEDS, TUNING_SEEDS, SceneFamily
from minebl_ros.sim.render import NodeTruth
from minebl_tools.benchmarks import family_pose as fp

POSITIONS = np.array([[3.0, 1.0, 0.5], [4.0, -1.0, 0.8], [5.0, 1.2, -0.4], [6.0, -0.9, 0.2], [7.0, 0.3, 1.1]])
IDS = ("A", "B", "C", "D", "E")


def _frame_result(labels: list[str], pose_error: np.ndarray | None, cov: np.ndarray | None = None, in_view: int = 5):
    """A frame at the identity camera pose, every anchor measured at its true centre, labelled ``labels``."""
    amap = AnchorMap(IDS, POSITIONS, 0.04)
    ident = Transform(np.eye(3), np.zeros(3))
    visible = tuple(NodeTruth("anchor", i, 0.0, 0.0, 5.0, 1.0, p.copy()) for i, p in zip(IDS, POSITIONS, strict=True))
    meas = [SimpleNamespace(position=p.copy()) for p in POSITIONS]
    nodes = [LabelledNode(lab, m) for lab, m in zip(labels, meas, strict=False)]
    frame = SimpleNamespace(visible=visible[:in_view], base_in_map=ident, camera_in_map=ident)
    pose = None
    if pose_error is not None:
        est = Transform(rotvec_to_matrix(pose_error[3:]), pose_error[:3])
        pose = SimpleNamespace(base_in_map=est, covariance=np.eye(6) * 1e-4 if cov is None else cov)
    return SimpleNamespace(frame=frame, pose=pose, labels=SimpleNamespace(nodes=nodes), measurements=meas), amap


def test_frame_record_error_and_nees_per_dof() -> None:
    e = np.array([0.01, 0.0, 0.0, 0.0, 0.0, 0.02])
    r, amap = _frame_result(list(IDS), e)
    rec = fp.frame_record(r, amap)
    assert rec.in_view == 5 and rec.posed and rec.verdict == "correct" and rec.wrong_labels == 0
    assert rec.error_m == pytest.approx(0.01)
    assert rec.nees_position == pytest.approx(1e-4 / 1e-4 / 3.0)
    assert rec.nees_pose == pytest.approx((1e-4 + 4e-4) / 1e-4 / 6.0)


def test_frame_record_verdicts() -> None:
    swapped, amap = _frame_result(["B", "A", "C", "D", "E"], None)
    rec = fp.frame_record(swapped, amap)
    assert rec.verdict == "wrong" and not rec.posed and math.isnan(rec.error_m)
    few, _ = _frame_result(["A", "B", "C"], None)
    assert fp.frame_record(few, amap).verdict == "none"
    three, _ = _frame_result(list(IDS), None, in_view=3)
    rec = fp.frame_record(three, amap)
    assert rec.in_view == 3 and rec.verdict is None


def test_summarise_counts() -> None:
    nan = math.nan
    recs = [
        fp.FrameRecord(5, True, 0.002, 1.0, 1.0, "correct"),
        fp.FrameRecord(4, True, 0.004, 3.0, 2.0, "correct"),
        fp.FrameRecord(6, False, nan, nan, nan, "none"),
        fp.FrameRecord(4, False, nan, nan, nan, "wrong"),
        fp.FrameRecord(3, True, 0.006, 2.0, 0.0, None),  # a pose on a frame with 3 in view: not in availability
        fp.FrameRecord(2, False, nan, nan, nan, None),
    ]
    s = fp.summarise(recs)
    assert s["frames"] == 6
    assert (s["frames_4_in_view"], s["poses_4_in_view"], s["poses"]) == (4, 2, 3)
    assert s["availability"] == pytest.approx(0.5)
    assert s["unposed_4_in_view_under_4_measured"] == 0  # both unposed 4+ frames had four measured
    assert s["median_error_m"] == pytest.approx(0.004)
    assert s["nees_per_dof"] == pytest.approx(2.0) and s["nees_per_dof_6"] == pytest.approx(1.0)
    assert (s["frames_4_measured"], s["identification_wrong_frames"], s["identification_none_frames"]) == (4, 1, 1)
    few = fp.summarise([fp.FrameRecord(5, False, nan, nan, nan, None), fp.FrameRecord(3, False, nan, nan, nan, None)])
    assert few["unposed_4_in_view_under_4_measured"] == 1
    empty = fp.summarise([])
    assert empty["frames"] == 0 and math.isnan(empty["availability"]) and math.isnan(empty["median_error_m"])


def test_checks_flag_missing_poses_and_wrong_labels() -> None:
    ok = fp.FrameRecord(5, True, 0.002, 1.0, 1.0, "correct")
    missed = fp.FrameRecord(5, False, math.nan, math.nan, math.nan, "wrong")
    conds = {"1": {"classical": fp.summarise([ok])}, "2": {"classical": fp.summarise([missed])}}
    pooled = fp.summarise([ok, missed])
    c = fp.checks(conds, {"classical": pooled}, ["classical"])["classical"]
    assert not c["pose_on_every_4_in_view_frame"] and c["conditions_missing_poses"] == ["2"]
    assert not c["identification_never_wrong"] and c["conditions_wrong"] == ["2"]
    assert c["median_within_1cm"] and c["nees_within_0.5_2"]


def test_tuning_row_is_apart_from_the_held_out_seeds() -> None:
    assert not set(fp.TUNING_ROW_SEEDS) & set(HELD_OUT_SEEDS)
    assert set(fp.TUNING_ROW_SEEDS) <= set(TUNING_SEEDS)


def test_loop_matches_run_offline_on_three_frames() -> None:
    """The benchmark's per-detector loop is run_offline's: same poses on the same frames (classical)."""
    cond = SceneFamily().condition(TUNING_SEEDS[1])
    recs = fp.run_condition(cond, frames=3, detectors=("classical",))["classical"]
    sim = cond.simulator()
    amap = AnchorMap(cond.anchor_ids, cond.anchor_positions, cond.scenario.ball_radius)
    start = sim.base_pose(0.0)
    cfg = fp.config_for("classical", cond.scenario.ball_radius)
    ref = run_offline(sim, amap, Transform(start.rotation, start.translation), cfg, range(3))
    for a, b in zip((fp.frame_record(r, amap) for r in ref), recs, strict=True):
        assert (a.in_view, a.posed, a.verdict) == (b.in_view, b.posed, b.verdict)
        assert np.allclose(a[2:5], b[2:5], equal_nan=True)
    assert any(r.posed for r in recs)


def test_wrong_labels_counted_on_frames_the_verdict_does_not_judge() -> None:
    r, amap = _frame_result(["B", "A", "C"], None, in_view=3)
    rec = fp.frame_record(r, amap)
    assert rec.verdict is None and rec.wrong_labels == 2
    s = fp.summarise([rec, fp.frame_record(_frame_result(list(IDS), None)[0], amap)])
    assert (s["wrong_label_frames_any"], s["wrong_labels_any"], s["identification_wrong_frames"]) == (1, 2, 0)
