"""BagRecorder in-process: publish a few messages, record them to MCAP, read them back with rosbags."""

from __future__ import annotations

from pathlib import Path

import pytest
from geometry_msgs.msg import PoseWithCovarianceStamped
from rclpy.duration import Duration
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


BAGS = Path(__file__).resolve().parents[1] / "bags"


def test_play_at_1x_delivers_every_message_and_records_it_back(ros, tmp_path) -> None:
    from minebl_ros.ros.player import BagPlayer

    info = bag_info(BAGS / "corridor")
    out = tmp_path / "replayed"
    rec = ros.add(BagRecorder(out, topics=list(info.topics) + ["/clock"], context=ros.context))
    player = ros.add(BagPlayer(BAGS / "corridor", clock=True, with_anchors=True, context=ros.context))
    assert ros.spin_until(lambda: rec.matched(info.topics), timeout=10.0), rec.counts
    player.start()
    assert ros.spin_until(player.done.is_set, timeout=info.duration_s + 10.0)
    want = {t: s.count for t, s in info.topics.items()}
    assert ros.spin_until(lambda: all(rec.counts.get(t) == n for t, n in want.items()), timeout=5.0), rec.counts
    assert player.published == info.message_count
    # /clock ticked through the bag's time while waiting between frames.
    assert rec.counts["/clock"] > info.duration_s / 0.05
    rec.close()
    replayed = bag_info(out)
    assert {t: replayed.count(t) for t in want} == want
    # The recorded QoS follows what the player offered: the bag's (camera best effort, anchors latched).
    assert replayed.topics["/camera/camera/color/image_raw"].qos[0].reliability.name == "BEST_EFFORT"
    assert replayed.topics["/minebl/anchors"].qos[0].durability.name == "TRANSIENT_LOCAL"
    assert len(player.frame_times) == 12


def test_play_window_start_and_duration(ros) -> None:
    from minebl_ros.ros.player import BagPlayer, PlayerError

    player = ros.add(
        BagPlayer(BAGS / "corridor", topics=["/minebl/ground_truth/pose"], start=1.0, duration=1.0, context=ros.context)
    )
    player.start()
    assert ros.spin_until(player.done.is_set, timeout=10.0)
    # 3 Hz ground truth: the frames at 1.0, 1.33 and 1.67 s of the bag (the window is [start, start + duration)).
    assert player.published == 3
    with pytest.raises(PlayerError, match="rate"):
        BagPlayer(BAGS / "corridor", rate=0, context=ros.context)


def test_minebl_record_cli_duration_and_sigint(ros, tmp_path) -> None:
    import signal
    import subprocess
    import sys

    from rclpy.node import Node

    from minebl_ros.launch.pipeline import ros_env

    node = ros.add(Node("minebl_test_record_cli", context=ros.context))
    pub = node.create_publisher(PoseWithCovarianceStamped, POSE, qos.RELIABLE)
    out = tmp_path / "cli"
    cmd = [sys.executable, "-m", "minebl_ros.cli", "record", str(out), "--topics", POSE, "--duration", "20"]
    proc = subprocess.Popen(cmd, env=ros_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert ros.spin_until(lambda: pub.get_subscription_count() > 0, timeout=20.0)
        for k in range(3):
            p = PoseWithCovarianceStamped(header=Header(frame_id="map", stamp=sec_to_stamp(10.0 + k)))
            p.pose.pose.orientation.w = 1.0
            pub.publish(p)
        # Ctrl-C ends the recording cleanly: the bag is closed and readable. The reliable samples are
        # acknowledged before SIGINT is sent.
        assert pub.wait_for_all_acked(Duration(seconds=5))
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, stderr
    assert "Traceback" not in stderr
    assert "wrote 3 messages" in stdout
    assert bag_info(out).count(POSE) == 3
