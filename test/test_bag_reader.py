"""minebl_ros.bag.reader and convert: reading bags, bag_info, frames as core numpy types, clear errors."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from rosbags.rosbag2 import Writer
from rosbags.rosbag2.enums import StoragePlugin

from minebl_ros.bag import topics as T
from minebl_ros.bag.convert import (
    BagConversionError,
    MessageFactory,
    camera_info_to_intrinsics,
    detections_from_msg,
    image_to_depth_mm,
    image_to_numpy,
    image_to_rgb,
    parse_label,
)
from minebl_ros.bag.reader import bag_info, iter_frames, read_anchor_map, read_bag
from minebl_ros.bag.simbag import DEFAULT_START_NS, sim_setup, write_sim_bag
from minebl_ros.bag.types import BagError, MessageDefinitionError, typestore
from minebl_ros.core.camera_model import CameraIntrinsics
from minebl_ros.core.transforms import Transform

REPO = Path(__file__).resolve().parents[1]
SMALL = {"width": 320, "height": 180}
SEED = 11


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    path = tmp_path_factory.mktemp("reader") / "bag"
    write_sim_bag(path, "default", 0.2, SEED, overrides=SMALL)
    return path, sim_setup("default", 0.2, SEED, overrides=SMALL)


def test_bag_info_counts_duration_types(bag):
    path, setup = bag
    info = bag_info(path)
    n = setup.frames
    assert info.message_count == 1 + 7 * n
    assert {t: s.count for t, s in info.topics.items()} == {
        T.ANCHORS: 1,
        T.COLOR_IMAGE: n,
        T.COLOR_INFO: n,
        T.DEPTH_IMAGE: n,
        T.DEPTH_INFO: n,
        T.GT_POSE: n,
        T.GT_TARGETS: n,
        T.GT_DETECTIONS: n,
    }
    assert info.msgtypes[T.GT_TARGETS] == "minebl_msgs/msg/TargetArray"
    assert info.start_ns == DEFAULT_START_NS
    assert info.duration_ns == round((n - 1) * 1e9 / setup.rate_hz)
    assert info.duration_s == pytest.approx((n - 1) / setup.rate_hz, abs=1e-9)
    assert info.size_bytes == sum(f.stat().st_size for f in path.glob("*.mcap"))
    text = str(info)
    assert T.DEPTH_IMAGE in text and "reliable/transient_local" in text
    d = json.loads(json.dumps(info.to_dict()))
    assert d["topics"][T.ANCHORS]["qos"] == [{"reliability": "reliable", "durability": "transient_local"}]


def test_bare_mcap_file_reads_too(bag):
    path, setup = bag
    (mcap,) = path.glob("*.mcap")
    info = bag_info(mcap)
    assert info.storage == "mcap" and info.count(T.COLOR_IMAGE) == setup.frames
    assert [m.timestamp_ns for m in read_bag(mcap, [T.GT_POSE])] == [
        m.timestamp_ns for m in read_bag(path, [T.GT_POSE])
    ]


def test_read_bag_filters_and_windows(bag):
    path, setup = bag
    msgs = list(read_bag(path, [T.GT_POSE, T.ANCHORS]))
    assert [m.topic for m in msgs[:2]] == [T.ANCHORS, T.GT_POSE]
    assert {m.msgtype for m in msgs} == {"geometry_msgs/msg/PoseStamped", "minebl_msgs/msg/AnchorMap"}
    stamps = [m.timestamp_ns for m in msgs]
    assert stamps == sorted(stamps)
    t2 = DEFAULT_START_NS + round(2e9 / setup.rate_hz)
    window = list(read_bag(path, [T.GT_POSE], start_ns=t2, stop_ns=t2 + 1))
    assert len(window) == 1 and window[0].timestamp_ns == t2


def test_raw_mode_gives_cdr_bytes(bag):
    path, _ = bag
    store = typestore()
    raw = next(read_bag(path, [T.GT_DETECTIONS], raw=True))
    dec = next(read_bag(path, [T.GT_DETECTIONS]))
    assert isinstance(raw.msg, bytes)
    assert repr(store.deserialize_cdr(raw.msg, raw.msgtype)) == repr(dec.msg)  # classes differ per store
    assert bytes(store.serialize_cdr(dec.msg, dec.msgtype)) == raw.msg


def test_frames_equal_the_simulator(bag):
    path, setup = bag
    sim = setup.simulator
    frames = list(iter_frames(path))
    assert len(frames) == setup.frames
    for f, k in zip(frames, setup.frame_indices, strict=True):
        s = sim.frame(k)
        assert f.color.dtype == np.uint8 and f.color.shape == (180, 320, 3)
        assert f.depth_mm.dtype == np.uint16 and f.depth_mm.shape == (180, 320)
        np.testing.assert_array_equal(f.color, s.color)
        np.testing.assert_array_equal(f.depth_mm, s.depth_mm)
        assert f.intrinsics == sim.intrinsics
        assert f.infra is None
        assert f.stamp_ns == DEFAULT_START_NS + round((k - setup.first_frame) * 1e9 / setup.rate_hz)
        truth = f.truth
        np.testing.assert_allclose(truth.base_in_map.rotation, s.base_in_map.rotation, atol=1e-12)
        np.testing.assert_array_equal(truth.base_in_map.translation, s.base_in_map.translation)
        assert [t.id for t in truth.targets] == [str(t.id) for t in s.targets]
        for a, b in zip(truth.targets, s.targets, strict=True):
            np.testing.assert_array_equal(a.position, b.position)
        assert [(n.kind, n.id, n.u, n.v, n.radius_px) for n in truth.visible] == [
            (n.kind, str(n.id), n.u, n.v, n.radius_px) for n in s.visible
        ]


def test_anchor_map(bag):
    path, setup = bag
    assert read_anchor_map(path) == setup.anchors


def _writer_bag(path: Path, store, topic: str, msgtype: str, msgs: list, stamps: list[int]):
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection(topic, msgtype, typestore=store)
        for m, ts in zip(msgs, stamps, strict=True):
            w.write(conn, ts, bytes(store.serialize_cdr(m, msgtype)))


def test_bag_without_anchors_or_frames(tmp_path):
    store = typestore()
    fac = MessageFactory(store)
    _writer_bag(
        tmp_path / "pose",
        store,
        T.GT_POSE,
        T.POSE_STAMPED,
        [fac.pose_stamped(Transform.identity(), fac.header(5, "map"))],
        [5],
    )
    assert read_anchor_map(tmp_path / "pose") is None
    with pytest.raises(BagError, match="no /camera/camera/color/image_raw topic"):
        list(iter_frames(tmp_path / "pose"))
    info = bag_info(tmp_path / "pose")
    assert info.message_count == 1 and info.duration_ns == 0 and info.start_ns == 5


def test_newer_message_revision_in_a_bag_fails_clearly(tmp_path):
    """A bag recorded with a different minebl_msgs (here: NodeDetection gained a field) is refused."""
    newer = tmp_path / "msg"
    shutil.copytree(REPO / "minebl_msgs" / "msg", newer)
    nd = newer / "NodeDetection.msg"
    nd.write_text(nd.read_text() + "uint8 class_id     # added in a newer revision\n")
    store = typestore(newer)
    t = store.types
    hdr = t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=1, nanosec=0), frame_id="c")
    det = t["minebl_msgs/msg/NodeDetection"](u=1.0, v=2.0, radius=3.0, score=0.5, label="node", class_id=7)
    arr = t[T.DETECTION_ARRAY](header=hdr, detections=[det])
    _writer_bag(tmp_path / "newer", store, "/minebl/detections", T.DETECTION_ARRAY, [arr], [1_000_000_000])
    with pytest.raises(MessageDefinitionError) as exc:
        next(read_bag(tmp_path / "newer"))
    err = str(exc.value)
    assert "minebl_msgs/msg/NodeDetectionArray" in err and "/minebl/detections" in err
    assert "nested type minebl_msgs/msg/NodeDetection" in err and "'class_id' (uint8)" in err
    assert isinstance(exc.value, BagError)
    # Other topics of such a bag can still be read; the check applies to the topics asked for.
    assert bag_info(tmp_path / "newer").count("/minebl/detections") == 1


def test_missing_topic_path_and_garbage_are_one_line_errors(bag, tmp_path):
    path, _ = bag
    with pytest.raises(BagError, match="has no topic.s. /nope"):
        list(read_bag(path, ["/nope"]))
    with pytest.raises(BagError, match="does not exist"):
        bag_info(tmp_path / "missing")
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all" * 10)
    with pytest.raises(BagError) as exc:
        list(read_bag(junk))
    assert "\n" not in str(exc.value) and "junk.mcap" in str(exc.value)
    txt = tmp_path / "notes.txt"
    txt.write_text("hello")
    with pytest.raises(BagError, match="notes.txt"):
        bag_info(txt)


def test_truncated_bag_is_a_bag_error(bag, tmp_path):
    path, _ = bag
    cut = tmp_path / "cut"
    shutil.copytree(path, cut)
    (mcap,) = cut.glob("*.mcap")
    data = mcap.read_bytes()
    mcap.write_bytes(data[: len(data) // 2])
    with pytest.raises(BagError) as exc:
        list(read_bag(cut))
    assert "\n" not in str(exc.value)


def test_sqlite3_bag_reads_like_mcap(tmp_path):
    write_sim_bag(tmp_path / "sq", "default", 0.1, SEED, overrides=SMALL, storage="sqlite3")
    write_sim_bag(tmp_path / "mc", "default", 0.1, SEED, overrides=SMALL)
    a, b = list(iter_frames(tmp_path / "sq")), list(iter_frames(tmp_path / "mc"))
    assert len(a) == len(b) == 3
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x.color, y.color)
        np.testing.assert_array_equal(x.depth_mm, y.depth_mm)
    assert read_anchor_map(tmp_path / "sq") == read_anchor_map(tmp_path / "mc")


def test_frames_pair_by_stamp_within_slop(tmp_path):
    """Depth stamped 2 ms after colour (as a D455 delivers it) is still paired; unpaired colour is dropped."""
    store = typestore()
    fac = MessageFactory(store)
    intr = CameraIntrinsics.d455(32, 18)
    rgb = np.arange(32 * 18 * 3, dtype=np.uint8).reshape(18, 32, 3)
    depth = (np.arange(32 * 18, dtype=np.uint16) * 7).reshape(18, 32)
    with Writer(tmp_path / "skew", version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c = {
            t: w.add_connection(t, ty, typestore=store)
            for t, ty in ((T.COLOR_IMAGE, T.IMAGE), (T.COLOR_INFO, T.CAMERA_INFO), (T.DEPTH_IMAGE, T.IMAGE))
        }
        for i in range(4):
            tc = 10**9 + i * 33_000_000
            td = tc + 2_000_000
            hc, hd = fac.header(tc, T.COLOR_FRAME), fac.header(td, T.COLOR_FRAME)
            w.write(c[T.COLOR_IMAGE], tc + 1000, fac.serialize(fac.image(rgb, "rgb8", hc), T.IMAGE))
            if i == 0:
                w.write(c[T.COLOR_INFO], tc + 1000, fac.serialize(fac.camera_info(intr, hc), T.CAMERA_INFO))
            if i != 2:  # frame 2 loses its depth
                w.write(c[T.DEPTH_IMAGE], td + 5000, fac.serialize(fac.image(depth, "16UC1", hd), T.IMAGE))
    frames = list(iter_frames(tmp_path / "skew"))
    assert [f.stamp_ns for f in frames] == [10**9 + i * 33_000_000 for i in (0, 1, 3)]
    for f in frames:
        np.testing.assert_array_equal(f.color, rgb)
        np.testing.assert_array_equal(f.depth_mm, depth)
        assert f.intrinsics == intr and f.truth is None


# ---------------------------------------------------------------------------------------------
# Converters on hand-made messages


def _img(arr: np.ndarray, encoding: str, big: bool = False, pad: int = 0):
    a = arr.astype(arr.dtype.newbyteorder(">" if big else "<"))
    h, w = a.shape[:2]
    row = a.reshape(h, -1).view(np.uint8)
    data = np.concatenate([row, np.zeros((h, pad), np.uint8)], axis=1).reshape(-1)
    return SimpleNamespace(
        encoding=encoding, height=h, width=w, step=row.shape[1] + pad, is_bigendian=int(big), data=data
    )


def test_image_converters_honour_step_and_endianness():
    d = (np.arange(12, dtype=np.uint16) * 1000).reshape(3, 4)
    for big in (False, True):
        out = image_to_depth_mm(_img(d, "16UC1", big=big, pad=6))
        np.testing.assert_array_equal(out, d)
        assert out.dtype == np.uint16 and out.dtype.byteorder in ("=", "<")
    rgb = np.arange(3 * 4 * 3, dtype=np.uint8).reshape(3, 4, 3)
    np.testing.assert_array_equal(image_to_rgb(_img(rgb, "rgb8", pad=4)), rgb)
    np.testing.assert_array_equal(image_to_rgb(_img(rgb[:, :, ::-1].copy(), "bgr8")), rgb)
    mono = rgb[:, :, 0].copy()
    np.testing.assert_array_equal(image_to_rgb(_img(mono, "mono8")), np.repeat(mono[:, :, None], 3, 2))
    metres = np.array([[1.2345, np.nan], [0.0, 2.0]], dtype=np.float32)
    np.testing.assert_array_equal(image_to_depth_mm(_img(metres, "32FC1")), [[1234, 0], [0, 2000]])
    with pytest.raises(BagConversionError, match="unsupported image encoding 'yuv422'"):
        image_to_numpy(SimpleNamespace(encoding="yuv422"))
    short = _img(d, "16UC1")
    short.step = 4
    with pytest.raises(BagConversionError, match="step 4 is shorter"):
        image_to_numpy(short)
    with pytest.raises(BagConversionError, match="must be rgb8"):
        image_to_rgb(_img(d, "16UC1"))


def test_camera_info_and_labels():
    store = typestore()
    fac = MessageFactory(store)
    intr = CameraIntrinsics(640, 360, 400.0, 401.0, 319.5, 179.5, (0.1, -0.01, 0.0, 0.0, 0.001))
    info = fac.camera_info(intr, fac.header(0, T.COLOR_FRAME))
    back = store.deserialize_cdr(store.serialize_cdr(info, T.CAMERA_INFO), T.CAMERA_INFO)
    assert camera_info_to_intrinsics(back) == intr
    empty = SimpleNamespace(width=0, height=0, k=np.zeros(9), d=np.zeros(0))
    with pytest.raises(BagConversionError, match="empty"):
        camera_info_to_intrinsics(empty)
    assert parse_label("anchor:A07") == ("anchor", "A07")
    assert parse_label("target:101") == ("target", "101")
    assert parse_label("node") == ("", "node")
    det = fac.detection_array([("target:9", 1.0, 2.0, 3.0, 1.0), ("node", 4.0, 5.0, 6.0, 0.5)], fac.header(0, "c"))
    nodes = detections_from_msg(det)
    assert [(n.kind, n.id, n.u, n.v, n.radius_px) for n in nodes] == [
        ("target", "9", 1.0, 2.0, 3.0),
        ("", "node", 4.0, 5.0, 6.0),
    ]
