"""minebl_ros.bag.types: the Jazzy + minebl_msgs typestore and the recorded-definition check (no rclpy)."""

from __future__ import annotations

import importlib
import json
from pathlib import Path

import numpy as np
import pytest
from rosbags.interfaces import MessageDefinitionFormat

from minebl_ros.bag.types import (
    MessageDefinitionError,
    check_definition,
    compare_fields,
    describe_type,
    minebl_types,
    msg_dir,
    parse_definition,
    typestore,
)

REPO = Path(__file__).resolve().parents[1]
MSG_FILES = sorted((REPO / "minebl_msgs" / "msg").glob("*.msg"))
TYPES = [f"minebl_msgs/msg/{p.stem}" for p in MSG_FILES]
SEP = "=" * 80 + "\n"


def _ros_module(name: str):
    """The module, or skip: these checks need the ROS 2 Python packages (rclpy, built minebl_msgs)."""
    try:
        return importlib.import_module(name)
    except ImportError as exc:
        pytest.skip(f"{name} is not importable here: {exc}")


@pytest.fixture(scope="module")
def store():
    return typestore()


def test_msg_dir_is_the_source_tree():
    assert msg_dir() == REPO / "minebl_msgs" / "msg"
    assert len(MSG_FILES) == 9


def test_every_msg_file_is_registered(store):
    assert set(minebl_types()) == set(TYPES)
    for t in TYPES:
        assert t in store.fielddefs
    # Standard Jazzy types come from rosbags' store.
    for t in ("sensor_msgs/msg/Image", "sensor_msgs/msg/CameraInfo", "geometry_msgs/msg/PoseStamped"):
        assert t in store.fielddefs


@pytest.mark.parametrize("name", TYPES)
def test_type_hash_matches_rosidl(store, name):
    """rosbags' RIHS01 equals the hash rosidl generated for the built package (what ros2 bag records)."""
    js = REPO / "install" / "minebl_msgs" / "share" / "minebl_msgs" / "msg" / f"{name.rsplit('/', 1)[1]}.json"
    if not js.is_file():
        pytest.skip("minebl_msgs is not built (no install/ type description)")
    desc = json.loads(js.read_text())
    hashes = {h["type_name"]: h["hash_string"] for h in desc["type_hashes"]}
    assert store.hash_rihs01(name) == hashes[name]


def _sample(store, name: str):
    t = store.types
    point = t["geometry_msgs/msg/Point"](x=1.5, y=-2.25, z=3.0)
    header = t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=12, nanosec=345), frame_id="map")
    cov = np.arange(9, dtype=np.float64) * 0.5
    one = {
        "minebl_msgs/msg/Anchor": lambda: t[name](id="A01", position=point, radius=0.035),
        "minebl_msgs/msg/NodeDetection": lambda: t[name](u=1.25, v=2.5, radius=3.0, score=0.75, label="node"),
        "minebl_msgs/msg/NodePoint": lambda: t[name](
            id="A02", position=point, covariance=cov, u=4.0, v=5.0, num_pixels=77
        ),
        "minebl_msgs/msg/NodeRange": lambda: t[name](anchor_id="A03", target_id="camera", range=4.5, variance=0.01),
        "minebl_msgs/msg/Target": lambda: t[name](
            id="101", position=point, covariance=cov, residual=0.02, num_anchors=5
        ),
    }
    if name in one:
        return one[name]()
    arrays = {
        "minebl_msgs/msg/AnchorMap": ("anchors", "minebl_msgs/msg/Anchor"),
        "minebl_msgs/msg/NodeDetectionArray": ("detections", "minebl_msgs/msg/NodeDetection"),
        "minebl_msgs/msg/TargetArray": ("targets", "minebl_msgs/msg/Target"),
    }
    if name in arrays:
        field, item = arrays[name]
        return t[name](header=header, **{field: [_sample(store, item), _sample(store, item)]})
    assert name == "minebl_msgs/msg/RangeArray"
    return t[name](
        header=header,
        nodes=[_sample(store, "minebl_msgs/msg/NodePoint")],
        ranges=[_sample(store, "minebl_msgs/msg/NodeRange")] * 3,
    )


def _as_plain(msg):
    if hasattr(msg, "__dataclass_fields__"):
        return {k: _as_plain(getattr(msg, k)) for k in msg.__dataclass_fields__ if k != "__msgtype__"}
    if isinstance(msg, np.ndarray):
        return msg.tolist()
    if isinstance(msg, list):
        return [_as_plain(x) for x in msg]
    return msg


@pytest.mark.parametrize("name", TYPES)
def test_minebl_types_serialise_and_deserialise(store, name):
    msg = _sample(store, name)
    raw = store.serialize_cdr(msg, name)
    back = store.deserialize_cdr(raw, name)
    assert _as_plain(back) == _as_plain(msg)


@pytest.mark.parametrize("name", TYPES)
def test_rclpy_reads_our_payloads(store, name):
    """The CDR bytes we write are what rclpy (and so ros2 bag play) deserialises, field for field."""
    ser = _ros_module("rclpy.serialization")
    mod = _ros_module("minebl_msgs.msg")
    cls = getattr(mod, name.rsplit("/", 1)[1], None)
    if cls is None:
        pytest.skip("minebl_msgs is not built (no Python message classes)")
    msg = _sample(store, name)
    ros = ser.deserialize_message(bytes(store.serialize_cdr(msg, name)), cls)

    def plain_ros(m):
        if hasattr(m, "get_fields_and_field_types"):
            return {k: plain_ros(getattr(m, k)) for k in m.get_fields_and_field_types()}
        if isinstance(m, (list, tuple)) or type(m).__name__ == "array":
            return [plain_ros(x) for x in m]
        if isinstance(m, np.ndarray):
            return m.tolist()
        return m

    assert plain_ros(ros) == _as_plain(msg)


@pytest.mark.parametrize("name", TYPES)
def test_own_definition_passes_the_check(store, name):
    text, _ = store.generate_msgdef(name, ros_version=2)
    check_definition(name, text, MessageDefinitionFormat.MSG, digest=store.hash_rihs01(name), store=store)


def _rosbag2_style(store, name: str, files: dict[str, str] | None = None) -> str:
    """Definition as rosbag2 records it: the .msg text with comments, then each dependency's."""
    files = files or {}
    own = {f"minebl_msgs/msg/{p.stem}": p.read_text() for p in MSG_FILES}
    own.update(files)
    text, _ = store.generate_msgdef(name, ros_version=2)
    sections = text.split(SEP)
    out = [own.get(name, sections[0])]
    for sec in sections[1:]:
        header, body = sec.split("\n", 1)
        dep = header.removeprefix("MSG: ")
        full = dep.replace("/", "/msg/", 1) if "/msg/" not in dep else dep
        out.append(f"MSG: {dep}\n{own.get(full, body)}")
    return SEP.join(out)


def test_rosbag2_style_text_with_comments_passes(store):
    for name in TYPES:
        check_definition(name, _rosbag2_style(store, name), "ros2msg", store=store)


def test_changed_field_type_raises_naming_type_and_field(store):
    name = "minebl_msgs/msg/NodeDetection"
    text = (MSG_FILES[0].parent / "NodeDetection.msg").read_text().replace("float64 score", "float32 score")
    with pytest.raises(MessageDefinitionError) as exc:
        check_definition(name, text, "ros2msg", store=store, topic="/minebl/detections")
    err = exc.value
    assert err.msgtype == name and err.topic == "/minebl/detections"
    assert name in str(err) and "/minebl/detections" in str(err)
    assert "'score' is float32 in the bag, float64 here" in str(err)


def test_added_and_removed_fields_are_named(store):
    name = "minebl_msgs/msg/Target"
    text = (MSG_FILES[0].parent / "Target.msg").read_text()
    text = text.replace("float64 residual", "uint8 quality").rstrip() + "\nstring source\n"
    with pytest.raises(MessageDefinitionError) as exc:
        check_definition(name, text, "ros2msg", store=store)
    msg = str(exc.value)
    assert "lacks field(s) 'residual' (float64)" in msg
    assert "extra field(s) 'quality' (uint8), 'source' (string)" in msg


def test_nested_type_difference_is_reported_with_the_topic_type(store):
    name = "minebl_msgs/msg/NodeDetectionArray"
    newer = (MSG_FILES[0].parent / "NodeDetection.msg").read_text() + "uint8 class_id\n"
    text = _rosbag2_style(store, name, {"minebl_msgs/msg/NodeDetection": newer})
    with pytest.raises(MessageDefinitionError) as exc:
        check_definition(name, text, "ros2msg", store=store)
    assert exc.value.msgtype == name
    assert "nested type minebl_msgs/msg/NodeDetection" in str(exc.value)
    assert "'class_id' (uint8)" in str(exc.value)


def test_array_length_change_raises(store):
    name = "minebl_msgs/msg/NodePoint"
    text = (MSG_FILES[0].parent / "NodePoint.msg").read_text().replace("float64[9]", "float64[6]")
    with pytest.raises(MessageDefinitionError, match=r"float64\[6\] in the bag, float64\[9\] here"):
        check_definition(name, text, "ros2msg", store=store)


def test_unknown_minebl_type_raises(store):
    with pytest.raises(MessageDefinitionError, match="minebl_msgs/msg/Widget"):
        check_definition("minebl_msgs/msg/Widget", "float64 x\n", "ros2msg", store=store)


def test_digest_only_is_compared(store):
    name = "minebl_msgs/msg/AnchorMap"
    check_definition(name, "", digest=store.hash_rihs01(name), store=store)
    with pytest.raises(MessageDefinitionError, match="type hash RIHS01_00"):
        check_definition(name, "", digest="RIHS01_" + "0" * 64, store=store)
    check_definition(name, "", digest=None, store=store)  # nothing recorded: nothing to check


def test_packages_limits_the_check(store):
    # A different std type nested in a minebl type is ignored when only minebl_msgs is checked.
    name = "minebl_msgs/msg/Anchor"
    text = (MSG_FILES[0].parent / "Anchor.msg").read_text() + SEP + "MSG: geometry_msgs/Point\nfloat32 x\n"
    with pytest.raises(MessageDefinitionError, match="geometry_msgs/msg/Point"):
        check_definition(name, text, "ros2msg", store=store)
    check_definition(name, text, "ros2msg", store=store, packages=("minebl_msgs",))


def test_idl_definitions_are_parsed():
    idl = """
module minebl_msgs { module msg {
  struct NodeDetection { double u; double v; double radius; float score; string label; };
}; };
"""
    types = parse_definition("minebl_msgs/msg/NodeDetection", idl, MessageDefinitionFormat.IDL)
    with pytest.raises(MessageDefinitionError, match="'score' is float32"):
        check_definition("minebl_msgs/msg/NodeDetection", idl, MessageDefinitionFormat.IDL)
    assert "minebl_msgs/msg/NodeDetection" in types


def test_describe_type_and_compare_fields(store):
    fields = dict(store.fielddefs["sensor_msgs/msg/CameraInfo"][1])
    assert describe_type(fields["k"]) == "float64[9]"
    assert describe_type(fields["d"]) == "float64[]"
    assert describe_type(fields["header"]) == "std_msgs/msg/Header"
    a = store.fielddefs["minebl_msgs/msg/NodeRange"]
    assert compare_fields(a, a) is None
    swapped = (a[0], [a[1][1], a[1][0], *a[1][2:]])
    assert "different order" in compare_fields(a, swapped)
