"""End to end from a bundled bag: the bag stands in for camera_node, three nodes run as processes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from simdata import gate

from minebl_ros.evaluate import bag_pipeline, replay_inputs
from minebl_ros.launch.live import run_live
from minebl_ros.launch.pipeline import ros_env

BAGS = Path(__file__).resolve().parents[1] / "bags"


@pytest.mark.parametrize("name", ["corridor", "tunnel"])
def test_bundled_bag_replays_through_the_live_nodes(name: str, tmp_path, domain_id: int) -> None:
    pipe, duration, player = bag_pipeline(replay_inputs(BAGS / name), tmp_path)
    pipe.env = ros_env(domain_id)
    run = run_live(pipe, duration, domain_id=domain_id, player_factory=player)
    logs = {p.name: p.read_text()[-1500:] for p in tmp_path.glob("*.log")}
    # Every frame of the bag is played; the player waits for the pipeline, so load costs no pose.
    assert run.frames == 12, logs
    assert len(run.errors) >= 11, logs
    # The bag's scenario in process over all 600 frames (make bench, pose_covariance_calibration).
    limit = gate("pose_covariance_calibration", name, "median_error_m")
    assert np.median(run.errors) < limit, (np.median(run.errors), limit)
    assert all(c == 0 for c in run.exit_codes.values()), (run.exit_codes, logs)
