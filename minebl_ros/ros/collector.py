"""Collects estimated and ground-truth poses from live topics and scores them (demo, e2e tests)."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from rclpy.node import Node

from minebl_msgs.msg import RangeArray
from minebl_ros.core.metrics import ErrorSummary, pair_by_stamp, summarize, wrap_angle
from minebl_ros.ros import qos
from minebl_ros.ros.convert import pose_to_transform, stamp_to_ns


class PoseCollector(Node):
    """Keeps every /minebl/pose and /minebl/ground_truth/pose it hears, keyed by stamp."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("minebl_pose_collector", **kwargs)
        self.estimates: list[tuple[int, np.ndarray, float, np.ndarray]] = []
        self.truths: list[tuple[int, np.ndarray, float]] = []
        self.range_frames = 0
        self.latencies: list[float] = []
        self.last_message = time.monotonic()
        self.create_subscription(PoseWithCovarianceStamped, "/minebl/pose", self._on_pose, qos.RELIABLE)
        self.create_subscription(PoseStamped, "/minebl/ground_truth/pose", self._on_truth, qos.RELIABLE)
        self.create_subscription(RangeArray, "/minebl/ranges", self._on_ranges, qos.RELIABLE)

    def _on_pose(self, msg: PoseWithCovarianceStamped) -> None:
        self.last_message = time.monotonic()
        t = pose_to_transform(msg.pose.pose)
        cov = np.reshape(np.asarray(msg.pose.covariance, dtype=float), (6, 6))
        stamp = stamp_to_ns(msg.header.stamp)
        self.estimates.append((stamp, t.translation, t.yaw(), cov))
        self.latencies.append((self.get_clock().now().nanoseconds - stamp) * 1e-9)

    def _on_truth(self, msg: PoseStamped) -> None:
        t = pose_to_transform(msg.pose)
        self.truths.append((stamp_to_ns(msg.header.stamp), t.translation, t.yaw()))

    def _on_ranges(self, msg: RangeArray) -> None:
        self.last_message = time.monotonic()
        self.range_frames += 1

    def errors(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position errors (N,), absolute yaw errors (N,) and position NEES (N,) of paired poses."""
        pairs = pair_by_stamp([e[0] for e in self.estimates], [t[0] for t in self.truths])
        if not pairs:
            return np.zeros(0), np.zeros(0), np.zeros(0)
        diffs = np.array([self.estimates[i][1] - self.truths[j][1] for i, j in pairs])
        yaw = np.abs(wrap_angle([self.estimates[i][2] - self.truths[j][2] for i, j in pairs]))
        nees = np.array(
            [d @ np.linalg.solve(self.estimates[i][3][:3, :3], d) for d, (i, _) in zip(diffs, pairs, strict=True)]
        )
        return np.linalg.norm(diffs, axis=1), yaw, nees

    def summary(self) -> ErrorSummary:
        err, yaw, _ = self.errors()
        return summarize(err, yaw)
