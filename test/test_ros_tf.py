"""minebl_ros.ros.tf: /tf and /tf_static through rclpy into a TFBuffer, with tf2_ros's QoS."""

from __future__ import annotations

import numpy as np
import pytest
from geometry_msgs.msg import TransformStamped
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy
from tf2_msgs.msg import TFMessage

from minebl_ros.core.tf_buffer import StampedTransform, TFError
from minebl_ros.core.transforms import OPTICAL_IN_BODY, Transform, yaw_to_rotation
from minebl_ros.ros import tf as rtf

MOUNT = Transform(yaw_to_rotation(0.0, 0.1), np.array([0.2, 0.0, 0.35]))
OPTICAL = Transform(OPTICAL_IN_BODY, np.array([0.0, 0.015, 0.0]))


def _odom(t: float) -> Transform:
    return Transform(yaw_to_rotation(0.3 * t), np.array([1.0 * t, 0.1 * t, 0.0]))


def test_msg_round_trip_and_bad_quaternion():
    st = StampedTransform("odom", "base_link", 12.25, _odom(2.0))
    back = rtf.from_msg(rtf.to_msg(st))
    assert (back.parent, back.child, back.stamp) == ("odom", "base_link", pytest.approx(12.25))
    np.testing.assert_allclose(back.transform.rotation, st.transform.rotation, atol=1e-12)
    np.testing.assert_allclose(back.transform.translation, st.transform.translation)
    bad = TransformStamped()
    bad.header.frame_id, bad.child_frame_id = "odom", "base_link"
    bad.transform.rotation.w = 0.0
    with pytest.raises(ValueError, match="zero norm"):
        rtf.from_msg(bad)


def test_qos_match_tf2_ros():
    assert rtf.TF_STATIC_LISTENER_QOS.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert rtf.TF_STATIC_BROADCASTER_QOS.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert rtf.TF_STATIC_BROADCASTER_QOS.depth == 1
    assert rtf.TF_QOS.durability == DurabilityPolicy.VOLATILE and rtf.TF_QOS.depth == 100


def test_listener_gets_dynamic_and_late_joins_static(ros):
    pub_node = ros.add(Node("tf_pub", context=ros.context))
    static = rtf.StaticTFBroadcaster(pub_node)
    static.send(rtf.make_stamped("base_link", "camera_link", 0.0, MOUNT))
    static.send(rtf.make_stamped("camera_link", "camera_color_optical_frame", 0.0, OPTICAL))
    # The listener starts after both static sends: transient local delivers the held set.
    sub_node = ros.add(Node("tf_sub", context=ros.context))
    listener = rtf.TFListener(sub_node)
    buf = listener.buffer
    assert ros.spin_until(lambda: buf.can_transform("base_link", "camera_color_optical_frame"), timeout=10.0)
    dyn = rtf.TFBroadcaster(pub_node)
    sent = 0

    def got_all() -> bool:
        nonlocal sent
        if sent < 11 and dyn.publisher.get_subscription_count() > 0:
            dyn.send(rtf.make_stamped("odom", "base_link", 50.0 + 0.1 * sent, _odom(0.1 * sent)))
            sent += 1
        return buf.can_transform("odom", "base_link", 51.0)

    assert ros.spin_until(got_all, timeout=10.0)
    got = buf.lookup("odom", "camera_color_optical_frame", 50.55)
    want = _odom(0.55) @ MOUNT @ OPTICAL
    np.testing.assert_allclose(got.translation, want.translation, atol=1e-9)
    np.testing.assert_allclose(got.rotation, want.rotation, atol=1e-9)
    assert listener.rejected == 0 and listener.received >= 13


def test_listener_drops_bad_transforms_keeps_the_rest(ros):
    pub_node = ros.add(Node("tf_pub_bad", context=ros.context))
    sub_node = ros.add(Node("tf_sub_bad", context=ros.context))
    listener = rtf.TFListener(sub_node)
    pub = pub_node.create_publisher(TFMessage, "/tf", rtf.TF_QOS)
    good = rtf.to_msg(rtf.make_stamped("odom", "base_link", 3.0, _odom(3.0)))
    zero_q = rtf.to_msg(rtf.make_stamped("odom", "wheel", 3.0, _odom(3.0)))
    zero_q.transform.rotation.w = zero_q.transform.rotation.z = 0.0
    empty = rtf.to_msg(rtf.make_stamped("odom", "x", 3.0, _odom(3.0)))
    empty.child_frame_id = ""

    def arrived() -> bool:
        if listener.received == 0 and pub.get_subscription_count() > 0:
            pub.publish(TFMessage(transforms=[zero_q, good, empty]))
        return listener.received >= 1 and listener.rejected >= 2

    assert ros.spin_until(arrived, timeout=10.0)
    assert listener.buffer.can_transform("odom", "base_link", 3.0)
    assert "wheel" not in listener.buffer.frames()
    assert "zero norm" in listener.last_error or "non-empty" in listener.last_error


def test_broadcaster_refuses_garbage(ros):
    node = ros.add(Node("tf_garbage", context=ros.context))
    b = rtf.TFBroadcaster(node)
    with pytest.raises(TFError, match="distinct"):
        b.send(rtf.make_stamped("odom", "odom", 1.0, _odom(1.0)))
    with pytest.raises(TFError, match="NaN"):
        b.send(rtf.make_stamped("odom", "base_link", float("nan"), _odom(1.0)))
