"""The bundled regression bags in bags/: readable with rosbags and mcap, complete, within 15 MB."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from minebl_ros.bag import topics as T
from minebl_ros.bag.reader import bag_info, iter_frames, read_anchor_map, read_bag
from minebl_ros.bag.simbag import load_anchor_map
from minebl_ros.resources import params_dir

BAGS = Path(__file__).resolve().parents[1] / "bags"
NAMES = ["corridor", "tunnel"]
MAX_BYTES = 15_000_000


def _bag(name: str) -> Path:
    path = BAGS / name
    if not (path / "metadata.yaml").is_file():
        pytest.fail(f"bundled bag {path} is missing; run bags/regenerate.sh")
    return path


@pytest.mark.parametrize("name", NAMES)
def test_bundled_bag_is_complete_and_small(name):
    info = bag_info(_bag(name))
    assert info.size_bytes <= MAX_BYTES, f"{name}: {info.size_bytes / 1e6:.2f} MB"
    assert info.storage == "mcap" and "zstd" in info.compression
    n = int(info.custom_data["minebl.frames"])
    assert n >= 10
    assert info.custom_data["minebl.scenario"] == name
    for topic in (*T.CAMERA_TOPICS, *T.GROUND_TRUTH_TOPICS):
        assert info.count(topic) == n, topic
    assert info.count(T.ANCHORS) == 1
    assert info.count(T.INFRA_IMAGE) in (0, n)
    assert info.duration_s >= 3.0


@pytest.mark.parametrize("name", NAMES)
def test_bundled_bag_frames_decode(name):
    path = _bag(name)
    info = bag_info(path)
    frames = list(iter_frames(path))
    assert len(frames) == int(info.custom_data["minebl.frames"])
    for f in frames:
        assert f.color.shape == (480, 848, 3) and f.depth_mm.shape == (480, 848)
        assert f.intrinsics.width == 848 and f.intrinsics.height == 480
        assert np.count_nonzero(f.depth_mm) > 0.5 * f.depth_mm.size
        assert f.truth is not None and f.truth.base_in_map is not None
        assert sum(n.kind == "anchor" for n in f.truth.visible) >= 4
    anchors = read_anchor_map(path)
    assert anchors == load_anchor_map(params_dir() / info.custom_data["minebl.anchors_file"])
    # Every message deserialises with this package's definitions (the check passes).
    assert sum(1 for _ in read_bag(path, [T.GT_DETECTIONS, T.GT_TARGETS, T.ANCHORS])) == 2 * len(frames) + 1


@pytest.mark.parametrize("name", NAMES)
def test_bundled_bag_schemas_read_with_mcap(name):
    from mcap.reader import make_reader

    (mcap_file,) = _bag(name).glob("*.mcap")
    with mcap_file.open("rb") as f:
        summary = make_reader(f).get_summary()
    topics = {c.topic for c in summary.channels.values()}
    assert {*T.CAMERA_TOPICS, *T.GROUND_TRUTH_TOPICS, T.ANCHORS} <= topics
    assert all(s.encoding == "ros2msg" and s.data for s in summary.schemas.values())


@pytest.mark.parametrize("name", NAMES)
def test_bundled_bag_is_what_the_simulator_renders_today(name):
    """A bag the current simulator, scenario and anchor map would not render byte for byte is stale:
    the eval gates would score old frames. If the simulator changed deliberately, run bags/regenerate.sh."""
    from minebl_ros.bag.simbag import verify_sim_bag

    diff = verify_sim_bag(_bag(name))
    assert diff is None, f"bags/{name} is stale against the simulator: {diff}; run bags/regenerate.sh {name}"
