"""evaluate.py: statistics, pairing by stamp, target matching, availability, summary keys, bounds, plots."""

from __future__ import annotations

import json

import numpy as np
import pytest

from minebl_ros import evaluate as ev

S = 1_000_000_000


def pose(t: float, x: float, yaw: float = 0.0, cov: float | None = 0.01) -> ev.PoseSample:
    c = np.eye(6) * cov if cov is not None else None
    return ev.PoseSample(int(t * S), np.array([x, 0.0, 0.0]), yaw, c)


def test_stats_percentiles_and_empty() -> None:
    s = ev.stats(np.arange(1, 101) / 100)
    assert s["count"] == 100
    assert s["median"] == pytest.approx(0.505)
    assert s["p90"] == pytest.approx(0.901)
    assert s["p95"] == pytest.approx(0.9505)
    assert s["max"] == pytest.approx(1.0)
    assert ev.stats([])["median"] is None and ev.stats([np.nan])["count"] == 0


def test_pairing_by_stamp_within_tolerance_and_once_per_truth() -> None:
    truths = [pose(1.0, 0.0), pose(2.0, 0.0), pose(3.0, 0.0)]
    poses = [pose(1.0005, 0.1), pose(1.0006, 0.2), pose(2.5, 0.3), pose(3.0, 0.4)]
    assert ev.pair_poses(poses, truths) == [(0, 0), (3, 2)]
    pe = ev.pose_errors(poses, truths)
    np.testing.assert_allclose(pe["errors"], [0.1, 0.4])
    # NEES of an error of 0.1 m along x with variance 0.01: 1.
    assert pe["nees"][0] == pytest.approx(1.0)


def test_truth_at_another_rate_is_interpolated_within_the_gap() -> None:
    truths = [pose(1.0, 0.0, yaw=0.0), pose(1.1, 1.0, yaw=0.2), pose(2.0, 5.0)]
    at = ev.truth_at(truths, [int(1.025 * S), int(1.1 * S), int(1.5 * S)], max_gap_ns=int(0.2 * S))
    # 1.025 s: a quarter of the way from the first sample; 1.1 s: the sample itself; 1.5 s: a 0.9 s gap, none.
    assert [t.stamp_ns for t in at] == [int(1.025 * S), int(1.1 * S)]
    assert at[0].position[0] == pytest.approx(0.25) and at[0].yaw == pytest.approx(0.05)
    pe = ev.pose_errors([pose(1.025, 0.35), pose(1.5, 3.0)], truths, max_gap_ns=int(0.2 * S))
    np.testing.assert_allclose(pe["errors"], [0.1])
    # Yaw interpolates the short way round +-pi.
    wrap = ev.truth_at([pose(0, 0, yaw=np.pi - 0.1), pose(0.1, 0, yaw=-np.pi + 0.1)], [int(0.05 * S)])
    assert abs(abs(wrap[0].yaw) - np.pi) < 1e-9


def test_yaw_error_wraps() -> None:
    pe = ev.pose_errors([pose(1, 0, yaw=np.pi - 0.01)], [pose(1, 0, yaw=-np.pi + 0.01)])
    assert pe["yaw"][0] == pytest.approx(0.02)


def test_targets_matched_by_position_not_id() -> None:
    truth = [ev.TargetSample(S, "101", np.array([1.0, 0, 0])), ev.TargetSample(S, "102", np.array([5.0, 0, 0]))]
    est = [
        ev.TargetSample(S, "target_1", np.array([5.1, 0, 0])),
        ev.TargetSample(S, "target_0", np.array([1.0, 0.2, 0])),
        ev.TargetSample(S, "target_2", np.array([20.0, 0, 0])),  # a false target
        ev.TargetSample(7 * S, "target_0", np.array([1.0, 0, 0])),  # no truth at this stamp
    ]
    errors, unmatched = ev.target_errors(est, truth)
    np.testing.assert_allclose(sorted(errors), [0.1, 0.2], atol=1e-12)
    assert unmatched == 2


def make_input() -> ev.EvalInput:
    frames = [int(t * S) for t in range(1, 11)]
    truths = [pose(t, 0.0) for t in range(1, 11)]
    poses = [pose(t, 0.01 * t) for t in range(1, 10)]  # none for the last frame
    return ev.EvalInput(
        frames=frames,
        poses=poses,
        truths=truths,
        visible_anchors={f: (4 if k < 9 else 2) for k, f in enumerate(frames)},
        latencies=[0.03] * 9,
        range_frames=10,
        duration_s=9.0,
    )


def test_summary_keys_availability_and_errors() -> None:
    s = ev.evaluate(make_input(), name="unit", mode="offline")
    for key in (
        "bag",
        "mode",
        "frames",
        "poses",
        "availability",
        "availability_4_anchors",
        "position_error_m",
        "yaw_error_deg",
        "nees_per_axis_mean",
        "target_error_m",
        "latency_s",
        "position_sigma_m",
        "paper_references_m",
        "ground_truth",
        "note",
    ):
        assert key in s, key
    assert s["frames"] == 10 and s["poses"] == 9
    assert s["availability"] == pytest.approx(0.9)
    assert s["availability_4_anchors"] == pytest.approx(1.0)  # the frame without a pose saw 2 anchors
    assert s["position_error_m"]["median"] == pytest.approx(0.05)
    assert s["position_error_m"]["max"] == pytest.approx(0.09)
    assert s["latency_s"]["median"] == pytest.approx(0.03)
    assert s["paper_references_m"]["corridor"] == {"median": 0.127, "p90": 0.256}
    json.dumps(s)  # serialisable


def test_no_ground_truth_is_summarised_with_a_note() -> None:
    data = make_input()
    data.truths = []
    s = ev.evaluate(data)
    assert not s["ground_truth"]
    assert s["position_error_m"]["count"] == 0
    assert "no error can be computed" in s["note"]
    assert s["poses"] == 9 and s["position_sigma_m"]["count"] == 9
    assert ev.check_bounds(s, 0.1, None) == ["median position error unavailable (no paired poses), bound 0.100 m"]


def test_bounds() -> None:
    s = ev.evaluate(make_input())
    assert ev.check_bounds(s, 0.1, 0.1) == []
    assert ev.check_bounds(s, None, None) == []
    (msg,) = ev.check_bounds(s, 0.01, 1.0)
    assert msg.startswith("median position error 0.050 m exceeds 0.010 m")


def test_report_files_written(tmp_path) -> None:
    files = ev.write_report(ev.evaluate(make_input(), name="unit"), tmp_path / "out")
    assert json.loads(files["summary"].read_text())["poses"] == 9
    for key in ("cdf", "over_time"):
        assert files[key].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert files[key].stat().st_size > 5000
    # Also without any paired pose.
    empty = ev.evaluate(ev.EvalInput(frames=[S], poses=[]))
    ev.write_report(empty, tmp_path / "empty")
    assert (tmp_path / "empty" / "error_cdf.png").exists()


def test_cdr_header_stamp() -> None:
    raw = bytes([0, 1, 0, 0]) + (12).to_bytes(4, "little") + (345).to_bytes(4, "little") + b"\0" * 8
    assert ev.cdr_header_stamp(raw) == 12 * S + 345


def test_foxglove_layout_names_the_pipeline_topics() -> None:
    from pathlib import Path

    layout = json.loads((Path(__file__).resolve().parents[1] / "params" / "foxglove_layout.json").read_text())
    text = json.dumps(layout["configById"])
    for topic in ("/camera/camera/color/image_raw", "/minebl/pose", "/minebl/ground_truth/pose", "/minebl/targets"):
        assert topic in text
    panels = set(layout["configById"])

    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])

    assert set(leaves(layout["layout"])) == panels


def test_continuity_over_frames_and_the_anchor_free_stretch() -> None:
    # 10 Hz for 8 s: the first pose at 0.5 s, no anchor in view from 3 s to 5 s (truth), the error 2 cm
    # at the stretch's end and back to 5 mm 0.2 s after the anchors return.
    ts = [0.1 * k for k in range(80)]
    frames = [int(round(t * S)) for t in ts]
    err = {k: 0.005 for k in range(5, 80)}
    err.update({k: 0.005 + 0.00075 * (k - 30) for k in range(30, 50)})
    err.update({50: 0.04, 51: 0.035})
    poses = [ev.PoseSample(frames[k], np.array([e, 0.0, 0.0]), 0.0, np.eye(6) * 1e-4) for k, e in err.items()]
    data = ev.EvalInput(
        frames=frames,
        poses=poses,
        truths=[ev.PoseSample(f, np.zeros(3), 0.0) for f in frames],
        visible_anchors={f: (0 if 30 <= k < 50 else 3) for k, f in enumerate(frames)},
    )
    s = ev.evaluate(data)
    c = s["continuity"]
    assert c["anchor_free_from"] == "ground-truth anchors in view"
    assert c["availability"] == pytest.approx(75 / 80) and c["availability_after_first_fix"] == pytest.approx(1.0)
    assert c["first_fix_s"] == pytest.approx(0.5) and c["longest_gap_s"] == pytest.approx(0.1)
    assert c["anchor_free_stretches"] == 1 and c["longest_anchor_free_s"] == pytest.approx(2.0)
    assert c["anchor_free_error_p95_m"] == pytest.approx(np.percentile([err[k] for k in range(30, 50)], 95))
    assert c["error_1s_after_anchors_m"] == pytest.approx(0.005)
    assert c["recovery_s"] == pytest.approx(0.2)
    text = ev.format_summary(s)
    assert "first fix after 0.50 s" in text and "longest 2.0 s" in text and "back under 3 cm in 0.20 s" in text
    json.dumps(s)
    # Without per-frame anchor visibility there are no stretches, and no truth still gives the first fix.
    data.visible_anchors, data.truths = {}, []
    c = ev.evaluate(data)["continuity"]
    assert c["anchor_free_from"] is None and c["anchor_free_stretches"] == 0 and c["first_fix_s"] == pytest.approx(0.5)
