"""compat/tf2_msgs: the wheel workspace's TFMessage is real tf2's (same RIHS01 hash, same CDR bytes)."""

from __future__ import annotations

import importlib
import json
import os
from pathlib import Path

import numpy as np
import pytest
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from minebl_ros.bag.types import check_definition, typestore

REPO = Path(__file__).resolve().parents[1]
COMPAT_MSG = REPO / "compat" / "tf2_msgs" / "msg" / "TFMessage.msg"
TFMESSAGE = "tf2_msgs/msg/TFMessage"
REQUIRE_ROS = os.environ.get("MINEBL_REQUIRE_ROS") == "1"


def _ros_module(name: str):
    """The module; skipped without ROS, a failure under MINEBL_REQUIRE_ROS=1 (make test)."""
    if REQUIRE_ROS:
        return importlib.import_module(name)
    try:
        return importlib.import_module(name)
    except ImportError as exc:
        pytest.skip(f"{name} is not importable here: {exc}")


def _installed_description() -> dict:
    """The rosidl type description of whichever tf2_msgs the ament index has (ours or an apt one)."""
    packages = _ros_module("ament_index_python.packages")
    try:
        share = Path(packages.get_package_share_directory("tf2_msgs"))
    except (LookupError, ValueError) as exc:
        if REQUIRE_ROS:
            raise AssertionError("tf2_msgs is in no ament index: run `make build`") from exc
        pytest.skip(f"tf2_msgs is not installed: {exc}")
    return json.loads((share / "msg" / "TFMessage.json").read_text())


def test_compat_definition_is_geometry2s():
    """Field for field the definition of ros2/geometry2 (jazzy), which rosbags' Jazzy store holds."""
    jazzy = get_typestore(Stores.ROS2_JAZZY)
    ours = get_types_from_msg(COMPAT_MSG.read_text(), TFMESSAGE)
    assert ours[TFMESSAGE] == jazzy.fielddefs[TFMESSAGE]
    mine = get_typestore(Stores.EMPTY)
    mine.register({k: v for k, v in jazzy.fielddefs.items() if not k.startswith("tf2_msgs/")})
    mine.register(ours)
    assert mine.hash_rihs01(TFMESSAGE) == jazzy.hash_rihs01(TFMESSAGE)


def test_installed_type_hash_equals_jazzy():
    """rosidl's generated hash (what DDS type matching and ros2 bag use) equals real tf2_msgs'."""
    desc = _installed_description()
    hashes = {h["type_name"]: h["hash_string"] for h in desc["type_hashes"]}
    jazzy = get_typestore(Stores.ROS2_JAZZY)
    assert hashes[TFMESSAGE] == jazzy.hash_rihs01(TFMESSAGE)
    assert hashes["geometry_msgs/msg/TransformStamped"] == jazzy.hash_rihs01("geometry_msgs/msg/TransformStamped")


def _sample(store):
    t = store.types
    out = []
    for i, (parent, child) in enumerate((("odom", "base_link"), ("base_link", "camera_link"))):
        out.append(
            t["geometry_msgs/msg/TransformStamped"](
                header=t["std_msgs/msg/Header"](
                    stamp=t["builtin_interfaces/msg/Time"](sec=10 + i, nanosec=500), frame_id=parent
                ),
                child_frame_id=child,
                transform=t["geometry_msgs/msg/Transform"](
                    translation=t["geometry_msgs/msg/Vector3"](x=1.0 + i, y=-0.5, z=0.25),
                    rotation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=np.sin(0.2), w=np.cos(0.2)),
                ),
            )
        )
    return t[TFMESSAGE](transforms=out)


def test_bag_typestore_reads_and_checks_tfmessage():
    """minebl_ros.bag.types' store (used by reader and simbag) round-trips TFMessage and accepts its text."""
    store = typestore()
    msg = _sample(store)
    back = store.deserialize_cdr(store.serialize_cdr(msg, TFMESSAGE), TFMESSAGE)
    assert [tf.child_frame_id for tf in back.transforms] == ["base_link", "camera_link"]
    assert back.transforms[1].transform.translation.x == 2.0
    text = COMPAT_MSG.read_text() + "\n" + "=" * 80 + "\nMSG: geometry_msgs/TransformStamped\n"
    text += "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/Transform transform\n"
    check_definition(TFMESSAGE, text, "ros2msg", store=store)
    check_definition(TFMESSAGE, "", digest=store.hash_rihs01(TFMESSAGE), store=store)


def test_rclpy_tfmessage_bytes_equal_rosbags():
    """The importable tf2_msgs (compat or apt) serialises exactly as the Jazzy definition does."""
    ser = _ros_module("rclpy.serialization")
    mod = _ros_module("tf2_msgs.msg")
    geo = _ros_module("geometry_msgs.msg")
    store = typestore()
    ref = _sample(store)
    msg = mod.TFMessage()
    for r in ref.transforms:
        ts = geo.TransformStamped()
        ts.header.stamp.sec = r.header.stamp.sec
        ts.header.stamp.nanosec = r.header.stamp.nanosec
        ts.header.frame_id = r.header.frame_id
        ts.child_frame_id = r.child_frame_id
        tr, q = r.transform.translation, r.transform.rotation
        ts.transform.translation.x, ts.transform.translation.y, ts.transform.translation.z = tr.x, tr.y, tr.z
        ts.transform.rotation.x, ts.transform.rotation.y = q.x, q.y
        ts.transform.rotation.z, ts.transform.rotation.w = q.z, q.w
        msg.transforms.append(ts)
    # Byte equality would compare alignment padding, which Fast CDR leaves uninitialised.
    back = store.deserialize_cdr(bytes(ser.serialize_message(msg)), TFMESSAGE)
    assert _plain(back) == _plain(ref)
    ros = ser.deserialize_message(bytes(store.serialize_cdr(ref, TFMESSAGE)), mod.TFMessage)
    assert ros == msg


def _plain(msg):
    if hasattr(msg, "__dataclass_fields__"):
        return {k: _plain(getattr(msg, k)) for k in msg.__dataclass_fields__ if k != "__msgtype__"}
    if isinstance(msg, list):
        return [_plain(x) for x in msg]
    return msg
