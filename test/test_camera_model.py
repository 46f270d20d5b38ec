"""Pinhole camera with Brown-Conrady (plumb-bob) distortion: projection, inversion, rays, OpenCV agreement."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from minebl_ros.core.camera_model import (
    CameraIntrinsics,
    CameraModelError,
    back_project,
    distort,
    distortion_jacobian,
    pixel_rays,
    pixels_to_normalized,
    project,
    undistort,
    undistort_pixels,
)

D455_COLOUR = (-0.0555, 0.0654, -0.0007, 0.0006, -0.0209)  # typical k1 k2 p1 p2 k3 of a D455 colour camera
STRONG = (-0.28, 0.09, 0.001, -0.002, -0.01)  # a wide-angle lens, barrel


def test_d455_defaults() -> None:
    intr = CameraIntrinsics.d455()
    assert (intr.width, intr.height) == (848, 480)
    assert intr.fx == pytest.approx(424.0) and intr.fy == intr.fx
    assert (intr.cx, intr.cy) == (423.5, 239.5)
    assert not intr.has_distortion and intr.distortion == (0.0,) * 5
    hd = CameraIntrinsics.d455(1280, 720)
    assert hd.fx == pytest.approx(640.0)
    assert np.degrees(2 * np.arctan(hd.width / 2 / hd.fx)) == pytest.approx(90.0)
    withd = CameraIntrinsics.d455(distortion=D455_COLOUR)
    assert withd.has_distortion and withd.distortion == D455_COLOUR and withd.pinhole().distortion == (0.0,) * 5


@pytest.mark.parametrize("bad", [(0.1, 0.0), (0.1, 0.0, 0.0, 0.0, float("nan")), (1, 2, 3, 4, 5, 6)])
def test_bad_distortion_rejected(bad) -> None:
    with pytest.raises(CameraModelError, match="distortion"):
        CameraIntrinsics(640, 480, 500.0, 500.0, 320.0, 240.0, bad)


@pytest.mark.parametrize("dist", [D455_COLOUR, STRONG])
def test_distort_undistort_round_trip(dist) -> None:
    xs, ys = np.meshgrid(np.linspace(-1.0, 1.0, 41), np.linspace(-0.6, 0.6, 25))
    xd, yd = distort(xs, ys, dist)
    x, y = undistort(xd, yd, dist)
    assert np.max(np.abs(x - xs)) < 1e-10 and np.max(np.abs(y - ys)) < 1e-10
    assert np.max(np.hypot(xd - xs, yd - ys)) > 1e-2  # the distortion is not negligible


@pytest.mark.parametrize("dist", [D455_COLOUR, STRONG])
def test_projection_agrees_with_opencv(dist) -> None:
    intr = CameraIntrinsics(848, 480, 424.0, 425.0, 421.0, 242.0, dist)
    rng = np.random.default_rng(0)
    pts = np.c_[rng.uniform(-3, 3, 200), rng.uniform(-1.8, 1.8, 200), rng.uniform(3.0, 9.0, 200)]
    ours = project(pts, intr)
    cv, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), intr.K, np.array(dist))
    assert np.max(np.abs(ours - cv[:, 0, :])) < 1e-6
    und = cv2.undistortPoints(cv.astype(np.float64), intr.K, np.array(dist), P=intr.K, criteria=(3, 50, 1e-12))
    mine = np.stack(undistort_pixels(ours[:, 0], ours[:, 1], intr), -1)
    assert np.max(np.abs(mine - und[:, 0, :])) < 1e-5


def test_back_project_inverts_project_with_distortion() -> None:
    intr = CameraIntrinsics.d455(distortion=D455_COLOUR)
    pts = np.array([[0.0, 0.0, 2.0], [1.5, -0.7, 2.5], [-4.0, 2.0, 4.5], [0.3, 0.2, 9.0]])
    uv = project(pts, intr)
    back = back_project(uv[:, 0], uv[:, 1], pts[:, 2], intr)
    assert np.allclose(back, pts, atol=1e-9)
    pinhole_uv = project(pts, intr, apply_distortion=False)
    assert np.max(np.linalg.norm(uv - pinhole_uv, axis=1)) > 5.0  # far off-axis points move by pixels


def test_pixel_rays_project_back_to_their_pixels() -> None:
    intr = CameraIntrinsics.d455(424, 240, distortion=STRONG)
    rays = pixel_rays(intr)
    assert np.allclose(rays[..., 2], 1.0)
    uv = project(rays.reshape(-1, 3), intr).reshape(240, 424, 2)
    uu, vv = np.meshgrid(np.arange(424.0), np.arange(240.0))
    assert np.max(np.abs(uv[..., 0] - uu)) < 1e-8 and np.max(np.abs(uv[..., 1] - vv)) < 1e-8
    x, y = pixels_to_normalized(uu, vv, intr)
    assert np.allclose(x, rays[..., 0]) and np.allclose(y, rays[..., 1])


def test_distortion_jacobian_matches_finite_differences() -> None:
    x, y, h = 0.6, -0.35, 1e-6
    j = distortion_jacobian(np.array(x), np.array(y), STRONG)
    fd = np.array(
        [
            [(distort(x + h, y, STRONG)[0] - distort(x - h, y, STRONG)[0]) / (2 * h), 0.0],
            [(distort(x + h, y, STRONG)[1] - distort(x - h, y, STRONG)[1]) / (2 * h), 0.0],
        ]
    )
    fd[:, 1] = [
        (distort(x, y + h, STRONG)[0] - distort(x, y - h, STRONG)[0]) / (2 * h),
        (distort(x, y + h, STRONG)[1] - distort(x, y - h, STRONG)[1]) / (2 * h),
    ]
    assert np.allclose(j, fd, atol=1e-7)


def test_no_distortion_is_the_plain_pinhole() -> None:
    intr = CameraIntrinsics(640, 480, 500.0, 510.0, 320.0, 240.0)
    p = np.array([[0.4, -0.2, 2.0]])
    assert np.allclose(project(p, intr), [[500.0 * 0.2 + 320.0, 510.0 * -0.1 + 240.0]])
    assert np.allclose(back_project(np.array(420.0), np.array(189.0), np.array(2.0), intr), [0.4, -0.2, 2.0])
