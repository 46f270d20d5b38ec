"""`make bench BENCH_ARGS="--only SECTION"`: one section measured again into an existing bench/results.json."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from minebl_tools import bench

ROOT = Path(__file__).resolve().parents[1]


def test_rerun_replaces_one_section_and_records_it(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "bench").mkdir()
    shutil.copy(ROOT / "bench" / "results.json", tmp_path / "bench" / "results.json")
    before = json.loads((tmp_path / "bench" / "results.json").read_text())
    fresh = {**before["ranging_denoise"], "marker": 1}
    monkeypatch.setitem(bench.RERUNNABLE, "ranging_denoise", lambda: fresh)
    assert bench.rerun(tmp_path, "ranging_denoise") == 0
    after = json.loads((tmp_path / "bench" / "results.json").read_text())
    assert after["ranging_denoise"] == fresh
    assert {k: v for k, v in after.items() if k not in ("ranging_denoise", "meta")} == {
        k: v for k, v in before.items() if k not in ("ranging_denoise", "meta")
    }
    assert after["meta"]["date"] == before["meta"]["date"]
    rec = after["meta"]["reruns"]["ranging_denoise"]
    assert rec["command"] == "make bench BENCH_ARGS='--only ranging_denoise'"
    md = (tmp_path / "BENCHMARKS.md").read_text()
    assert "Measured again alone since: `ranging_denoise`" in md.split("## ")[0]


def test_rerun_refuses_unknown_sections_and_missing_results(tmp_path: Path) -> None:
    with pytest.raises(bench.BenchError, match="'pose_method_tunnel'"):
        bench.rerun(tmp_path, "pose_method_tunnel")
    with pytest.raises(bench.BenchError, match="does not exist"):
        bench.rerun(tmp_path, "detection_heldout")


def test_cli_names_every_rerunnable_section() -> None:
    text = next(a.help for a in bench.build_parser()._actions if "--only" in a.option_strings)
    assert all(k in text for k in bench.RERUNNABLE)


def test_continuous_section_is_rerunnable_and_scores_a_synthetic_run() -> None:
    from typing import NamedTuple

    import numpy as np

    from minebl_ros.core.transforms import Transform
    from minebl_tools.benchmarks import continuous

    assert bench.RERUNNABLE["continuous"] is continuous.run

    class Pose(NamedTuple):
        base_in_map: Transform
        covariance: np.ndarray

    class Odom(NamedTuple):
        t: float
        pose: Transform

    class Robot:  # odometry 10 % long: 1 m of drift over the 10 m anchor-free stretch
        def odometry_between(self, t0: float, t1: float) -> list[Odom]:
            ts = np.arange(0.0, 30.0, 0.1)
            return [Odom(t, Transform(np.eye(3), np.array([1.1 * t, 0, 0]))) for t in ts if t0 < t <= t1]

    ts = np.arange(0.0, 30.0, 0.5)
    truth = [
        {"t": t, "pose": Transform(np.eye(3), np.array([t, 0, 0])), "anchors": 0 if 10 <= t < 20 else 4} for t in ts
    ]
    err = [0.004 if not 10 <= t < 21 else (0.05 if 10 <= t < 20 else 0.02) for t in ts]
    est = [Pose(Transform(np.eye(3), np.array([t + e, 0, 0])), np.eye(6) * e * e) for t, e in zip(ts, err, strict=True)]
    peer = [p if x["anchors"] else None for p, x in zip(est, truth, strict=True)]
    run = {"truth": truth, "records": {continuous.ESTIMATOR_ODOM: est, continuous.PEER: peer}, "robot": Robot()}
    f = continuous.figures(run, continuous.ESTIMATOR_ODOM)
    assert f["availability_after_first_fix"] == 1.0 and f["first_fix_after_3_anchors_s"] == 0.0
    assert f["median_in_view_m"] == pytest.approx(0.004) and f["nees_position_per_dof"] == pytest.approx(1 / 3)
    assert f["anchor_free_s"] == pytest.approx(10.0) and f["anchor_free_end_error_m"] == pytest.approx(0.05)
    assert f["odometry_drift_m"] == pytest.approx(0.95)  # from 10.0 s to the stretch's last frame at 19.5 s
    assert f["error_1s_after_return_m"] == pytest.approx(0.004) and f["back_under_3cm_s"] == 0.0
    g = continuous.figures(run, continuous.PEER)
    assert g["availability_after_first_fix"] == pytest.approx(40 / 60) and g["longest_gap_s"] == pytest.approx(10.5)
    rows = continuous._with_peer({k: continuous._pooled([continuous.figures(run, k)]) for k in run["records"]})
    assert rows[continuous.ESTIMATOR_ODOM]["availability_after_first_fix_ratio_vs_multilateration"] == pytest.approx(
        1.5
    )
    res = {"step": 15, "camera_hz": 2.0, "scenarios": {"sparse": {"seeds": [41], "held_out": False, "rows": rows}}}
    md = "\n".join(continuous.markdown(res))
    assert continuous.ESTIMATOR_ODOM in md and "100.0 %" in md
