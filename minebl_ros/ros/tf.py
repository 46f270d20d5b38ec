"""/tf and /tf_static for rclpy without tf2_ros: a listener feeding core.tf_buffer, and broadcasters.

tf2_ros has no PyPI wheel; tf2_msgs comes from compat/tf2_msgs in the wheel workspace or from
ros-jazzy-tf2-msgs on an apt install (same type hash), so this module works on both. The QoS are
tf2_ros's: /tf reliable, volatile, depth 100; /tf_static reliable and transient local (the
listener depth 100, the static broadcaster depth 1 re-sending every static transform it holds),
so a listener that starts late still receives the mount a URDF or realsense-ros published once.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
from geometry_msgs.msg import TransformStamped
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from minebl_ros.core.tf_buffer import StampedTransform, TFBuffer, TFError
from minebl_ros.core.transforms import Transform, TransformError
from minebl_ros.ros.convert import sec_to_stamp, stamp_to_sec

try:
    from tf2_msgs.msg import TFMessage
except ImportError as exc:  # pragma: no cover - depends on the installation
    raise ImportError(
        "tf2_msgs is not importable: build the workspace (`make build` adds compat/tf2_msgs when no"
        " ROS installation provides it) and source scripts/env.sh, or install ros-jazzy-tf2-msgs"
    ) from exc

TF_TOPIC = "/tf"
TF_STATIC_TOPIC = "/tf_static"

TF_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE)
"""tf2_ros DynamicListenerQoS / DynamicBroadcasterQoS."""
TF_STATIC_LISTENER_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=100,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
"""tf2_ros StaticListenerQoS."""
TF_STATIC_BROADCASTER_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
"""tf2_ros StaticBroadcasterQoS: one message holding every static transform."""


def from_msg(msg: TransformStamped) -> StampedTransform:
    """A TransformStamped as the core's StampedTransform; TransformError for a zero quaternion or NaN."""
    tr, q = msg.transform.translation, msg.transform.rotation
    t = Transform.from_xyzquat([tr.x, tr.y, tr.z, q.x, q.y, q.z, q.w])
    return StampedTransform(msg.header.frame_id, msg.child_frame_id, stamp_to_sec(msg.header.stamp), t)


def to_msg(st: StampedTransform) -> TransformStamped:
    """The core's StampedTransform as a TransformStamped (header.frame_id = parent)."""
    msg = TransformStamped()
    msg.header.stamp = sec_to_stamp(st.stamp)
    msg.header.frame_id = st.parent
    msg.child_frame_id = st.child
    x, y, z = (float(v) for v in st.transform.translation)
    msg.transform.translation.x, msg.transform.translation.y, msg.transform.translation.z = x, y, z
    qx, qy, qz, qw = (float(v) for v in st.transform.quaternion())
    r = msg.transform.rotation
    r.x, r.y, r.z, r.w = qx, qy, qz, qw
    return msg


def make_stamped(parent: str, child: str, stamp: float, transform: Transform) -> StampedTransform:
    """Shorthand for the broadcasters' input."""
    return StampedTransform(parent, child, float(stamp), transform)


class TFListener:
    """Subscribes /tf and /tf_static on ``node`` and stores every valid transform in ``buffer``.

    A malformed transform (empty frame, zero quaternion, NaN, a loop) is dropped, counted in
    ``rejected`` and logged (throttled) with the reason; the rest of its message is still used.
    """

    def __init__(
        self,
        node: Node,
        buffer: TFBuffer | None = None,
        tf_topic: str = TF_TOPIC,
        static_topic: str = TF_STATIC_TOPIC,
        callback_group=None,
    ) -> None:
        self.node = node
        self.buffer = buffer if buffer is not None else TFBuffer()
        self.received = 0
        self.rejected = 0
        self.last_error = ""
        self._subs = [
            node.create_subscription(
                TFMessage, tf_topic, lambda m: self._on(m, False), TF_QOS, callback_group=callback_group
            ),
            node.create_subscription(
                TFMessage,
                static_topic,
                lambda m: self._on(m, True),
                TF_STATIC_LISTENER_QOS,
                callback_group=callback_group,
            ),
        ]

    def _on(self, msg: TFMessage, static: bool) -> None:
        topic = "/tf_static" if static else "/tf"
        for ts in msg.transforms:
            try:
                self.buffer.set(from_msg(ts), static=static)
            except (TFError, TransformError) as exc:
                self.rejected += 1
                self.last_error = f"{topic}: {ts.header.frame_id!r} -> {ts.child_frame_id!r} dropped: {exc}"
                self.node.get_logger().warning(self.last_error, throttle_duration_sec=5.0)
                continue
            self.received += 1

    def destroy(self) -> None:
        """Remove the subscriptions from the node."""
        for s in self._subs:
            self.node.destroy_subscription(s)
        self._subs = []


def _checked(transforms: Iterable[StampedTransform]) -> list[TransformStamped]:
    out = []
    for st in transforms:
        if not st.parent or not st.child or st.parent == st.child:
            raise TFError(f"cannot broadcast {st.parent!r} -> {st.child!r}: frames must be distinct and non-empty")
        t = st.transform
        if not (np.all(np.isfinite(t.rotation)) and np.all(np.isfinite(t.translation)) and np.isfinite(st.stamp)):
            raise TFError(f"cannot broadcast {st.parent} -> {st.child}: NaN or inf")
        out.append(to_msg(st))
    return out


class TFBroadcaster:
    """Publishes transforms on /tf (tf2_ros TransformBroadcaster's QoS)."""

    def __init__(self, node: Node, topic: str = TF_TOPIC) -> None:
        self.publisher = node.create_publisher(TFMessage, topic, TF_QOS)

    def send(self, transforms: StampedTransform | Iterable[StampedTransform]) -> None:
        """Publish one or more transforms in one TFMessage; TFError (nothing sent) for a bad one."""
        items = [transforms] if isinstance(transforms, StampedTransform) else list(transforms)
        self.publisher.publish(TFMessage(transforms=_checked(items)))


class StaticTFBroadcaster:
    """Publishes static transforms on /tf_static, latched; each send re-sends all it holds (by child)."""

    def __init__(self, node: Node, topic: str = TF_STATIC_TOPIC) -> None:
        self.publisher = node.create_publisher(TFMessage, topic, TF_STATIC_BROADCASTER_QOS)
        self._held: dict[str, TransformStamped] = {}

    def send(self, transforms: StampedTransform | Iterable[StampedTransform]) -> None:
        """Add or replace transforms (keyed by child frame) and publish the whole set."""
        items = [transforms] if isinstance(transforms, StampedTransform) else list(transforms)
        for msg in _checked(items):
            self._held[msg.child_frame_id] = msg
        self.publisher.publish(TFMessage(transforms=list(self._held.values())))
