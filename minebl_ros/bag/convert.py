"""rosbags messages <-> the core's numpy types, without rclpy (bags are read and written offline).

Readers take any object with the message's fields (rosbags deserialises into dataclasses), so
they also accept rclpy messages. Builders need a typestore (``minebl_ros.bag.types.typestore()``)
to construct its message classes.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np

from minebl_ros.bag import topics as T
from minebl_ros.core.anchors import DEFAULT_RADIUS, AnchorMap
from minebl_ros.core.camera_model import CameraIntrinsics, CameraModelError
from minebl_ros.core.errors import MineblError
from minebl_ros.core.transforms import Transform


class BagConversionError(MineblError, ValueError):
    """A bag message whose content cannot be turned into the core's types."""


class GroundTruthNode(NamedTuple):
    """A visible ball of /minebl/ground_truth/detections: kind 'anchor' or 'target', id, pixel centre."""

    kind: str
    id: str
    u: float
    v: float
    radius_px: float


class TargetPosition(NamedTuple):
    """One target of /minebl/ground_truth/targets (map frame)."""

    id: str
    position: np.ndarray


IMAGE_ENCODINGS = {
    "rgb8": (np.uint8, 3),
    "bgr8": (np.uint8, 3),
    "rgba8": (np.uint8, 4),
    "bgra8": (np.uint8, 4),
    "mono8": (np.uint8, 1),
    "8UC1": (np.uint8, 1),
    "16UC1": (np.uint16, 1),
    "mono16": (np.uint16, 1),
    "32FC1": (np.float32, 1),
}


# ---------------------------------------------------------------------------------------------
# Reading


def stamp_ns(header: Any) -> int:
    """Header (or builtin_interfaces/Time) stamp in nanoseconds."""
    st = getattr(header, "stamp", header)
    return int(st.sec) * 1_000_000_000 + int(st.nanosec)


def image_to_numpy(msg: Any) -> np.ndarray:
    """(H, W) or (H, W, C) array of an Image, honouring step padding and endianness."""
    if msg.encoding not in IMAGE_ENCODINGS:
        known = ", ".join(IMAGE_ENCODINGS)
        raise BagConversionError(f"unsupported image encoding '{msg.encoding}' (accepted: {known})")
    dtype, channels = IMAGE_ENCODINGS[msg.encoding]
    dt = np.dtype(dtype).newbyteorder(">" if msg.is_bigendian else "<")
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    if h == 0 or w == 0:
        raise BagConversionError(f"image is empty ({w}x{h})")
    row_bytes = w * channels * dt.itemsize
    if step < row_bytes:
        raise BagConversionError(f"image step {step} is shorter than a {w}-pixel {msg.encoding} row ({row_bytes} B)")
    data = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
    if data.size < step * h:
        raise BagConversionError(f"image data has {data.size} bytes, expected step*height = {step * h}")
    rows = data[: step * h].reshape(h, step)[:, :row_bytes]
    arr = np.ascontiguousarray(rows).view(dt).reshape((h, w, channels) if channels > 1 else (h, w))
    return arr.astype(arr.dtype.newbyteorder("="), copy=False)


def image_to_rgb(msg: Any) -> np.ndarray:
    """Colour image as RGB uint8 (H, W, 3); bgr8/rgba8/bgra8 reordered, mono8 replicated."""
    arr = image_to_numpy(msg)
    enc = msg.encoding
    if enc == "rgb8":
        return arr
    if enc in ("bgr8", "bgra8"):
        return np.ascontiguousarray(arr[:, :, 2::-1])
    if enc == "rgba8":
        return np.ascontiguousarray(arr[:, :, :3])
    if enc in ("mono8", "8UC1"):
        return np.repeat(arr[:, :, None], 3, axis=2)
    raise BagConversionError(f"colour image must be rgb8, bgr8 or mono8, got '{enc}'")


def image_to_mono(msg: Any) -> np.ndarray:
    """Infrared (mono8) image as uint8 (H, W)."""
    if msg.encoding not in ("mono8", "8UC1"):
        raise BagConversionError(f"infrared image must be mono8, got '{msg.encoding}'")
    return image_to_numpy(msg)


def image_to_depth_mm(msg: Any) -> np.ndarray:
    """Depth as uint16 millimetres (H, W), 0 = no reading; 16UC1/mono16 as is, 32FC1 metres rounded."""
    arr = image_to_numpy(msg)
    if msg.encoding in ("16UC1", "mono16"):
        return arr
    if msg.encoding == "32FC1":
        ok = np.isfinite(arr) & (arr > 0)
        mm = np.zeros(arr.shape, dtype=np.uint16)
        mm[ok] = np.clip(np.round(arr[ok] * 1000.0), 0, 65535).astype(np.uint16)
        return mm
    raise BagConversionError(f"depth image must be 16UC1 (mm) or 32FC1 (m), got '{msg.encoding}'")


def camera_info_to_intrinsics(msg: Any) -> CameraIntrinsics:
    k = np.asarray(msg.k, dtype=float).reshape(-1)
    if int(msg.width) == 0 or int(msg.height) == 0 or k.size != 9 or not np.any(k):
        raise BagConversionError("camera_info is empty (zero size or all-zero K)")
    d = np.asarray(msg.d, dtype=float).reshape(-1)
    dist = tuple(float(x) for x in d[:5]) if d.size >= 5 else (0.0,) * 5
    try:
        return CameraIntrinsics(int(msg.width), int(msg.height), k[0], k[4], k[2], k[5], dist)
    except CameraModelError as exc:
        raise BagConversionError(f"camera_info is invalid: {exc}") from exc


def pose_to_transform(msg: Any) -> Transform:
    """Transform of a Pose or PoseStamped (or the pose of a PoseWithCovarianceStamped)."""
    pose = getattr(msg, "pose", msg)
    pose = getattr(pose, "pose", pose)
    p, o = pose.position, pose.orientation
    return Transform.from_xyzquat([p.x, p.y, p.z, o.x, o.y, o.z, o.w])


def targets_from_msg(msg: Any) -> tuple[TargetPosition, ...]:
    """Targets of a TargetArray: (id, position (3,)) in the message's frame."""
    return tuple(
        TargetPosition(str(t.id), np.array([t.position.x, t.position.y, t.position.z], dtype=float))
        for t in msg.targets
    )


def parse_label(label: str) -> tuple[str, str]:
    """('anchor', 'A01') from 'anchor:A01', ('target', '101') from 'target:101', else ('', label)."""
    for prefix in (T.ANCHOR_LABEL_PREFIX, T.TARGET_LABEL_PREFIX):
        if label.startswith(prefix):
            return prefix[:-1], label[len(prefix) :]
    return "", label


def detections_from_msg(msg: Any) -> tuple[GroundTruthNode, ...]:
    """Ground-truth nodes of a NodeDetectionArray whose labels are 'anchor:<id>' or 'target:<id>'."""
    out = []
    for d in msg.detections:
        kind, nid = parse_label(str(d.label))
        out.append(GroundTruthNode(kind, nid, float(d.u), float(d.v), float(d.radius)))
    return tuple(out)


def detections_to_numpy(msg: Any) -> np.ndarray:
    """(N, 4) array of u, v, radius, score."""
    if not msg.detections:
        return np.zeros((0, 4))
    return np.array([[d.u, d.v, d.radius, d.score] for d in msg.detections], dtype=float)


def anchor_map_from_msg(msg: Any) -> AnchorMap:
    """Core AnchorMap of an AnchorMap message (validated; raises AnchorMapError)."""
    ids = [str(a.id) for a in msg.anchors]
    flat = [c for a in msg.anchors for c in (a.position.x, a.position.y, a.position.z)]
    radius = float(msg.anchors[0].radius) if msg.anchors else DEFAULT_RADIUS
    return AnchorMap.from_flat(ids, flat, radius=radius if radius > 0 else DEFAULT_RADIUS)


# ---------------------------------------------------------------------------------------------
# Building (for the bag writer)


class MessageFactory:
    """Builds rosbags message objects of a typestore from the core's types."""

    def __init__(self, store: Any) -> None:
        self._t = store.types
        self._store = store

    def serialize(self, msg: Any, msgtype: str) -> bytes:
        return bytes(self._store.serialize_cdr(msg, msgtype))

    def header(self, ns: int, frame_id: str) -> Any:
        time = self._t["builtin_interfaces/msg/Time"](sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))
        return self._t["std_msgs/msg/Header"](stamp=time, frame_id=frame_id)

    def image(self, arr: np.ndarray, encoding: str, header: Any) -> Any:
        dtype, channels = IMAGE_ENCODINGS[encoding]
        a = np.ascontiguousarray(arr, dtype=np.dtype(dtype).newbyteorder("<"))
        if a.ndim != (2 if channels == 1 else 3) or (channels > 1 and a.shape[2] != channels):
            raise BagConversionError(f"array of shape {a.shape} is not a {encoding} image")
        h, w = int(a.shape[0]), int(a.shape[1])
        return self._t[T.IMAGE](
            header=header,
            height=h,
            width=w,
            encoding=encoding,
            is_bigendian=0,
            step=w * channels * a.dtype.itemsize,
            data=a.reshape(-1).view(np.uint8),
        )

    def camera_info(self, intr: CameraIntrinsics, header: Any) -> Any:
        roi = self._t["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        return self._t[T.CAMERA_INFO](
            header=header,
            height=int(intr.height),
            width=int(intr.width),
            distortion_model="plumb_bob",
            d=np.array([float(x) for x in intr.distortion], dtype=np.float64),
            k=np.array([intr.fx, 0.0, intr.cx, 0.0, intr.fy, intr.cy, 0.0, 0.0, 1.0], dtype=np.float64),
            r=np.array([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0], dtype=np.float64),
            p=np.array([intr.fx, 0.0, intr.cx, 0.0, 0.0, intr.fy, intr.cy, 0.0, 0.0, 0.0, 1.0, 0.0], dtype=np.float64),
            binning_x=0,
            binning_y=0,
            roi=roi,
        )

    def point(self, p: Sequence[float]) -> Any:
        return self._t["geometry_msgs/msg/Point"](x=float(p[0]), y=float(p[1]), z=float(p[2]))

    def pose_stamped(self, t: Transform, header: Any) -> Any:
        q = t.quaternion()
        orientation = self._t["geometry_msgs/msg/Quaternion"](
            x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])
        )
        pose = self._t["geometry_msgs/msg/Pose"](position=self.point(t.translation), orientation=orientation)
        return self._t[T.POSE_STAMPED](header=header, pose=pose)

    def target_array(self, targets: Sequence[tuple[str, Sequence[float]]], header: Any) -> Any:
        target = self._t["minebl_msgs/msg/Target"]
        msgs = [
            target(
                id=str(tid),
                position=self.point(pos),
                covariance=np.zeros(9, dtype=np.float64),
                residual=0.0,
                num_anchors=0,
            )
            for tid, pos in targets
        ]
        return self._t[T.TARGET_ARRAY](header=header, targets=msgs)

    def detection_array(self, nodes: Sequence[tuple[str, float, float, float, float]], header: Any) -> Any:
        """nodes: (label, u, v, radius_px, score) each."""
        det = self._t["minebl_msgs/msg/NodeDetection"]
        msgs = [
            det(u=float(u), v=float(v), radius=float(r), score=float(s), label=str(label))
            for label, u, v, r, s in nodes
        ]
        return self._t[T.DETECTION_ARRAY](header=header, detections=msgs)

    def anchor_map(self, amap: AnchorMap, header: Any) -> Any:
        anchor = self._t["minebl_msgs/msg/Anchor"]
        msgs = [
            anchor(id=str(i), position=self.point(p), radius=float(amap.radius))
            for i, p in zip(amap.ids, amap.positions, strict=True)
        ]
        return self._t[T.ANCHOR_MAP](header=header, anchors=msgs)
