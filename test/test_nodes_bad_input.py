"""Bad input to ranging_node and pose_solver_node: each case keeps the node up, logs a throttled message
naming the fault (NodeHealth.logged holds what went to the log), publishes nothing computed from it, and
the next good input is processed as usual.

ranging_node's inputs are handed to its subscription callbacks directly (the DDS wiring is covered by
test_nodes_ranging), so each bad message is processed before the good one that follows; its output is
received over DDS, reliable and in order, so a range message computed from the bad input would arrive
before the good one's.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import pytest
from geometry_msgs.msg import PoseWithCovarianceStamped
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message
from sensor_msgs.msg import CameraInfo, Image
from simdata import bundled_anchors, default_simulator
from std_msgs.msg import Header

from minebl_msgs.msg import NodeDetection, NodeDetectionArray, RangeArray
from minebl_ros.nodes.ranging_node import RangingNode
from minebl_ros.ros import diagnostics as diag
from minebl_ros.ros import qos
from minebl_ros.ros.convert import (
    anchor_map_msg,
    intrinsics_to_camera_info,
    ns_to_stamp,
    numpy_to_image,
    stamp_to_ns,
)

T0 = 100_000_000_000  # stamps start at 100 s
PERIOD = 33_333_333


@lru_cache(maxsize=8)
def sim_frame(k: int):
    f = default_simulator().frame(k)
    return f, f.depth_mm.copy()


def header(stamp_ns: int) -> Header:
    return Header(frame_id="camera_color_optical_frame", stamp=ns_to_stamp(stamp_ns))


def frame_msgs(k: int, stamp_ns: int):
    f, mm = sim_frame(k)
    h = header(stamp_ns)
    depth = numpy_to_image(mm, "16UC1", h)
    info = intrinsics_to_camera_info(default_simulator().intrinsics, h)
    det = NodeDetectionArray(header=h)
    det.detections = [NodeDetection(u=n.u, v=n.v, radius=n.radius_px, score=1.0, label="node") for n in f.visible]
    return det, depth, info


class RangingRig:
    def __init__(self, ros) -> None:
        sim = default_simulator()
        f, _ = sim_frame(45)
        overrides = [
            Parameter("initial_pose", value=f.base_in_map.to_xyzquat().tolist()),
            Parameter("camera_in_base", value=list(sim.scenario.camera_in_base)),
        ]
        self.ros = ros
        self.node = ros.add(RangingNode(context=ros.context, parameter_overrides=overrides))
        self.node._on_anchors(anchor_map_msg(bundled_anchors(), Header(frame_id="map")))
        probe = ros.add(Node("probe_bad_rng", context=ros.context))
        self.got: list[RangeArray] = []
        probe.create_subscription(RangeArray, "/minebl/ranges", self.got.append, qos.RELIABLE)
        assert ros.spin_until(lambda: self.node._pub.get_subscription_count() > 0)
        self.k = 45
        self.stamp = T0

    def send(self, det=None, depth=None, info=None) -> None:
        n = self.node
        if depth is not None:  # as its raw subscription receives it
            n._on_serialized_depth(serialize_message(depth))
        if info is not None:
            n._on_info(info)
        if det is not None:
            n._on_det(det)

    def good(self, stamp_ns: int | None = None) -> int:
        """Send the next good frame; returns its stamp."""
        self.stamp = stamp_ns if stamp_ns is not None else self.stamp + PERIOD
        self.k = 45 + (self.k - 44) % 4
        self.send(*frame_msgs(self.k, self.stamp))
        return self.stamp

    def next_ranges(self, stamp_ns: int, before: int) -> RangeArray:
        assert self.ros.spin_until(lambda: len(self.got) > before), "no ranges for the good frame"
        msg = self.got[before]
        assert stamp_to_ns(msg.header.stamp) == stamp_ns, "ranges computed from the bad input were published"
        return msg

    def fault_logged(self, key: str, text: str) -> None:
        assert key in self.node.health.faults, f"fault '{key}' not recorded: {list(self.node.health.faults)}"
        logged = [m for m in self.node.health.logged if f"[{key}," in m]
        assert logged and text in logged[-1], f"log for '{key}' does not say '{text}': {logged}"


@pytest.fixture
def rig(ros) -> RangingRig:
    r = RangingRig(ros)
    s = r.good()
    r.next_ranges(s, 0)
    return r


def _bad_then_good(rig: RangingRig, send_bad, key: str, text: str) -> None:
    before = len(rig.got)
    send_bad()
    rig.fault_logged(key, text)
    s = rig.good()
    msg = rig.next_ranges(s, before)
    assert len([n for n in msg.nodes if n.id in bundled_anchors().ids]) >= 4  # fully recovered
    # Throttled: the same fault again is counted, not logged again.
    n_logged = len(rig.node.health.logged)
    send_bad()
    assert rig.node.health.faults[key].count >= 2 and len(rig.node.health.logged) == n_logged


def _with(stamp_ns: int, **replace):
    det, depth, info = frame_msgs(45, stamp_ns)
    msgs = {"det": det, "depth": depth, "info": info}
    msgs.update(replace)
    return msgs


def bad_depth(make):
    """A frame whose depth image is replaced by make(header)."""

    def build(rig: RangingRig):
        def send():
            rig.stamp += PERIOD
            m = _with(rig.stamp)
            m["depth"] = make(m["depth"].header)
            rig.send(**m)

        return send

    return build


def bad_info(make):
    def build(rig: RangingRig):
        def send():
            rig.stamp += PERIOD
            m = _with(rig.stamp)
            m["info"] = make(m["info"])
            rig.send(**m)

        return send

    return build


def _zero_info(info: CameraInfo) -> CameraInfo:
    return CameraInfo(header=info.header)


def _half_info(info: CameraInfo) -> CameraInfo:
    info.width, info.height = info.width // 2, info.height // 2
    return info


H, W = 480, 848
CASES = {
    "encoding rgb8 as depth": (
        bad_depth(lambda h: numpy_to_image(np.zeros((H, W, 3), np.uint8), "rgb8", h)),
        "encoding",
        "depth image encoding 'rgb8' is not accepted",
    ),
    "encoding 8UC3": (
        bad_depth(lambda h: Image(header=h, height=H, width=W, encoding="8UC3", step=3 * W, data=bytes(3 * W * H))),
        "encoding",
        "'8UC3'",
    ),
    "depth and camera_info sizes differ": (bad_info(_half_info), "size_mismatch", "does not match its camera_info"),
    "all-zero camera_info": (bad_info(_zero_info), "camera_info", "camera_info is empty"),
    "NaN depth": (
        bad_depth(lambda h: numpy_to_image(np.full((H, W), np.nan, np.float32), "32FC1", h)),
        "no_depth",
        "no valid reading",
    ),
    "inf depth": (
        bad_depth(lambda h: numpy_to_image(np.full((H, W), np.inf, np.float32), "32FC1", h)),
        "no_depth",
        "no valid reading",
    ),
    "all-zero depth": (
        bad_depth(lambda h: numpy_to_image(np.zeros((H, W), np.uint16), "16UC1", h)),
        "no_depth",
        "all zero, NaN or inf",
    ),
    "empty depth image": (
        bad_depth(lambda h: Image(header=h, height=0, width=0, encoding="16UC1", step=0, data=b"")),
        "empty_image",
        "depth image is empty (0x0)",
    ),
    "oversized depth image": (
        bad_depth(lambda h: Image(header=h, height=4000, width=6000, encoding="16UC1", step=12000, data=b"")),
        "oversized_image",
        "6000x4000",
    ),
    "truncated depth data": (
        bad_depth(lambda h: Image(header=h, height=H, width=W, encoding="16UC1", step=2 * W, data=bytes(100))),
        "size_mismatch",
        "100 bytes of data",
    ),
}


@pytest.mark.parametrize("case", list(CASES))
def test_ranging_bad_frame_refused_by_name_and_recovers(rig, case) -> None:
    build, key, text = CASES[case]
    _bad_then_good(rig, build(rig), key, text)


def test_ranging_accepts_32fc1_metres_like_16uc1_mm(rig) -> None:
    before = len(rig.got)
    rig.stamp += PERIOD
    m = _with(rig.stamp)
    mm = sim_frame(45)[1]
    metres = np.where(mm > 0, mm.astype(np.float32) / 1000.0, np.nan).astype(np.float32)
    m["depth"] = numpy_to_image(metres, "32FC1", m["depth"].header)
    rig.send(**m)
    a = rig.next_ranges(rig.stamp, before)
    s = rig.good(rig.stamp + PERIOD)
    rig.k = 44  # so that good() above sent frame 45 again
    b = rig.next_ranges(s, before + 1)
    pa = {n.id: (n.position.x, n.position.y, n.position.z) for n in a.nodes}
    pb = {n.id: (n.position.x, n.position.y, n.position.z) for n in b.nodes}
    common = set(pa) & set(pb) & set(bundled_anchors().ids)
    assert len(common) >= 4
    for i in common:
        assert np.allclose(pa[i], pb[i], atol=0.05)


def test_ranging_colour_and_depth_of_different_sizes(rig) -> None:
    info = frame_msgs(45, rig.stamp)[2]
    big = CameraInfo(header=info.header, width=1280, height=720, k=[640.0, 0, 640, 0, 640, 360, 0, 0, 1])
    rig.node._on_color_info(big)
    before = len(rig.got)
    rig.good()
    rig.fault_logged("size_mismatch", "colour 1280x720 and depth 848x480 differ in size")
    rig.node._on_color_info(info)
    s = rig.good()
    rig.next_ranges(s, before)


def test_ranging_missing_camera_info_named(rig) -> None:
    before = len(rig.got)
    for _ in range(12):
        rig.stamp += PERIOD
        m = _with(rig.stamp)
        rig.send(det=m["det"], depth=m["depth"])
    rig.fault_logged("unpaired", "waiting for info")
    s = rig.good()
    rig.next_ranges(s, before)


def test_ranging_stale_inputs_not_paired(rig) -> None:
    before = len(rig.got)
    t = rig.stamp + PERIOD
    det, _, _ = frame_msgs(46, t)
    _, depth, info = frame_msgs(46, t + 50_000_000)  # 50 ms apart: beyond the 5 ms slop
    rig.send(det=det, depth=depth, info=info)
    assert len(rig.got) == before and rig.node._sync.last_emitted == rig.stamp
    rig.stamp = t + 50_000_000
    det2, _, _ = frame_msgs(46, rig.stamp)
    rig.send(det=det2)  # the detections the depth belongs to
    rig.next_ranges(rig.stamp, before)


def test_ranging_duplicate_frame_processed_once(rig) -> None:
    before = len(rig.got)
    s = rig.good()
    rig.send(*frame_msgs(rig.k, s))  # the same frame again
    rig.fault_logged("duplicate", "not newer than the last paired frame")
    s2 = rig.good()
    rig.next_ranges(s, before)
    rig.next_ranges(s2, before + 1)


def test_ranging_time_going_back_resets_and_continues(rig) -> None:
    before = len(rig.got)
    for _ in range(3):
        rig.good()
    back = rig.good(T0 - 5_000_000_000)  # the bag loops: 5 s earlier
    rig.fault_logged("time_backwards", "went back")
    for i in range(4):
        assert rig.ros.spin_until(lambda i=i: len(rig.got) > before + i)
    assert stamp_to_ns(rig.got[before + 3].header.stamp) == back
    s = rig.good()
    rig.next_ranges(s, before + 4)


def test_ranging_big_time_jump_resets_tracking(rig) -> None:
    before = len(rig.got)
    s = rig.good(rig.stamp + 30_000_000_000)
    rig.fault_logged("time_jump", "jumped forward 30.0")
    rig.next_ranges(s, before)


def test_ranging_detections_outside_the_image_left_out(rig) -> None:
    before = len(rig.got)
    rig.stamp += PERIOD
    m = _with(rig.stamp)
    good_ids = len(m["det"].detections)
    m["det"].detections += [
        NodeDetection(u=-20.0, v=100.0, radius=5.0, score=1.0, label="node"),
        NodeDetection(u=5000.0, v=100.0, radius=5.0, score=1.0, label="node"),
        NodeDetection(u=float("nan"), v=100.0, radius=5.0, score=1.0, label="node"),
    ]
    rig.send(**m)
    rig.fault_logged("detection_outside", "3 detection(s) outside the 848x480 image")
    msg = rig.next_ranges(rig.stamp, before)
    assert 4 <= len(msg.nodes) <= good_ids
    assert all(0 <= n.u < W and 0 <= n.v < H for n in msg.nodes)


# ---------------------------------------------------------------------------------------------
# pose_solver_node


@pytest.fixture
def solver(ros):
    from test_nodes_pose_solver import make_node

    node = make_node(ros)
    probe = ros.add(Node("probe_bad_pose", context=ros.context))
    poses: list[PoseWithCovarianceStamped] = []
    probe.create_subscription(PoseWithCovarianceStamped, "/minebl/pose", poses.append, qos.RELIABLE)
    pub = probe.create_publisher(RangeArray, "/minebl/ranges", qos.RELIABLE)
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0 and node._pose_pub.get_subscription_count() > 0)
    return node, pub, poses


def _ranges(stamp_ns: int, seed: int = 3) -> RangeArray:
    from test_nodes_pose_solver import synthetic_ranges

    from minebl_ros.core.transforms import Transform

    msg = synthetic_ranges(Transform.identity(), np.array([5.0, 0, 1]), 0.01, np.random.default_rng(seed))
    msg.header.stamp = ns_to_stamp(stamp_ns)
    return msg


def _now_ns(node) -> int:
    return node.get_clock().now().nanoseconds


def _solver_bad_then_good(ros, solver, bad: RangeArray, key: str, text: str) -> None:
    node, pub, poses = solver
    pub.publish(bad)
    assert ros.spin_until(lambda: key in node.health.faults), list(node.health.faults)
    assert any(f"[{key}," in m and text in m for m in node.health.logged), list(node.health.logged)
    good = _ranges(_now_ns(node))
    pub.publish(good)
    assert ros.spin_until(lambda: bool(poses))
    assert poses[0].header.stamp == good.header.stamp, "a pose computed from the bad ranges was published"


def test_solver_nan_ranges_refused(ros, solver) -> None:
    bad = _ranges(_now_ns(solver[0]))
    bad.nodes[0].position.x = float("nan")
    _solver_bad_then_good(ros, solver, bad, "bad_ranges", "NaN or inf")


def test_solver_non_positive_definite_covariance_refused(ros, solver) -> None:
    bad = _ranges(_now_ns(solver[0]))
    for n in bad.nodes:
        n.covariance = [-1.0, 0, 0, 0, -1.0, 0, 0, 0, -1.0]
    _solver_bad_then_good(ros, solver, bad, "solver_input", "positive definite")


def test_solver_stale_ranges_refused(ros, solver) -> None:
    node, pub, poses = solver
    for k in range(3):  # the usual lag
        pub.publish(_ranges(_now_ns(node)))
        assert ros.spin_until(lambda k=k: len(poses) > k)
    poses.clear()
    _solver_bad_then_good(ros, solver, _ranges(_now_ns(node) - 2_000_000_000), "stale_input", "later than it should")


def test_solver_too_few_anchors_is_a_reason_not_a_crash(ros, solver) -> None:
    node, pub, poses = solver
    few = _ranges(_now_ns(node))
    keep = {"A1", "A2", "A3"}
    few.nodes = [n for n in few.nodes if n.id in keep]
    few.ranges = [r for r in few.ranges if r.anchor_id in keep]
    pub.publish(few)
    assert ros.spin_until(lambda: "3 anchors identified, 4 needed" in node.health.reason)
    level, message = node.health.level()
    assert level == diag.WARN and "4 needed" in message
    pub.publish(_ranges(_now_ns(node)))
    assert ros.spin_until(lambda: bool(poses))
    assert node.health.level()[0] == diag.OK


# ---------------------------------------------------------------------------------------------
# detector_node


@pytest.fixture
def detector(ros):
    from minebl_ros.nodes.detector_node import DetectorNode

    node = ros.add(DetectorNode(context=ros.context))
    probe = ros.add(Node("probe_bad_det", context=ros.context))
    got: list[NodeDetectionArray] = []
    probe.create_subscription(NodeDetectionArray, "/minebl/detections", got.append, qos.RELIABLE)
    assert ros.spin_until(lambda: node._pub.get_subscription_count() > 0)
    return node, got


def _color(stamp_ns: int, encoding: str = "rgb8") -> Image:
    f, _ = sim_frame(45)
    rgb = f.color
    arr = {"rgb8": rgb, "bgr8": rgb[:, :, ::-1], "mono8": rgb.mean(axis=2).astype(np.uint8)}[encoding]
    return numpy_to_image(arr, encoding, header(stamp_ns))


DETECTOR_CASES = {
    "yuv422": (Image(height=H, width=W, encoding="yuv422", step=2 * W, data=bytes(2 * W * H)), "encoding", "yuv422"),
    "depth as colour": (
        Image(height=H, width=W, encoding="16UC1", step=2 * W, data=bytes(2 * W * H)),
        "encoding",
        "'16UC1' is not accepted",
    ),
    "empty": (Image(height=0, width=0, encoding="rgb8", step=0, data=b""), "empty_image", "0x0"),
    "oversized": (
        Image(height=4000, width=8000, encoding="rgb8", step=24000, data=b""),
        "oversized_image",
        "8000x4000",
    ),
    "truncated": (Image(height=H, width=W, encoding="rgb8", step=3 * W, data=bytes(99)), "size_mismatch", "99 bytes"),
}


@pytest.mark.parametrize("case", list(DETECTOR_CASES))
def test_detector_bad_image_refused_by_name_and_recovers(ros, detector, case) -> None:
    node, got = detector
    bad, key, text = DETECTOR_CASES[case]
    bad.header = header(T0)
    node._on_serialized_image(serialize_message(bad))  # as its raw subscription receives it
    assert key in node.health.faults
    assert any(f"[{key}," in m and text in m for m in node.health.logged), list(node.health.logged)
    good = _color(T0 + PERIOD)
    node._on_serialized_image(serialize_message(good))
    assert ros.spin_until(lambda: bool(got))
    assert got[0].header.stamp == good.header.stamp and len(got[0].detections) >= 4


def test_undecodable_image_bytes_are_refused_and_the_nodes_recover(ros, rig, detector) -> None:
    """Bytes that are no Image (a raw publisher's garbage, a truncated sample) on either camera topic."""
    node, got = detector
    good = serialize_message(_color(T0))
    for junk in (b"", b"\x00\x01\x00\x00" + b"\xff" * 40, good[: len(good) // 2]):
        node._on_serialized_image(junk)
        assert "bad_image" in node.health.faults
        assert any("cannot be decoded" in m for m in node.health.logged), list(node.health.logged)
        rig.node._on_serialized_depth(junk)
        assert "bad_frame" in rig.node.health.faults
    node._on_serialized_image(good)
    assert ros.spin_until(lambda: bool(got))
    assert got[0].header.stamp == header(T0).stamp and len(got) == 1
    before = len(rig.got)
    stamp = rig.good()
    rig.next_ranges(stamp, before)


def test_detector_accepts_bgr8_and_mono8(ros, detector) -> None:
    node, got = detector
    for k, enc in enumerate(("rgb8", "bgr8", "mono8")):
        node._on_image(_color(T0 + k * PERIOD, enc))
    assert ros.spin_until(lambda: len(got) == 3)
    uv = [sorted((round(d.u), round(d.v)) for d in m.detections) for m in got]
    assert uv[0] == uv[1], "bgr8 must give the rgb8 detections (channels reordered)"
    assert len(uv[2]) >= 4
    assert not node.health.faults


def test_every_node_reports_its_fault_on_diagnostics(ros, rig, detector) -> None:
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

    seen: dict[str, DiagnosticStatus] = {}
    probe = ros.add(Node("probe_diag", context=ros.context))
    probe.create_subscription(
        DiagnosticArray, "/diagnostics", lambda m: seen.update({s.name: s for s in m.status}), qos.RELIABLE
    )
    node, _ = detector
    node._on_image(DETECTOR_CASES["yuv422"][0])
    rig.stamp += PERIOD
    m = _with(rig.stamp)
    m["depth"] = numpy_to_image(np.zeros((H, W), np.uint16), "16UC1", m["depth"].header)
    rig.send(**m)
    want = {"detector_node: detector": "yuv422", "ranging_node: ranging": "no valid reading"}
    assert ros.spin_until(lambda: all(n in seen and t in seen[n].message for n, t in want.items()), 3.0), {
        n: (s.level, s.message) for n, s in seen.items()
    }
    for name in want:
        assert seen[name].level in (DiagnosticStatus.WARN, DiagnosticStatus.ERROR)
        assert any(kv.key.startswith("fault ") for kv in seen[name].values)
