"""minebl_ros.core.tf_buffer: static and dynamic edges, interpolation, chains, tolerance, time jumps."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from minebl_ros.core.tf_buffer import (
    ConnectivityError,
    ExtrapolationError,
    FrameNotFoundError,
    StampedTransform,
    TFBuffer,
    TFError,
)
from minebl_ros.core.transforms import OPTICAL_IN_BODY, Transform, yaw_to_rotation


def _tf(yaw: float, x: float, y: float = 0.0, z: float = 0.0, pitch: float = 0.0) -> Transform:
    return Transform(yaw_to_rotation(yaw, pitch), np.array([x, y, z]))


def _close(a: Transform, b: Transform, tol: float = 1e-9) -> None:
    np.testing.assert_allclose(a.translation, b.translation, atol=tol)
    np.testing.assert_allclose(a.rotation, b.rotation, atol=tol)


MOUNT = _tf(0.0, 0.20, 0.0, 0.35, pitch=0.1)  # base_link -> camera_link
OPTICAL = Transform(OPTICAL_IN_BODY, np.array([0.0, 0.015, 0.0]))  # camera_link -> optical


def _robot() -> TFBuffer:
    buf = TFBuffer()
    buf.set_transform("base_link", "camera_link", 0.0, MOUNT, static=True)
    buf.set_transform("camera_link", "camera_color_optical_frame", 0.0, OPTICAL, static=True)
    for k in range(11):
        t = 0.1 * k
        buf.set_transform("odom", "base_link", 100.0 + t, _tf(0.5 * t, 2.0 * t))
    return buf


def test_static_chain_composes_in_tf2_order():
    buf = _robot()
    got = buf.lookup("base_link", "camera_color_optical_frame", stamp=12345.0)
    _close(got, MOUNT @ OPTICAL)
    # The inverse direction and a point mapped through it.
    back = buf.lookup("camera_color_optical_frame", "base_link", stamp=None)
    _close(back, (MOUNT @ OPTICAL).inverse())
    p = np.array([0.3, -0.2, 4.0])
    np.testing.assert_allclose(got.apply(p), MOUNT.apply(OPTICAL.apply(p)))


def test_dynamic_interpolation_translation_linear_rotation_slerp():
    buf = _robot()
    got = buf.lookup("odom", "base_link", 100.25)  # a quarter of the way from 100.2 to 100.3
    _close(got, _tf(0.5 * 0.25, 2.0 * 0.25))
    # Slerp over a large angle: exactly half way in angle, not a normalised linear blend.
    buf2 = TFBuffer()
    buf2.set_transform("a", "b", 0.0, _tf(0.0, 0.0))
    buf2.set_transform("a", "b", 1.0, _tf(2.0, 0.0))
    for s in (0.1, 0.5, 0.8):
        assert buf2.lookup("a", "b", s).yaw() == pytest.approx(2.0 * s, abs=1e-9)
    # Across the +-pi seam the shortest arc is taken.
    buf2.set_transform("a", "c", 0.0, _tf(np.pi - 0.1, 0.0))
    buf2.set_transform("a", "c", 1.0, _tf(-np.pi + 0.1, 0.0))
    assert abs(buf2.lookup("a", "c", 0.5).yaw()) == pytest.approx(np.pi, abs=1e-9)


def test_chain_through_dynamic_and_static_edges():
    buf = _robot()
    got = buf.lookup("odom", "camera_color_optical_frame", 100.5)
    _close(got, _tf(0.25, 1.0) @ MOUNT @ OPTICAL)
    # Between two children of one parent (siblings) through the common ancestor.
    buf.set_transform("base_link", "imu_link", 0.0, _tf(0.0, -0.1, 0.0, 0.2), static=True)
    got = buf.lookup("imu_link", "camera_link", 7.0)
    _close(got, _tf(0.0, -0.1, 0.0, 0.2).inverse() @ MOUNT)


def test_latest_common_time_and_stamp_none():
    buf = _robot()
    assert buf.latest_common_time("odom", "camera_link") == pytest.approx(101.0)
    assert buf.latest_common_time("base_link", "camera_link") is None
    st = buf.lookup_stamped("camera_link", "odom")
    assert isinstance(st, StampedTransform)
    assert st.stamp == pytest.approx(101.0)
    _close(st.transform, (_tf(0.5, 2.0) @ MOUNT).inverse())
    # A second dynamic edge that lags: the chain's latest time is the older one.
    buf.set_transform("map", "odom", 100.4, _tf(0.0, 5.0))
    assert buf.latest_common_time("map", "base_link") == pytest.approx(100.4)


def test_no_extrapolation_beyond_tolerance():
    buf = _robot()
    with pytest.raises(ExtrapolationError, match=r"odom -> base_link at t=101.050000 s is after the last"):
        buf.lookup("odom", "base_link", 101.05)
    with pytest.raises(ExtrapolationError, match="before the first"):
        buf.lookup("odom", "camera_link", 99.9)
    # Within the tolerance the newest (oldest) sample is used as it is.
    _close(buf.lookup("odom", "base_link", 101.05, tolerance=0.06), _tf(0.5, 2.0))
    _close(buf.lookup("odom", "base_link", 99.97, tolerance=0.05), _tf(0.0, 0.0))
    assert not buf.can_transform("odom", "base_link", 101.2, tolerance=0.1)
    assert buf.can_transform("odom", "base_link", 101.2, tolerance=0.21)
    lenient = TFBuffer(tolerance=0.2)
    lenient.set_transform("odom", "base_link", 1.0, _tf(0.0, 1.0))
    _close(lenient.lookup("odom", "base_link", 1.15), _tf(0.0, 1.0))


def test_unknown_and_disconnected_frames_are_named():
    buf = _robot()
    with pytest.raises(FrameNotFoundError, match="'laser'.*known frames: base_link, camera_color_optical_frame"):
        buf.lookup("laser", "base_link", 100.5)
    buf.set_transform("world", "other", 0.0, _tf(0.0, 1.0), static=True)
    with pytest.raises(ConnectivityError, match="tree of 'world'.*tree of 'odom'"):
        buf.lookup("odom", "other", 100.5)
    assert issubclass(ConnectivityError, TFError) and issubclass(TFError, LookupError)


def test_bad_transforms_are_refused_and_change_nothing():
    buf = _robot()
    with pytest.raises(TFError, match="to itself"):
        buf.set_transform("odom", "odom", 1.0, _tf(0.0, 0.0))
    with pytest.raises(TFError, match="non-empty"):
        buf.set_transform("", "base_link", 1.0, _tf(0.0, 0.0))
    with pytest.raises(TFError, match="leading '/'"):
        buf.set_transform("/odom", "base_link", 1.0, _tf(0.0, 0.0))
    with pytest.raises(TFError, match="not finite"):
        buf.set_transform("odom", "base_link", float("nan"), _tf(0.0, 0.0))
    with pytest.raises(TFError, match="NaN or inf"):
        buf.set_transform("odom", "base_link", 100.0, Transform(np.eye(3), np.array([np.inf, 0.0, 0.0])))
    with pytest.raises(TFError, match="close a loop"):
        buf.set_transform("camera_color_optical_frame", "odom", 100.0, _tf(0.0, 0.0))
    with pytest.raises(TFError, match="cache_time"):
        TFBuffer(cache_time=0.0)
    _close(buf.lookup("odom", "camera_color_optical_frame", 101.0), _tf(0.5, 2.0) @ MOUNT @ OPTICAL)


def test_cache_keeps_only_cache_time_and_accepts_late_samples_in_order():
    buf = TFBuffer(cache_time=1.0)
    for k in range(31):
        buf.set_transform("odom", "base_link", 0.1 * k, _tf(0.0, 0.1 * k))
    assert not buf.can_transform("odom", "base_link", 1.5)
    assert buf.can_transform("odom", "base_link", 2.05)
    # A late sample (within reset_jump) lands in order and is interpolated from.
    late = TFBuffer()
    late.set_transform("odom", "base_link", 1.0, _tf(0.0, 1.0))
    late.set_transform("odom", "base_link", 1.4, _tf(0.0, 1.4))
    late.set_transform("odom", "base_link", 1.2, _tf(0.0, 5.0))
    assert late.lookup("odom", "base_link", 1.1).translation[0] == pytest.approx(3.0)
    assert late.resets == 0


def test_time_going_back_clears_dynamic_keeps_static():
    buf = _robot()
    buf.set_transform("odom", "base_link", 3.0, _tf(0.0, 7.0))  # the bag started again
    assert buf.resets == 1
    assert not buf.can_transform("odom", "base_link", 100.5)
    _close(buf.lookup("odom", "base_link", 3.0), _tf(0.0, 7.0))
    _close(buf.lookup("base_link", "camera_link", 3.0), MOUNT)
    # The clock going back clears too; forward or small jitter does not.
    assert not buf.notice_time(3.5)
    assert not buf.notice_time(3.2)
    assert buf.notice_time(1.0)
    assert buf.resets == 2
    assert not buf.can_transform("odom", "base_link", 3.0)
    buf.clear()
    assert buf.frames() == set()


def test_motion_is_the_odometry_increment():
    buf = _robot()
    inc = buf.motion("odom", "base_link", 100.2, 100.6)
    _close(inc, _tf(0.1, 0.4).inverse() @ _tf(0.3, 1.2))
    # The increment in the robot frame: forward motion with the yaw change.
    assert inc.yaw() == pytest.approx(0.2)


def test_replacing_a_static_edge_and_reparenting():
    buf = _robot()
    new_mount = _tf(0.05, 0.25, 0.0, 0.30)
    buf.set_transform("base_link", "camera_link", 5.0, new_mount, static=True)
    _close(buf.lookup("base_link", "camera_link", 0.0), new_mount)
    rng = np.random.default_rng(3)
    q = Rotation.random(random_state=rng)
    buf.set_transform("odom", "camera_link", 1.0, Transform(q.as_matrix(), np.ones(3)), static=True)
    assert buf.parent("camera_link") == "odom"
    _close(buf.lookup("odom", "camera_color_optical_frame", 0.0), Transform(q.as_matrix(), np.ones(3)) @ OPTICAL)
