"""Input validation: realsense-ros encodings accepted, everything else refused with a fault key and a named value."""

from __future__ import annotations

import numpy as np
import pytest
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import Header

from minebl_ros.core.camera_model import CameraIntrinsics
from minebl_ros.ros import inputs
from minebl_ros.ros.convert import intrinsics_to_camera_info, numpy_to_image

H, W = 48, 64


def img(arr, enc):
    return numpy_to_image(arr, enc, Header())


@pytest.mark.parametrize("enc", ["rgb8", "bgr8", "rgba8", "bgra8", "mono8"])
def test_colour_encodings_of_realsense_accepted(enc) -> None:
    ch = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1}[enc]
    a = np.zeros((H, W, ch) if ch > 1 else (H, W), np.uint8)
    if ch > 1:
        a[..., 0] = 10  # first channel: red for rgb*, blue for bgr*
    rgb = inputs.color_to_rgb(img(a, enc))
    assert rgb.shape == (H, W, 3)
    if enc.startswith("bgr"):
        assert rgb[0, 0, 2] == 10 and rgb[0, 0, 0] == 0
    elif enc.startswith("rgb"):
        assert rgb[0, 0, 0] == 10


@pytest.mark.parametrize(
    ("msg", "fault", "text"),
    [
        (Image(height=H, width=W, encoding="yuv422", step=2 * W, data=bytes(2 * W * H)), "encoding", "'yuv422'"),
        (Image(height=H, width=W, encoding="16UC1", step=2 * W, data=bytes(2 * W * H)), "encoding", "'16UC1'"),
        (Image(height=0, width=0, encoding="rgb8", step=0, data=b""), "empty_image", "0x0"),
        (Image(height=4000, width=4000, encoding="mono8", step=4000, data=b""), "oversized_image", "4000x4000"),
        (Image(height=H, width=W, encoding="rgb8", step=3 * W, data=bytes(10)), "size_mismatch", "10 bytes"),
        (Image(height=H, width=W, encoding="rgb8", step=3 * W, data=bytes(3 * W * H + 7)), "size_mismatch", "bytes"),
        (Image(height=H, width=W, encoding="rgb8", step=W, data=bytes(W * H)), "size_mismatch", "step 64"),
    ],
)
def test_bad_colour_refused_by_name(msg, fault, text) -> None:
    with pytest.raises(inputs.InputError, match=text) as e:
        inputs.color_to_rgb(msg)
    assert e.value.fault == fault


def test_depth_units_nan_inf_and_no_reading() -> None:
    mm = np.full((H, W), 1500, np.uint16)
    mm[0, 0] = 0
    d = inputs.depth_to_m(img(mm, "16UC1"))
    assert d[1, 1] == pytest.approx(1.5) and np.isnan(d[0, 0])
    m = np.full((H, W), 2.25, np.float32)
    m[0, :4] = [np.nan, np.inf, -np.inf, -1.0]
    d = inputs.depth_to_m(img(m, "32FC1"))
    assert d[1, 1] == pytest.approx(2.25) and np.isnan(d[0, :4]).all()
    for bad in (np.zeros((H, W), np.uint16), np.full((H, W), np.nan, np.float32), np.full((H, W), np.inf, np.float32)):
        with pytest.raises(inputs.InputError, match="no valid reading") as e:
            inputs.depth_to_m(img(bad, "16UC1" if bad.dtype == np.uint16 else "32FC1"))
        assert e.value.fault == "no_depth"
    with pytest.raises(inputs.InputError, match="depth image encoding 'rgb8'"):
        inputs.depth_to_m(img(np.zeros((H, W, 3), np.uint8), "rgb8"))


@pytest.mark.parametrize("shape", [(480, 848), (1, 1), (1, 7), (7, 1), (5, 3)])
def test_depth_mm_to_m_is_the_float32_product(shape) -> None:
    """16UC1 (either byte order) converts to float32(mm) * float32(0.001), NaN exactly where mm is 0."""
    rng = np.random.default_rng(shape[0] * 31 + shape[1])
    mm = rng.integers(1, 65536, shape).astype(np.uint16)
    mm[rng.random(shape) < 0.3] = 0
    mm.flat[0] = 1234
    ref = mm.astype(np.float32) * np.float32(0.001)
    ref[mm == 0] = np.nan
    for big in (False, True):
        msg = img(mm, "16UC1")
        if big:
            msg.is_bigendian = 1
            msg.data = mm.astype(">u2").tobytes()
        d = inputs.depth_to_m(msg)
        assert d.dtype == np.float32 and d.flags.writeable and np.array_equal(d, ref, equal_nan=True)
        d[0, 0] = 0.0  # a fresh array each time: the next conversion is unaffected
    assert np.array_equal(inputs.depth_to_m(img(mm, "16UC1")), ref, equal_nan=True)


def test_camera_info_zero_or_nan_refused() -> None:
    with pytest.raises(inputs.InputError, match="empty") as e:
        inputs.camera_info(CameraInfo())
    assert e.value.fault == "camera_info"
    info = intrinsics_to_camera_info(CameraIntrinsics(W, H, 50.0, 50.0, 32.0, 24.0), Header())
    assert inputs.camera_info(info).width == W
    info.k[0] = float("nan")
    with pytest.raises(inputs.InputError, match="NaN or inf"):
        inputs.camera_info(info)


def test_detections_outside_the_image_left_out_and_named() -> None:
    dets = np.array(
        [[10, 10, 3, 1], [-1, 10, 3, 1], [10, 48, 3, 1], [np.nan, 5, 3, 1], [5, 5, -2, 1], [63.5, 47.5, 2, 1]]
    )
    got = inputs.detections_in_image(dets, W, H)
    assert got.uvr.tolist() == [[10, 10, 3], [63.5, 47.5, 2]]
    assert got.dropped == 4 and "outside the 64x48 image" in got.reason and "u=-1.0" in got.reason
    assert inputs.detections_in_image(np.zeros((0, 4)), W, H).uvr.shape == (0, 3)


def test_sizes_of_depth_info_and_colour_must_agree() -> None:
    intr = CameraIntrinsics(W, H, 50.0, 50.0, 32.0, 24.0)
    inputs.check_sizes(np.zeros((H, W)), intr, (W, H))
    with pytest.raises(inputs.InputError, match="depth image 32x48 does not match its camera_info 64x48"):
        inputs.check_sizes(np.zeros((H, 32)), intr, None)
    with pytest.raises(inputs.InputError, match="colour 128x96 and depth 64x48 differ") as e:
        inputs.check_sizes(np.zeros((H, W)), intr, (128, 96))
    assert e.value.fault == "size_mismatch"
