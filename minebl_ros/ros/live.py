"""Run the node processes over DDS while collecting their poses in this process (demo, bench, e2e)."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor

from minebl_ros.pipeline import Pipeline
from minebl_ros.ros.collector import PoseCollector


class LiveRunError(RuntimeError):
    """A node process died during the run."""


@dataclass(frozen=True, eq=False)
class LiveRun:
    """What a live run produced: paired errors, counts, latency and the nodes' exit codes."""

    errors: np.ndarray
    yaw_errors: np.ndarray
    nees: np.ndarray
    poses: int
    frames: int
    latencies: np.ndarray
    exit_codes: dict[str, int]
    duration: float


def run_live(
    pipe: Pipeline,
    duration: float,
    domain_id: int | None = None,
    stop_when: Callable[[PoseCollector], bool] | None = None,
) -> LiveRun:
    """Start the pipeline, spin a collector for up to duration seconds (or until stop_when), stop."""
    ctx = Context()
    rclpy.init(args=[], context=ctx, domain_id=domain_id)
    executor = SingleThreadedExecutor(context=ctx)
    collector = PoseCollector(context=ctx)
    executor.add_node(collector)
    t0 = time.monotonic()
    pipe.start()
    try:
        while time.monotonic() - t0 < duration and not (stop_when and stop_when(collector)):
            executor.spin_once(timeout_sec=0.1)
            dead = pipe.dead()
            if dead:
                raise LiveRunError(f"node exited early: {dead} (logs in {pipe.log_dir})")
    finally:
        codes = pipe.stop()
        executor.remove_node(collector)
        collector.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown(context=ctx)
    err, yaw, nees = collector.errors()
    return LiveRun(
        errors=err,
        yaw_errors=yaw,
        nees=nees,
        poses=len(collector.estimates),
        frames=len(collector.truths),
        latencies=np.array(collector.latencies),
        exit_codes=codes,
        duration=time.monotonic() - t0,
    )
