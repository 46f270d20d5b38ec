"""Collects estimated and ground-truth poses from live topics and scores them (demo, e2e tests)."""

from __future__ import annotations

import struct
import time
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from rclpy.node import Node
from sensor_msgs.msg import Image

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
        # The colour image raw (no deserialisation): its stamp and when its writer published it, so the
        # pipeline's latency is measured from the publication, apart from what producing it cost.
        self.image_published: dict[int, int] = {}  # header stamp ns -> DDS source timestamp ns
        self.arrivals: list[tuple[int, int]] = []  # (pose stamp ns, arrival ns)
        self.create_subscription(Image, COLOR_TOPIC, self._on_image, qos.SENSOR, raw=True)

    def _on_image(self, data: bytes, info: Any) -> None:
        stamp = cdr_header_stamp_ns(data)
        if stamp is not None:
            self.image_published[stamp] = int(info["source_timestamp"])

    def _on_pose(self, msg: PoseWithCovarianceStamped) -> None:
        self.last_message = time.monotonic()
        t = pose_to_transform(msg.pose.pose)
        cov = np.reshape(np.asarray(msg.pose.covariance, dtype=float), (6, 6))
        stamp = stamp_to_ns(msg.header.stamp)
        self.estimates.append((stamp, t.translation, t.yaw(), cov))
        now = self.get_clock().now().nanoseconds
        self.latencies.append((now - stamp) * 1e-9)
        self.arrivals.append((stamp, now))

    def pipeline_latencies(self) -> tuple[np.ndarray, np.ndarray]:
        """(s) From each posed image's publication to its pose's arrival here, and from its stamp to its
        publication (what the camera, e.g. the simulator rendering the frame, cost before the pipeline
        saw it); for the poses whose image this collector received."""
        pairs = [(self.image_published[s], s, a) for s, a in self.arrivals if s in self.image_published]
        pipeline = np.array([(a - pub) * 1e-9 for pub, _, a in pairs])
        camera = np.array([(pub - s) * 1e-9 for pub, s, _ in pairs])
        return pipeline, camera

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


COLOR_TOPIC = "/camera/camera/color/image_raw"


def cdr_header_stamp_ns(data: bytes) -> int | None:
    """The header stamp of a serialised message that starts with a std_msgs/Header (CDR: a 4-byte
    encapsulation header, then int32 sec and uint32 nanosec), or None if too short."""
    if len(data) < 12:
        return None
    endian = "<" if data[1] & 1 else ">"
    sec, nsec = struct.unpack_from(endian + "iI", data, 4)
    return sec * 1_000_000_000 + nsec
