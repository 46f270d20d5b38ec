"""The bundled scenarios: each loads, matches its anchor map and renders; what each one exercises;
distractors that fool a bright-blob detector; lens distortion applied to pictures and truth alike."""

from __future__ import annotations

from functools import cache
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from minebl_ros.core.anchors import AnchorMap
from minebl_ros.core.camera_model import project
from minebl_ros.sim import Scenario, TunnelSimulator
from minebl_ros.sim import geometry as geo

PARAMS = Path(__file__).resolve().parents[1] / "params"
NAMES = ("default", "corridor", "tunnel", "far", "dark", "clutter")


def load(name: str) -> dict:
    return yaml.safe_load((PARAMS / "scenarios" / f"{name}.yaml").read_text())


def anchors_of(sc: Scenario) -> AnchorMap:
    p = yaml.safe_load((PARAMS / sc.anchor_map).read_text())["/**"]["ros__parameters"]
    return AnchorMap.from_flat(p["anchor_ids"], p["anchor_positions"], radius=p["anchor_radius"])


@cache
def simulator(name: str) -> TunnelSimulator:
    sc = Scenario.from_dict(load(name))
    amap = anchors_of(sc)
    return TunnelSimulator(sc, list(amap.ids), amap.positions)


@cache
def frame(name: str, k: int):
    return simulator(name).frame(k)


def test_the_bundled_scenarios_are_all_there() -> None:
    found = {p.stem for p in (PARAMS / "scenarios").glob("*.yaml")}
    assert set(NAMES) <= found


@pytest.mark.parametrize("name", NAMES)
def test_scenario_loads_and_renders(name: str) -> None:
    sc = Scenario.from_dict(load(name))
    assert sc.name == name and (sc.width, sc.height) == (848, 480)
    assert (PARAMS / sc.anchor_map).is_file()
    sim = simulator(name)
    f = frame(name, 300)
    assert f.color.shape == (480, 848, 3) and f.depth_mm.shape == (480, 848)
    assert (f.infra is not None) == sc.infra
    assert len([n for n in f.visible if n.kind == "anchor"]) >= 4  # the anchor map fits the scene
    assert 0.5 < np.mean(f.depth_mm > 0) < 0.99
    assert sim.anchor_positions.shape[0] == len(sim.anchor_ids)


def test_corridor_is_narrow_and_indoor_with_ceiling_lights() -> None:
    sc = simulator("corridor").scenario
    assert sc.tunnel.shape == "box" and sc.tunnel.width < 3.0 and sc.lighting.ambient == "led"
    assert {d.kind for d in frame("corridor", 300).distractors} >= {"lamp"}


def test_tunnel_is_an_arched_roadway() -> None:
    sc = simulator("tunnel").scenario
    tun = sc.tunnel
    assert tun.shape == "arch" and tun.rise > 0.5 and sc.lighting.ambient == "sodium"
    assert sc.distractors.pipes and sc.distractors.cables and sc.distractors.wet_patches.count
    assert any(t.kind == "equipment" for t in sc.targets) and sc.distractors.workers
    kinds = {d.kind for k in (150, 300, 450) for d in frame("tunnel", k).distractors}
    assert {"lamp", "strip", "dust"} <= kinds


def test_arch_roof_is_cast_on_its_circle() -> None:
    tun = simulator("tunnel").scenario.tunnel
    o = np.array([10.0, 0.3, 0.5])
    ang = np.radians(np.linspace(-70.0, 70.0, 57))  # rays in the cross-section, fanning over the roof
    dy, dz = np.sin(ang).astype(np.float32), np.cos(ang).astype(np.float32)
    dx = np.full_like(dy, 1e-3)
    t, face, _, _, nd = geo.cast_shell(tun, o, dx[None], dy[None], dz[None])
    hy, hz = o[1] + t[0] * dy, o[2] + t[0] * dz
    on_arch = hz > tun.springing + 1e-3
    assert on_arch.sum() > 20 and np.all(face[0][on_arch] == geo.MAT_ROOF)
    r = np.hypot(hy[on_arch], hz[on_arch] - tun.arch_centre_z)
    assert np.allclose(r, tun.arch_radius, atol=1e-4)
    walls = ~on_arch
    assert np.allclose(np.abs(hy[walls]), tun.width / 2, atol=1e-4)  # the steep rays hit the walls
    # |n . d| is the cosine of incidence on the circle (rays are unit length here).
    n = np.stack([hy[on_arch], hz[on_arch] - tun.arch_centre_z]) / r
    assert np.allclose(nd[0][on_arch], np.abs(n[0] * dy[on_arch] + n[1] * dz[on_arch]), atol=1e-4)


def test_far_scenario_puts_every_node_8_to_10_m_away() -> None:
    for k in (0, 300, 599):
        f = frame("far", k)
        assert len(f.visible) >= 6
        assert all(8.0 <= n.range_m <= 10.0 + 1e-9 for n in f.visible), [n.range_m for n in f.visible]
        assert all(n.radius_px < 2.0 for n in f.visible)


def test_dark_scenario_is_dark() -> None:
    f, ref = frame("dark", 300), frame("default", 300)
    assert simulator("dark").scenario.lighting.lux == 1.0
    assert f.exposure.gain == pytest.approx(16.0) and f.exposure.time_s == pytest.approx(0.95 / 30)
    assert f.color.mean() < 0.75 * ref.color.mean()
    for n in f.visible:  # the balls still return the lamp's light
        if n.range_m < 6.0:
            assert f.color[int(round(n.v)), int(round(n.u))].mean() > 150


def _bright_blobs(img: np.ndarray, level: int = 235) -> int:
    grey = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    n, _, stats, _ = cv2.connectedComponentsWithStats((grey >= level).astype(np.uint8), connectivity=8)
    return int(np.sum(stats[1:, cv2.CC_STAT_AREA] >= 2))


def test_clutter_fools_a_bright_blob_detector() -> None:
    kinds = set()
    for k in (150, 300, 450):
        f = frame("clutter", k)
        kinds |= {d.kind for d in f.distractors}
        balls = len(f.visible)
        blobs = _bright_blobs(f.color)
        assert blobs > balls + 5, (k, blobs, balls)  # lamps, strips, reflections, dust motes
        if k == 300:
            ref = frame("default", 300)
            assert blobs > _bright_blobs(ref.color) + 5
    assert {"lamp", "strip", "dust", "lamp_reflection"} <= kinds


def test_distortion_is_applied_to_picture_depth_and_truth_alike() -> None:
    """A ball near the corner of the distorted corridor image sits where the truth says, not where
    the pinhole model would put it; its depth hole is there too."""
    d = load("corridor")
    d["targets"] = []
    d["distractors"] = {}
    d["robot"] = {"start_x": 1.0, "speed": 0.0, "yaw_amplitude_deg": 0.0}
    sc = Scenario.from_dict(d)
    ball = np.array([[3.3, 1.05, 1.75]])  # up and to the left, about 2 m ahead
    sim = TunnelSimulator(sc, ["corner"], ball)
    f = sim.frame(0)
    (n,) = f.visible
    pinhole = project(n.position_cam, sim.intrinsics, apply_distortion=False)[0]
    assert np.hypot(*(pinhole - [n.u, n.v])) > 3.0
    grey = f.color.astype(float).mean(axis=2)
    v0, u0 = int(round(n.v)), int(round(n.u))
    r = int(n.radius_px * 2)
    win = grey[v0 - r : v0 + r + 1, u0 - r : u0 + r + 1]
    wts = np.clip(win - np.percentile(win, 50), 0, None)
    vv, uu = np.mgrid[v0 - r : v0 + r + 1, u0 - r : u0 + r + 1]
    cu, cv_ = (wts * uu).sum() / wts.sum(), (wts * vv).sum() / wts.sum()
    assert np.hypot(cu - n.u, cv_ - n.v) < 0.5
    assert f.depth_mm[v0, u0] == 0 and f.depth_masks.saturated[v0, u0]  # the saturated centre, in place
    rho = np.hypot(uu - n.u, vv - n.v) / n.radius_px
    patch = f.depth_mm[v0 - r : v0 + r + 1, u0 - r : u0 + r + 1]
    rim = patch[(rho > 0.6) & (rho < 0.95) & (patch > 0)] / 1000.0
    assert rim.size > 10 and abs(np.median(rim) - (n.position_cam[2] - 0.02)) < 0.03  # the ball's front surface
