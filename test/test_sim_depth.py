"""Depth physics of the simulated D455: stereo noise on a flat wall, occlusion shadows, flying pixels,
holes on saturated retroreflectors, independence from ambient light."""

from __future__ import annotations

import numpy as np
import pytest

from minebl_ros.core.camera_model import project
from minebl_ros.sim import Scenario, TunnelSimulator
from minebl_ros.sim.noise import (
    D455_BASELINE_M,
    correlated_normal,
    occlusion_shadow,
    stereo_depth_sigma,
)

LEVEL_CAMERA = [0.2, 0.0, 0.5, -0.5, 0.5, -0.5, 0.5]  # optical axis level along base x, 0.5 m up
HIGH_CAMERA = [0.2, 0.0, 4.0, -0.5, 0.5, -0.5, 0.5]  # the same 4 m up: the floor stays out of the wall patch
SIGMA_D = 0.08


def wall_scene(distance: float, high: bool = False, **over) -> dict:
    """The robot stands 1.2 m into a wide tunnel whose end wall is `distance` ahead of the lens."""
    d = {
        "name": "wall",
        "seed": 3,
        "duration_s": 2.0,
        "width": 424,
        "height": 240,
        "tunnel": {"length": 1.2 + distance, "width": 12.0, "height": 8.0},
        "robot": {"start_x": 1.0, "speed": 0.0, "yaw_amplitude_deg": 0.0},
        "camera_in_base": HIGH_CAMERA if high else LEVEL_CAMERA,
        "noise": {"sigma_d_px": SIGMA_D, "depth_dropout": 0.0},
    }
    d.update(over)
    return d


# ---------------------------------------------------------------------------------------------
# Noise


@pytest.mark.parametrize("distance", [1.0, 2.5, 5.0, 7.5, 9.5])
def test_flat_wall_noise_matches_stereo_model(distance: float) -> None:
    """Per-pixel temporal std over 16 frames, averaged over a 48 x 48 patch of the fronto-parallel end
    wall, against sigma_z = z^2 sigma_d / (f B); the noise is spatially correlated, so only the
    temporal spread at each pixel is a clean estimate of the per-pixel sigma."""
    sim = TunnelSimulator(Scenario.from_dict(wall_scene(distance, high=True)), [], np.zeros((0, 3)))
    patch = np.stack([sim.frame(k).depth_mm[96:144, 188:236] for k in range(16)]).astype(float) / 1000.0
    assert np.all(patch > 0)
    model = float(stereo_depth_sigma(distance, sim.intrinsics.fx, SIGMA_D))
    measured = float(np.sqrt(np.mean(np.var(patch, axis=0, ddof=1))))
    assert measured == pytest.approx(model, rel=0.10), (distance, measured, model)
    assert abs(patch.mean() - distance) < 0.1 * model + 0.002  # unbiased (to second order in sigma/d)


def test_depth_noise_is_spatially_correlated_but_keeps_its_sigma() -> None:
    n = correlated_normal(np.random.default_rng(5), (300, 400), 1.0)
    inner = n[20:-20, 20:-20]
    assert inner.std() == pytest.approx(1.0, rel=0.03)
    rho = np.corrcoef(inner[:, :-1].ravel(), inner[:, 1:].ravel())[0, 1]
    assert 0.6 < rho < 0.9  # a Gaussian of sigma 1 px gives exp(-1/4) = 0.78 for neighbours
    white = correlated_normal(np.random.default_rng(5), (300, 400), 0.0)
    assert abs(np.corrcoef(white[:, :-1].ravel(), white[:, 1:].ravel())[0, 1]) < 0.02


def test_full_frame_depth_noise_is_the_model_at_848x480() -> None:
    """The same on the D455's 848x480 mode at 4 m: the wall of a frame difference, divided by sqrt 2."""
    d = wall_scene(4.0, high=True, width=848, height=480)
    sim = TunnelSimulator(Scenario.from_dict(d), [], np.zeros((0, 3)))
    a, b = (sim.frame(k).depth_mm[160:320, 324:524].astype(float) / 1000.0 for k in (0, 1))
    model = float(stereo_depth_sigma(4.0, sim.intrinsics.fx, SIGMA_D))
    assert np.std(a - b) / np.sqrt(2.0) == pytest.approx(model, rel=0.10)


# ---------------------------------------------------------------------------------------------
# Edges


def _box_scene(flying: float) -> tuple[TunnelSimulator, float, float]:
    """A mine car (box, front face fronto-parallel) 2 m ahead, the end wall 5 m ahead."""
    d = wall_scene(5.0, width=848, height=480)
    d["noise"] = {"sigma_d_px": 0.0, "depth_dropout": 0.0, "flying_pixel_prob": flying}
    d["targets"] = [
        {
            "id": "car",
            "kind": "equipment",
            "start_x": 4.0,
            "start_y": 0.0,
            "height": 1.6,
            "speed": 0.0,
            "body_radius": 0.4,
            "body_length": 1.6,
            "head_gap": 0.0,  # no mast: the ball sits on the roof, above the rows looked at
        }
    ]
    return TunnelSimulator(Scenario.from_dict(d), [], np.zeros((0, 3))), 2.0, 5.0


def test_occlusion_shadow_is_left_of_near_objects_with_the_predicted_width() -> None:
    sim, z_near, z_far = _box_scene(flying=0.0)
    f = sim.frame(0)
    fb = sim.intrinsics.fx * D455_BASELINE_M
    expected = fb * (1.0 / z_near - 1.0 / z_far)  # 12.1 px
    widths, right_gaps = [], []
    for v in range(60, 275, 5):  # rows across the car's front face with the wall (not the floor) beside it
        row = f.depth_mm[v].astype(int)
        car = np.flatnonzero(np.abs(row - 1000 * z_near) < 50)
        left, right = car.min(), car.max()
        run = 0
        while row[left - 1 - run] == 0:
            run += 1
        widths.append(run)
        assert abs(row[left - run - 2] - 1000 * z_far) < 50  # wall beyond the shadow
        right_gaps.append(np.count_nonzero(row[right + 1 : right + 15] == 0))
    assert np.mean(widths) == pytest.approx(expected, abs=0.6)
    assert max(widths) - min(widths) <= 1
    assert sum(right_gaps) == 0  # the right imager sees round the right edge: no shadow there
    assert np.array_equal(f.depth_mm == 0, f.depth_masks.shadow | (f.depth_mm == 0) & ~f.depth_masks.shadow)


def test_shadow_geometry_matches_the_formula_on_a_synthetic_step() -> None:
    fx, w = 400.0, 300
    rx = ((np.arange(w) - 149.5) / fx)[None, :].repeat(4, 0).astype(np.float32)
    z = np.full((4, w), 6.0, np.float32)
    z[:, 150:200] = 1.5
    shadow = occlusion_shadow(z, rx, D455_BASELINE_M)
    expected = fx * D455_BASELINE_M * (1 / 1.5 - 1 / 6.0)  # 19 px
    run = np.flatnonzero(shadow[0, 60:150])
    assert run.size == pytest.approx(expected, abs=1.0) and run.max() + 60 == 149
    assert not shadow[0, 150:].any()
    band = fx * D455_BASELINE_M / 6.0  # the left border strip the right imager does not cover
    assert np.flatnonzero(shadow[0, :60]).size == pytest.approx(band, abs=1.0)


def test_flying_pixels_appear_at_depth_edges_only_when_enabled() -> None:
    for prob, want in ((0.0, False), (1.0, True)):
        sim, z_near, z_far = _box_scene(flying=prob)
        f = sim.frame(0)
        mm = f.depth_mm[60:275].astype(int)  # rows with the wall, not the floor, round the car
        between = (mm > 1000 * z_near + 60) & (mm < 1000 * z_far - 60)
        assert between.any() == want
        if want:
            assert not (between & ~f.depth_masks.flying[60:275]).any()
            assert 20 < np.count_nonzero(between) < 5000  # a one-pixel seam round the car, not a blur


# ---------------------------------------------------------------------------------------------
# Retroreflectors


def _ball_scene(distance: float, **over) -> tuple[TunnelSimulator, np.ndarray]:
    d = wall_scene(12.0, width=848, height=480, **over)
    ball = np.array([1.2 + distance, 0.1, 0.55])
    return TunnelSimulator(Scenario.from_dict(d), [1], ball[None]), ball


def test_saturated_ball_centre_has_no_depth_but_its_rim_does() -> None:
    sim, ball = _ball_scene(1.4, noise={"sigma_d_px": SIGMA_D, "depth_dropout": 0.0, "flying_pixel_prob": 0.0})
    f = sim.frame(0)
    (n,) = f.visible
    assert n.radius_px > 10
    vv, uu = np.mgrid[0:480, 0:848]
    r = np.hypot(uu - n.u, vv - n.v) / n.radius_px
    assert f.depth_masks.saturated[r < 0.9].mean() > 0.95  # infrared saturated across the ball ...
    assert np.all(f.depth_mm[r < 0.4] == 0)  # ... so the matcher finds no texture in the middle
    rim = (r > 0.8) & (r < 1.0)
    assert np.mean(f.depth_mm[rim] > 0) > 0.5  # where the window reaches past the saturated blob
    z_rim = f.depth_mm[rim & (f.depth_mm > 0)] / 1000.0
    z_c = n.position_cam[2]
    assert np.all((z_rim > z_c - 0.036 - 0.02) & (z_rim < z_c + 0.02))  # the ball's front surface


def test_small_far_ball_keeps_its_depth() -> None:
    """A saturated ball smaller than the matching window leaves no hole: the window always sees edge."""
    sim, ball = _ball_scene(8.0)
    f = sim.frame(0)
    (n,) = f.visible
    assert n.radius_px < 2.5
    u, v = int(round(n.u)), int(round(n.v))
    assert f.depth_masks.saturated[v, u]
    assert f.depth_mm[v, u] > 0 and abs(f.depth_mm[v, u] / 1000.0 - 8.0) < 0.5


def test_depth_does_not_depend_on_ambient_light() -> None:
    """The paper measures ranging as robust to light: same noise, same holes (LED light has no infrared)."""
    frames = {}
    for lux in (1.0, 250.0, 5000.0):
        sim, _ = _ball_scene(1.4, lighting={"lux": lux})
        frames[lux] = sim.frame(0)
    a = frames[250.0]
    for lux in (1.0, 5000.0):
        b = frames[lux]
        assert np.array_equal(a.depth_mm, b.depth_mm)
        assert not np.array_equal(a.color, b.color)
    # Daylight does bring infrared; the camera turns its infrared exposure down and depth stays put.
    sim, _ = _ball_scene(1.4, lighting={"lux": 5000.0, "ambient": "daylight"})
    c = sim.frame(0)
    same = np.mean(c.depth_mm == a.depth_mm)
    assert same > 0.995
    assert abs(np.mean(c.depth_mm > 0) - np.mean(a.depth_mm > 0)) < 0.005


def test_ball_truth_pixel_is_the_blob_centre() -> None:
    sim, ball = _ball_scene(3.0)
    f = sim.frame(0)
    (n,) = f.visible
    assert np.allclose(project(n.position_cam, sim.intrinsics)[0], [n.u, n.v])
    grey = f.color.astype(float).mean(axis=2)
    v0, u0 = int(n.v), int(n.u)
    win = grey[v0 - 12 : v0 + 13, u0 - 12 : u0 + 13]
    wts = np.clip(win - np.median(win), 0, None)
    vv, uu = np.mgrid[v0 - 12 : v0 + 13, u0 - 12 : u0 + 13]
    assert np.hypot((wts * uu).sum() / wts.sum() - n.u, (wts * vv).sum() / wts.sum() - n.v) < 0.3


def test_calibration_offset_biases_depth_as_z_squared() -> None:
    for offset in (0.05, -0.1):
        d = wall_scene(6.0, high=True)
        d["noise"]["disparity_offset_px"] = offset
        sim = TunnelSimulator(Scenario.from_dict(d), [], np.zeros((0, 3)))
        patch = np.stack([sim.frame(k).depth_mm[96:144, 188:236] for k in range(6)]).astype(float) / 1000.0
        fb = sim.intrinsics.fx * D455_BASELINE_M
        expected = fb / (fb / 6.0 + offset)  # about 6 - 36 offset / (f B)
        assert patch.mean() == pytest.approx(expected, abs=0.02)  # the offset moves it 9 to 18 cm
        assert abs(patch.mean() - 6.0) > 0.05
