"""The in-process pipeline on the default scenario: accuracy, availability, honest covariance, ids."""

from __future__ import annotations

import numpy as np
import pytest
from simdata import bundled_anchors, default_simulator, scenario_simulator

from minebl_ros.core.offline import run_offline


def test_offline_pipeline_tracks_the_default_run() -> None:
    sim = default_simulator()
    # No initial pose: the first frame is identified from the geometry alone, later ones tracked.
    results = run_offline(sim, bundled_anchors(), None, frames=range(0, 600, 12))
    posed = [r for r in results if r.pose is not None]
    assert len(posed) >= 0.95 * len(results), [r.reason for r in results if r.pose is None][:5]
    methods = [r.identification.method for r in results]
    assert methods[0] == "global" and methods.count("tracked") >= 0.9 * len(methods)
    err = np.array([np.linalg.norm(r.pose.base_in_map.translation - r.frame.base_in_map.translation) for r in posed])
    assert np.median(err) < 0.05 and np.percentile(err, 95) < 0.15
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
