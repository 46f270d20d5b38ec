"""PoseCollector's helpers: the header stamp read from a serialised message without deserialising it."""

from __future__ import annotations

from rclpy.serialization import serialize_message
from sensor_msgs.msg import Image
from std_msgs.msg import Header

from minebl_ros.ros.collector import cdr_header_stamp_ns
from minebl_ros.ros.convert import ns_to_stamp


def test_stamp_of_a_serialised_image() -> None:
    ns = 1_735_689_600_123_456_789
    msg = Image(header=Header(stamp=ns_to_stamp(ns), frame_id="camera"), height=1, width=2, encoding="mono8", step=2)
    msg.data = b"\x01\x02"
    assert cdr_header_stamp_ns(serialize_message(msg)) == ns
    assert cdr_header_stamp_ns(b"\x00\x01\x00") is None
