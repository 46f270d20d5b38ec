"""`minebl eval` on a bag the pipeline never wrote: written here from the bundled tunnel bag the way
a robot team records one (camera under /d455, /tf, /tf_static, /odom, a vendor message type, no
/minebl/anchors, ground truth from a motion-capture topic at twice the frame rate, log times a
recorder's wall clock later than the header stamps). Evaluated with --params, --camera-ns and
--truth-topic it must give the summary of the bundled bag itself; any --rate gives the same poses.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import get_types_from_msg
from test_e2e_eval import AGREE_AVAILABILITY, AGREE_MEDIAN_M, AGREE_P95_M, AGREE_STAMP_M, BAGS, minebl

from minebl_ros.bag import topics as T
from minebl_ros.bag.convert import pose_to_transform, stamp_ns
from minebl_ros.bag.reader import open_reader, read_bag
from minebl_ros.bag.types import typestore
from minebl_ros.launch.pipeline import scenario_setup

AGREE_FUSED_STAMP_M = 0.02
"""Per frame, live (fix fused with odometry by the estimator) against offline (the fix alone)."""
VENDOR = "acme_camera_msgs/msg/DeviceStatus"
VENDOR_DEF = "std_msgs/Header header\nstring serial\nfloat32 temperature\n"
TRUTH_TOPIC = "/mocap/base_link"
LOG_OFFSET_NS = 3_600_000_000_000  # recorded an hour after the stamps' clock (a bag re-recorded later)

SCORED = ("frames", "poses", "availability", "position_error_m", "yaw_error_deg", "nees_per_axis_mean", "series")


def _header(store, ns: int, frame: str):
    Header = store.types["std_msgs/msg/Header"]
    Time = store.types["builtin_interfaces/msg/Time"]
    return Header(stamp=Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000), frame_id=frame)


def _transform(store, ns: int, parent: str, child: str, xyz, quat):
    g = store.types
    tf = g["geometry_msgs/msg/Transform"](
        translation=g["geometry_msgs/msg/Vector3"](x=xyz[0], y=xyz[1], z=xyz[2]),
        rotation=g["geometry_msgs/msg/Quaternion"](x=quat[0], y=quat[1], z=quat[2], w=quat[3]),
    )
    return g["geometry_msgs/msg/TransformStamped"](
        header=_header(store, ns, parent), child_frame_id=child, transform=tf
    )


def _pose(store, v):
    g = store.types
    return g["geometry_msgs/msg/Pose"](
        position=g["geometry_msgs/msg/Point"](x=v[0], y=v[1], z=v[2]),
        orientation=g["geometry_msgs/msg/Quaternion"](x=v[3], y=v[4], z=v[5], w=v[6]),
    )


def _odometry(store, ns: int, v):
    g = store.types
    zero = g["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
    return g["nav_msgs/msg/Odometry"](
        header=_header(store, ns, "odom"),
        child_frame_id="base_link",
        pose=g["geometry_msgs/msg/PoseWithCovariance"](pose=_pose(store, v), covariance=np.zeros(36)),
        twist=g["geometry_msgs/msg/TwistWithCovariance"](
            twist=g["geometry_msgs/msg/Twist"](linear=zero, angular=zero), covariance=np.zeros(36)
        ),
    )


def write_foreign_bag(src: Path, dst: Path) -> Path:
    """The robot team's version of src; returns the parameter file a team would pass (map + dock)."""
    store = typestore()
    store.register(get_types_from_msg(VENDOR_DEF, VENDOR))
    g = store.types
    truth = [(stamp_ns(m.msg.header), pose_to_transform(m.msg)) for m in read_bag(src, [T.GT_POSE])]
    with open_reader(src) as reader:
        conns = [c for c in reader.connections if c.topic.startswith("/camera/camera/")]
        writer = Writer(dst, version=9, storage_plugin=StoragePlugin.MCAP)
        writer.open()
        out = {
            c.topic: writer.add_connection(
                "/d455" + c.topic[len("/camera/camera") :],
                c.msgtype,
                msgdef=c.msgdef.data,
                rihs01=c.digest,
                offered_qos_profiles=c.ext.offered_qos_profiles,
            )
            for c in conns
        }

        def add(topic: str, msgtype: str):
            text, _ = store.generate_msgdef(msgtype)
            return writer.add_connection(topic, msgtype, msgdef=text, rihs01=store.hash_rihs01(msgtype))

        tf, tf_static = add("/tf", "tf2_msgs/msg/TFMessage"), add("/tf_static", "tf2_msgs/msg/TFMessage")
        odom, mocap, status = (
            add("/odom", "nav_msgs/msg/Odometry"),
            add(TRUTH_TOPIC, T.POSE_STAMPED),
            add("/d455/status", VENDOR),
        )
        static = g["tf2_msgs/msg/TFMessage"](
            transforms=[
                _transform(store, truth[0][0], "base_link", "d455_color_optical_frame", (0.2, 0, 0.5), (0, 0, 0, 1))
            ]
        )
        writer.write(tf_static, truth[0][0] + LOG_OFFSET_NS, store.serialize_cdr(static, "tf2_msgs/msg/TFMessage"))
        for c, t, data in reader.messages(connections=conns):
            writer.write(out[c.topic], t + LOG_OFFSET_NS, data)
        # Odometry, TF and the vendor's status at the frames; motion capture at twice their rate.
        period = truth[1][0] - truth[0][0]
        for k, (ns, base) in enumerate(truth):
            q = base.to_xyzquat()
            log = ns + LOG_OFFSET_NS
            msg = g["tf2_msgs/msg/TFMessage"](transforms=[_transform(store, ns, "odom", "base_link", q[:3], q[3:])])
            writer.write(tf, log, store.serialize_cdr(msg, "tf2_msgs/msg/TFMessage"))
            writer.write(odom, log, store.serialize_cdr(_odometry(store, ns, q), "nav_msgs/msg/Odometry"))
            st = g[VENDOR](header=_header(store, ns, "d455_link"), serial="123622270", temperature=41.5)
            writer.write(status, log, store.serialize_cdr(st, VENDOR))
            samples = [(ns, q)]
            if k + 1 < len(truth):  # the motion between frames, as a 2x-rate mocap system sees it
                nxt = truth[k + 1][1].to_xyzquat()
                samples.append(
                    (ns + period // 2, [(a + b) / 2 for a, b in zip(q[:3], nxt[:3], strict=True)] + list(q[3:]))
                )
            for s, v in samples:
                p = g["geometry_msgs/msg/PoseStamped"](header=_header(store, s, "map"), pose=_pose(store, v))
                writer.write(mocap, s + LOG_OFFSET_NS, store.serialize_cdr(p, T.POSE_STAMPED))
        writer.close()
    # The team's parameter file: the survey's anchor map, the pipeline's settings, the dock pose.
    files, overrides = scenario_setup("tunnel")
    merged: dict = {}
    for f in files:
        for section, body in (yaml.safe_load(f.read_text()) or {}).items():
            merged.setdefault(section, {"ros__parameters": {}})["ros__parameters"].update(body["ros__parameters"])
    dock = list(overrides["ranging_node"]["initial_pose"])
    merged.setdefault("ranging_node", {"ros__parameters": {}})["ros__parameters"]["initial_pose"] = dock
    params = dst.parent / "site.yaml"
    params.write_text(yaml.safe_dump(merged))
    return params


@pytest.fixture(scope="module")
def foreign(tmp_path_factory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("foreign")
    params = write_foreign_bag(BAGS / "tunnel", root / "robot_bag")
    return root / "robot_bag", params


def _eval(out: Path, *args: str) -> tuple[dict, str]:
    proc = minebl("eval", *args, "--out", str(out))
    assert proc.returncode == 0, (proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr
    return json.loads((out / "summary.json").read_text()), proc.stdout


def _foreign_args(foreign) -> list[str]:
    bag, params = foreign
    return [str(bag), "--params", str(params), "--camera-ns", "/d455", "--truth-topic", TRUTH_TOPIC]


@pytest.fixture(scope="module")
def bundled_offline(tmp_path_factory) -> dict:
    return _eval(tmp_path_factory.mktemp("bundled") / "out", str(BAGS / "tunnel"), "--offline")[0]


def test_foreign_bag_offline_gives_the_bundled_summary(foreign, bundled_offline, tmp_path) -> None:
    summary, stdout = _eval(tmp_path / "out", *_foreign_args(foreign), "--offline")
    assert "anchor map: 41 anchors from --params" in stdout
    assert summary["truth_source"] == TRUTH_TOPIC
    for key in SCORED:
        assert summary[key] == bundled_offline[key], key


def test_foreign_bag_live_agrees_with_the_bundled_summary(foreign, bundled_offline, tmp_path) -> None:
    summary, stdout = _eval(tmp_path / "out", *_foreign_args(foreign))
    # The vendor's type is left out, named on one line (/tf and /tf_static play: compat/tf2_msgs).
    notes = [line for line in stdout.splitlines() if "not played" in line]
    assert len(notes) == 1 and VENDOR in notes[0], stdout
    assert summary["frames"] == bundled_offline["frames"]
    assert abs(summary["availability"] - bundled_offline["availability"]) <= AGREE_AVAILABILITY
    a, b = summary["position_error_m"], bundled_offline["position_error_m"]
    assert abs(a["median"] - b["median"]) <= AGREE_MEDIAN_M and abs(a["p95"] - b["p95"]) <= AGREE_P95_M
    live = dict(zip(summary["series"]["t_s"], summary["series"]["position_error_m"], strict=True))
    off = dict(zip(bundled_offline["series"]["t_s"], bundled_offline["series"]["position_error_m"], strict=True))
    common = set(live) & set(off)
    assert len(common) >= len(off) - 1
    # Live, the pose solver's estimator fuses the bag's /odom with each fix; the offline evaluation
    # scores the fixes alone (it runs no estimator for bags yet), so frames differ by the fusion.
    assert max(abs(live[t] - off[t]) for t in common) <= AGREE_FUSED_STAMP_M


def test_truth_from_a_tf_child_frame_and_from_a_file(foreign, bundled_offline, tmp_path) -> None:
    bag, params = foreign
    base = [str(bag), "--params", str(params), "--camera-ns", "/d455", "--offline"]
    # TF: odom -> base_link is no map -> base_link transform: refused naming what the topic has.
    proc = minebl("eval", *base, "--truth-topic", "/tf", "--truth-frame", "base_link", "--out", str(tmp_path / "tf"))
    assert proc.returncode == 1 and "no transform map -> base_link (its parent there: odom)" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and not (tmp_path / "tf").exists()
    # A CSV of the frames' truth gives the bundled summary.
    rows = ["stamp_ns,x,y,z,qx,qy,qz,qw"]
    for m in read_bag(BAGS / "tunnel", [T.GT_POSE]):
        rows.append(
            ",".join([str(stamp_ns(m.msg.header)), *(repr(float(v)) for v in pose_to_transform(m.msg).to_xyzquat())])
        )
    (tmp_path / "truth.csv").write_text("\n".join(rows) + "\n")
    summary, _ = _eval(tmp_path / "csv", *base, "--truth-file", str(tmp_path / "truth.csv"))
    for key in ("frames", "poses", "availability", "position_error_m", "series"):
        assert summary[key] == bundled_offline[key], key
    assert summary["yaw_error_deg"]["median"] == pytest.approx(bundled_offline["yaw_error_deg"]["median"])


def test_anchor_csv_and_missing_anchor_map(foreign, bundled_offline, tmp_path) -> None:
    bag, params = foreign
    doc = yaml.safe_load(params.read_text())["/**"]["ros__parameters"]
    xyz = np.reshape(doc["anchor_positions"], (-1, 3))
    lines = ["id,x,y,z,sigma"] + [
        f"{i},{float(p[0])!r},{float(p[1])!r},{float(p[2])!r},0.002"
        for i, p in zip(doc["anchor_ids"], xyz, strict=True)
    ]
    (tmp_path / "survey.csv").write_text("\n".join(lines) + "\n")
    no_map = tmp_path / "no_map.yaml"
    body = yaml.safe_load(params.read_text())
    del body["/**"]["ros__parameters"]["anchor_ids"], body["/**"]["ros__parameters"]["anchor_positions"]
    no_map.write_text(yaml.safe_dump(body))
    args = [str(bag), "--params", str(no_map), "--camera-ns", "/d455", "--truth-topic", TRUTH_TOPIC, "--offline"]
    summary, stdout = _eval(tmp_path / "csv", *args, "--anchors", str(tmp_path / "survey.csv"))
    assert "41 anchors from" in stdout and "survey.csv" in stdout
    assert summary["position_error_m"] == bundled_offline["position_error_m"]
    proc = minebl("eval", *args, "--out", str(tmp_path / "none"))
    assert proc.returncode == 1 and "no anchor map: pass --anchors FILE" in proc.stderr
    # Without --camera-ns the bag has no realsense-ros topics: the error names the bag's image topics.
    proc = minebl("eval", str(bag), "--params", str(params), "--offline", "--out", str(tmp_path / "ns"))
    assert proc.returncode == 1 and "/d455/color/image_raw" in proc.stderr and "--camera-ns" in proc.stderr


@pytest.mark.parametrize("rate", ["0.5", "4"])
def test_any_rate_gives_the_poses_of_1x(rate: str, bundled_offline, tmp_path) -> None:
    summary, _ = _eval(tmp_path / "out", str(BAGS / "tunnel"), "--rate", rate)
    assert summary["poses"] == bundled_offline["poses"], summary["poses"]
    live = dict(zip(summary["series"]["t_s"], summary["series"]["position_error_m"], strict=True))
    off = dict(zip(bundled_offline["series"]["t_s"], bundled_offline["series"]["position_error_m"], strict=True))
    assert set(live) == set(off)
    assert max(abs(live[t] - off[t]) for t in off) <= AGREE_STAMP_M


def test_failed_live_eval_leaves_the_old_output_intact(tmp_path) -> None:
    out = tmp_path / "out"  # an earlier evaluation's output
    (out / "recorded").mkdir(parents=True)
    (out / "recorded" / "metadata.yaml").write_text("earlier recording\n")
    old = {"bag": "corridor", "poses": 12}
    (out / "summary.json").write_text(json.dumps(old))
    before = {p.name: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    # A parameter file the nodes refuse at start-up: the live run fails after writing logs.
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({"/**": {"ros__parameters": {"min_anchors": 2, "initial_pose": [1.0] * 7}}}))
    proc = minebl("eval", str(BAGS / "corridor"), "--params", str(bad), "--out", str(out), timeout=180)
    assert proc.returncode == 1, (proc.stdout, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and f"{out} is as it was" in lines[0], proc.stderr
    assert {p.name: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
    assert json.loads((out / "summary.json").read_text()) == old
    assert (tmp_path / "out.failed" / "logs").is_dir()
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".partial")]
