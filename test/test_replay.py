"""minebl_ros.replay (ROS-free): anchor files (YAML, CSV), remaps, truth from topics of each type and
from CSV, each bad input refused with a message naming the fault."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer

from minebl_ros import replay
from minebl_ros.bag.types import typestore

ROOT = Path(__file__).resolve().parents[1]
S = 1_000_000_000


def test_anchor_csv_and_yaml(tmp_path) -> None:
    csv = tmp_path / "survey.csv"
    csv.write_text("ID, X, Y, Z, sigma\nA1,0,0,0,0.01\nA2,4,0,0,0.01\nA3,0,4,0,0.01\nA4,0,0,3,0.01\n")
    amap = replay.load_anchor_file(csv)
    assert amap.ids == ("A1", "A2", "A3", "A4") and amap.positions[3, 2] == 3.0
    # Column order follows the header; sigma is optional.
    (tmp_path / "b.csv").write_text("x,y,z,id\n0,0,0,A\n4,0,0,B\n0,4,0,C\n0,0,3,D\n")
    assert replay.load_anchor_file(tmp_path / "b.csv").ids == ("A", "B", "C", "D")
    yml = tmp_path / "site.yaml"
    yml.write_text(replay.anchor_map_yaml(amap))
    assert replay.load_anchor_file(yml).ids == amap.ids
    np.testing.assert_array_equal(replay.anchors_from_params([yml]).positions, amap.positions)
    assert replay.load_anchor_file(ROOT / "params" / "anchors.yaml").positions.shape[1] == 3


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        ("id,x,y\nA1,0,0\n", "missing z"),
        ("id,x,y,z\nA1,0,0,zero\n", "line 2"),
        ("id,x,y,z\nA1,0,0,0\nA1,1,0,0\nA3,0,1,0\nA4,0,0,1\n", "duplicate"),
        ("id,x,y,z\nA1,0,0,0\n", "anchor"),
        ("", "empty"),
    ],
)
def test_bad_anchor_csv_is_refused_by_name(tmp_path, text, reason) -> None:
    f = tmp_path / "a.csv"
    f.write_text(text)
    with pytest.raises(replay.ReplayInputError, match=f"(?i){reason}") as err:
        replay.load_anchor_file(f)
    assert "a.csv" in str(err.value)


def test_anchor_choice_order(tmp_path) -> None:
    params = ROOT / "params" / "anchors.yaml"
    bag_map = replay.load_anchor_file(params)
    assert "'x.csv'" not in replay.choose_anchors(None, [params], lambda: None).origin
    assert replay.choose_anchors(None, None, lambda: bag_map).origin.startswith("the bag's")
    no_map = tmp_path / "p.yaml"
    no_map.write_text("/**:\n  ros__parameters:\n    min_anchors: 4\n")
    assert replay.choose_anchors(None, [no_map], lambda: bag_map).origin.startswith("the bag's")
    with pytest.raises(replay.ReplayInputError, match="no anchor map"):
        replay.choose_anchors(None, [no_map], lambda: None)


def test_remaps() -> None:
    topics = ["/d455/color/image_raw", "/d455/aligned_depth_to_color/image_raw", "/odom"]
    m = replay.topic_map(topics, "d455/", ["/odom:=/robot/odom"])
    assert m == {
        "/d455/color/image_raw": "/camera/camera/color/image_raw",
        "/d455/aligned_depth_to_color/image_raw": "/camera/camera/aligned_depth_to_color/image_raw",
        "/odom": "/robot/odom",
    }
    assert replay.bag_topic_for(m, "/camera/camera/color/image_raw") == "/d455/color/image_raw"
    assert replay.camera_remaps(topics, "/camera/camera") == {}
    with pytest.raises(replay.ReplayInputError, match="FROM:=TO"):
        replay.parse_remaps(["/a=/b"])
    with pytest.raises(replay.ReplayInputError, match="not topics of the bag"):
        replay.topic_map(topics, None, ["/nope:=/x"])
    with pytest.raises(replay.ReplayInputError, match=r"image topics: /d455/.*--camera-ns"):
        replay.require_camera(Path("b"), topics, {})


def _truth_bag(path: Path) -> Path:
    store = typestore()
    g = store.types
    w = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    w.open()

    def add(topic, msgtype):
        return w.add_connection(
            topic, msgtype, msgdef=store.generate_msgdef(msgtype)[0], rihs01=store.hash_rihs01(msgtype)
        )

    def header(ns, frame):
        return g["std_msgs/msg/Header"](
            stamp=g["builtin_interfaces/msg/Time"](sec=ns // S, nanosec=ns % S), frame_id=frame
        )

    def pose(x):
        return g["geometry_msgs/msg/Pose"](
            position=g["geometry_msgs/msg/Point"](x=x, y=1.0, z=0.0),
            orientation=g["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        )

    conns = {
        "/pwc": add("/pwc", "geometry_msgs/msg/PoseWithCovarianceStamped"),
        "/odom": add("/odom", "nav_msgs/msg/Odometry"),
        "/tf": add("/tf", "tf2_msgs/msg/TFMessage"),
        "/img": add("/img", "std_msgs/msg/String"),
    }
    zero = g["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
    for k in range(3):
        ns = 5 * S + k * S // 10
        cov = g["geometry_msgs/msg/PoseWithCovariance"](pose=pose(float(k)), covariance=np.zeros(36))
        msg = g["geometry_msgs/msg/PoseWithCovarianceStamped"](header=header(ns, "map"), pose=cov)
        w.write(conns["/pwc"], ns, store.serialize_cdr(msg, "geometry_msgs/msg/PoseWithCovarianceStamped"))
        twist = g["geometry_msgs/msg/TwistWithCovariance"](
            twist=g["geometry_msgs/msg/Twist"](linear=zero, angular=zero), covariance=np.zeros(36)
        )
        odom = g["nav_msgs/msg/Odometry"](header=header(ns, "map"), child_frame_id="base_link", pose=cov, twist=twist)
        w.write(conns["/odom"], ns, store.serialize_cdr(odom, "nav_msgs/msg/Odometry"))
        tfs = [
            g["geometry_msgs/msg/TransformStamped"](
                header=header(ns, parent),
                child_frame_id=child,
                transform=g["geometry_msgs/msg/Transform"](
                    translation=g["geometry_msgs/msg/Vector3"](x=float(k) + off, y=1.0, z=0.0),
                    rotation=g["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
                ),
            )
            for parent, child, off in (("map", "base_link", 0.0), ("odom", "base_link", 9.0), ("map", "cam", 5.0))
        ]
        w.write(
            conns["/tf"], ns, store.serialize_cdr(g["tf2_msgs/msg/TFMessage"](transforms=tfs), "tf2_msgs/msg/TFMessage")
        )
        w.write(conns["/img"], ns, store.serialize_cdr(g["std_msgs/msg/String"](data="x"), "std_msgs/msg/String"))
    w.close()
    return path


@pytest.mark.parametrize(("topic", "frame"), [("/pwc", None), ("/odom", None), ("/tf", "base_link")])
def test_truth_from_each_topic_type(tmp_path, topic, frame) -> None:
    bag = _truth_bag(tmp_path / "truth")
    samples = replay.truth_from_topic(bag, topic, frame)
    assert [s.stamp_ns for s in samples] == [5 * S, 5 * S + S // 10, 5 * S + 2 * S // 10]
    assert [s.xyzquat[0] for s in samples] == [0.0, 1.0, 2.0]  # map -> base_link only, not odom's


def test_truth_topic_faults(tmp_path) -> None:
    bag = _truth_bag(tmp_path / "truth")
    with pytest.raises(replay.ReplayInputError, match="--truth-frame"):
        replay.truth_from_topic(bag, "/tf")
    with pytest.raises(replay.ReplayInputError, match="no transform map -> base_footprint"):
        replay.truth_from_topic(bag, "/tf", "base_footprint")
    with pytest.raises(replay.ReplayInputError, match="std_msgs/msg/String; expected one of"):
        replay.truth_from_topic(bag, "/img")
    with pytest.raises(replay.ReplayInputError, match="has no truth topic /nope"):
        replay.truth_from_topic(bag, "/nope")


def test_truth_csv(tmp_path) -> None:
    f = tmp_path / "t.csv"
    f.write_text("stamp_ns,x,y,z\n2000,1,2,3\n1000,0,0,0\n")
    s = replay.truth_from_csv(f)
    assert [x.stamp_ns for x in s] == [1000, 2000] and s[1].xyzquat == (1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 1.0)
    f.write_text("t,x,y,z\n1,0,0,0\n")
    with pytest.raises(replay.ReplayInputError, match="header must be stamp_ns"):
        replay.truth_from_csv(f)
    f.write_text("stamp_ns,x,y,z\n1,0,nan,0\n")
    with pytest.raises(replay.ReplayInputError, match="line 2"):
        replay.truth_from_csv(f)
