"""Conversions between sensor/minebl messages and the core's numpy types (no cv_bridge needed)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from functools import lru_cache
from typing import NamedTuple

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, Pose, PoseStamped, PoseWithCovarianceStamped
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Typestore
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import Header

from minebl_msgs.msg import (
    Anchor,
    AnchorMap,
    NodeDetection,
    NodeDetectionArray,
    NodePoint,
    NodeRange,
    RangeArray,
    Target,
    TargetArray,
)
from minebl_ros.bag.convert import IMAGE_ENCODINGS, BagConversionError, image_to_depth_mm
from minebl_ros.bag.convert import image_to_numpy as image_to_numpy
from minebl_ros.bag.convert import image_to_rgb as image_to_rgb
from minebl_ros.core.anchors import AnchorMap as CoreAnchorMap
from minebl_ros.core.camera_model import CameraIntrinsics, CameraModelError
from minebl_ros.core.labelling import LabelledNode, RangeRecord
from minebl_ros.core.pose import matrix_to_quaternion
from minebl_ros.core.transforms import Transform
from minebl_ros.core.types import NodeMeasurement

# Image decoding is shared with the bag tools (ROS-free, any object with Image's fields).
ConversionError = BagConversionError
"""A message whose content cannot be turned into the core's types."""

SAME_POINT_M = 1e-3
"""Two measured balls closer than this are one point counted twice (distinct balls are a diameter apart)."""


class DuplicateError(ConversionError):
    """A RangeArray that would count one measurement twice: a repeated node id, range or point."""

    fault = "duplicate"


def check_unique(nodes: Sequence[LabelledNode], ranges: Sequence[RangeRecord]) -> None:
    """Raise DuplicateError naming the id when a node id, an (anchor, target) range or a point repeats.

    Counted twice, one measurement would shrink the published covariance as if it were two
    independent ones (a thousand copies: a thousand times too confident).
    """
    seen: dict[str, int] = {}
    for n in nodes:
        seen[n.id] = seen.get(n.id, 0) + 1
    dup = [i for i, k in seen.items() if k > 1]
    if dup:
        raise DuplicateError(f"node id '{dup[0]}' appears {seen[dup[0]]} times in one frame" + _more(dup))
    pairs: dict[tuple[str, str], int] = {}
    for r in ranges:
        key = (r.anchor_id, r.target_id)
        pairs[key] = pairs.get(key, 0) + 1
    dup_r = [k for k, c in pairs.items() if c > 1]
    if dup_r:
        a, t = dup_r[0]
        raise DuplicateError(f"range anchor '{a}' to '{t}' appears {pairs[dup_r[0]]} times in one frame")
    if len(nodes) > 1:
        from scipy.spatial import cKDTree

        pos = np.array([n.measurement.position for n in nodes], dtype=float).reshape(-1, 3)
        if np.all(np.isfinite(pos)):
            close = cKDTree(pos).query_pairs(SAME_POINT_M, output_type="ndarray")
            if len(close):
                i, j = (int(x) for x in close[0])
                raise DuplicateError(
                    f"nodes '{nodes[i].id}' and '{nodes[j].id}' are the same point "
                    f"(closer than {SAME_POINT_M * 1000:.0f} mm): {len(close)} repeated point pair(s)"
                )


def _more(dup: list[str]) -> str:
    return f" (and {len(dup) - 1} more repeated ids: {', '.join(dup[1:4])}...)" if len(dup) > 1 else ""


def stamp_to_sec(stamp: Time) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def stamp_to_ns(stamp: Time) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def ns_to_stamp(ns: int) -> Time:
    return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def sec_to_stamp(t: float) -> Time:
    return ns_to_stamp(int(round(t * 1e9)))


def image_to_depth_m(msg: Image) -> np.ndarray:
    """Depth in metres as float32 (H, W), NaN where there is no reading (16UC1 mm or 32FC1 m)."""
    mm = image_to_depth_mm(msg)
    depth = mm.astype(np.float32) * np.float32(0.001)
    depth[mm == 0] = np.nan
    return depth


class RawImage(NamedTuple):
    """A sensor_msgs/Image decoded from its serialized form: Image's fields, ``data`` a uint8 array."""

    header: Header
    height: int
    width: int
    encoding: str
    is_bigendian: int
    step: int
    data: np.ndarray


@lru_cache(maxsize=1)
def _jazzy_types() -> Typestore:
    return get_typestore(Stores.ROS2_JAZZY)


def image_from_cdr(data: bytes) -> RawImage:
    """An Image from a raw subscription's CDR bytes, by rosbags' deserialiser.

    For camera images on the critical path: rclpy's conversion of an 848x480 rgb8 Image into a
    Python message took 0.77 ms here, rosbags' 0.07 ms, and the pixels come as the numpy array the
    nodes decode anyway.
    """
    try:
        m = _jazzy_types().deserialize_cdr(data, "sensor_msgs/msg/Image")
    except SerdeError as exc:
        raise ConversionError(f"image message cannot be decoded ({len(data)} bytes): {exc}") from exc
    stamp = Time(sec=int(m.header.stamp.sec), nanosec=int(m.header.stamp.nanosec))
    return RawImage(
        Header(stamp=stamp, frame_id=m.header.frame_id),
        int(m.height),
        int(m.width),
        m.encoding,
        int(m.is_bigendian),
        int(m.step),
        np.asarray(m.data, dtype=np.uint8),
    )


def handle_serialized_image(
    data: bytes, handler: Callable[[RawImage], None], refuse: Callable[[ConversionError], None]
) -> None:
    """A raw image subscription's bytes: decoded (:func:`image_from_cdr`) and handed to ``handler``, or
    ``refuse`` told why they are no Image."""
    try:
        msg = image_from_cdr(data)
    except ConversionError as exc:
        refuse(exc)
        return
    handler(msg)


def numpy_to_image(arr: np.ndarray, encoding: str, header: Header) -> Image:
    dtype, channels = IMAGE_ENCODINGS[encoding]
    a = np.ascontiguousarray(arr, dtype=dtype)
    msg = Image()
    msg.header = header
    msg.height, msg.width = int(a.shape[0]), int(a.shape[1])
    msg.encoding = encoding
    msg.is_bigendian = 0
    msg.step = msg.width * channels * a.dtype.itemsize
    msg.data = a.tobytes()
    return msg


def camera_info_to_intrinsics(msg: CameraInfo) -> CameraIntrinsics:
    k = np.asarray(msg.k, dtype=float)
    if msg.width == 0 or msg.height == 0 or not np.any(k):
        raise ConversionError("camera_info is empty (zero size or all-zero K)")
    dist = tuple(float(d) for d in msg.d[:5]) if len(msg.d) >= 5 else (0.0,) * 5
    try:
        return CameraIntrinsics(int(msg.width), int(msg.height), k[0], k[4], k[2], k[5], dist)
    except CameraModelError as exc:
        raise ConversionError(f"camera_info is invalid: {exc}") from exc


def intrinsics_to_camera_info(intr: CameraIntrinsics, header: Header) -> CameraInfo:
    msg = CameraInfo()
    msg.header = header
    msg.width, msg.height = intr.width, intr.height
    msg.distortion_model = "plumb_bob"
    msg.d = [float(x) for x in intr.distortion]
    msg.k = [intr.fx, 0.0, intr.cx, 0.0, intr.fy, intr.cy, 0.0, 0.0, 1.0]
    msg.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    msg.p = [intr.fx, 0.0, intr.cx, 0.0, 0.0, intr.fy, intr.cy, 0.0, 0.0, 0.0, 1.0, 0.0]
    return msg


def point_msg(p: Sequence[float]) -> Point:
    return Point(x=float(p[0]), y=float(p[1]), z=float(p[2]))


def point_to_numpy(p: Point) -> np.ndarray:
    return np.array([p.x, p.y, p.z])


def transform_to_pose(t: Transform) -> Pose:
    pose = Pose()
    pose.position = point_msg(t.translation)
    pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = _quaternion(t)
    return pose


def _quaternion(t: Transform) -> tuple[float, float, float, float]:
    """t.quaternion() (qw >= 0) as floats, without a scipy Rotation for an orthonormal rotation (every
    pose the solver makes): the same formulas; anything else goes through Transform.quaternion."""
    R = t.rotation
    if float(np.max(np.abs(R @ R.T - _EYE3))) <= 1e-12 and np.linalg.det(R) > 0.0:
        x, y, z, w = matrix_to_quaternion(R)
        return (-x, -y, -z, -w) if w < 0 else (x, y, z, w)
    return tuple(float(x) for x in t.quaternion())


_EYE3 = np.eye(3)


def pose_to_transform(pose: Pose) -> Transform:
    o = pose.orientation
    return Transform.from_xyzquat([pose.position.x, pose.position.y, pose.position.z, o.x, o.y, o.z, o.w])


def pose_stamped(t: Transform, header: Header) -> PoseStamped:
    return PoseStamped(header=header, pose=transform_to_pose(t))


def pose_with_covariance(t: Transform, cov6: np.ndarray, header: Header) -> PoseWithCovarianceStamped:
    msg = PoseWithCovarianceStamped()
    msg.header = header
    msg.pose.pose = transform_to_pose(t)
    msg.pose.covariance = [float(x) for x in np.asarray(cov6, dtype=float).reshape(36)]
    return msg


def detections_msg(dets: Sequence, header: Header) -> NodeDetectionArray:
    msg = NodeDetectionArray(header=header)
    msg.detections = [
        NodeDetection(u=float(d.u), v=float(d.v), radius=float(d.radius), score=float(d.score), label=str(d.label))
        for d in dets
    ]
    return msg


def truth_label(kind: str, node_id: object) -> str:
    """Label of a ground-truth detection: 'anchor:<id>' or 'target:<id>'."""
    return f"{kind}:{node_id}"


def truth_detections_msg(visible: Sequence, header: Header) -> NodeDetectionArray:
    """Every visible ball's true pixel centre and radius, labelled by kind and id."""
    msg = NodeDetectionArray(header=header)
    msg.detections = [
        NodeDetection(u=float(n.u), v=float(n.v), radius=float(n.radius_px), score=1.0, label=truth_label(n.kind, n.id))
        for n in visible
    ]
    return msg


def detections_to_numpy(msg: NodeDetectionArray) -> np.ndarray:
    """(N, 4) array of u, v, radius, score."""
    if not msg.detections:
        return np.zeros((0, 4))
    return np.array([[d.u, d.v, d.radius, d.score] for d in msg.detections], dtype=float)


def node_point_msg(node_id: str, m) -> NodePoint:
    return NodePoint(
        id=node_id,
        position=point_msg(m.position),
        covariance=[float(x) for x in np.asarray(m.covariance).reshape(9)],
        u=float(m.u),
        v=float(m.v),
        num_pixels=int(m.num_pixels),
    )


def node_range_msg(anchor_id: str, target_id: str, rng: float, var: float) -> NodeRange:
    return NodeRange(anchor_id=anchor_id, target_id=target_id, range=float(rng), variance=float(var))


def range_array_msg(nodes: Sequence[LabelledNode], ranges: Sequence[RangeRecord], header: Header) -> RangeArray:
    """The RangeArray of a frame; raises DuplicateError rather than publish a measurement twice."""
    check_unique(nodes, ranges)
    return RangeArray(
        header=header,
        nodes=[node_point_msg(n.id, n.measurement) for n in nodes],
        ranges=[node_range_msg(*r) for r in ranges],
    )


def range_array_from_msg(msg: RangeArray) -> tuple[list[LabelledNode], list[RangeRecord]]:
    """Labelled nodes and ranges of a RangeArray; raises ConversionError on NaN, bad covariance or duplicates."""
    # All nodes' positions and covariances as two arrays, checked at once.
    ns = msg.nodes
    pos = np.array([(n.position.x, n.position.y, n.position.z) for n in ns], dtype=float).reshape(-1, 3)
    covs = np.array([n.covariance for n in ns], dtype=float).reshape(-1, 3, 3)
    bad = np.flatnonzero(~(np.isfinite(pos).all(axis=1) & np.isfinite(covs).all(axis=(1, 2))))
    if bad.size:
        raise ConversionError(f"node '{ns[bad[0]].id}' has a NaN or inf position or covariance")
    nodes = [
        LabelledNode(n.id, NodeMeasurement(n.u, n.v, p, cov, int(n.num_pixels)))
        for n, p, cov in zip(ns, pos, covs, strict=True)
    ]
    ranges = [RangeRecord(r.anchor_id, r.target_id, float(r.range), float(r.variance)) for r in msg.ranges]
    check_unique(nodes, ranges)
    return nodes, ranges


def anchor_map_msg(amap: CoreAnchorMap, header: Header) -> AnchorMap:
    msg = AnchorMap(header=header)
    msg.anchors = [
        Anchor(id=i, position=point_msg(p), radius=float(amap.radius))
        for i, p in zip(amap.ids, amap.positions, strict=True)
    ]
    return msg


def anchor_map_from_msg(msg: AnchorMap) -> CoreAnchorMap:
    ids = [a.id for a in msg.anchors]
    flat = [c for a in msg.anchors for c in (a.position.x, a.position.y, a.position.z)]
    radius = msg.anchors[0].radius if msg.anchors else 0.035
    return CoreAnchorMap.from_flat(ids, flat, radius=radius if radius > 0 else 0.035)


def target_msg(target_id: str, position, cov3, residual: float, num_anchors: int) -> Target:
    return Target(
        id=target_id,
        position=point_msg(position),
        covariance=[float(x) for x in np.asarray(cov3, dtype=float).reshape(9)],
        residual=float(residual),
        num_anchors=int(num_anchors),
    )


def target_array(targets: list[Target], header: Header) -> TargetArray:
    return TargetArray(header=header, targets=targets)
