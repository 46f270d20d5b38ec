"""Tests of the tunnel simulator: scenario parsing, determinism, geometry, depth noise, occlusion."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
import yaml

from minebl_ros.core.camera_model import pixel_rays, project
from minebl_ros.core.sim import (
    Scenario,
    ScenarioError,
    SimulatorError,
    TunnelSimulator,
)
from minebl_ros.core.sim.noise import D455_BASELINE_M, standard_normal, stereo_depth_sigma

DEFAULT_YAML = Path(__file__).resolve().parents[1] / "params" / "scenarios" / "default.yaml"


def default_dict() -> dict:
    with open(DEFAULT_YAML) as fh:
        return yaml.safe_load(fh)


def wall_anchors(n: int = 20) -> tuple[list[int], np.ndarray]:
    """n anchors on the walls (y = +-2.45) and roof (z = 2.95) of a 40 x 5 x 3 tunnel, x from 1 to 39 m."""
    pos = []
    for i, x in enumerate(np.linspace(1.0, 39.0, n)):
        pos.append([x, 2.45, 2.0] if i % 3 == 0 else [x, 0.3, 2.95] if i % 3 == 1 else [x, -2.45, 1.8])
    return list(range(1, n + 1)), np.array(pos)


def quiet_dict(**noise) -> dict:
    """A straight-driving scenario with no targets; noise fields overridable."""
    d = default_dict()
    d["targets"] = []
    d["robot"] = {"start_x": 1.0, "start_y": 0.0, "speed": 0.5, "yaw_amplitude_deg": 0.0}
    d["noise"] = {"sigma_d_px": 0.0, "color_sigma": 0.0, "depth_dropout": 0.0, "ball_hole_prob": 0.0, **noise}
    return d


@pytest.fixture(scope="module")
def default_sim() -> TunnelSimulator:
    return TunnelSimulator(Scenario.from_dict(default_dict()), *wall_anchors())


# ---------------------------------------------------------------------------------------------
# Scenario


def test_default_yaml_parses() -> None:
    sc = Scenario.from_dict(default_dict())
    assert sc.num_frames == 600
    assert (sc.width, sc.height, sc.rate_hz) == (848, 480, 30.0)
    assert [t.id for t in sc.targets] == [101, 102]
    # The yaml's camera pose equals the built-in default (optical axis pitched up 5 degrees).
    assert np.allclose(sc.camera_in_base, Scenario().camera_in_base, atol=1e-6)


def test_empty_dict_gives_defaults() -> None:
    sc = Scenario.from_dict({})
    assert sc == Scenario()
    assert sc.noise.sigma_d_px == 0.08 and sc.noise.lux == 250.0 and sc.ball_radius == 0.035


@pytest.mark.parametrize(
    ("patch", "needle"),
    [
        ({"colour": 1}, "colour"),
        ({"noise": {"sigma": 1.0}}, "sigma"),
        ({"rate_hz": 0}, "rate_hz"),
        ({"seed": -1}, "seed"),
        ({"seed": 1.5}, "seed"),
        ({"width": "wide"}, "width"),
        ({"tunnel": {"height": float("nan")}}, "tunnel.height"),
        ({"camera_in_base": [0, 0, 0.5]}, "camera_in_base"),
        ({"camera_in_base": [0, 0, 0.5, 0, 0, 0, 0]}, "quaternion"),
        ({"targets": [{"start_x": 3.0, "start_y": 0.0}]}, "targets[0].id"),
        (
            {"targets": [{"id": 1, "start_x": 3, "start_y": 0}, {"id": 1, "start_x": 5, "start_y": 0}]},
            "duplicate",
        ),
        ({"targets": [{"id": 1, "start_x": 3, "start_y": 2.4}]}, "targets[0].start_y"),
        ({"robot": {"speed": 3.0}}, "outside the tunnel"),
        ({"noise": {"ball_hole_prob": 1.5}}, "noise.ball_hole_prob"),
    ],
)
def test_bad_scenarios_are_named(patch: dict, needle: str) -> None:
    d = default_dict()
    d.update(patch)
    with pytest.raises(ScenarioError, match=needle.replace("[", r"\[").replace("]", r"\]")):
        Scenario.from_dict(d)


def test_robot_trajectory_is_tangent() -> None:
    robot = Scenario.from_dict(default_dict()).robot
    dt = 1e-4
    for t in robot.dwell_s + np.array([0.3, 2.0, 5.5]):
        x0, y0, _ = robot.pose_at(t - dt)
        x1, y1, _ = robot.pose_at(t + dt)
        assert np.arctan2(y1 - y0, x1 - x0) == pytest.approx(robot.pose_at(t)[2], abs=1e-6)


# ---------------------------------------------------------------------------------------------
# Frames and determinism


def test_robot_stands_still_while_dwelling() -> None:
    robot = Scenario.from_dict(default_dict()).robot
    assert robot.dwell_s > 0
    assert robot.pose_at(0.0) == robot.pose_at(0.999 * robot.dwell_s)
    assert robot.pose_at(robot.dwell_s + 1.0)[0] == pytest.approx(robot.start_x + robot.speed)


def test_frame_fields(default_sim: TunnelSimulator) -> None:
    f = default_sim.frame(45)
    h, w = default_sim.intrinsics.height, default_sim.intrinsics.width
    assert f.color.shape == (h, w, 3) and f.color.dtype == np.uint8
    assert f.depth_mm.shape == (h, w) and f.depth_mm.dtype == np.uint16
    assert f.index == 45 and f.stamp == pytest.approx(1.5)
    valid = f.depth_mm[f.depth_mm > 0]
    assert valid.min() >= 350 and valid.max() <= 11_500  # true depth 0.4..10 m plus noise
    assert np.allclose(f.camera_in_map.rotation, (f.base_in_map @ default_sim.camera_in_base).rotation)
    assert [t.id for t in f.targets] == [101, 102]
    assert {n.kind for n in f.visible} == {"anchor", "target"}
    assert default_sim.num_frames == 600


def test_frames_are_deterministic(default_sim: TunnelSimulator) -> None:
    a = default_sim.frame(100)
    default_sim.frame(7)  # rendering other frames in between changes nothing
    b = TunnelSimulator(default_sim.scenario, *wall_anchors()).frame(100)
    assert np.array_equal(a.color, b.color) and np.array_equal(a.depth_mm, b.depth_mm)
    assert len(a.visible) == len(b.visible) > 0
    for x, y in zip(a.visible, b.visible, strict=True):
        assert x[:-1] == y[:-1] and np.array_equal(x.position_cam, y.position_cam)


def test_seed_and_frame_change_the_noise(default_sim: TunnelSimulator) -> None:
    d = default_dict()
    d["seed"] = 8
    other = TunnelSimulator(Scenario.from_dict(d), *wall_anchors()).frame(100)
    a = default_sim.frame(100)
    diff = a.color.astype(int) - other.color.astype(int)
    assert np.mean(diff != 0) > 0.3  # noise differs almost everywhere ...
    assert abs(diff.mean()) < 3.0  # ... but the scene is the same
    both = (a.depth_mm > 0) & (other.depth_mm > 0)
    assert np.mean(a.depth_mm[both] != other.depth_mm[both]) > 0.5


def test_bad_inputs() -> None:
    sc = Scenario.from_dict(default_dict())
    ids, pos = wall_anchors()
    with pytest.raises(SimulatorError, match="shape"):
        TunnelSimulator(sc, ids, pos[:, :2])
    with pytest.raises(SimulatorError, match="anchor_ids"):
        TunnelSimulator(sc, ids[:-1], pos)
    with pytest.raises(SimulatorError, match="unique"):
        TunnelSimulator(sc, [1] * len(pos), pos)
    with pytest.raises(SimulatorError, match="'x'"):
        TunnelSimulator(sc, ["x"], np.array([[5.0, 3.0, 1.0]]))
    sim = TunnelSimulator(sc, ids, pos)
    for k in (-1, 600, 2.0):
        with pytest.raises(SimulatorError, match="frame index"):
            sim.frame(k)


# ---------------------------------------------------------------------------------------------
# Geometry


def test_truth_projects_to_its_pixel(default_sim: TunnelSimulator) -> None:
    intr = default_sim.intrinsics
    for k in (0, 200, 450):
        f = default_sim.frame(k)
        assert len(f.visible) >= 3
        world = {
            ("anchor", i): p
            for i, p in zip(default_sim.anchor_ids, default_sim.anchor_positions, strict=True)
        }
        world.update({("target", t.id): t.position for t in f.targets})
        for n in f.visible:
            pc = f.camera_in_map.inverse().apply(world[(n.kind, n.id)])
            assert np.allclose(pc, n.position_cam)
            assert np.allclose(project(pc, intr)[0], [n.u, n.v], atol=1e-9)
            assert n.range_m == pytest.approx(np.linalg.norm(pc))
            assert 0.4 <= pc[2] <= 10.0
            # Equal-area radius is close to f R / z near the image centre and only grows off-axis.
            r0 = intr.fx * default_sim.scenario.ball_radius / pc[2]
            assert r0 * 0.99 < n.radius_px < r0 * 1.6


def _near_ball_sim(**noise) -> tuple[TunnelSimulator, np.ndarray]:
    sc = Scenario.from_dict(quiet_dict(**noise))
    ball = np.array([2.7, 0.05, 0.62])  # about 1.3 m ahead of the camera at t = 0
    return TunnelSimulator(sc, [1], ball[None]), ball


def _sphere_depth(sim: TunnelSimulator, centre_cam: np.ndarray, radius: float) -> np.ndarray:
    """Analytic optical z of the sphere surface per pixel (NaN where the ray misses)."""
    d = pixel_rays(sim.intrinsics)
    b = d @ centre_cam
    a = np.sum(d * d, axis=-1)
    disc = b * b - a * (centre_cam @ centre_cam - radius**2)
    with np.errstate(invalid="ignore"):
        return np.where(disc >= 0, (b - np.sqrt(disc)) / a, np.nan)


def test_ball_rim_depth_is_sphere_surface() -> None:
    sim, _ = _near_ball_sim(sigma_d_px=0.08, ball_hole_prob=1.0)
    f = sim.frame(0)
    (n,) = [n for n in f.visible if n.kind == "anchor"]
    assert n.radius_px > 9
    z_true = _sphere_depth(sim, n.position_cam, sim.scenario.ball_radius)
    vv, uu = np.mgrid[0 : f.depth_mm.shape[0], 0 : f.depth_mm.shape[1]]
    r = np.hypot(uu - n.u, vv - n.v) / n.radius_px
    rim = (r > 0.55) & (r < 0.9) & (f.depth_mm > 0)
    inner = r < 0.3
    assert rim.sum() > 100
    assert np.all(f.depth_mm[inner] == 0)  # IR-saturated centre reads no depth
    sigma = stereo_depth_sigma(z_true[rim], sim.intrinsics.fx, 0.08)
    resid = f.depth_mm[rim] / 1000.0 - z_true[rim]
    assert np.all(np.abs(resid) < 5 * sigma + 1e-3)
    assert abs(np.mean(resid)) < 0.5 * np.mean(sigma)
    # Rim pixels are nearer than the centre depth by up to a radius.
    assert np.all(z_true[rim] < n.position_cam[2]) and np.all(z_true[rim] > n.position_cam[2] - 0.036)


def test_ball_looks_bright_with_soft_edge() -> None:
    sim, _ = _near_ball_sim()
    f = sim.frame(0)
    (n,) = f.visible
    grey = f.color.mean(axis=2)
    assert grey[int(round(n.v)), int(round(n.u))] > 230
    ring = grey[int(round(n.v)), int(round(n.u + 1.6 * n.radius_px))]
    assert ring < 150
    edge = grey[int(round(n.v)), int(round(n.u)) : int(round(n.u + 1.3 * n.radius_px))]
    assert np.any((edge > ring + 20) & (edge < 220))  # at least one partially covered pixel


def test_flat_wall_depth_noise_matches_stereo_model() -> None:
    sigma_d = 0.08
    sc = Scenario.from_dict(quiet_dict(sigma_d_px=sigma_d))
    sim = TunnelSimulator(sc, [], np.zeros((0, 3)))
    f = sim.frame(30)
    cam = f.camera_in_map
    d_map = pixel_rays(sim.intrinsics) @ cam.rotation.T
    half_w = sc.tunnel.width / 2.0
    with np.errstate(divide="ignore"):
        z_left = (half_w - cam.translation[1]) / d_map[..., 1]  # left wall y = +w/2
        z_floor = -cam.translation[2] / d_map[..., 2]
    for z_true in (z_left, z_floor):
        hit = cam.translation + z_true[..., None] * d_map
        inside = (hit >= sc.tunnel.lo - 1e-6) & (hit <= sc.tunnel.hi + 1e-6)
        on_plane = (z_true > 0) & np.all(inside, axis=-1)
        for lo, hi in ((1.5, 3.0), (4.0, 7.0)):
            sel = on_plane & (z_true > lo) & (z_true < hi) & (f.depth_mm > 0)
            assert sel.sum() > 2000
            norm = (f.depth_mm[sel] / 1000.0 - z_true[sel]) / stereo_depth_sigma(
                z_true[sel], sim.intrinsics.fx, sigma_d
            )
            assert np.std(norm) == pytest.approx(1.0, rel=0.3)
            assert abs(np.mean(norm)) < 0.1
    # Nothing beyond 10 m: the far tunnel end (38 m away) has no depth.
    centre = f.depth_mm[235:245, 419:429]
    assert np.all(centre == 0)
    assert D455_BASELINE_M == 0.095


def test_fast_normal_samples_are_standard() -> None:
    x = standard_normal(np.random.default_rng(3), (200_000,))
    assert x.dtype == np.float32
    assert abs(x.mean()) < 0.01 and abs(x.std() - 1.0) < 0.01


# ---------------------------------------------------------------------------------------------
# Occlusion


def _occlusion_dict(with_person: bool) -> dict:
    d = quiet_dict()
    if with_person:
        d["targets"] = [
            {"id": 9, "start_x": 4.0, "start_y": 0.0, "height": 1.6, "speed": 0.0, "sway_amplitude": 0.0}
        ]
    return d


def test_person_hides_ball_behind_it() -> None:
    anchor = np.array([[7.0, 0.0, 0.8]])  # straight ahead, behind a person standing at x = 4
    clear = TunnelSimulator(Scenario.from_dict(_occlusion_dict(False)), [5], anchor).frame(0)
    (seen,) = clear.visible
    assert seen.kind == "anchor" and seen.id == 5

    sim = TunnelSimulator(Scenario.from_dict(_occlusion_dict(True)), [5], anchor)
    f = sim.frame(0)
    assert [(n.kind, n.id) for n in f.visible] == [("target", 9)]  # own helmet ball above the body is seen
    u, v = int(round(seen.u)), int(round(seen.v))
    assert f.color[v, u].mean() < 60  # dark clothing where the ball would be
    person_z = 4.0 - 0.22 - f.camera_in_map.translation[0]
    assert f.depth_mm[v, u] / 1000.0 == pytest.approx(person_z, abs=0.1)
    assert clear.color[v, u].mean() > 200


def test_ball_behind_camera_or_too_far_is_not_visible() -> None:
    sc = Scenario.from_dict(quiet_dict())
    anchors = np.array([[0.5, 0.0, 1.0], [15.0, 0.0, 1.5], [3.0, 0.0, 0.7]])
    f = TunnelSimulator(sc, ["behind", "far", "near"], anchors).frame(0)
    assert [n.id for n in f.visible] == ["near"]


# ---------------------------------------------------------------------------------------------


def test_scenario_dict_is_not_mutated() -> None:
    d = default_dict()
    before = copy.deepcopy(d)
    Scenario.from_dict(d)
    assert d == before
