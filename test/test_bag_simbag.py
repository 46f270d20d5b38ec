"""minebl_ros.bag.simbag: simulated MCAP bags hold camera_node's topics, ground truth and the anchor map."""

from __future__ import annotations

import importlib

import numpy as np
import pytest
import yaml
from rosbags.interfaces import QosDurability, QosReliability

from minebl_ros.bag import topics as T
from minebl_ros.bag.reader import bag_info, iter_frames, read_bag
from minebl_ros.bag.simbag import DEFAULT_START_NS, load_anchor_map, main, sim_setup, verify_sim_bag, write_sim_bag
from minebl_ros.bag.types import BagError
from minebl_ros.core.anchors import AnchorMapError
from minebl_ros.resources import ResourceError, scenario_path
from minebl_ros.sim.render import TunnelSimulator
from minebl_ros.sim.scenario import Scenario, ScenarioError

SMALL = {"width": 320, "height": 180}
SECONDS = 0.2  # 6 frames at the default scenario's 30 Hz
SEED = 5
CAMERA_NODE_TOPICS = {
    "/camera/camera/color/image_raw": "sensor_msgs/msg/Image",
    "/camera/camera/color/camera_info": "sensor_msgs/msg/CameraInfo",
    "/camera/camera/aligned_depth_to_color/image_raw": "sensor_msgs/msg/Image",
    "/camera/camera/aligned_depth_to_color/camera_info": "sensor_msgs/msg/CameraInfo",
    "/minebl/ground_truth/pose": "geometry_msgs/msg/PoseStamped",
    "/minebl/ground_truth/targets": "minebl_msgs/msg/TargetArray",
    "/minebl/ground_truth/detections": "minebl_msgs/msg/NodeDetectionArray",
    "/minebl/anchors": "minebl_msgs/msg/AnchorMap",
}


def _ros_module(name: str):
    """The module, or skip: these checks need the ROS 2 Python packages (rclpy, built minebl_msgs)."""
    try:
        return importlib.import_module(name)
    except ImportError as exc:
        pytest.skip(f"{name} is not importable here: {exc}")


def _write(path, seed=SEED, **kw):
    kw.setdefault("overrides", SMALL)
    return write_sim_bag(path, "default", kw.pop("seconds", SECONDS), seed, **kw)


@pytest.fixture(scope="module")
def small_bag(tmp_path_factory):
    path = tmp_path_factory.mktemp("simbag") / "small"
    summary = _write(path)
    setup = sim_setup("default", SECONDS, SEED, overrides=SMALL)
    return path, summary, setup


def _payloads(path):
    return [(m.topic, m.timestamp_ns, m.msg) for m in read_bag(path, raw=True)]


def test_topics_types_and_counts(small_bag):
    path, summary, setup = small_bag
    assert summary.msgtypes == CAMERA_NODE_TOPICS
    n = setup.frames
    assert n == 6
    for topic in CAMERA_NODE_TOPICS:
        assert summary.count(topic) == (1 if topic == T.ANCHORS else n)
    assert summary.storage == "mcap" and "zstd" in summary.compression
    assert summary.size_bytes > 0 and summary.files[0].suffix == ".mcap"


def test_topic_constants_match_camera_node():
    cam = _ros_module("minebl_ros.nodes.camera_node")
    assert T.COLOR_NS == cam.COLOR_NS and T.DEPTH_NS == cam.DEPTH_NS
    assert T.INFRA_IMAGE == getattr(cam, "INFRA_TOPIC", T.INFRA_IMAGE)
    frame_param = next(s for s in cam.SPECS if s.name == "frame_id")
    map_param = next(s for s in cam.SPECS if s.name == "map_frame")
    assert (frame_param.default, map_param.default) == (T.COLOR_FRAME, T.MAP_FRAME)


def test_ground_truth_labels_match_camera_node():
    convert = _ros_module("minebl_ros.ros.convert")
    if not hasattr(convert, "truth_label"):
        pytest.skip("camera_node's label helper is not there")
    assert convert.truth_label("anchor", "A01") == T.ANCHOR_LABEL_PREFIX + "A01"
    assert convert.truth_label("target", 101) == T.TARGET_LABEL_PREFIX + "101"


def test_recorded_qos(small_bag):
    _, summary, _ = small_bag
    for topic in T.CAMERA_TOPICS:
        (q,) = summary.topics[topic].qos
        assert q.reliability == QosReliability.BEST_EFFORT and q.durability == QosDurability.VOLATILE
        assert q.depth == 5
    (q,) = summary.topics[T.ANCHORS].qos
    assert q.reliability == QosReliability.RELIABLE and q.durability == QosDurability.TRANSIENT_LOCAL
    assert q.depth == 1
    for topic in T.GROUND_TRUTH_TOPICS:
        (q,) = summary.topics[topic].qos
        assert q.reliability == QosReliability.RELIABLE and q.durability == QosDurability.VOLATILE


def test_qos_mirrors_the_nodes_profiles():
    qos = _ros_module("minebl_ros.ros.qos")
    for ours, theirs in (
        (T.SENSOR_QOS, qos.SENSOR),
        (T.RELIABLE_QOS, qos.RELIABLE),
        (T.LATCHED_QOS, qos.LATCHED),
    ):
        assert ours.depth == theirs.depth
        assert ours.reliability.name == theirs.reliability.name
        assert ours.durability.name == theirs.durability.name
        assert ours.history.name == theirs.history.name


def test_stamps_and_log_times(small_bag):
    path, summary, setup = small_bag
    rate = setup.rate_hz
    expect = [DEFAULT_START_NS + round(i * 1e9 / rate) for i in range(setup.frames)]
    for topic in CAMERA_NODE_TOPICS:
        msgs = list(read_bag(path, [topic]))
        for m in msgs:
            h = m.msg.header
            assert m.timestamp_ns == h.stamp.sec * 10**9 + h.stamp.nanosec
        if topic != T.ANCHORS:
            assert [m.timestamp_ns for m in msgs] == expect
    assert summary.start_ns == DEFAULT_START_NS
    assert summary.duration_ns == expect[-1] - expect[0]


def test_round_trip_of_every_topic(small_bag):
    path, _, setup = small_bag
    sim = setup.simulator
    intr = sim.intrinsics
    by_topic: dict[str, list] = {}
    for m in read_bag(path):
        by_topic.setdefault(m.topic, []).append(m.msg)

    (amsg,) = by_topic[T.ANCHORS]
    assert amsg.header.frame_id == "map"
    assert [a.id for a in amsg.anchors] == list(setup.anchors.ids)
    pos = np.array([[a.position.x, a.position.y, a.position.z] for a in amsg.anchors])
    np.testing.assert_array_equal(pos, setup.anchors.positions)
    assert {a.radius for a in amsg.anchors} == {setup.anchors.radius}

    for i, k in enumerate(setup.frame_indices):
        f = sim.frame(k)
        img = by_topic[T.COLOR_IMAGE][i]
        assert (img.encoding, img.height, img.width, img.step, img.is_bigendian) == ("rgb8", 180, 320, 960, 0)
        assert img.header.frame_id == "camera_color_optical_frame"
        np.testing.assert_array_equal(np.asarray(img.data).reshape(180, 320, 3), f.color)
        dep = by_topic[T.DEPTH_IMAGE][i]
        assert (dep.encoding, dep.height, dep.width, dep.step, dep.is_bigendian) == (
            "16UC1",
            180,
            320,
            640,
            0,
        )
        assert dep.header.frame_id == "camera_color_optical_frame"
        np.testing.assert_array_equal(np.asarray(dep.data).view("<u2").reshape(180, 320), f.depth_mm)
        for info in (by_topic[T.COLOR_INFO][i], by_topic[T.DEPTH_INFO][i]):
            assert info.header.frame_id == "camera_color_optical_frame"
            assert (info.width, info.height, info.distortion_model) == (320, 180, "plumb_bob")
            np.testing.assert_allclose(info.k.reshape(3, 3), intr.K)
            np.testing.assert_allclose(info.p.reshape(3, 4)[:, :3], intr.K)
            np.testing.assert_array_equal(info.r.reshape(3, 3), np.eye(3))
            np.testing.assert_array_equal(info.d, np.zeros(5))
        pose = by_topic[T.GT_POSE][i]
        assert pose.header.frame_id == "map"
        p, o = pose.pose.position, pose.pose.orientation
        np.testing.assert_allclose([p.x, p.y, p.z, o.x, o.y, o.z, o.w], f.base_in_map.to_xyzquat(), atol=1e-12)
        tgt = by_topic[T.GT_TARGETS][i]
        assert tgt.header.frame_id == "map"
        assert [t.id for t in tgt.targets] == [str(t.id) for t in f.targets]
        for t, truth in zip(tgt.targets, f.targets, strict=True):
            np.testing.assert_array_equal([t.position.x, t.position.y, t.position.z], truth.position)
            assert not np.any(t.covariance) and t.residual == 0.0 and t.num_anchors == 0
        det = by_topic[T.GT_DETECTIONS][i]
        assert det.header.frame_id == "camera_color_optical_frame"  # pixel coordinates, as camera_node
        assert len(det.detections) == len(f.visible) > 0
        for d, node in zip(det.detections, f.visible, strict=True):
            assert d.label == f"{node.kind}:{node.id}"
            assert (d.u, d.v, d.radius, d.score) == (node.u, node.v, node.radius_px, 1.0)
    labels = {d.label.split(":")[0] for msg in by_topic[T.GT_DETECTIONS] for d in msg.detections}
    assert labels == {"anchor", "target"}


def test_same_seed_gives_identical_payloads(small_bag, tmp_path):
    path, _, _ = small_bag
    again = tmp_path / "again"
    _write(again)
    a, b = _payloads(path), _payloads(again)
    assert len(a) == len(b) == 1 + 7 * 6
    assert a == b


def test_other_seed_changes_the_noise_not_the_motion(small_bag, tmp_path):
    path, _, _ = small_bag
    other = tmp_path / "other"
    _write(other, seed=SEED + 1)
    a = {(t, ts): d for t, ts, d in _payloads(path)}
    b = {(t, ts): d for t, ts, d in _payloads(other)}
    assert a.keys() == b.keys()
    colour = [k for k in a if k[0] == T.COLOR_IMAGE]
    assert all(a[k] != b[k] for k in colour)
    poses = [k for k in a if k[0] == T.GT_POSE]
    assert all(a[k] == b[k] for k in poses)


def test_rate_start_and_start_time(tmp_path):
    start_ns = 1_000_000_123
    summary = _write(tmp_path / "b", seconds=1.0, rate_hz=5.0, start_s=2.0, start_time_ns=start_ns)
    assert summary.count(T.COLOR_IMAGE) == 5
    assert summary.start_ns == start_ns and summary.duration_ns == 800_000_000
    assert summary.custom_data["minebl.first_frame"] == "10"
    assert summary.custom_data["minebl.rate_hz"] == "5.0"
    setup = sim_setup("default", 1.0, SEED, rate_hz=5.0, start_s=2.0, overrides=SMALL)
    frames = list(iter_frames(tmp_path / "b"))
    assert [f.stamp_ns for f in frames] == [start_ns + i * 200_000_000 for i in range(5)]
    for f, k in zip(frames, setup.frame_indices, strict=True):
        np.testing.assert_array_equal(f.color, setup.simulator.frame(k).color)


def test_custom_data_records_how_the_bag_was_made(small_bag):
    _, summary, setup = small_bag
    cd = summary.custom_data
    assert cd["minebl.scenario"] == "default" and cd["minebl.seed"] == str(SEED)
    assert cd["minebl.frames"] == "6" and cd["minebl.start_time_ns"] == str(DEFAULT_START_NS)
    scen = yaml.safe_load(cd["minebl.scenario_yaml"])
    assert scen["width"] == 320 and scen["seed"] == SEED
    assert [float(x) for x in cd["minebl.camera_in_base"].split()] == list(setup.simulator.scenario.camera_in_base)


def test_mcap_library_reads_the_schemas(small_bag):
    """The mcap package (Foxglove's reader, which ros2 bag's MCAP plugin matches) decodes every message."""
    from mcap.reader import make_reader

    path, _, _ = small_bag
    (mcap_file,) = path.glob("*.mcap")
    with mcap_file.open("rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
        assert header.profile == "ros2"
        schemas = {s.name: s for s in summary.schemas.values()}
        assert set(schemas) == set(CAMERA_NODE_TOPICS.values())
        assert {s.encoding for s in schemas.values()} == {"ros2msg"}
        assert "MSG: minebl_msgs/NodeDetection" in schemas["minebl_msgs/msg/NodeDetectionArray"].data.decode()
        channels = {c.topic: c for c in summary.channels.values()}
        assert set(channels) == set(CAMERA_NODE_TOPICS)
        assert {c.message_encoding for c in channels.values()} == {"cdr"}
        latched = yaml.safe_load(channels[T.ANCHORS].metadata["offered_qos_profiles"])
        assert latched[0]["durability"] == "transient_local" and latched[0]["reliability"] == "reliable"
        assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
        assert summary.statistics.message_count == 1 + 7 * 6
    decoder = pytest.importorskip("mcap_ros2.decoder")
    with mcap_file.open("rb") as f:
        reader = make_reader(f, decoder_factories=[decoder.DecoderFactory()])
        seen = {}
        for _, channel, _, msg in reader.iter_decoded_messages():
            seen.setdefault(channel.topic, msg)
    assert seen[T.COLOR_IMAGE].encoding == "rgb8" and seen[T.COLOR_IMAGE].width == 320
    assert seen[T.GT_DETECTIONS].detections[0].score == 1.0
    assert seen[T.ANCHORS].anchors[0].id == "A01"


def _needs_infra():
    if "infra" not in Scenario.__dataclass_fields__:
        pytest.skip("this simulator renders no infrared image")


def test_infrared_is_written_when_frames_have_it(tmp_path):
    _needs_infra()
    ir_small = {**SMALL, "infra": True}
    summary = _write(tmp_path / "ir", seconds=0.1, overrides=ir_small)
    assert summary.count(T.INFRA_IMAGE) == 3
    assert set(summary.topics) == set(CAMERA_NODE_TOPICS) | {T.INFRA_IMAGE}  # no infra camera_info, as camera_node
    (q,) = summary.topics[T.INFRA_IMAGE].qos
    assert q.reliability == QosReliability.BEST_EFFORT
    ir = next(read_bag(tmp_path / "ir", [T.INFRA_IMAGE])).msg
    assert ir.encoding == "mono8" and ir.header.frame_id == "camera_color_optical_frame"
    assert (ir.width, ir.height, ir.step) == (320, 180, 320)
    frames = list(iter_frames(tmp_path / "ir"))
    setup = sim_setup("default", 0.1, SEED, overrides=ir_small)
    assert len(frames) == 3
    for f, k in zip(frames, setup.frame_indices, strict=True):
        np.testing.assert_array_equal(f.infra, setup.simulator.frame(k).infra)
    # infra=False leaves it out; infra=True on a scenario without it is an error.
    no_ir = _write(tmp_path / "no_ir", seconds=0.05, overrides=ir_small, infra=False)
    assert T.INFRA_IMAGE not in no_ir.topics
    with pytest.raises(ValueError, match="no infrared image"):
        _write(tmp_path / "x", seconds=0.05, overrides={**SMALL, "infra": False}, infra=True)
    assert not (tmp_path / "x").exists()


def test_without_infrared_there_is_no_infra_topic(small_bag):
    _, summary, _ = small_bag
    assert T.INFRA_IMAGE not in summary.topics


def test_sqlite3_storage(tmp_path):
    summary = _write(tmp_path / "sq", seconds=0.1, storage="sqlite3")
    assert summary.storage == "sqlite3" and summary.files[0].suffix == ".db3"
    assert summary.count(T.COLOR_IMAGE) == 3
    mcap = _write(tmp_path / "mc", seconds=0.1)
    assert _payloads(tmp_path / "sq") == _payloads(tmp_path / "mc")
    assert mcap.size_bytes < summary.size_bytes  # chunk compression works


def test_compression_level(tmp_path):
    fast = _write(tmp_path / "l1", seconds=0.1, compression_level=1)
    best = _write(tmp_path / "l19", seconds=0.1, compression_level=19)
    assert best.size_bytes < fast.size_bytes
    assert _payloads(tmp_path / "l1") == _payloads(tmp_path / "l19")


def test_errors_are_clear_and_leave_nothing(tmp_path, small_bag):
    path, _, _ = small_bag
    with pytest.raises(BagError, match="exists already"):
        _write(path)
    with pytest.raises(ResourceError, match="unknown scenario 'nope'"):
        write_sim_bag(tmp_path / "x", "nope", 1.0, 1)
    with pytest.raises(ScenarioError, match="width"):
        _write(tmp_path / "x", overrides={"width": 4})
    with pytest.raises(ValueError, match="seconds"):
        _write(tmp_path / "x", seconds=0)
    with pytest.raises(ValueError, match="seed"):
        _write(tmp_path / "x", seed=-1)
    bad = tmp_path / "anchors.yaml"
    bad.write_text("anchor_ids: [A]\nanchor_positions: [1.0, 2.0]\n")
    with pytest.raises(AnchorMapError):
        _write(tmp_path / "x", anchors_file=bad)
    with pytest.raises(AnchorMapError, match="does not exist"):
        _write(tmp_path / "x", anchors_file=tmp_path / "none.yaml")
    assert not (tmp_path / "x").exists()


def test_the_scenarios_anchor_map_is_used(tmp_path):
    if "anchor_map" not in Scenario.__dataclass_fields__:
        pytest.skip("scenarios name no anchor map in this revision")
    scen = tmp_path / "mine.yaml"
    raw = yaml.safe_load(scenario_path("default").read_text())
    amap = load_anchor_map()
    sub = tmp_path / "few.yaml"
    sub.write_text(
        yaml.safe_dump({"anchor_ids": list(amap.ids[:6]), "anchor_positions": amap.positions[:6].reshape(-1).tolist()})
    )
    scen.write_text(yaml.safe_dump({**raw, "anchor_map": "few.yaml"}))  # found beside the scenario file
    summary = write_sim_bag(tmp_path / "b", scen, 0.05, 1, overrides=SMALL)
    assert summary.custom_data["minebl.anchors_file"] == "few.yaml"
    assert [a.id for a in next(read_bag(tmp_path / "b", [T.ANCHORS])).msg.anchors] == list(amap.ids[:6])
    scen.write_text(yaml.safe_dump({**raw, "anchor_map": "missing.yaml"}))
    with pytest.raises(AnchorMapError, match="missing.yaml"):
        write_sim_bag(tmp_path / "c", scen, 0.05, 1, overrides=SMALL)


@pytest.mark.parametrize("name", ["corridor", "tunnel"])
def test_bundled_scenarios_write_with_their_anchor_maps(tmp_path, name):
    try:
        path = scenario_path(name)
    except ResourceError:
        pytest.skip(f"no {name} scenario yet")
    expected = yaml.safe_load(path.read_text()).get("anchor_map", "anchors.yaml")
    summary = write_sim_bag(tmp_path / f"{name}2", name, 0.05, None, overrides=SMALL)
    assert summary.custom_data["minebl.anchors_file"] == expected
    assert summary.custom_data["minebl.scenario_name"] == name


def test_failure_while_writing_removes_the_partial_bag(tmp_path, monkeypatch):
    def boom(self, k):
        if k >= 2:
            raise RuntimeError("render failed")
        return original(self, k)

    original = TunnelSimulator.frame
    monkeypatch.setattr(TunnelSimulator, "frame", boom)
    with pytest.raises(RuntimeError, match="render failed"):
        _write(tmp_path / "partial")
    assert not (tmp_path / "partial").exists()


def test_plain_anchor_file_and_custom_anchor_map(tmp_path):
    amap = load_anchor_map()
    plain = tmp_path / "plain.yaml"
    sub = amap.positions[:8]
    plain.write_text(
        yaml.safe_dump(
            {
                "anchor_ids": list(amap.ids[:8]),
                "anchor_positions": sub.reshape(-1).tolist(),
                "anchor_radius": 0.04,
            }
        )
    )
    summary = _write(tmp_path / "p", seconds=0.05, anchors_file=plain)
    msg = next(read_bag(tmp_path / "p", [T.ANCHORS])).msg
    assert [a.id for a in msg.anchors] == list(amap.ids[:8]) and msg.anchors[0].radius == 0.04
    assert summary.custom_data["minebl.anchors_file"] == "plain.yaml"


def test_module_entry_point(tmp_path, capsys):
    out = tmp_path / "cli"
    rc = main([str(out), "--seconds", "0.05", "--seed", "2", "--width", "160", "--height", "90", "--quiet"])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "/camera/camera/color/image_raw" in printed and str(out) in printed
    assert bag_info(out).count(T.COLOR_IMAGE) == 2
    assert main([str(out), "--seconds", "0.05"]) == 1
    assert "exists already" in capsys.readouterr().err


def test_payloads_are_what_camera_node_publishes(small_bag):
    """Each camera and ground-truth message is what camera_node's _publish builds, as rclpy deserialises it.

    (Not byte for byte: rclpy's CDR leaves alignment padding uninitialised, rosbags writes zeros.)
    """
    ser = _ros_module("rclpy.serialization")
    conv = _ros_module("minebl_ros.ros.convert")
    if not hasattr(conv, "truth_detections_msg"):
        pytest.skip("camera_node's ground-truth detections helper is not there")
    from std_msgs.msg import Header

    path, _, setup = small_bag
    sim = setup.simulator
    by_key = {(t, ts): d for t, ts, d in _payloads(path)}
    for i, k in enumerate(setup.frame_indices):
        f = sim.frame(k)
        ts = DEFAULT_START_NS + round(i * 1e9 / setup.rate_hz)
        header = Header(frame_id=T.COLOR_FRAME, stamp=conv.ns_to_stamp(ts))
        gt = Header(frame_id=T.MAP_FRAME, stamp=conv.ns_to_stamp(ts))
        info = conv.intrinsics_to_camera_info(sim.intrinsics, header)
        targets = [conv.target_msg(str(t.id), t.position, [0.0] * 9, 0.0, 0) for t in f.targets]
        expected = {
            T.COLOR_IMAGE: conv.numpy_to_image(f.color, "rgb8", header),
            T.COLOR_INFO: info,
            T.DEPTH_IMAGE: conv.numpy_to_image(f.depth_mm, "16UC1", header),
            T.DEPTH_INFO: info,
            T.GT_POSE: conv.pose_stamped(f.base_in_map, gt),
            T.GT_TARGETS: conv.target_array(targets, gt),
            T.GT_DETECTIONS: conv.truth_detections_msg(f.visible, header),
        }
        for topic, msg in expected.items():
            assert ser.deserialize_message(by_key[(topic, ts)], type(msg)) == msg, topic


def test_verify_re_renders_from_the_record(small_bag, tmp_path, capsys, monkeypatch):
    path, _, _ = small_bag
    assert verify_sim_bag(path) is None
    assert main(["--verify", str(path)]) == 0 and "up to date" in capsys.readouterr().out
    original = TunnelSimulator.frame

    def changed(self, k):  # a simulator change: one pixel brighter
        f = original(self, k)
        f.color[0, 0] = f.color[0, 0] // 2 + 1
        return f

    monkeypatch.setattr(TunnelSimulator, "frame", changed)
    diff = verify_sim_bag(path)
    assert diff is not None and T.COLOR_IMAGE in diff and "stale" in diff
    assert main(["--verify", str(path)]) == 1
    monkeypatch.undo()
    other = tmp_path / "other.mcap"
    other.write_bytes(b"junk")
    assert main(["--verify", str(other)]) == 1
    assert "error:" in capsys.readouterr().err
