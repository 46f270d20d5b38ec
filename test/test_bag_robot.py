"""minebl_ros.bag.robot and sim-bag's robot topics: /odom, /tf, /tf_static and the camera IMU in bags."""

from __future__ import annotations

import math

import numpy as np
import pytest
from rosbags.interfaces import QosDurability, QosReliability

from minebl_ros.bag import topics as T
from minebl_ros.bag.convert import BagConversionError
from minebl_ros.bag.reader import bag_info, iter_frames, read_bag
from minebl_ros.bag.robot import (
    imu_from_msg,
    odometry_from_msg,
    tf_buffer_from_bag,
    transforms_from_msg,
)
from minebl_ros.bag.simbag import main, sim_setup, verify_sim_bag, write_sim_bag
from minebl_ros.bag.types import typestore
from minebl_ros.core.transforms import Transform
from minebl_ros.sim.odometry import SimRobotData

SMALL = {"width": 96, "height": 54}
ROBOT_TOPICS = {T.ODOM, T.TF, T.TF_STATIC, T.IMU}


@pytest.fixture(scope="module")
def sparse_bag(tmp_path_factory):
    """1 s of the sparse scenario from t = 3.14 s at 7 Hz (frames off the odometry's 50 Hz grid)."""
    path = tmp_path_factory.mktemp("robotbag") / "sparse"
    args = dict(rate_hz=7.0, start_s=3.1, overrides=SMALL)
    summary = write_sim_bag(path, "sparse", 1.0, None, **args)
    return path, summary, sim_setup("sparse", 1.0, None, **args)


def test_topics_types_qos_and_counts(sparse_bag):
    path, summary, setup = sparse_bag
    assert ROBOT_TOPICS <= set(summary.msgtypes)
    assert summary.msgtypes[T.ODOM] == "nav_msgs/msg/Odometry"
    assert summary.msgtypes[T.TF] == summary.msgtypes[T.TF_STATIC] == "tf2_msgs/msg/TFMessage"
    assert summary.msgtypes[T.IMU] == "sensor_msgs/msg/Imu"
    # 7 frames; odometry at 50 Hz and the IMU at 200 Hz over them, and one sample either side.
    assert summary.count(T.COLOR_IMAGE) == 7
    first, last = setup.first_frame / 7.0, (setup.first_frame + 6) / 7.0
    for topic, rate in ((T.ODOM, 50.0), (T.IMU, 200.0)):
        inside = math.floor(last * rate) - math.ceil(first * rate) + 1
        assert summary.count(topic) == inside + 2, topic
    assert summary.count(T.TF) == summary.count(T.ODOM)
    assert summary.count(T.TF_STATIC) == 1
    (q,) = summary.topics[T.TF_STATIC].qos
    assert q.durability == QosDurability.TRANSIENT_LOCAL and q.reliability == QosReliability.RELIABLE
    (q,) = summary.topics[T.TF].qos
    assert q.durability == QosDurability.VOLATILE and q.depth == 100
    (q,) = summary.topics[T.IMU].qos
    assert q.reliability == QosReliability.BEST_EFFORT
    assert summary.custom_data["minebl.scenario_name"] == "sparse"
    # The camera side reads as before (the robot topics do not get in the way).
    frames = list(iter_frames(path))
    assert len(frames) == 7 and all(f.truth is not None for f in frames)


def test_stamps_are_the_frames_clock_and_in_order(sparse_bag):
    path, _, setup = sparse_bag
    msgs = list(read_bag(path))
    stamps = [m.timestamp_ns for m in msgs]
    assert stamps == sorted(stamps)
    frames = [m.timestamp_ns for m in msgs if m.topic == T.COLOR_IMAGE]
    first_s = setup.first_frame / setup.rate_hz
    for m in msgs:
        if m.topic in (T.ODOM, T.IMU):
            h = m.msg.header
            assert m.timestamp_ns == h.stamp.sec * 10**9 + h.stamp.nanosec
            s = first_s + (m.timestamp_ns - frames[0]) * 1e-9  # scenario time of the sample
            rate = 50.0 if m.topic == T.ODOM else 200.0
            assert s * rate == pytest.approx(round(s * rate), abs=1e-6)  # on its own grid
    odom = [m.timestamp_ns for m in msgs if m.topic == T.ODOM]
    assert odom[0] < frames[0] and odom[-1] > frames[-1]


def test_tf_from_the_bag_serves_every_frame(sparse_bag):
    path, summary, setup = sparse_bag
    buf = tf_buffer_from_bag(path)
    cib = Transform.from_xyzquat([float(v) for v in summary.custom_data["minebl.camera_in_base"].split()])
    mount = buf.lookup("base_link", T.COLOR_FRAME)
    np.testing.assert_allclose(mount.translation, cib.translation, atol=1e-9)
    np.testing.assert_allclose(mount.rotation, cib.rotation, atol=1e-9)
    data = setup.robot_data()
    truth = {m.timestamp_ns: m.msg for m in read_bag(path, [T.GT_POSE])}
    for i, ts in enumerate(sorted(truth)):
        # The camera in odom at every frame stamp, interpolated between odometry samples ...
        cam = buf.lookup("odom", T.COLOR_FRAME, ts * 1e-9)
        s = (setup.first_frame + i) / setup.rate_hz
        # ... close to the truth (odometry has drifted a few cm in the 5 s since it started).
        true_cam = data.true_base_in_odom(s) @ cib
        assert np.linalg.norm(cam.translation - true_cam.translation) < 0.1
    with pytest.raises(LookupError):
        buf.lookup("odom", "base_link", sorted(truth)[0] * 1e-9 - 0.5)


def test_messages_are_the_simulated_samples(sparse_bag):
    path, _, setup = sparse_bag
    data: SimRobotData = setup.robot_data()
    first = setup.first_frame / setup.rate_hz
    t0 = next(m.timestamp_ns for m in read_bag(path, [T.COLOR_IMAGE]))
    for m in read_bag(path, [T.ODOM]):
        o = odometry_from_msg(m.msg)
        s = first + (o.stamp_ns - t0) * 1e-9
        (want,) = data.odometry_between(s - 1e-6, s + 1e-6)
        assert (o.frame, o.child) == ("odom", "base_link")
        np.testing.assert_allclose(o.pose.translation, want.pose.translation, atol=1e-12)
        np.testing.assert_allclose(o.pose_covariance, want.pose_covariance)
        np.testing.assert_allclose(o.twist_linear, want.twist_linear)
        np.testing.assert_allclose(o.twist_covariance, want.twist_covariance)
    imu = [imu_from_msg(m.msg) for m in read_bag(path, [T.IMU])]
    assert {x.frame for x in imu} == {T.IMU_FRAME}
    s = first + (imu[50].stamp_ns - t0) * 1e-9
    (want,) = data.imu_between(s - 1e-6, s + 1e-6)
    np.testing.assert_allclose(imu[50].angular_velocity, want.angular_velocity)
    np.testing.assert_allclose(imu[50].linear_acceleration, want.linear_acceleration)
    np.testing.assert_allclose(imu[50].linear_acceleration_covariance, want.linear_acceleration_covariance)
    raw_imu = next(read_bag(path, [T.IMU])).msg
    assert raw_imu.orientation_covariance[0] == -1.0
    (tf,) = transforms_from_msg(next(read_bag(path, [T.TF])).msg)
    assert (tf.parent, tf.child) == ("odom", "base_link")


def test_verify_covers_the_robot_topics(sparse_bag, monkeypatch):
    path, _, _ = sparse_bag
    assert verify_sim_bag(path) is None
    original = SimRobotData._make_imu

    def biased(self, spec, rng):  # a change in the IMU model
        out = original(self, spec, rng)
        return [s._replace(angular_velocity=s.angular_velocity + 1e-3) for s in out]

    monkeypatch.setattr(SimRobotData, "_make_imu", biased)
    diff = verify_sim_bag(path)
    assert diff is not None and T.IMU in diff and "stale" in diff


def test_robot_data_follows_the_scenario_unless_forced(tmp_path):
    plain = write_sim_bag(tmp_path / "a", "default", 0.1, 3, overrides=SMALL)
    assert not ROBOT_TOPICS & set(plain.msgtypes)
    forced = write_sim_bag(tmp_path / "b", "default", 0.1, 3, overrides=SMALL, robot_data=True)
    assert ROBOT_TOPICS <= set(forced.msgtypes)
    assert verify_sim_bag(tmp_path / "b") is None  # the record holds the sections it was made with
    off = write_sim_bag(tmp_path / "c", "sparse", 0.1, None, overrides=SMALL, robot_data=False)
    assert not ROBOT_TOPICS & set(off.msgtypes)
    # The images do not depend on it.
    a = {(m.topic, m.timestamp_ns): m.msg for m in read_bag(tmp_path / "a", [T.COLOR_IMAGE, T.GT_POSE], raw=True)}
    b = {(m.topic, m.timestamp_ns): m.msg for m in read_bag(tmp_path / "b", [T.COLOR_IMAGE, T.GT_POSE], raw=True)}
    assert a == b
    with pytest.raises(ValueError, match="robot_data"):
        write_sim_bag(tmp_path / "d", "default", 0.1, 3, overrides=SMALL, robot_data="yes")
    assert not (tmp_path / "d").exists()


def test_cli_flags(tmp_path, capsys):
    out = tmp_path / "cli"
    argv = [str(out), "--seconds", "0.1", "--width", "96", "--height", "54", "--robot-data", "--quiet"]
    assert main(argv) == 0
    assert "/camera/camera/imu" in capsys.readouterr().out
    assert ROBOT_TOPICS <= set(bag_info(out).msgtypes)
    out2 = tmp_path / "cli2"
    assert (
        main(
            [str(out2), "--scenario", "sparse", "--seconds", "0.1", "--width", "96", "--height", "54"]
            + ["--no-robot-data", "--quiet"]
        )
        == 0
    )
    assert not ROBOT_TOPICS & set(bag_info(out2).msgtypes)


def test_readers_reject_garbage():
    store = typestore()
    t = store.types
    header = t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=1, nanosec=0), frame_id="odom")
    zero = t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=0.0)
    vec = t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
    bad_tf = t["tf2_msgs/msg/TFMessage"](
        transforms=[
            t["geometry_msgs/msg/TransformStamped"](
                header=header,
                child_frame_id="base_link",
                transform=t["geometry_msgs/msg/Transform"](translation=vec, rotation=zero),
            )
        ]
    )
    with pytest.raises(BagConversionError, match="'odom' -> 'base_link'.*zero norm"):
        transforms_from_msg(bad_tf)
    nan = t["geometry_msgs/msg/Vector3"](x=math.nan, y=0.0, z=0.0)
    imu = t["sensor_msgs/msg/Imu"](
        header=header,
        orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        orientation_covariance=np.zeros(9),
        angular_velocity=nan,
        angular_velocity_covariance=np.zeros(9),
        linear_acceleration=vec,
        linear_acceleration_covariance=np.zeros(9),
    )
    with pytest.raises(BagConversionError, match="NaN"):
        imu_from_msg(imu)
