"""pose_solver_node in-process: anchor-map parameters (rejections, runtime updates) and pose output."""

from __future__ import annotations

import numpy as np
import pytest
from geometry_msgs.msg import PoseWithCovarianceStamped
from rclpy.parameter import Parameter
from std_msgs.msg import Header
from visualization_msgs.msg import Marker, MarkerArray

from minebl_msgs.msg import AnchorMap, RangeArray, TargetArray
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
)

IDS = ["A1", "A2", "A3", "A4", "A5", "A6"]
POS = [3, 2.4, 1.0, 5, -2.4, 2.0, 7, 2.4, 2.5, 9, -2.4, 0.8, 6, 0, 2.9, 8, 1.0, 2.9]
CAMERA_IN_BASE = [0.2, 0.0, 0.5, -0.5, 0.5, -0.5, 0.5]


def make_node(ros):
    overrides = [
        Parameter("anchor_ids", value=IDS),
        Parameter("anchor_positions", value=[float(x) for x in POS]),
        Parameter("camera_in_base", value=CAMERA_IN_BASE),
        Parameter("autostart", value=True),
    ]
    return ros.add(PoseSolverNode(context=ros.context, parameter_overrides=overrides))


@pytest.mark.parametrize(
    ("ids", "flat", "reason"),
    [
        (IDS[:5], POS, "anchor"),
        (IDS, POS[:-1], "multiple of 3"),
        (IDS, POS[:-1] + [float("nan")], "NaN"),
        (["A1", "A1", "A3", "A4", "A5", "A6"], POS, "duplicate"),
        (IDS, POS[:-1] + [float("inf")], "inf"),
        (IDS, POS[:3] + POS[:3] + POS[6:], "A1"),
        (IDS[:5] + [""], POS, "empty"),
        (IDS[:3], POS[:9], "4"),
    ],
)
def test_invalid_anchor_map_rejected_and_previous_kept(ros, ids, flat, reason) -> None:
    node = make_node(ros)
    before = node._params.snapshot.anchors
    results = node.set_parameters_atomically(
        [Parameter("anchor_ids", value=ids), Parameter("anchor_positions", value=[float(x) for x in flat])]
    )
    assert not results.successful
    assert reason.lower() in results.reason.lower()
    assert node._params.snapshot.anchors == before


@pytest.mark.parametrize("removed", ["wls", "wcentroid"])
def test_removed_solver_method_alias_is_rejected_naming_the_valid_ones(ros, removed) -> None:
    node = make_node(ros)
    results = node.set_parameters_atomically([Parameter("solver_method", value=removed)])
    assert not results.successful
    assert f"solver_method '{removed}' is unknown" in results.reason
    assert "robust, ls, weighted_centroid, centroid, trilateration" in results.reason
    assert node._params.snapshot.method == "robust"


def test_valid_map_at_runtime_is_republished(ros) -> None:
    node = make_node(ros)
    got: list[AnchorMap] = []
    probe = ros.add(rclpy_node(ros, "probe_anchors"))
    probe.create_subscription(AnchorMap, "/minebl/anchors", got.append, qos.LATCHED)
    assert ros.spin_until(lambda: len(got) >= 1)
    assert [a.id for a in got[-1].anchors] == IDS
    new_pos = [float(x) + 1.0 for x in POS]
    res = node.set_parameters_atomically([Parameter("anchor_positions", value=new_pos)])
    assert res.successful, res.reason
    assert ros.spin_until(lambda: len(got) >= 2)
    assert got[-1].anchors[0].position.x == pytest.approx(POS[0] + 1.0)


def rclpy_node(ros, name):
    from rclpy.node import Node

    return Node(name, context=ros.context)


def synthetic_ranges(base: Transform, target_map: np.ndarray, sigma: float, rng) -> RangeArray:
    cam = base @ Transform.from_xyzquat(CAMERA_IN_BASE)
    anchors = np.reshape(POS, (-1, 3)).astype(float)
    cov = np.eye(3) * sigma**2
    msg = RangeArray(header=Header(frame_id="camera_color_optical_frame", stamp=sec_to_stamp(12.5)))
    pts = cam.inverse().apply(anchors) + rng.normal(scale=sigma, size=anchors.shape)
    tgt = cam.inverse().apply(target_map) + rng.normal(scale=sigma, size=3)
    for i, p in zip(IDS, pts, strict=True):
        msg.nodes.append(node_point_msg(i, NodeMeasurement(0.0, 0.0, p, cov, 20)))
        r = point_range(p, cov)
        msg.ranges.append(node_range_msg(i, "camera", r.range, r.variance))
    msg.nodes.append(node_point_msg("target_1", NodeMeasurement(0.0, 0.0, tgt, cov, 20)))
    for i, p in zip(IDS, pts, strict=True):
        r = point_range(p, cov, tgt, cov)
        msg.ranges.append(node_range_msg(i, "target_1", r.range, r.variance))
    return msg


def test_pose_and_target_from_ranges(ros) -> None:
    make_node(ros)
    probe = ros.add(rclpy_node(ros, "probe_pose"))
    poses: list[PoseWithCovarianceStamped] = []
    targets: list[TargetArray] = []
    probe.create_subscription(PoseWithCovarianceStamped, "/minebl/pose", poses.append, qos.RELIABLE)
    probe.create_subscription(TargetArray, "/minebl/targets", targets.append, qos.RELIABLE)
    markers: list[MarkerArray] = []
    probe.create_subscription(MarkerArray, "/minebl/markers", markers.append, qos.RELIABLE)
    pub = probe.create_publisher(RangeArray, "/minebl/ranges", qos.RELIABLE)
    base = Transform(yaw_to_rotation(0.15), np.array([1.5, 0.3, 0.0]))
    target = np.array([6.5, -0.5, 1.4])
    msg = synthetic_ranges(base, target, 0.01, np.random.default_rng(1))
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0)
    pub.publish(msg)
    assert ros.spin_until(lambda: bool(poses) and bool(targets))
    est = pose_to_transform(poses[0].pose.pose)
    assert poses[0].header.frame_id == "map"
    assert poses[0].header.stamp == msg.header.stamp
    assert np.linalg.norm(est.translation - base.translation) < 0.05
    assert abs(est.yaw() - base.yaw()) < np.radians(1.5)
    cov = np.reshape(poses[0].pose.covariance, (6, 6))
    assert np.all(np.linalg.eigvalsh(cov) > 0)
    t = targets[0].targets[0]
    assert t.id == "target_1" and t.num_anchors == 6
    assert np.linalg.norm([t.position.x - target[0], t.position.y - target[1], t.position.z - target[2]]) < 0.08
    assert ros.spin_until(lambda: bool(markers))
    kinds = {(m.ns, m.type) for m in markers[0].markers}
    assert ("robot", Marker.ARROW) in kinds and ("targets", Marker.SPHERE) in kinds


def test_too_few_anchors_publishes_nothing(ros) -> None:
    make_node(ros)
    probe = ros.add(rclpy_node(ros, "probe_few"))
    poses: list = []
    probe.create_subscription(PoseWithCovarianceStamped, "/minebl/pose", poses.append, qos.RELIABLE)
    pub = probe.create_publisher(RangeArray, "/minebl/ranges", qos.RELIABLE)
    rng = np.random.default_rng(2)
    few = synthetic_ranges(Transform.identity(), np.array([5.0, 0, 1]), 0.01, rng)
    keep = {"A1", "A2", "A3"}
    few.nodes = [n for n in few.nodes if n.id in keep]
    few.ranges = [r for r in few.ranges if r.anchor_id in keep]
    few.header.stamp = sec_to_stamp(1.0)
    full = synthetic_ranges(Transform.identity(), np.array([5.0, 0, 1]), 0.01, rng)
    full.header.stamp = sec_to_stamp(2.0)
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0)
    pub.publish(few)
    pub.publish(full)
    assert ros.spin_until(lambda: bool(poses))
    # Reliable and in order: had the three-anchor frame produced a pose, it would come first.
    assert poses[0].header.stamp.sec == 2


def test_diagnostics_stale_within_1s_of_input_stopping_and_no_stale_pose(ros) -> None:
    import time

    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

    from minebl_ros.ros.convert import ns_to_stamp, stamp_to_ns

    node = make_node(ros)
    probe = ros.add(rclpy_node(ros, "probe_stale"))
    poses: list[tuple[float, PoseWithCovarianceStamped]] = []
    statuses: list[tuple[float, DiagnosticStatus]] = []
    probe.create_subscription(
        PoseWithCovarianceStamped, "/minebl/pose", lambda m: poses.append((time.monotonic(), m)), qos.RELIABLE
    )

    def on_diag(msg: DiagnosticArray) -> None:
        statuses.extend((time.monotonic(), s) for s in msg.status if s.name == "pose_solver_node: pose")

    probe.create_subscription(DiagnosticArray, "/diagnostics", on_diag, qos.RELIABLE)
    pub = probe.create_publisher(RangeArray, "/minebl/ranges", qos.RELIABLE)
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0)
    rng = np.random.default_rng(5)
    sent: list[float] = []

    def feed() -> None:  # a 30 Hz camera, for 1 s
        if len(sent) < 30:
            msg = synthetic_ranges(Transform.identity(), np.array([5.0, 0, 1]), 0.01, rng)
            msg.header.stamp = ns_to_stamp(node.get_clock().now().nanoseconds)
            pub.publish(msg)
            sent.append(time.monotonic())

    timer = probe.create_timer(1.0 / 30.0, feed)
    assert ros.spin_until(lambda: len(sent) == 30 and len(poses) == 30, timeout=10.0)
    timer.cancel()
    stopped = sent[-1]
    ok = [s for t, s in statuses if t < stopped and s.level == DiagnosticStatus.OK]
    assert ok, [(s.level, s.message) for _, s in statuses]
    values = {kv.key: kv.value for kv in ok[-1].values}
    assert int(values["anchors visible"]) == 6 and float(values["solver residual (m)"]) < 0.05
    assert float(values["in /minebl/ranges (Hz)"]) > 20 and float(values["out /minebl/pose (Hz)"]) > 20
    assert "processing median (ms)" in values
    assert ros.spin_until(lambda: any(s.level == DiagnosticStatus.STALE for t, s in statuses if t > stopped), 2.0)
    stale_at = next(t for t, s in statuses if t > stopped and s.level == DiagnosticStatus.STALE)
    assert stale_at - stopped < 1.0, f"STALE {stale_at - stopped:.2f} s after the input stopped"
    # Nothing published after the input stopped, and a late frame arriving now is not turned into a pose.
    late = synthetic_ranges(Transform.identity(), np.array([5.0, 0, 1]), 0.01, rng)
    late.header.stamp = ns_to_stamp(stamp_to_ns(poses[-1][1].header.stamp) - 1_000_000_000)
    pub.publish(late)
    assert ros.spin_until(lambda: "stale_input" in node.health.faults)
    assert len(poses) == 30 and all(t <= stopped + 0.2 for t, _ in poses)
