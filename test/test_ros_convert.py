"""Message <-> numpy conversions: encodings, padding, depth units, rejection by name."""

from __future__ import annotations

import numpy as np
import pytest
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import Header

from minebl_ros.core.camera_model import CameraIntrinsics
from minebl_ros.core.transforms import Transform, yaw_to_rotation
from minebl_ros.ros.convert import (
    ConversionError,
    camera_info_to_intrinsics,
    image_to_depth_m,
    image_to_rgb,
    intrinsics_to_camera_info,
    numpy_to_image,
    pose_to_transform,
    sec_to_stamp,
    stamp_to_sec,
    transform_to_pose,
)


def test_rgb_bgr_mono_round_trip() -> None:
    rgb = np.random.default_rng(0).integers(0, 255, (4, 5, 3), dtype=np.uint8)
    assert np.array_equal(image_to_rgb(numpy_to_image(rgb, "rgb8", Header())), rgb)
    assert np.array_equal(image_to_rgb(numpy_to_image(rgb[:, :, ::-1], "bgr8", Header())), rgb)
    mono = rgb[:, :, 0]
    assert np.array_equal(image_to_rgb(numpy_to_image(mono, "mono8", Header()))[:, :, 2], mono)


def test_row_padding_is_skipped() -> None:
    msg = Image(height=2, width=3, encoding="mono8", step=4)
    msg.data = bytes([1, 2, 3, 99, 4, 5, 6, 99])
    assert image_to_rgb(msg)[:, :, 0].tolist() == [[1, 2, 3], [4, 5, 6]]


def test_depth_units_and_missing_readings() -> None:
    mm = np.array([[0, 1000], [2500, 65535]], dtype=np.uint16)
    d = image_to_depth_m(numpy_to_image(mm, "16UC1", Header()))
    assert np.isnan(d[0, 0]) and d[0, 1] == pytest.approx(1.0) and d[1, 0] == pytest.approx(2.5)
    m = np.array([[np.nan, 1.5], [np.inf, -1.0]], dtype=np.float32)
    d = image_to_depth_m(numpy_to_image(m, "32FC1", Header()))
    assert d[0, 1] == pytest.approx(1.5) and np.isnan(d[0, 0]) and np.isnan(d[1, 0]) and np.isnan(d[1, 1])


def test_bad_images_rejected_by_name() -> None:
    with pytest.raises(ConversionError, match="'yuv422'"):
        image_to_rgb(Image(height=1, width=1, encoding="yuv422", step=2, data=b"ab"))
    with pytest.raises(ConversionError, match="empty"):
        image_to_rgb(Image(height=0, width=0, encoding="rgb8"))
    with pytest.raises(ConversionError, match="expected step"):
        image_to_rgb(Image(height=2, width=2, encoding="rgb8", step=6, data=b"\x00" * 6))
    with pytest.raises(ConversionError, match="colour image"):
        image_to_rgb(numpy_to_image(np.zeros((2, 2), np.uint16), "16UC1", Header()))
    with pytest.raises(ConversionError, match="depth image"):
        image_to_depth_m(numpy_to_image(np.zeros((2, 2, 3), np.uint8), "rgb8", Header()))


def test_camera_info_round_trip_and_empty_rejected() -> None:
    intr = CameraIntrinsics.d455(848, 480)
    back = camera_info_to_intrinsics(intrinsics_to_camera_info(intr, Header()))
    assert back.fx == pytest.approx(intr.fx) and back.cy == pytest.approx(intr.cy) and back.width == 848
    with pytest.raises(ConversionError, match="empty"):
        camera_info_to_intrinsics(CameraInfo())


def test_pose_and_stamp_round_trip() -> None:
    t = Transform(yaw_to_rotation(0.3, 0.1, -0.2), np.array([1.0, 2.0, 3.0]))
    back = pose_to_transform(transform_to_pose(t))
    assert np.allclose(back.rotation, t.rotation) and np.allclose(back.translation, t.translation)
    assert stamp_to_sec(sec_to_stamp(12.345678901)) == pytest.approx(12.345678901, abs=1e-9)
