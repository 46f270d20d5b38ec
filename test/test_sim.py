"""Tests of the tunnel simulator: scenario parsing, determinism, geometry, ground truth, occlusion."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
import yaml

from minebl_ros.core.camera_model import pixel_rays, project
from minebl_ros.sim import (
    Scenario,
    ScenarioError,
    SimulatorError,
    TunnelSimulator,
    TunnelSpec,
)
from minebl_ros.sim.noise import D455_BASELINE_M, standard_normal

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
    """A straight-driving scenario with no targets and no depth noise; noise fields overridable."""
    d = default_dict()
    d["targets"] = []
    d["robot"] = {"start_x": 1.0, "start_y": 0.0, "speed": 0.5, "yaw_amplitude_deg": 0.0}
    d["noise"] = {"sigma_d_px": 0.0, "depth_dropout": 0.0, "flying_pixel_prob": 0.0, **noise}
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
    assert sc.lighting.lux == 250.0 and not sc.infra and sc.anchor_map == "anchors.yaml"
    # The yaml's camera pose equals the built-in default (optical axis pitched up 5 degrees).
    assert np.allclose(sc.camera_in_base, Scenario().camera_in_base, atol=1e-6)


def test_empty_dict_gives_defaults() -> None:
    sc = Scenario.from_dict({})
    assert sc == Scenario()
    assert sc.noise.sigma_d_px == 0.08 and sc.lighting.lux == 250.0 and sc.ball_radius == 0.035
    assert sc.distractors.lamps is None and sc.distractors.dust.particles == 0


def test_old_noise_lux_key_still_sets_the_light() -> None:
    assert Scenario.from_dict({"noise": {"lux": 50.0}}).lighting.lux == 50.0
    with pytest.raises(ScenarioError, match="once"):
        Scenario.from_dict({"noise": {"lux": 50.0}, "lighting": {"lux": 5.0}})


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
        ({"tunnel": {"shape": "dome"}}, "tunnel.shape"),
        ({"tunnel": {"shape": "arch", "width": 4.0, "wall_height": 0.6, "height": 3.0}}, "rise"),
        ({"tunnel": {"wall_height": 2.0}}, "arch only"),
        ({"camera_in_base": [0, 0, 0.5]}, "camera_in_base"),
        ({"camera_in_base": [0, 0, 0.5, 0, 0, 0, 0]}, "quaternion"),
        ({"targets": [{"start_x": 3.0, "start_y": 0.0}]}, "targets[0].id"),
        (
            {"targets": [{"id": 1, "start_x": 3, "start_y": 0}, {"id": 1, "start_x": 5, "start_y": 0}]},
            "duplicate",
        ),
        ({"targets": [{"id": 1, "start_x": 3, "start_y": 2.4}]}, "targets[0].start_y"),
        ({"targets": [{"id": 1, "start_x": 3, "start_y": 0, "kind": "robot"}]}, "targets[0].kind"),
        (
            {"targets": [{"id": 1, "start_x": 3, "start_y": 0, "walk_min_x": 5, "walk_max_x": 4}]},
            "walk_max_x",
        ),
        ({"robot": {"speed": 3.0}}, "outside the tunnel"),
        ({"ball_radius": 0.01}, "ball_radius"),
        ({"ball_radius": 0.08}, "ball_radius"),
        ({"distortion": [0.1, 0.0, 0.0]}, "distortion"),
        ({"lighting": {"ambient": "candle"}}, "lighting.ambient"),
        ({"noise": {"flying_pixel_prob": 1.5}}, "noise.flying_pixel_prob"),
        ({"distractors": {"lamps": {"mount": "floor"}}}, "distractors.lamps.mount"),
        ({"distractors": {"pipes": [{"y": 3.0, "z": 1.0}]}}, "distractors.pipes[0]"),
        ({"distractors": {"cables": [{"z": 1.0}]}}, "distractors.cables[0].y"),
        ({"distractors": {"dust": {"particles": -1}}}, "distractors.dust.particles"),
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


def test_robot_stands_still_while_dwelling() -> None:
    robot = Scenario.from_dict(default_dict()).robot
    assert robot.dwell_s > 0
    assert robot.pose_at(0.0) == robot.pose_at(0.999 * robot.dwell_s)
    assert robot.pose_at(robot.dwell_s + 1.0)[0] == pytest.approx(robot.start_x + robot.speed)


def test_rough_floor_rolls_and_pitches_only_while_driving() -> None:
    d = default_dict()
    d["robot"]["bump_deg"] = 1.0
    sim = TunnelSimulator(Scenario.from_dict(d), [], np.zeros((0, 3)))
    level = sim.base_pose(1.0).rotation
    assert np.allclose(level[2], [0.0, 0.0, 1.0])  # standing at the dock: level
    tilts = [np.degrees(np.arccos(sim.base_pose(t).rotation[2, 2])) for t in np.linspace(5.0, 15.0, 50)]
    assert 0.2 < max(tilts) < 1.5


def test_targets_walk_within_their_bounds_and_bob() -> None:
    tun = TunnelSpec()
    d = {"targets": [{"id": 1, "start_x": 9.5, "start_y": 0, "speed": 0.6, "walk_min_x": 9, "walk_max_x": 11}]}
    d["targets"][0]["bob_amplitude"] = 0.02
    tg = Scenario.from_dict(d).targets[0]
    p = np.array([tg.position_at(t, tun) for t in np.linspace(0, 30, 400)])
    assert p[:, 0].min() >= 9.0 - 1e-9 and p[:, 0].max() <= 11.0 + 1e-9
    assert p[:, 0].max() - p[:, 0].min() > 1.9  # it does walk to both ends
    assert 0.015 < p[:, 2].max() - p[:, 2].min() < 0.025


def test_arch_shell_contains() -> None:
    tun = TunnelSpec.from_dict({"shape": "arch", "width": 5.0, "wall_height": 2.2, "height": 3.4})
    assert tun.rise == pytest.approx(1.2)
    r, zc = tun.arch_radius, tun.arch_centre_z
    assert np.hypot(2.5, 2.2 - zc) == pytest.approx(r)  # the arch meets the walls at the springing
    assert tun.roof_z(0.0) == pytest.approx(3.4)
    assert tun.contains(np.array([5.0, 0.0, 3.3])) and not tun.contains(np.array([5.0, 2.4, 3.0]))
    assert tun.contains(np.array([5.0, 2.4, 2.1]))


# ---------------------------------------------------------------------------------------------
# Frames and determinism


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
    assert f.infra is None  # default.yaml: infra false
    assert f.exposure is not None and 0.0 < f.exposure.time_s <= 1.0 / 30.0


def test_frames_are_deterministic(default_sim: TunnelSimulator) -> None:
    a = default_sim.frame(100)
    default_sim.frame(7)  # rendering other frames in between changes nothing
    b = TunnelSimulator(default_sim.scenario, *wall_anchors()).frame(100)
    assert np.array_equal(a.color, b.color) and np.array_equal(a.depth_mm, b.depth_mm)
    assert len(a.visible) == len(b.visible) > 0
    for x, y in zip(a.visible, b.visible, strict=True):
        assert x[:6] == y[:6] and np.array_equal(x.position_cam, y.position_cam)


def test_infra_is_deterministic_too() -> None:
    d = default_dict()
    d["infra"] = True
    sc = Scenario.from_dict(d)
    a, b = TunnelSimulator(sc, *wall_anchors()).frame(200), TunnelSimulator(sc, *wall_anchors()).frame(200)
    assert a.infra.dtype == np.uint8 and a.infra.shape == a.depth_mm.shape
    assert np.array_equal(a.infra, b.infra)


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
    assert not np.array_equal(default_sim.frame(101).depth_mm, a.depth_mm)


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
# Geometry and ground truth


def test_truth_projects_to_its_pixel(default_sim: TunnelSimulator) -> None:
    intr = default_sim.intrinsics
    for k in (0, 200, 450):
        f = default_sim.frame(k)
        assert len(f.visible) >= 3
        world = {("anchor", i): p for i, p in zip(default_sim.anchor_ids, default_sim.anchor_positions, strict=True)}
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
            assert 0.0 <= n.visible_fraction <= 1.0


def test_end_wall_depth_is_exact_without_noise() -> None:
    d = quiet_dict(shadows=False, disparity_subpixel=0)
    d["robot"]["speed"] = 0.0
    d["camera_in_base"] = [0.2, 0.0, 0.5, -0.5, 0.5, -0.5, 0.5]  # level, looking along +x
    d["tunnel"] = {"length": 6.2, "width": 8.0, "height": 4.0}
    sim = TunnelSimulator(Scenario.from_dict(d), [], np.zeros((0, 3)))
    f = sim.frame(0)
    centre = f.depth_mm[200:280, 380:468]
    assert np.all(np.abs(centre.astype(int) - 5000) <= 1)
    d["noise"]["disparity_subpixel"] = 32  # the D4xx's 1/32 px disparity steps are 19 mm at 5 m
    f = TunnelSimulator(Scenario.from_dict(d), [], np.zeros((0, 3))).frame(0)
    fb = sim.intrinsics.fx * D455_BASELINE_M
    assert np.all(f.depth_mm[200:280, 380:468] == int(round(1000 * fb / (np.round(32 * fb / 5.0) / 32))))


def test_ball_looks_bright_with_soft_edge() -> None:
    sc = Scenario.from_dict(quiet_dict())
    ball = np.array([2.7, 0.05, 0.62])  # about 1.3 m ahead of the camera at t = 0
    f = TunnelSimulator(sc, [1], ball[None]).frame(0)
    (n,) = f.visible
    grey = f.color.mean(axis=2)
    assert grey[int(round(n.v)), int(round(n.u))] > 240
    ring = grey[int(round(n.v)), int(round(n.u + 1.6 * n.radius_px))]
    assert ring < 170
    edge = grey[int(round(n.v)), int(round(n.u)) : int(round(n.u + 1.3 * n.radius_px))]
    assert np.any((edge > ring + 20) & (edge < 230))  # at least one partially covered pixel


def test_fast_normal_samples_are_standard() -> None:
    x = standard_normal(np.random.default_rng(3), (200_000,))
    assert x.dtype == np.float32
    assert abs(x.mean()) < 0.01 and abs(x.std() - 1.0) < 0.01
    assert D455_BASELINE_M == 0.095


# ---------------------------------------------------------------------------------------------
# Occlusion


def _occlusion_dict(with_person: bool) -> dict:
    d = quiet_dict()
    if with_person:
        d["targets"] = [{"id": 9, "start_x": 4.0, "start_y": 0.0, "height": 1.6, "speed": 0.0, "sway_amplitude": 0.0}]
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
    assert f.color[v, u].mean() < 120  # dark clothing where the ball would be
    person_z = 4.0 - 0.22 - f.camera_in_map.translation[0]
    assert f.depth_mm[v, u] / 1000.0 == pytest.approx(person_z, abs=0.1)
    assert clear.color[v, u].mean() > 200


def test_person_has_a_head_under_the_helmet_ball() -> None:
    sim = TunnelSimulator(Scenario.from_dict(_occlusion_dict(True)), [], np.zeros((0, 3)))
    f = sim.frame(0)
    (n,) = f.visible
    head_c = np.array([4.0, 0.0, 1.6 - 0.035 - 0.11])  # head centre: the helmet's top touches the ball
    pc = f.camera_in_map.inverse().apply(head_c)
    u, v = project(pc, sim.intrinsics)[0]
    z_front = pc[2] - 0.11 * pc[2] / np.linalg.norm(pc)
    assert f.depth_mm[int(round(v)), int(round(u))] / 1000.0 == pytest.approx(z_front, abs=0.05)
    assert n.v < v  # the ball sits above the head in the image


def test_nearer_ball_hides_farther_ball() -> None:
    sc = Scenario.from_dict(quiet_dict())
    cam0 = np.array([1.2, 0.0, 0.5])
    far = np.array([8.0, 0.0, 1.1])
    near = cam0 + 0.4 * (far - cam0)  # on the line of sight, nearer
    f = TunnelSimulator(sc, ["near", "far"], np.vstack([near, far])).frame(0)
    assert [n.id for n in f.visible] == ["near"]
    f2 = TunnelSimulator(sc, ["far"], far[None]).frame(0)
    assert [n.id for n in f2.visible] == ["far"]
    (m,) = f2.visible
    u, v = int(round(m.u)), int(round(m.v))
    assert f.depth_masks.saturated[v, u]  # the near ball's saturated centre, not the far ball
    ring = f.depth_mm[v - 8 : v + 9, u - 8 : u + 9]
    assert abs(np.median(ring[ring > 0]) - 1000 * (near[0] - cam0[0])) < 100


def test_half_hidden_ball_reports_its_visible_fraction() -> None:
    # The camera (x = 1.2, y = 0) grazes the body (radius 0.22 at x = 4) along y = x tan(asin(0.22 / 2.8)).
    edge_y = 5.8 * np.tan(np.arcsin(0.22 / 2.8))
    anchor = np.array([[7.0, edge_y + 0.012, 0.8]])  # centre just clear, a good part of the ball behind the body
    f = TunnelSimulator(Scenario.from_dict(_occlusion_dict(True)), [5], anchor).frame(0)
    (n,) = [n for n in f.visible if n.kind == "anchor"]
    assert 0.3 < n.visible_fraction < 0.9
    clear = TunnelSimulator(Scenario.from_dict(_occlusion_dict(False)), [5], anchor).frame(0)
    assert clear.visible[0].visible_fraction == 1.0


def test_ball_behind_camera_or_too_far_is_not_visible() -> None:
    sc = Scenario.from_dict(quiet_dict())
    anchors = np.array([[0.5, 0.0, 1.0], [15.0, 0.0, 1.5], [3.0, 0.0, 0.7]])
    f = TunnelSimulator(sc, ["behind", "far", "near"], anchors).frame(0)
    assert [n.id for n in f.visible] == ["near"]


def test_end_wall_beyond_range_has_no_depth(default_sim: TunnelSimulator) -> None:
    f = default_sim.frame(30)
    assert np.all(f.depth_mm[235:245, 419:429] == 0)  # the far tunnel end is 38 m away
    cam = f.camera_in_map
    d_map = pixel_rays(default_sim.intrinsics) @ cam.rotation.T
    assert d_map[240, 424, 0] > 0.99  # looking down the tunnel


def test_scenario_dict_is_not_mutated() -> None:
    d = default_dict()
    before = copy.deepcopy(d)
    Scenario.from_dict(d)
    assert d == before


def test_equipment_carries_its_ball_on_a_mast_above_the_roof() -> None:
    d = quiet_dict()
    d["robot"]["speed"] = 0.0
    d["targets"] = [{"id": "car", "kind": "equipment", "start_x": 6.0, "start_y": 0.5, "height": 1.5, "speed": 0.0}]
    sim = TunnelSimulator(Scenario.from_dict(d), [], np.zeros((0, 3)))
    f = sim.frame(0)
    (n,) = f.visible  # 4.8 m away, seen over the roof's front edge
    assert n.id == "car" and n.kind == "target"
    front = np.array([5.4, 0.5, 0.9])  # on the box's front face, x = 6 - 1.2 / 2
    roof = f.camera_in_map.inverse().apply(front)
    u, v = project(roof, sim.intrinsics)[0]
    assert f.depth_mm[int(round(v)), int(round(u))] / 1000.0 == pytest.approx(roof[2], abs=0.05)
    assert f.color[int(round(v)), int(round(u))].mean() < f.color[int(round(n.v)), int(round(n.u))].mean()
