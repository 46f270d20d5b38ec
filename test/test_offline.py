"""The in-process pipeline on the default scenario: accuracy, availability, honest covariance, ids."""

from __future__ import annotations

import numpy as np
import pytest
from simdata import bundled_anchors, default_simulator, gate, scenario_simulator

from minebl_ros.launch.pipeline import offset_prior
from minebl_ros.offline import run_offline


def test_offline_pipeline_tracks_the_default_run() -> None:
    sim = default_simulator()
    # No initial pose: the first frame is identified from the geometry alone, later ones tracked.
    results = run_offline(sim, bundled_anchors(), None, frames=range(0, 600, 12))
    posed = [r for r in results if r.pose is not None]
    # Without a prior the global search waits for five anchors (the first second has four).
    first = next(k for k, r in enumerate(results) if r.pose is not None)
    assert all("no pose prior" in r.reason for r in results[:first]) and first <= 3, [r.reason for r in results]
    assert len(posed) >= 0.95 * len(results[first:]), [r.reason for r in results if r.pose is None][:5]
    methods = [r.identification.method for r in results]
    assert methods[0] == "global" and methods[first:].count("tracked") >= 0.9 * len(methods[first:])
    err = np.array([np.linalg.norm(r.pose.base_in_map.translation - r.frame.base_in_map.translation) for r in posed])
    # make bench's default-scenario median (every frame at 30 Hz; README), here every 12th frame.
    assert np.median(err) < gate("pose_covariance_calibration", "default", "median_error_m"), np.median(err)
    assert np.percentile(err, 95) < 0.15
    nees = [
        (d := r.pose.base_in_map.translation - r.frame.base_in_map.translation)
        @ np.linalg.solve(r.pose.covariance[:3, :3], d)
        for r in posed
    ]
    # Conservative is acceptable here, overconfident is not.
    assert np.mean(nees) / 3.0 < 2.0
    terr = [
        min(np.linalg.norm(t.position - p) for p in (tt.position for tt in r.frame.targets))
        for r in posed
        for t in r.targets
    ]
    assert len(terr) > len(posed) and np.median(terr) < 0.15
    # Two people walk ahead of the robot: two confirmed target ids over the whole run, fused from both routes.
    ids = {t.id for r in posed for t in r.targets}
    assert len(ids) == 2, ids
    assert all(t.source in ("fused", "pose") for r in posed for t in r.targets)
    assert {"render", "detect", "range", "identify", "solve"} <= set(results[0].timings)


@pytest.mark.parametrize("scene", ["default", "corridor"])
def test_pose_covariance_is_calibrated_at_camera_rate(scene: str) -> None:
    """Normalised squared robot-position errors average between 0.5 and 2 over 5 s at 30 Hz."""
    sim, amap = scenario_simulator(scene)
    results = run_offline(sim, amap, None, frames=range(90, 240))
    posed = [r for r in results if r.pose is not None]
    assert len(posed) >= 0.95 * len(results)
    nees = [
        (d := r.pose.base_in_map.translation - r.frame.base_in_map.translation)
        @ np.linalg.solve(r.pose.covariance[:3, :3], d)
        / 3.0
        for r in posed
    ]
    assert 0.5 < np.mean(nees) < 2.0


def test_clutter_half_hidden_anchor_is_still_identified() -> None:
    """Clutter, 2.7-3.7 s, started there from a prior off by its 1 m / 0.35 rad sigmas: a worker hides about
    a third of an anchor 9.7 m away, whose centroid then sits 0.8-1 px off its centre. Every frame
    with four or more anchors measured is labelled correctly (frames 88, 92 and 93 were refused
    before the occluder model), and no pose is wrong: the second frame, with three anchors
    and lamps every 4 m, had a four-point fit 3.8 m off the prior that passed the alignment and
    the prior tests each alone, not both together. Frame 101 (also refused before the occluder model)
    is not required since the guarded default: anchor A11 enters there at 9.5 m, and its first
    single-frame raw range is 17 cm off (per_node's spatial smoothing happened to give 5 cm)."""
    from minebl_ros.offline import labels_verdict

    sim, amap = scenario_simulator("clutter")
    results = run_offline(sim, amap, offset_prior(sim.base_pose(80 / sim.scenario.rate_hz)), frames=range(80, 112))
    err = [np.linalg.norm(r.pose.base_in_map.translation - r.frame.base_in_map.translation) for r in results if r.pose]
    assert len(err) >= 15 and max(err) < 0.1, err
    verdicts = {r.frame.index: labels_verdict(r, amap) for r in results}
    counted = {k: v for k, v in verdicts.items() if v is not None}
    assert {88, 92, 93} <= set(counted) and len(counted) >= 12, counted
    assert all(v == "correct" for v in counted.values()), counted


def test_global_identification_without_a_prior_never_mislabels_clutter() -> None:
    """Clutter, 1.0-1.3 s: three anchors measured plus lamps every 4 m, which with four-point
    hypotheses matched anchors 11 and 28 m away. Without a prior the global search needs five
    anchors (global_min_anchors) and gives no ball an id it is not."""
    from minebl_ros.core.global_search import identify_global
    from minebl_ros.core.identification import ViewModel

    sim, amap = scenario_simulator("clutter")
    results = run_offline(sim, amap, offset_prior(sim.base_pose(0.0)), frames=range(0, 40))
    view = ViewModel(sim.intrinsics)
    for r in results[28:]:
        labels = identify_global(r.measurements, amap, view=view).labels
        pts = r.frame.camera_in_map.inverse().apply(amap.positions)
        for m, label in zip(r.measurements, labels, strict=True):
            if label is not None:
                d = np.linalg.norm(pts - m.position, axis=1)
                assert amap.ids[int(np.argmin(d))] == label and d.min() < 0.4, (r.frame.index, label)


def test_rigid_pose_against_solvepnp_on_the_tunnel() -> None:
    """Our pose and solvePnPRansac on the same identified anchors (make bench: ratio 0.94 over 189
    frames; here 30): the ratio of medians within twice the stated one, and our median within the gate."""
    from minebl_ros.offline import pnp_errors

    sim, amap = scenario_simulator("tunnel")
    results = run_offline(sim, amap, offset_prior(sim.base_pose(0.0)), frames=range(0, 600, 20))
    pnp, ours = pnp_errors(results, sim, amap)
    assert len(ours) >= 25, len(ours)
    ratio = np.median(ours) / np.median(pnp)
    assert ratio < gate("pose_vs_solvepnp_tunnel", "error_ratio_ours_vs_pnp", factor=2.0), (ratio, np.median(ours))
    assert np.median(ours) < gate("pose_vs_solvepnp_tunnel", "ours_median_m"), np.median(ours)
