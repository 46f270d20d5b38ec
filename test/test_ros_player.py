"""BagPlayer on bags the pipeline never wrote: topics of types this install lacks are left out and
named (the rest plays), /minebl/anchors only when asked, remapped topics, and waiting for the
pipeline's output before the next frame."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import pytest
from rclpy.node import Node
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import get_types_from_msg
from sensor_msgs.msg import Image
from std_msgs.msg import Header, String

from minebl_msgs.msg import RangeArray
from minebl_ros.bag.types import typestore
from minebl_ros.ros import qos
from minebl_ros.ros.player import BagPlayer, PlayerError, header_stamp_ns

BAGS = Path(__file__).resolve().parents[1] / "bags"
VENDOR = "acme_msgs/msg/Status"


def _mixed_bag(path: Path) -> Path:
    """/chatter (std_msgs/String), /tf (tf2_msgs, no wheel here) and a vendor type, 3 messages each."""
    store = typestore()
    store.register(get_types_from_msg("string serial\n", VENDOR))
    g = store.types
    w = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    w.open()

    def add(topic: str, msgtype: str):
        text, _ = store.generate_msgdef(msgtype)
        return w.add_connection(topic, msgtype, msgdef=text, rihs01=store.hash_rihs01(msgtype))

    chatter, tf, vendor = (
        add("/chatter", "std_msgs/msg/String"),
        add("/tf", "tf2_msgs/msg/TFMessage"),
        add("/v", VENDOR),
    )
    for k in range(3):
        t = 1_000_000_000 + k * 10_000_000
        w.write(chatter, t, store.serialize_cdr(g["std_msgs/msg/String"](data=f"m{k}"), "std_msgs/msg/String"))
        w.write(tf, t, store.serialize_cdr(g["tf2_msgs/msg/TFMessage"](transforms=[]), "tf2_msgs/msg/TFMessage"))
        w.write(vendor, t, store.serialize_cdr(g[VENDOR](serial="x"), VENDOR))
    w.close()
    return path


def _tf2_installed() -> bool:
    try:
        import tf2_msgs.msg  # noqa: F401
    except ImportError:
        return False
    return True


def test_types_this_install_lacks_are_skipped_and_named(ros, tmp_path) -> None:
    bag = _mixed_bag(tmp_path / "mixed")
    probe = ros.add(Node("probe_mixed", context=ros.context))
    got: list[String] = []
    probe.create_subscription(String, "/renamed", got.append, qos.RELIABLE)
    player = ros.add(BagPlayer(bag, remap={"/chatter": "/renamed"}, context=ros.context))
    assert VENDOR in player.skipped_note() and "/v" in player.skipped
    assert ("/tf" in player.skipped) == (not _tf2_installed())
    assert ros.spin_until(lambda: player._pubs["/chatter"].get_subscription_count() > 0)
    player.start()
    assert ros.spin_until(lambda: len(got) == 3 and player.done.is_set())
    assert [m.data for m in got] == ["m0", "m1", "m2"]
    # Only unplayable topics: refused with the note.
    with pytest.raises(PlayerError, match="no topic to play.*acme_msgs"):
        BagPlayer(bag, topics=["/v"], context=ros.context)


@pytest.mark.parametrize(
    ("kwargs", "plays"),
    [({}, False), ({"with_anchors": True}, True), ({"topics": ["/minebl/anchors"]}, True)],
)
def test_anchor_map_played_only_when_asked(ros, kwargs, plays) -> None:
    player = ros.add(BagPlayer(BAGS / "corridor", context=ros.context, **kwargs))
    assert ("/minebl/anchors" in player._pubs) == plays


def test_waits_for_the_pipeline_before_the_next_frame(ros) -> None:
    """With wait_for, frame k+1 goes out only after an output stamped with frame k arrived."""
    probe = ros.add(Node("probe_lockstep", context=ros.context))
    answer = probe.create_publisher(RangeArray, "/minebl/ranges", qos.RELIABLE)
    frames: list[int] = []
    lock = threading.Lock()

    def on_frame(raw: bytes) -> None:
        with lock:
            frames.append(header_stamp_ns(bytes(raw)))

    probe.create_subscription(Image, "/camera/camera/color/image_raw", on_frame, qos.SENSOR, raw=True)
    player = ros.add(
        BagPlayer(
            BAGS / "corridor",
            rate=10.0,
            topics=["/camera/camera/color/image_raw"],
            wait_for="/minebl/ranges",
            wait_s=5.0,
            context=ros.context,
        )
    )
    assert ros.spin_until(lambda: player.subscribed() and answer.get_subscription_count() > 0)
    player.start()
    assert ros.spin_until(lambda: len(frames) == 1)
    # No answer: the second frame is held back (0.1 s apart at 10x; give it 0.6 s).
    deadline = time.monotonic() + 0.6
    ros.spin_until(lambda: len(frames) > 1 or time.monotonic() > deadline, timeout=1.0)
    assert len(frames) == 1
    for _ in range(11):
        stamp = frames[-1]
        msg = RangeArray(header=Header())
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
        answer.publish(msg)
        n = len(frames)
        assert ros.spin_until(lambda n=n: len(frames) == n + 1, timeout=5.0), frames
    assert len(frames) == 12 and player.waited_out == 0
