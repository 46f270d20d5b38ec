"""Time faults, duplicate inputs and a second anchor map, at the nodes (in-process, over DDS).

pose_solver_node gets RangeArrays from a probe publisher; ranging_node gets its inputs handed to its
callbacks (the RangingRig of test_nodes_bad_input) and its output over DDS, reliable and in order.
"""

from __future__ import annotations

import numpy as np
import pytest
from geometry_msgs.msg import PoseWithCovarianceStamped
from rclpy.node import Node
from std_msgs.msg import Header
from test_nodes_bad_input import RangingRig, _now_ns, _ranges, frame_msgs
from test_nodes_pose_solver import IDS, POS, make_node

from minebl_msgs.msg import AnchorMap, RangeArray
from minebl_ros.core.anchors import AnchorMap as CoreAnchorMap
from minebl_ros.nodes.ranging_node import RangingNode
from minebl_ros.ros import diagnostics as diag
from minebl_ros.ros import qos
from minebl_ros.ros.convert import anchor_map_msg, ns_to_stamp, stamp_to_ns, transform_to_pose

S = 1_000_000_000


@pytest.fixture
def solver(ros):
    node = make_node(ros)
    node.taken = [0]  # ranges messages taken by the node, refused or not
    count = node.health.input

    def counting(topic: str) -> None:
        node.taken[0] += 1
        count(topic)

    node.health.input = counting
    probe = ros.add(Node("probe_reliability", context=ros.context))
    poses: list[PoseWithCovarianceStamped] = []
    probe.create_subscription(PoseWithCovarianceStamped, "/minebl/pose", poses.append, qos.RELIABLE)
    pub = probe.create_publisher(RangeArray, "/minebl/ranges", qos.RELIABLE)
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0 and node._pose_pub.get_subscription_count() > 0)
    return node, pub, poses


def _inputs(node) -> int:
    return node.taken[0]


def _publish_each(ros, node, pub, stamps: list[int], seed: int = 10) -> None:
    for k, s in enumerate(stamps):
        n0 = _inputs(node)
        pub.publish(_ranges(s, seed=seed + k))
        assert ros.spin_until(lambda n0=n0: _inputs(node) > n0), "the pose solver did not take the ranges"


def _poses_for(ros, poses, stamps: list[int]) -> list[int]:
    want = set(stamps)  # some of them are meant to get no pose: wait at most 5 s for all
    ros.spin_until(lambda: want <= {stamp_to_ns(p.header.stamp) for p in poses}, timeout=5.0)
    return [stamp_to_ns(p.header.stamp) for p in poses]


def test_solver_one_future_frame_refused_and_every_later_frame_solved(ros, solver) -> None:
    node, pub, poses = solver
    t = _now_ns(node)
    _publish_each(ros, node, pub, [t + k * S // 10 for k in range(3)])
    future = _now_ns(node) + 3600 * S
    _publish_each(ros, node, pub, [future])
    assert "future_stamp" in node.health.faults
    after = [_now_ns(node) + k * S // 30 for k in range(8)]
    _publish_each(ros, node, pub, after)
    got = _poses_for(ros, poses, after)
    assert future not in got, "a pose was published with the future stamp"
    assert set(after) <= set(got), f"{len(set(after) - set(got))} of 8 valid frames after the glitch got no pose"


@pytest.mark.parametrize("back_s", [20.0, 3600.0])
def test_solver_time_going_back_costs_at_most_one_frame(ros, solver, back_s: float) -> None:
    node, pub, poses = solver
    t = _now_ns(node)
    _publish_each(ros, node, pub, [t + k * S // 10 for k in range(5)])
    t0 = _now_ns(node) - int(back_s * S)  # a bag loop / a second `minebl play` into running nodes
    loop = [t0 + k * S // 10 for k in range(8)]
    _publish_each(ros, node, pub, loop)
    got = set(_poses_for(ros, poses, loop[1:]))
    assert set(loop[1:]) <= got, f"after time went back {back_s} s: {len(set(loop[1:]) - got)} of 7 frames unsolved"
    assert "time_backwards" in node.health.faults


@pytest.mark.parametrize("copies", [2, 1000])
def test_solver_duplicate_node_refused_naming_the_id(ros, solver, copies: int) -> None:
    node, pub, poses = solver
    bad = _ranges(_now_ns(node))
    a1 = next(n for n in bad.nodes if n.id == "A1")
    bad.nodes += [a1] * (copies - 1)
    n0 = _inputs(node)
    pub.publish(bad)
    assert ros.spin_until(lambda: _inputs(node) > n0 and "duplicate" in node.health.faults)
    assert any("[duplicate," in m and f"'A1' appears {copies} times" in m for m in node.health.logged)
    good = _ranges(_now_ns(node))
    pub.publish(good)
    assert ros.spin_until(lambda: bool(poses))
    assert poses[0].header.stamp == good.header.stamp, "a pose computed from the duplicated ranges was published"


@pytest.mark.parametrize("copies", [2, 1000])
def test_solver_duplicate_range_and_copied_point_refused(ros, solver, copies: int) -> None:
    node, pub, poses = solver
    bad = _ranges(_now_ns(node))
    bad.ranges += [bad.ranges[0]] * (copies - 1)
    n0 = _inputs(node)
    pub.publish(bad)
    assert ros.spin_until(lambda: _inputs(node) > n0 and "duplicate" in node.health.faults)
    r = bad.ranges[0]
    assert any(
        f"range anchor '{r.anchor_id}' to '{r.target_id}' appears {copies} times" in m for m in node.health.logged
    )
    copied = _ranges(_now_ns(node), seed=4)
    src = copied.nodes[0]
    clone = type(src)(id="A99", position=src.position, covariance=src.covariance, u=src.u, v=src.v)
    copied.nodes.append(clone)  # the same point under another id
    pub.publish(copied)
    fault = node.health.faults["duplicate"]  # logged once per 5 s: the fault holds the latest message
    assert ros.spin_until(lambda: "same point" in fault.message), fault.message
    assert "'A99'" in fault.message
    assert not poses


# ---------------------------------------------------------------------------------------------
# ranging_node


def test_ranging_future_frame_refused_and_the_next_frames_ranged(ros) -> None:
    rig = RangingRig(ros)
    for k in range(3):  # the usual lag is known after 3 frames
        rig.next_ranges(rig.good(), k)
    before = len(rig.got)
    future = rig.stamp + 3600 * S
    rig.send(*frame_msgs(46, future))
    rig.fault_logged("future_stamp", "ahead of the usual")
    stamps = [rig.good() for _ in range(4)]
    for k, st in enumerate(stamps):
        msg = rig.next_ranges(st, before + k)
        assert len([n for n in msg.nodes if n.id in rig.node._anchors.ids]) >= 4
    assert "time_jump" not in rig.node.health.faults and "time_backwards" not in rig.node.health.faults


def test_ranging_pose_from_the_future_does_not_stop_prediction(ros) -> None:
    rig = RangingRig(ros)
    s = rig.good()
    rig.next_ranges(s, 0)
    msg = PoseWithCovarianceStamped()
    msg.header.stamp = ns_to_stamp(rig.stamp + 3600 * S)
    msg.pose.pose = transform_to_pose(rig.node._params.snapshot.initial_pose)
    msg.pose.covariance = list(np.eye(6).ravel() * 0.01)
    rig.node._on_pose(msg)
    rig.fault_logged("future_pose", "after the last frame")
    track = rig.node._step.identifier.predictor.stamp
    assert track is None or track <= rig.stamp * 1e-9 + 1.0
    s = rig.good()
    rig.next_ranges(s, 1)


# ---------------------------------------------------------------------------------------------
# one anchor map in force


def _other_map() -> CoreAnchorMap:
    return CoreAnchorMap.from_flat(IDS, [float(x) + 0.5 for x in POS])


def _source_map() -> CoreAnchorMap:
    return CoreAnchorMap.from_flat(IDS, [float(x) for x in POS])


def _conflict_reported(ros, ranging) -> bool:
    return ros.spin_until(lambda: "anchor_map_conflict" in ranging.health.faults, timeout=10.0)


def test_conflicting_anchor_map_is_an_error_not_adopted(ros) -> None:
    make_node(ros)
    ranging = ros.add(RangingNode(context=ros.context))
    src = _source_map()
    assert ros.spin_until(lambda: ranging._anchors is not None and ranging._anchors.map_id == src.map_id)
    probe = ros.add(Node("probe_other_map", context=ros.context))
    pub = probe.create_publisher(AnchorMap, "/minebl/anchors", qos.LATCHED)
    pub.publish(anchor_map_msg(_other_map(), Header(frame_id="map")))  # a bag's map, re-latched
    assert _conflict_reported(ros, ranging), list(ranging.health.faults)
    fault = ranging.health.faults["anchor_map_conflict"]
    assert fault.level == diag.ERROR and "/probe_other_map" in fault.message and "not adopted" in fault.message
    ranging.health.input("det")  # with input flowing (else STALE, which outranks every fault)
    assert ranging.health.level()[0] == diag.ERROR
    assert ranging._anchors.map_id == src.map_id


@pytest.fixture
def other_process():
    """A node in a context of its own (its own DDS participant, as `minebl play` would be)."""
    import rclpy
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(context=ctx)
    nodes: list[Node] = []
    try:
        yield lambda name: nodes.append(Node(name, context=ctx)) or nodes[-1]
    finally:
        for n in nodes:
            n.destroy_node()
        rclpy.try_shutdown(context=ctx)


def test_a_map_latched_before_the_ranging_node_starts_loses_to_the_pose_solvers(ros, other_process) -> None:
    probe = other_process("probe_early_map")
    pub = probe.create_publisher(AnchorMap, "/minebl/anchors", qos.LATCHED)
    pub.publish(anchor_map_msg(_other_map(), Header(frame_id="map")))
    make_node(ros)
    ranging = ros.add(RangingNode(context=ros.context))
    src = _source_map()
    assert ros.spin_until(
        lambda: ranging._anchors is not None and ranging._anchors.map_id == src.map_id, timeout=10.0
    ), "the pose solver's map is not the one in force"
    assert _conflict_reported(ros, ranging)
    assert ranging._anchors.map_id == src.map_id


# ---------------------------------------------------------------------------------------------
# a 10,000-anchor map through the parameter call


def test_solver_takes_a_10000_anchor_map_without_an_n_squared_allocation(ros, solver) -> None:
    import tracemalloc

    from rclpy.parameter import Parameter
    from test_reliability_maps import long_mine

    node, pub, poses = solver
    mine = long_mine(10_000 - len(IDS))
    ids = list(IDS) + list(mine.ids)
    flat = [float(x) for x in POS] + (mine.positions + [20.0, 0.0, 0.0]).ravel().tolist()
    params = [Parameter("anchor_ids", value=ids), Parameter("anchor_positions", value=flat)]
    tracemalloc.start()
    try:
        res = node.set_parameters_atomically(params)
        peak = tracemalloc.get_traced_memory()[1] / 1e6
    finally:
        tracemalloc.stop()
    assert res.successful, res.reason
    assert peak < 200, f"{peak:.0f} MB allocated by the parameter call (the N x N x 3 check took 2400 MB)"
    assert len(node._params.snapshot.anchors) == 10_000
    good = _ranges(_now_ns(node))
    pub.publish(good)
    assert ros.spin_until(lambda: any(p.header.stamp == good.header.stamp for p in poses), timeout=20.0)
    assert ros.spin_until(node._map_publisher.idle, timeout=60.0)  # the map's messages, built off the executor


# ---------------------------------------------------------------------------------------------
# a restarted ranging node resumes from the pose solver's latest pose


def test_a_restarted_ranging_node_tracks_from_the_latched_latest_pose(ros, other_process) -> None:
    from rclpy.parameter import Parameter
    from rclpy.serialization import serialize_message
    from simdata import bundled_anchors, default_simulator
    from test_nodes_bad_input import T0, sim_frame

    from minebl_ros.core.transforms import Transform
    from minebl_ros.ros.runtime import LAST_POSE_TOPIC

    sim = default_simulator()
    f, _ = sim_frame(45)
    # the pose solver's latest pose, latched, from before the ranging node (re)started
    solver = other_process("pose_solver_stand_in")
    pub = solver.create_publisher(PoseWithCovarianceStamped, LAST_POSE_TOPIC, qos.LATCHED)
    last = PoseWithCovarianceStamped()
    last.header.stamp = ns_to_stamp(T0 - 100_000_000)
    last.pose.pose = transform_to_pose(f.base_in_map)
    last.pose.covariance = list((np.eye(6) * 0.02**2).ravel())
    pub.publish(last)
    far_dock = Transform(np.eye(3), f.base_in_map.translation + [30.0, 0.0, 0.0])  # the robot left the dock long ago
    node = ros.add(
        RangingNode(
            context=ros.context,
            parameter_overrides=[
                Parameter("initial_pose", value=far_dock.to_xyzquat().tolist()),
                Parameter("camera_in_base", value=list(sim.scenario.camera_in_base)),
            ],
        )
    )
    node._on_anchors(anchor_map_msg(bundled_anchors(), Header(frame_id="map")))
    assert ros.spin_until(lambda: node._step is not None and node._step.identifier.predictor.stamp is not None), (
        "latched latest pose not taken in"
    )
    probe = ros.add(Node("probe_restarted_ranging", context=ros.context))
    got: list[RangeArray] = []
    probe.create_subscription(RangeArray, "/minebl/ranges", got.append, qos.RELIABLE)
    assert ros.spin_until(lambda: node._pub.get_subscription_count() > 0)
    det, depth, info = frame_msgs(45, T0)
    node._on_serialized_depth(serialize_message(depth))
    node._on_info(info)
    node._on_det(det)
    assert ros.spin_until(lambda: bool(got))
    assert len([n for n in got[0].nodes if n.id in bundled_anchors().ids]) >= 4, "first frame not identified"
