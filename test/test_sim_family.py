"""Scene and sensor families: every family parameter really changes what the simulator renders."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from minebl_ros.sim.family import (
    HELD_OUT_SEEDS,
    LAYOUT_SPACING_M,
    TUNING_SEEDS,
    FamilyError,
    SceneFamily,
    anchor_layout,
)
from minebl_ros.sim.noise import DepthNoiseModel, stereo_depth_mm
from minebl_ros.sim.render import SceneVariation
from minebl_ros.sim.scenario import NoiseSpec

FX = 424.0
FB = FX * 0.095
SMALL = SceneFamily(width=424, height=240)


def _plane(z: float, shape=(120, 160)) -> tuple[np.ndarray, np.ndarray]:
    zz = np.full(shape, z, np.float32)
    rx = np.tile(((np.arange(shape[1]) - shape[1] / 2) / FX).astype(np.float32), (shape[0], 1))
    return zz, rx


def _depth(z: float, spec: NoiseSpec, model: DepthNoiseModel | None, seed: int = 0) -> np.ndarray:
    zz, rx = _plane(z)
    mm, _ = stereo_depth_mm(zz, rx, FX, spec, np.random.default_rng(seed), model=model)
    return mm.astype(float) / 1000.0


QUIET = NoiseSpec(disparity_subpixel=0, depth_dropout=0.0, shadows=False, flying_pixel_prob=0.0)


def test_seeds_held_out_are_separate_and_enough():
    assert len(HELD_OUT_SEEDS) >= 20
    assert not set(HELD_OUT_SEEDS) & set(TUNING_SEEDS)
    assert HELD_OUT_SEEDS == tuple(range(9001, 9025))  # never changed


def test_condition_is_deterministic_and_seeds_differ():
    a, b, c = SceneFamily().condition(9001), SceneFamily().condition(9001), SceneFamily().condition(9002)
    assert a.info == b.info and np.array_equal(a.anchor_positions, b.anchor_positions)
    assert a.info != c.info
    with pytest.raises(FamilyError, match="seed"):
        SceneFamily().condition(-1)
    with pytest.raises(FamilyError, match="sigma_d_px"):
        SceneFamily(sigma_d_px=(0.2, 0.1))


def test_drawn_values_stay_in_their_ranges_and_cover_them():
    fam = SceneFamily()
    infos = [fam.condition(s).info for s in TUNING_SEEDS + HELD_OUT_SEEDS]
    for key, (lo, hi) in {
        "sigma_d_px": fam.sigma_d_px,
        "ball_radius_m": fam.ball_radius_m,
        "gap_m": fam.gap_m,
        "speed_mps": fam.speed_mps,
        "core_fraction": fam.core_fraction,
    }.items():
        vals = np.array([i[key] for i in infos])
        assert vals.min() >= lo and vals.max() <= hi, key
        assert vals.max() - vals.min() > 0.3 * (hi - lo), key  # the range is really used
    assert {i["rate_hz"] for i in infos} == {6.0, 15.0, 30.0}
    assert {i["noise_domain"] for i in infos} == {"disparity", "depth"}
    assert {i["kernel"] for i in infos} == {"white", "gaussian", "block"}
    assert {i["layout"] for i in infos} == {"dense", "sparse"}
    for key in ("lamps", "lamp_depth", "strips"):
        assert {i[key] for i in infos} == {True, False}, key
    assert max(abs(i["disparity_offset_px"]) for i in infos) <= 0.1
    assert any(i["wet_patches"] > 0 for i in infos) and any(i["wet_patches"] == 0 for i in infos)


def test_depth_domain_noise_is_constant_in_depth_disparity_domain_grows_as_z2():
    spec = replace(QUIET, sigma_d_px=0.1)
    dz = DepthNoiseModel("depth", 0.02, "white")
    s2, s6 = (np.std(_depth(z, spec, dz)) for z in (2.0, 6.0))
    assert s2 == pytest.approx(0.02, rel=0.1) and s6 == pytest.approx(0.02, rel=0.1)
    dd = DepthNoiseModel("disparity", 0.0, "white")
    d2, d6 = (np.std(_depth(z, spec, dd)) for z in (2.0, 6.0))
    assert d2 == pytest.approx(4.0 * 0.1 / FB, rel=0.1)
    assert d6 / d2 == pytest.approx(9.0, rel=0.15)


def _lag1(img: np.ndarray) -> float:
    a = img - img.mean()
    return float(np.mean(a[:, 1:] * a[:, :-1]) / np.mean(a * a))


@pytest.mark.parametrize(
    ("kernel", "px", "expect"),
    [("white", 0.0, 0.0), ("block", 4.0, 0.75), ("gaussian", 3.0, float(np.exp(-1.0 / 36.0)))],
)
def test_noise_kernel_sets_the_spatial_correlation(kernel, px, expect):
    spec = replace(QUIET, sigma_d_px=0.1)
    d = FB / _depth(3.0, spec, DepthNoiseModel("disparity", 0.0, kernel, px))
    assert _lag1(d) == pytest.approx(expect, abs=0.08)
    assert np.std(d) == pytest.approx(0.1, rel=0.2 if kernel == "white" else 0.35)


def test_no_model_is_the_old_noise_exactly():
    zz, rx = _plane(4.0)
    spec = NoiseSpec()
    a, _ = stereo_depth_mm(zz, rx, FX, spec, np.random.default_rng(3))
    b, _ = stereo_depth_mm(zz, rx, FX, spec, np.random.default_rng(3), model=None)
    assert np.array_equal(a, b)


def test_disparity_offset_shifts_every_disparity():
    base = FB / _depth(5.0, replace(QUIET, sigma_d_px=0.05), None)
    off = FB / _depth(5.0, replace(QUIET, sigma_d_px=0.05, disparity_offset_px=0.1), None)
    assert np.mean(off) - np.mean(base) == pytest.approx(0.1, abs=0.01)


def test_flying_pixel_probability_mixes_edges():
    z = np.full((60, 80), 6.0, np.float32)
    z[:, 40:] = 2.0
    _, rx = _plane(1.0, z.shape)
    counts = []
    for prob in (0.0, 1.0):
        _, diag = stereo_depth_mm(z, rx, FX, replace(QUIET, flying_pixel_prob=prob), np.random.default_rng(0))
        counts.append(int(diag.flying.sum()))
    assert counts[0] == 0 and counts[1] >= 2 * 60


def _nearest_ball(frame):
    return min((t for t in frame.visible if t.visible_fraction > 0.9), key=lambda t: t.position_cam[2])


def _ball_depth_pixels(frame, t) -> int:
    h, w = frame.depth_mm.shape
    yy, xx = np.mgrid[0:h, 0:w]
    disc = (xx - t.u) ** 2 + (yy - t.v) ** 2 <= (0.8 * t.radius_px) ** 2
    z = frame.depth_mm[disc].astype(float) / 1000.0
    return int(np.sum(np.abs(z - t.position_cam[2]) < 0.2))


def test_saturated_cores_remove_depth_out_to_their_range():
    cond = SceneFamily().condition(TUNING_SEEDS[0])
    cond = replace(cond, variation=replace(cond.variation, lamp_depth=True))
    none = replace(cond, variation=replace(cond.variation, core_fraction=0.0)).simulator().frame(5)
    core = replace(cond, variation=replace(cond.variation, core_fraction=0.7, core_max_range_m=20.0)).simulator()
    short = replace(cond, variation=replace(cond.variation, core_fraction=0.7, core_max_range_m=0.5)).simulator()
    t = _nearest_ball(none)
    n0, n1 = _ball_depth_pixels(none, t), _ball_depth_pixels(core.frame(5), t)
    n2 = _ball_depth_pixels(short.frame(5), t)
    assert n0 >= 5
    assert n1 < 0.6 * n0  # a 70 % core removes about half the disc's readings
    assert n2 == n0  # beyond the core range the ball keeps its depth


def test_lamps_with_and_without_depth():
    fam = replace(SMALL, lamp_prob=1.0)
    cond = fam.condition(TUNING_SEEDS[1])
    with_depth = replace(cond, variation=replace(cond.variation, lamp_depth=True)).simulator()
    without = replace(cond, variation=replace(cond.variation, lamp_depth=False)).simulator()
    for k in range(0, cond.scenario.num_frames, 5):
        fa = with_depth.frame(k)
        lamps = [d for d in fa.distractors if d.kind == "lamp" and d.pixels >= 4]
        if lamps:
            break
    assert lamps, "no lamp in view"
    fb = without.frame(k)
    d = lamps[0]
    r = (slice(int(d.v) - 1, int(d.v) + 2), slice(int(d.u) - 1, int(d.u) + 2))
    assert (fa.depth_mm[r] > 0).sum() >= 5
    assert (fb.depth_mm[r] > 0).sum() <= 1  # a reading at the lamp's rim can remain (mixed edge)


def test_ball_radius_and_gap_place_the_anchors_off_the_rock():
    rng = np.random.default_rng(0)
    for radius, gap in ((0.03, 0.02), (0.05, 0.15)):
        ids, pos = anchor_layout("dense", 40.0, 5.0, 3.5, radius, gap, rng)
        walls = np.abs(pos[:, 1]) > 1.5
        assert np.allclose(2.5 - np.abs(pos[walls, 1]), radius + gap)
        assert np.allclose(3.5 - pos[~walls, 2], radius + gap)
        assert len(ids) == len(pos)
    c = SceneFamily().condition(9003)
    assert c.scenario.ball_radius == pytest.approx(c.info["ball_radius_m"])


def test_layouts_dense_and_sparse():
    rng = np.random.default_rng(0)
    n_dense = len(anchor_layout("dense", 40.0, 5.0, 3.5, 0.04, 0.05, rng)[0])
    n_sparse = len(anchor_layout("sparse", 40.0, 5.0, 3.5, 0.04, 0.05, rng)[0])
    assert n_dense / n_sparse == pytest.approx(LAYOUT_SPACING_M["sparse"] / LAYOUT_SPACING_M["dense"], rel=0.2)


def test_frame_rate_speed_and_turns_drive_the_camera():
    fam = SceneFamily()
    for seed in TUNING_SEEDS[:6]:
        c = fam.condition(seed)
        sim = c.simulator()
        a, b = sim.base_pose(2.0), sim.base_pose(2.0 + 1.0 / c.scenario.rate_hz)
        step = np.linalg.norm(b.translation - a.translation)
        assert step == pytest.approx(c.info["speed_mps"] / c.info["rate_hz"], rel=0.05, abs=1e-6)
        assert c.scenario.num_frames == round(c.scenario.duration_s * c.info["rate_hz"])
        assert c.scenario.robot.yaw_amplitude_deg == pytest.approx(c.info["yaw_amplitude_deg"])


def test_scene_variation_is_validated():
    with pytest.raises(ValueError, match="core_fraction"):
        SceneVariation(core_fraction=1.5)
    with pytest.raises(ValueError, match="domain"):
        DepthNoiseModel(domain="tof")
