"""BagRecorder in-process: publish a few messages, record them to MCAP, read them back with rosbags."""

from __future__ import annotations

import pytest
from geometry_msgs.msg import PoseWithCovarianceStamped
from rosbags.highlevel import AnyReader
from std_msgs.msg import Header

from minebl_msgs.msg import NodeRange, RangeArray
from minebl_ros.bag.reader import bag_info, read_bag
from minebl_ros.ros import qos
from minebl_ros.ros.convert import sec_to_stamp
from minebl_ros.ros.recorder import BagRecorder, RecorderError

POSE = "/minebl_test_recorder/pose"
RANGES = "/minebl_test_recorder/ranges"
N = 5


def test_recorded_messages_read_back_with_rosbags(ros, tmp_path) -> None:
    node = ros.add(ros_node(ros))
    pose_pub = node.create_publisher(PoseWithCovarianceStamped, POSE, qos.RELIABLE)
    range_pub = node.create_publisher(RangeArray, RANGES, qos.RELIABLE)
    out = tmp_path / "rec"
    rec = ros.add(BagRecorder(out, topics=[POSE, RANGES], context=ros.context))
    assert ros.spin_until(lambda: pose_pub.get_subscription_count() > 0 and range_pub.get_subscription_count() > 0)
    for k in range(N):
        header = Header(frame_id="map", stamp=sec_to_stamp(100.0 + k))
        p = PoseWithCovarianceStamped(header=header)
        p.pose.pose.position.x = float(k)
        p.pose.pose.orientation.w = 1.0
        pose_pub.publish(p)
        r = RangeArray(header=header)
        r.ranges = [NodeRange(anchor_id="A1", target_id="camera", range=1.5 + k, variance=0.01)]
        range_pub.publish(r)
    assert ros.spin_until(lambda: rec.counts.get(POSE) == N and rec.counts.get(RANGES) == N), rec.counts
    rec.close()

    info = bag_info(out)
    assert info.storage == "mcap"
    assert info.count(POSE) == N and info.count(RANGES) == N
    assert info.topics[POSE].qos and info.topics[POSE].qos[0].reliability.name == "RELIABLE"
    xs = [m.msg.pose.pose.position.x for m in read_bag(out, [POSE])]
    assert xs == [float(k) for k in range(N)]
    ranges = [m.msg.ranges[0].range for m in read_bag(out, [RANGES])]
    assert ranges == pytest.approx([1.5 + k for k in range(N)])
    # Plain rosbags (what Foxglove and ros2 bag info rely on): every connection carries its definition.
    with AnyReader([out]) as reader:
        for c in reader.connections:
            assert c.msgdef.data, c.topic
        assert {c.msgtype for c in reader.connections} == {
            "geometry_msgs/msg/PoseWithCovarianceStamped",
            "minebl_msgs/msg/RangeArray",
        }
        assert sum(1 for _ in reader.messages()) == 2 * N


def test_existing_output_is_refused(ros, tmp_path) -> None:
    with pytest.raises(RecorderError, match="exists"):
        BagRecorder(tmp_path, context=ros.context)


def ros_node(ros):
    from rclpy.node import Node

    return Node("minebl_test_recorder_pub", context=ros.context)
