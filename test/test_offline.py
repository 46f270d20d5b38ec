"""The in-process pipeline on the default scenario: accuracy, availability, honest covariance."""

from __future__ import annotations

import numpy as np
from simdata import bundled_anchors, default_simulator

from minebl_ros.core.offline import run_offline
from minebl_ros.core.transforms import Transform


def test_offline_pipeline_tracks_the_default_run() -> None:
    sim = default_simulator()
    start = sim.base_pose(0.0)
    results = run_offline(sim, bundled_anchors(), Transform(start.rotation, start.translation), frames=range(0, 600, 6))
    posed = [r for r in results if r.pose is not None]
    assert len(posed) >= 0.9 * len(results), [r.reason for r in results if r.pose is None][:5]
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
