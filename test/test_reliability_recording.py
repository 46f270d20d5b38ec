"""Crash-safe recording: a SIGKILLed `minebl record` leaves a bag that `minebl bag reindex` makes whole.

The recorder writes its pending MCAP chunk out every second; what a kill leaves is every record up to
the last flush, without MCAP's summary and without metadata.yaml. reindex rebuilds both.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from rosbags.rosbag2 import Reader, StoragePlugin, Writer

from minebl_ros.bag.types import typestore
from minebl_ros.ros.recorder import RecorderError, reindex

STRING = "std_msgs/msg/String"


def _partial_bag(tmp_path: Path, chunks: int, per_chunk: int = 3) -> tuple[Path, list[int]]:
    """A bag whose writer was never closed (as after a kill): ``chunks`` flushed chunks, then one pending."""
    store = typestore()
    bag = tmp_path / "killed"
    w = Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP)
    w.open()
    conn = w.add_connection("/chatter", STRING, typestore=store)
    String = store.types[STRING]
    ends = []
    for c in range(chunks + 1):
        for k in range(per_chunk):
            i = c * per_chunk + k
            w.write(conn, 1000 + i, store.serialize_cdr(String(data=f"m{i}"), STRING))
        if c < chunks:
            w.storage.close_chunk()
            w.storage.bio.flush()
            ends.append(w.storage.bio.tell())
    # killed here: no close(), so no summary, no footer, no metadata.yaml (the pending chunk is lost)
    w.storage.bio.flush()
    return bag, ends


def _read(bag: Path) -> list[str]:
    store = typestore()
    with Reader(bag) as r:
        return [store.deserialize_cdr(raw, c.msgtype).data for c, _, raw in r.messages()]


def test_a_bag_left_by_a_killed_writer_does_not_open_and_reindex_rebuilds_it(tmp_path) -> None:
    bag, _ = _partial_bag(tmp_path, chunks=3)
    assert not (bag / "metadata.yaml").exists()
    got = reindex(bag)
    assert got.rebuilt and got.counts == {"/chatter": 9}
    assert _read(bag) == [f"m{i}" for i in range(9)]
    with Reader(bag) as r:  # what ros2 bag info reads: metadata.yaml
        assert r.message_count == 9 and r.connections[0].msgtype == STRING
    assert not reindex(bag).rebuilt, "a bag that opens is left alone"
    assert [p.name for p in tmp_path.iterdir()] == ["killed"], "temporary directories left behind"


@pytest.mark.parametrize("cut", [1, 17, 100])
def test_a_file_cut_off_mid_chunk_keeps_the_chunks_before_the_cut(tmp_path, cut: int) -> None:
    bag, ends = _partial_bag(tmp_path, chunks=3)
    mcap = next(bag.glob("*.mcap"))
    data = mcap.read_bytes()
    mcap.write_bytes(data[: ends[1] + cut])  # the third chunk half on disk
    got = reindex(bag)
    assert got.truncated and got.counts == {"/chatter": 6}
    assert _read(bag) == [f"m{i}" for i in range(6)]


def test_reindex_refuses_what_is_not_a_bag(tmp_path) -> None:
    with pytest.raises(RecorderError, match="not a bag directory"):
        reindex(tmp_path / "absent")
    (tmp_path / "empty").mkdir()
    with pytest.raises(RecorderError, match="0 .mcap files"):
        reindex(tmp_path / "empty")


# ---------------------------------------------------------------------------------------------
# `minebl record` SIGKILLed, `minebl bag reindex`, `minebl play`


def _messages_on_disk(mcap: Path) -> int:
    from mcap.exceptions import McapError
    from mcap.records import Message
    from mcap.stream_reader import StreamReader

    n = 0
    try:
        with mcap.open("rb") as f:
            for rec in StreamReader(f, validate_crcs=True).records:
                n += isinstance(rec, Message)
    except (McapError, EOFError, ValueError):
        pass
    return n


def test_a_sigkilled_minebl_record_leaves_a_bag_that_opens_and_plays(ros, tmp_path) -> None:
    from rclpy.node import Node
    from std_msgs.msg import String

    from minebl_ros.cli import main as minebl
    from minebl_ros.ros import qos

    topic = "/minebl_test_killed_recorder/chatter"
    out = tmp_path / "rec"
    env = dict(os.environ)
    rec = subprocess.Popen(
        [sys.executable, "-m", "minebl_ros.cli", "record", str(out), "--topics", topic],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        node = ros.add(Node("probe_killed_recorder", context=ros.context))
        pub = node.create_publisher(String, topic, qos.RELIABLE)
        assert ros.spin_until(lambda: pub.get_subscription_count() > 0, timeout=30.0), "minebl record never subscribed"
        mcap = out / f"{out.name}.mcap"
        for batch in range(2):  # bursts within the recorder's queue (10): none dropped before it takes them
            for k in range(8 * batch, 8 * batch + 8):
                pub.publish(String(data=f"m{k}"))
            # the recorder writes its chunk out within its 1 s flush period: wait for the records on disk
            want = 8 * batch + 8
            assert ros.spin_until(lambda want=want: mcap.exists() and _messages_on_disk(mcap) == want, timeout=20.0)
        rec.send_signal(signal.SIGKILL)
        assert rec.wait(timeout=10.0) == -signal.SIGKILL
    finally:
        if rec.poll() is None:
            rec.kill()
            rec.wait(timeout=10.0)
    assert not (out / "metadata.yaml").exists()
    with pytest.raises(Exception):  # noqa: B017 - whatever rosbags raises: it does not open
        Reader(out).open()
    assert minebl(["bag", "reindex", str(out)]) == 0
    assert _read(out) == [f"m{k}" for k in range(16)]

    # played as `minebl play` plays it (its BagPlayer), once our reader has matched its publisher
    from minebl_ros.ros.player import BagPlayer

    got: list[str] = []
    node.create_subscription(String, topic, lambda m: got.append(m.data), qos.RELIABLE)
    player = ros.add(BagPlayer(out, context=ros.context))
    assert ros.spin_until(lambda: node.count_publishers(topic) > 0 and player._pubs[topic].get_subscription_count() > 0)
    player.start()
    assert ros.spin_until(lambda: len(got) == 16 and player.done.is_set(), timeout=30.0), got
    assert got == [f"m{k}" for k in range(16)]
