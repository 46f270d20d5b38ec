"""The estimator's ROS wiring (minebl_ros.ros.localization) inside pose_solver_node.

A probe node publishes wheel odometry and labelled ranges; the pose solver's map->odom on /tf,
composed with the odometry's odom->base_link at the frame's stamp, must equal /minebl/pose; frames
with three anchors (no geometric fix) still give a pose; map->odom keeps coming at tf_rate between
frames, future-dated; /initialpose in a foreign frame is refused.
"""

from __future__ import annotations

import numpy as np
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_msgs.msg import Header
from test_nodes_pose_solver import CAMERA_IN_BASE, IDS, POS  # the same six anchors and mount
from tf2_msgs.msg import TFMessage

from minebl_msgs.msg import RangeArray
from minebl_ros.core.ranging import point_range
from minebl_ros.core.transforms import Transform, yaw_to_rotation
from minebl_ros.core.types import NodeMeasurement
from minebl_ros.nodes.pose_solver_node import PoseSolverNode
from minebl_ros.ros import qos
from minebl_ros.ros.convert import (
    node_point_msg,
    node_range_msg,
    pose_to_transform,
    sec_to_stamp,
    stamp_to_sec,
    transform_to_pose,
)
from minebl_ros.ros.tf import TF_QOS, from_msg

MAP_TO_ODOM = Transform(yaw_to_rotation(0.2), np.array([1.0, 0.5, 0.0]))
"""Where the odometry frame lies in the map (what the estimator has to find)."""


def odom_pose(t: float, t0: float) -> Transform:
    """odom->base_link: driving at 0.5 m/s along odom x, turning slowly."""
    s = t - t0
    return Transform(yaw_to_rotation(0.05 * s), np.array([0.5 * s, 0.0, 0.0]))


def odometry(t: float, t0: float) -> Odometry:
    msg = Odometry()
    msg.header.stamp = sec_to_stamp(t)
    msg.header.frame_id = "odom"
    msg.child_frame_id = "base_link"
    msg.pose.pose = transform_to_pose(odom_pose(t, t0))
    msg.twist.twist.linear.x = 0.5
    msg.twist.twist.angular.z = 0.05
    cov = np.zeros((6, 6))
    cov[0, 0], cov[5, 5] = 1e-4, 1e-4
    msg.twist.covariance = [float(x) for x in cov.reshape(36)]
    return msg


def ranges(t: float, t0: float, keep: set[str], rng) -> RangeArray:
    base = MAP_TO_ODOM @ odom_pose(t, t0)
    cam = base @ Transform.from_xyzquat(CAMERA_IN_BASE)
    anchors = np.reshape(POS, (-1, 3)).astype(float)
    cov = np.eye(3) * 0.003**2
    msg = RangeArray(header=Header(frame_id="camera_color_optical_frame", stamp=sec_to_stamp(t)))
    pts = cam.inverse().apply(anchors) + rng.normal(scale=0.003, size=anchors.shape)
    for i, p in zip(IDS, pts, strict=True):
        if i in keep:
            msg.nodes.append(node_point_msg(i, NodeMeasurement(0.0, 0.0, p, cov, 20)))
            r = point_range(p, cov)
            msg.ranges.append(node_range_msg(i, "camera", r.range, r.variance))
    return msg


def make_node(ros, **extra):
    overrides = [
        Parameter("anchor_ids", value=IDS),
        Parameter("anchor_positions", value=[float(x) for x in POS]),
        Parameter("camera_in_base", value=CAMERA_IN_BASE),
        Parameter("autostart", value=True),
        *(Parameter(k, value=v) for k, v in extra.items()),
    ]
    return ros.add(PoseSolverNode(context=ros.context, parameter_overrides=overrides))


class Probe:
    def __init__(self, ros, name: str) -> None:
        self.node = ros.add(Node(name, context=ros.context))
        self.poses: list[PoseWithCovarianceStamped] = []
        self.tf: list[tuple[float, TFMessage]] = []
        self.node.create_subscription(PoseWithCovarianceStamped, "/minebl/pose", self.poses.append, qos.RELIABLE)
        clock = self.node.get_clock()
        self.node.create_subscription(
            TFMessage, "/tf", lambda m: self.tf.append((clock.now().nanoseconds * 1e-9, m)), TF_QOS
        )
        self.odom = self.node.create_publisher(Odometry, "/odom", qos.RELIABLE)
        self.ranges = self.node.create_publisher(RangeArray, "/minebl/ranges", qos.RELIABLE)
        self.initialpose = self.node.create_publisher(PoseWithCovarianceStamped, "/initialpose", qos.RELIABLE)

    def map_to_odom(self) -> list[tuple[float, float, Transform]]:
        """(receive time on the clock, stamp, transform) of every map->odom received."""
        out = []
        for t, m in self.tf:
            for ts in m.transforms:
                if ts.header.frame_id == "map" and ts.child_frame_id == "odom":
                    st = from_msg(ts)
                    out.append((t, st.stamp, st.transform))
        return out


def _feed_odometry(ros, probe: Probe, node, t0: float, t1: float) -> None:
    assert ros.spin_until(lambda: probe.odom.get_subscription_count() > 0)
    k = 0
    while t0 + 0.02 * k <= t1 + 1e-9:
        probe.odom.publish(odometry(t0 + 0.02 * k, t0))
        k += 1
    # The stamp as the node reads it back (whole nanoseconds): a float computed beside it differs in
    # its last bits for about one start time in eight.
    last = stamp_to_sec(sec_to_stamp(t0 + 0.02 * (k - 1)))
    assert ros.spin_until(lambda: node.localization.estimator.latest_input == last)


def test_map_to_odom_composed_with_odometry_is_the_published_pose(ros) -> None:
    node = make_node(ros)
    probe = Probe(ros, "probe_loc")
    t0 = node.get_clock().now().nanoseconds * 1e-9
    _feed_odometry(ros, probe, node, t0, t0 + 1.0)
    rng = np.random.default_rng(4)
    assert ros.spin_until(lambda: probe.ranges.get_subscription_count() > 0)
    # The first frame has every anchor (the geometric fix); the next ones three (no fix alone).
    frames = [(t0 + 0.2, set(IDS)), (t0 + 0.4, {"A1", "A2", "A5"}), (t0 + 0.6, {"A2", "A3", "A5"})]
    for n, (t, keep) in enumerate(frames, 1):
        probe.ranges.publish(ranges(t, t0, keep, rng))
        assert ros.spin_until(lambda n=n: len(probe.poses) >= n), node.localization.status
        seen = len(probe.map_to_odom())
        # The map->odom sent for this frame (published as the frame is processed, before the pose).
        assert ros.spin_until(lambda seen=seen: len(probe.map_to_odom()) > seen or seen > 0)
        pose = probe.poses[-1]
        assert stamp_to_sec(pose.header.stamp) == np.float64(stamp_to_sec(sec_to_stamp(t)))
        m2o = node.localization.map_to_odom
        composed = m2o @ odom_pose(stamp_to_sec(pose.header.stamp), t0)
        published = pose_to_transform(pose.pose.pose)
        assert np.linalg.norm(composed.translation - published.translation) < 1e-6
        assert np.allclose(composed.rotation, published.rotation, atol=1e-6)
        truth = MAP_TO_ODOM @ odom_pose(t, t0)
        assert np.linalg.norm(published.translation - truth.translation) < 0.02
    # What went out on /tf is that transform, and it is close to where odom truly lies in the map.
    m2o = node.localization.map_to_odom
    assert ros.spin_until(
        lambda: any(np.allclose(tr.translation, m2o.translation, atol=1e-6) for _, _, tr in probe.map_to_odom())
    )
    assert np.linalg.norm(m2o.translation - MAP_TO_ODOM.translation) < 0.03


def test_map_to_odom_republished_at_tf_rate_future_dated(ros) -> None:
    node = make_node(ros, tf_rate=20.0, transform_tolerance=0.1)
    probe = Probe(ros, "probe_rate")
    t0 = node.get_clock().now().nanoseconds * 1e-9
    _feed_odometry(ros, probe, node, t0, t0 + 0.5)
    assert ros.spin_until(lambda: probe.ranges.get_subscription_count() > 0)
    probe.ranges.publish(ranges(t0 + 0.2, t0, set(IDS), np.random.default_rng(5)))
    assert ros.spin_until(lambda: len(probe.poses) == 1)
    start = len(probe.map_to_odom())
    # No further input: the timer alone keeps map->odom coming.
    assert ros.spin_until(lambda: len(probe.map_to_odom()) >= start + 20, timeout=10.0)
    got = probe.map_to_odom()[start:]
    stamps = np.array([s for _, s, _ in got])
    assert np.all(np.diff(stamps) > 0)
    period = (stamps[-1] - stamps[0]) / (len(stamps) - 1)
    assert period <= 1.0 / 15.0, f"map->odom every {1000 * period:.0f} ms"
    assert np.max(np.diff(stamps)) < 0.25, "a gap in map->odom"
    # Future-dated by transform_tolerance: each stamp lies up to 0.1 s ahead of the clock when received.
    ahead = np.array([s - r for r, s, _ in got])
    assert np.all(ahead > 0.0) and np.all(ahead <= 0.1 + 1e-3), ahead
    assert np.allclose([tr.translation for _, _, tr in got], got[0][2].translation)


def test_initialpose_in_another_frame_is_refused_and_in_map_reinitialises(ros) -> None:
    node = make_node(ros)
    probe = Probe(ros, "probe_init")
    t0 = node.get_clock().now().nanoseconds * 1e-9
    _feed_odometry(ros, probe, node, t0, t0 + 0.5)
    assert ros.spin_until(lambda: probe.initialpose.get_subscription_count() > 0)
    msg = PoseWithCovarianceStamped()
    msg.header.frame_id = "odom"
    msg.header.stamp = sec_to_stamp(t0 + 0.5)
    target = Transform(yaw_to_rotation(0.3), np.array([2.0, -1.0, 0.0]))
    msg.pose.pose = transform_to_pose(target)
    probe.initialpose.publish(msg)
    assert ros.spin_until(lambda: len(node.localization.refusals) == 1)
    assert "'odom'" in node.localization.refusals[0] and "'map'" in node.localization.refusals[0]
    assert not node.localization.estimator.initialized
    msg.header.frame_id = "map"
    cov = np.zeros((6, 6))
    cov[0, 0] = cov[1, 1] = 0.25
    cov[5, 5] = 0.07
    msg.pose.covariance = [float(x) for x in cov.reshape(36)]  # as RViz sends it: z, roll, pitch zero
    probe.initialpose.publish(msg)
    assert ros.spin_until(lambda: node.localization.estimator.initialized)
    st = node.localization.estimator.state_at(t0 + 0.5)
    assert np.allclose(st.base_in_map.translation, target.translation)
    assert np.all(np.linalg.eigvalsh(st.covariance) > 0)
    # map->odom follows: map->base_link at the stamp times the odometry's inverse.
    expect = target @ odom_pose(t0 + 0.5, t0).inverse()
    assert np.allclose(node.localization.map_to_odom.translation, expect.translation, atol=1e-9)


def test_bad_frame_parameters_are_rejected(ros) -> None:
    node = make_node(ros)
    for name, value, reason in (
        ("odom_frame", "map", "must differ"),
        ("base_frame", "", "non-empty"),
        ("odom_frame", "/odom", "leading"),
    ):
        res = node.set_parameters_atomically([Parameter(name, value=value)])
        assert not res.successful and reason in res.reason
    res = node.set_parameters_atomically([Parameter("base_frame", value="base_footprint")])
    assert res.successful and node.localization.config.base_frame == "base_footprint"


def test_mount_from_tf_static_is_used_and_a_disagreement_named(ros) -> None:
    from minebl_ros.ros.tf import StaticTFBroadcaster, make_stamped

    node = make_node(ros)
    probe = Probe(ros, "probe_mount")
    mount = Transform.from_xyzquat(CAMERA_IN_BASE)
    moved = Transform(mount.rotation, mount.translation + np.array([0.0, 0.02, 0.0]))
    StaticTFBroadcaster(probe.node).send(make_stamped("base_link", "camera_color_optical_frame", 0.0, moved))
    loc = node.localization
    assert ros.spin_until(lambda: loc.tf.buffer.can_transform("base_link", "camera_color_optical_frame"))
    used = loc.mount("camera_color_optical_frame")
    assert np.allclose(used.translation, moved.translation)
    assert "mount" in loc._warned
    # A frame with no TF for it falls back to camera_in_base.
    assert np.allclose(loc.mount("other_optical_frame").translation, mount.translation)
