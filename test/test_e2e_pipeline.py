"""End to end: the four nodes as separate processes over DDS on the default simulator scenario."""

from __future__ import annotations

import os
import time

import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor

from minebl_ros.pipeline import Pipeline, ros_env
from minebl_ros.ros.collector import PoseCollector

# A domain of its own, so in-process node tests running alongside are not heard.
DOMAIN = (int(os.environ.get("ROS_DOMAIN_ID", "42")) + 100) % 200
NEEDED = 50


def test_pipeline_localizes_on_default_scenario(tmp_path) -> None:
    ctx = Context()
    rclpy.init(context=ctx, domain_id=DOMAIN)
    executor = SingleThreadedExecutor(context=ctx)
    collector = PoseCollector(context=ctx)
    executor.add_node(collector)
    pipe = Pipeline(env=ros_env(DOMAIN), log_dir=tmp_path)
    pipe.start()
    try:
        # Bounded: generous for a loaded 2-core machine; stops as soon as enough poses are paired.
        deadline = time.monotonic() + 120.0
        while time.monotonic() < deadline and len(collector.errors()[0]) < NEEDED:
            executor.spin_once(timeout_sec=0.1)
            assert not pipe.dead(), f"node died: {pipe.dead()}; logs in {tmp_path}"
    finally:
        codes = pipe.stop()
        executor.remove_node(collector)
        collector.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown(context=ctx)
    errors, yaw, nees = collector.errors()
    logs = {p.name: p.read_text()[-2000:] for p in tmp_path.glob("*.log")}
    assert len(errors) >= NEEDED, f"only {len(errors)} poses paired with ground truth; logs: {logs}"
    assert np.median(errors) < 0.30, f"median error {np.median(errors):.3f} m"
    assert np.median(yaw) < np.radians(5.0)
    # Clean SIGINT shutdown: every node exits 0 (no traceback path).
    assert all(c == 0 for c in codes.values()), f"exit codes {codes}; logs: {logs}"
