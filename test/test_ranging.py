"""Ball-centre estimation on synthetic depth of a sphere, and range variance propagation."""

from __future__ import annotations

import numpy as np
import pytest

from minebl_ros.core.camera_model import CameraIntrinsics, project
from minebl_ros.core.ranging import RangingError, RangingParams, measure_node, measure_nodes, point_range

INTR = CameraIntrinsics.d455(848, 480)
R = 0.035


def sphere_depth(centre: np.ndarray, wall_z: float, rng: np.random.Generator | None, params: RangingParams, hole=0.4):
    """Depth image of a sphere in front of a wall, with stereo noise and a saturated centre hole."""
    us = (np.arange(INTR.width) - INTR.cx) / INTR.fx
    vs = (np.arange(INTR.height) - INTR.cy) / INTR.fy
    dx, dy = np.meshgrid(us, vs)
    d = np.stack([dx, dy, np.ones_like(dx)], axis=-1)
    dn = d / np.linalg.norm(d, axis=-1, keepdims=True)
    b = dn @ centre
    disc = b * b - (centre @ centre - R * R)
    hit = disc > 0
    t = b - np.sqrt(np.where(hit, disc, 0))
    z = np.where(hit, t * dn[..., 2], wall_z)
    if rng is not None:
        sigma = z**2 * params.disparity_sigma_px / (INTR.fx * params.baseline)
        z = z + rng.normal(size=z.shape) * sigma
    uv = project(centre[None], INTR)[0]
    r_px = INTR.fx * R / centre[2]
    vv, uu = np.mgrid[0 : INTR.height, 0 : INTR.width]
    z[np.hypot(uu - uv[0], vv - uv[1]) < hole * r_px] = np.nan
    return z.astype(np.float32), uv, r_px


@pytest.mark.parametrize("dist", [1.0, 3.0, 6.0])
def test_noiseless_sphere_centre_recovered(dist: float) -> None:
    params = RangingParams(ball_radius=R)
    centre = np.array([0.3, -0.2, dist])
    depth, uv, r_px = sphere_depth(centre, dist + 2.0, None, params)
    m = measure_node(uv[0], uv[1], r_px, depth, INTR, params)
    assert m is not None
    # The surface is R in front of the centre; the estimate must remove that bias.
    assert np.linalg.norm(m.position - centre) < 0.15 * R


def test_background_pixels_rejected_when_window_too_large() -> None:
    params = RangingParams(ball_radius=R)
    centre = np.array([0.0, 0.0, 2.0])
    depth, uv, r_px = sphere_depth(centre, 2.5, None, params, hole=0.0)
    m = measure_node(uv[0], uv[1], 1.5 * r_px, depth, INTR, params)
    assert m is not None and abs(m.position[2] - centre[2]) < 0.2 * R


def test_covariance_is_calibrated_under_stereo_noise() -> None:
    params = RangingParams(ball_radius=R)
    rng = np.random.default_rng(7)
    nees = []
    for _ in range(80):
        centre = np.array([rng.uniform(-1, 1), rng.uniform(-0.5, 0.5), rng.uniform(1.5, 6.0)])
        depth, uv, r_px = sphere_depth(centre, centre[2] + 3.0, rng, params)
        uv_noisy = uv + rng.normal(scale=params.centre_sigma_px, size=2)
        m = measure_node(uv_noisy[0], uv_noisy[1], r_px, depth, INTR, params)
        assert m is not None
        e = m.position - centre
        nees.append(e @ np.linalg.solve(m.covariance, e) / 3.0)
    # Independent pixel noise here, so the correlated-noise model is conservative: NEES <= ~1.
    assert 0.05 < np.mean(nees) < 2.0


def test_too_few_pixels_gives_none() -> None:
    depth = np.full((INTR.height, INTR.width), np.nan, dtype=np.float32)
    assert measure_node(100.0, 100.0, 3.0, depth, INTR) is None


def test_bad_detections_raise_named_errors() -> None:
    depth = np.ones((INTR.height, INTR.width), dtype=np.float32)
    with pytest.raises(RangingError, match="outside"):
        measure_node(5000.0, 10.0, 3.0, depth, INTR)
    with pytest.raises(RangingError, match="positive radius"):
        measure_node(10.0, 10.0, 0.0, depth, INTR)
    with pytest.raises(RangingError, match="camera_info says"):
        measure_nodes([(1.0, 1.0, 2.0)], np.ones((10, 10)), INTR)


def test_point_range_variance_matches_monte_carlo() -> None:
    rng = np.random.default_rng(3)
    p, q = np.array([1.0, 0.5, 4.0]), np.array([-0.5, 0.2, 3.0])
    cp, cq = np.diag([1e-4, 2e-4, 4e-3]), np.diag([3e-4, 1e-4, 2e-3])
    r = point_range(p, cp, q, cq)
    assert r.range == pytest.approx(np.linalg.norm(p - q))
    samples = np.linalg.norm(rng.multivariate_normal(p, cp, 20000) - rng.multivariate_normal(q, cq, 20000), axis=1)
    assert r.variance == pytest.approx(np.var(samples), rel=0.1)
    cam = point_range(p, cp)
    assert cam.range == pytest.approx(np.linalg.norm(p))


def test_centre_correction_removes_the_surface_bias() -> None:
    """The front surface is about 2/3 r nearer than the centre; the estimate of the centre is not."""
    from minebl_tools.benchmarks.ranging import raw_median_point

    params = RangingParams(ball_radius=R)
    surface, centre = [], []
    for dist in (1.0, 2.0, 3.0):
        c = np.array([0.2, 0.1, dist])
        depth, uv, r_px = sphere_depth(c, dist + 1.0, None, params, hole=0.0)
        true = float(np.linalg.norm(c))
        surface.append(np.linalg.norm(raw_median_point((uv[0], uv[1], r_px), depth, INTR).position) - true)
        centre.append(np.linalg.norm(measure_node(uv[0], uv[1], r_px, depth, INTR, params).position) - true)
    assert np.mean(surface) < -0.5 * R  # the paper's reading: biased by most of the radius
    assert np.max(np.abs(centre)) < 0.05 * R


def test_ranger_restarts_temporal_state_when_time_goes_back() -> None:
    from minebl_ros.core.ranging import NodeRanger

    params = RangingParams(ball_radius=R, denoise_mode="per_node")
    depth, uv, r_px = sphere_depth(np.array([0.1, 0.0, 3.0]), 4.0, np.random.default_rng(5), params)
    ranger = NodeRanger(params)
    det = [(uv[0], uv[1], r_px)]
    ranger.measure(det, depth, INTR, 10.0)
    ranger.measure(det, depth, INTR, 10.033)
    assert ranger._nodes._tracks  # state kept
    ranger.measure(det, depth, INTR, 5.0)  # a bag looping
    assert all(t.seen == 1 for t in ranger._nodes._tracks.values())
    with pytest.raises(RangingError, match="outside"):
        ranger.measure([(900.0, 10.0, 3.0)], depth, INTR, 5.1)


def test_variances_are_calibrated_on_simulated_scenes() -> None:
    """Normalised squared errors of ranges (camera and target to anchor) and points average 0.5 to 2."""
    from minebl_tools.benchmarks import ranging as bench

    methods = [bench.Method("default", bench._ranger_method(RangingParams()))]
    rows = bench.summarise(bench.evaluate(methods, bench.sequences(("default", "tunnel"), segments=3, length=12)))
    row = rows["default"]
    assert row["cam_n_2-5m"] + row["cam_n_5-8m"] + row["cam_n_8-10m"] > 50
    for key in ("cam_nees", "tgt_nees", "point_nees_per_dof"):
        assert 0.5 <= row[key] <= 2.0, (key, row[key])


def test_ball_near_max_depth_is_not_biased_near_by_the_cut(monkeypatch: pytest.MonkeyPatch) -> None:
    """A ball 9.9 m away (max_depth 10 m): its pixels that read beyond 10 m are kept, so the
    centre is not pulled near; a hard cut at 10 m is (the same draws, checked against it)."""
    params = RangingParams(ball_radius=R)

    def mean_error(seed: int) -> float:
        rng = np.random.default_rng(seed)
        errs = []
        for _ in range(40):
            centre = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.3, 0.3), 9.9])
            depth, uv, r_px = sphere_depth(centre, 30.0, rng, params, hole=0.0)
            depth[depth > 12.0] = np.nan  # the wall is out of range
            m = measure_node(uv[0], uv[1], r_px, depth, INTR, params)
            if m is not None:
                errs.append(np.linalg.norm(m.position) - np.linalg.norm(centre))
        return float(np.mean(errs))

    kept = mean_error(3)
    monkeypatch.setattr("minebl_ros.core.ranging.TRUNCATION_SIGMAS", 0.0)
    cut = mean_error(3)
    assert abs(kept) < 0.02 and cut < kept - 0.02, (kept, cut)


def test_a_moving_nodes_velocity_keeps_its_temporal_average_from_lagging() -> None:
    """A ball walking towards a still camera at 1 m/s: told its velocity (as the ranging node tells
    it from the target's track), the per-node average follows it; without, it lags behind."""
    from minebl_ros.core.ranging import NodeRanger

    params = RangingParams(ball_radius=R, estimate_offset=False, denoise_mode="per_node")

    def last_error(tell: bool) -> float:
        rng = np.random.default_rng(5)
        ranger = NodeRanger(params)
        velocity = np.array([0.0, 0.0, -1.0])
        for k in range(10):
            centre = np.array([0.2, -0.1, 4.5]) + velocity * k / 30.0  # radius 3.3 to 3.5 px: one window size
            depth, uv, r_px = sphere_depth(centre, 9.0, rng, params, hole=0.3)
            (m,) = ranger.measure([(uv[0], uv[1], r_px)], depth, INTR, stamp=k / 30.0)
            if tell:
                ranger.set_velocities([(m, velocity)])
        return float(np.linalg.norm(m.position) - np.linalg.norm(centre))

    lagging, following = last_error(False), last_error(True)
    assert lagging > 0.03 and abs(following) < 0.015, (lagging, following)


def _half_hidden(dist: float, hidden_rows_from: float):
    """A ball at dist in front of a wall 2 m behind it, hidden below image row v_c + hidden_rows_from
    by a surface 2 m nearer; the detection is the centroid of the visible part of its disc."""
    params = RangingParams(ball_radius=R)
    centre = np.array([0.2, -0.1, dist])
    depth, uv, r_px = sphere_depth(centre, dist + 2.0, None, params, hole=0.0)
    vv, uu = np.mgrid[0 : INTR.height, 0 : INTR.width]
    hidden = vv + 0.5 > uv[1] + hidden_rows_from
    disc = np.hypot(uu - uv[0], vv - uv[1]) < r_px
    visible = disc & ~hidden
    depth[hidden] = dist - 2.0
    u_det, v_det = float(uu[visible].mean()), float(vv[visible].mean())
    return params, centre, depth, uv, r_px, (u_det, v_det, float(np.sqrt(visible.sum() / np.pi)))


def test_occluder_found_below_a_half_hidden_ball() -> None:
    from minebl_ros.core.ranging import occluder_direction

    params, centre, depth, uv, r_px, (u, v, rd) = _half_hidden(4.0, 0.0)
    assert v < uv[1] - 0.2 * r_px  # the visible half's centroid sits above the centre
    found = occluder_direction(u, v, rd, depth, float(np.linalg.norm(centre)), 1.0, INTR.fx, params)
    assert found is not None
    ou, ov, radius = found
    assert ov > 0.9 and abs(ou) < 0.3
    assert radius == pytest.approx(max(rd, INTR.fx * R / np.linalg.norm(centre)))


def test_no_occluder_for_a_free_ball_or_the_wall_behind_it() -> None:
    from minebl_ros.core.ranging import occluder_direction

    params = RangingParams(ball_radius=R)
    centre = np.array([0.2, -0.1, 5.0])
    depth, uv, r_px = sphere_depth(centre, 5.0 + R, None, params, hole=0.0)  # mounted on the wall
    assert occluder_direction(uv[0], uv[1], r_px, depth, 5.0, 1.0, INTR.fx, params) is None
    # a nearer surface that starts well clear of the disc does not count
    far_off = depth.copy()
    far_off[int(uv[1] + 3 * r_px + 2) :] = 3.0
    assert occluder_direction(uv[0], uv[1], r_px, far_off, 5.0, 1.0, INTR.fx, params) is None


@pytest.mark.parametrize("dist", [3.0, 6.0, 9.0])
def test_half_hidden_ball_centre_is_within_its_covariance(dist: float) -> None:
    """The centroid of a half-hidden ball is off its centre by about half its image radius; the
    covariance grows along the occluder's direction so the error stays inside the 3-sigma gate,
    and only along it (a free ball's covariance is as before)."""
    params, centre, depth, uv, r_px, (u, v, rd) = _half_hidden(dist, 0.0)
    m = measure_node(u, v, rd, depth, INTR, params)
    assert m is not None
    e = m.position - centre
    assert np.linalg.norm(e) > 0.1 * R  # the centroid's shift is real
    assert e @ np.linalg.solve(m.covariance, e) < 9.0
    free_depth, uv_f, r_f = sphere_depth(centre, dist + 2.0, None, params, hole=0.0)
    free = measure_node(uv_f[0], uv_f[1], r_f, free_depth, INTR, params)
    w_occ, w_free = np.linalg.eigvalsh(m.covariance), np.linalg.eigvalsh(free.covariance)
    assert w_occ[-1] > 4.0 * w_free[-1] or w_occ[1] > 4.0 * w_free[1]  # one direction grew
    assert w_occ[0] == pytest.approx(w_free[0], rel=0.3)  # the other lateral one did not


def test_windows_measured_together_match_each_alone() -> None:
    """measure_windows over a frame's balls at once gives each ball what it gives alone, and None
    where alone it gives None (cut by the border, no depth), in order."""
    from minebl_ros.core.denoise import depth_to_disparity
    from minebl_ros.core.ranging import BallWindow, ball_window, measure_window, measure_windows

    params = RangingParams(ball_radius=R)
    rng = np.random.default_rng(3)
    centres = [
        np.array([x, y, z]) for x, y, z in ((-0.8, -0.2, 2.0), (0.3, 0.1, 4.5), (1.2, 0.4, 8.0), (-0.2, 0.3, 6.0))
    ]
    depth = np.full((INTR.height, INTR.width), np.inf, np.float32)
    dets = []
    for c in centres:
        d, uv, r_px = sphere_depth(c, 10.5, rng, params)
        on_ball = np.hypot(*np.meshgrid(np.arange(INTR.width) - uv[0], np.arange(INTR.height) - uv[1])) < 1.6 * r_px
        depth = np.where(on_ball, d, np.fmin(depth, d))
        dets.append((float(uv[0]), float(uv[1]), float(r_px)))
    depth[np.isinf(depth)] = 10.5
    u, v, r = dets[3]
    depth[int(v) + 1 :, int(u - 3 * r) : int(u + 3 * r)] = 1.5  # the fourth ball half hidden
    dets += [(1.0, 100.0, 4.0), (400.0, 40.0, 3.0)]  # cut by the border; on a patch with no reading
    depth[35:46, 395:406] = np.nan
    fb = INTR.fx * params.baseline
    wins = []
    for u, v, r in dets:
        rows, cols = ball_window(u, v, r, depth.shape)
        wins.append(BallWindow(u, v, r, depth_to_disparity(depth[rows, cols], fb), cols.start, rows.start))
    kw = {"offset_px": 0.02, "offset_var": 1e-4, "depth_m": depth}
    together = measure_windows(wins, INTR, params, **kw)
    alone = [measure_window(*w[:6], INTR, params, **kw) for w in wins]
    assert [m is None for m in together] == [False, False, False, False, True, True]
    for a, b in zip(alone, together, strict=True):
        if a is None:
            assert b is None
            continue
        assert a.num_pixels == b.num_pixels
        np.testing.assert_allclose(b.position, a.position, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(b.covariance, a.covariance, rtol=1e-9, atol=1e-15)
    # the occluder model grew the half-hidden ball's covariance and no other's
    blind = [measure_window(*w[:6], INTR, params, offset_px=0.02, offset_var=1e-4) for w in wins[:4]]
    grown = [np.linalg.eigvalsh(t.covariance - b.covariance)[-1] for t, b in zip(together[:4], blind, strict=True)]
    assert grown[3] > 1e-6 and max(abs(g) for g in grown[:3]) < 1e-15


def _sphere_patch(centre: np.ndarray, wall_z: float, rng: np.random.Generator, params: RangingParams, hole=0.3):
    """:func:`sphere_depth` computed only in a 41 x 41 box round the ball (the rest is the wall)."""
    uv = project(centre[None], INTR)[0]
    u0, v0 = int(uv[0]) - 20, int(uv[1]) - 20
    us = (np.arange(u0, u0 + 41) - INTR.cx) / INTR.fx
    vs = (np.arange(v0, v0 + 41) - INTR.cy) / INTR.fy
    dx, dy = np.meshgrid(us, vs)
    d = np.stack([dx, dy, np.ones_like(dx)], axis=-1)
    dn = d / np.linalg.norm(d, axis=-1, keepdims=True)
    b = dn @ centre
    disc = b * b - (centre @ centre - R * R)
    hit = disc > 0
    z = np.where(hit, (b - np.sqrt(np.where(hit, disc, 0))) * dn[..., 2], wall_z)
    z = z + rng.normal(size=z.shape) * z**2 * params.disparity_sigma_px / (INTR.fx * params.baseline)
    r_px = INTR.fx * R / centre[2]
    vv, uu = np.mgrid[v0 : v0 + 41, u0 : u0 + 41]
    z[np.hypot(uu - uv[0], vv - uv[1]) < hole * r_px] = np.nan
    depth = np.full((INTR.height, INTR.width), wall_z, np.float32)
    depth[v0 : v0 + 41, u0 : u0 + 41] = z
    return depth, uv, r_px


def _moving_run(mode: str, motion: bool, seed: int = 2, frames: int = 10):
    """A camera driving 5 cm per frame towards a ball (noisy stereo): ranging errors per frame."""
    from minebl_ros.core.ranging import NodeRanger
    from minebl_ros.core.transforms import Transform

    params = RangingParams(ball_radius=R, estimate_offset=False, denoise_mode=mode)
    rng = np.random.default_rng(seed)
    ranger = NodeRanger(params)
    step = Transform(np.eye(3), np.array([0.0, 0.0, -0.05]))  # points move 5 cm nearer each frame
    errs, sig = [], []
    for k in range(frames):
        centre = np.array([0.2, -0.1, 5.0 - 0.05 * k])
        depth, uv, r_px = _sphere_patch(centre, 5.1 - 0.05 * k, rng, params)
        (m,) = ranger.measure([(uv[0], uv[1], r_px)], depth, INTR, k / 30.0, step if motion and k else None)
        rng_ = point_range(m.position, m.covariance)
        errs.append(rng_.range - np.linalg.norm(centre))
        sig.append(np.sqrt(rng_.variance))
    return np.array(errs), np.array(sig)


def test_guarded_without_a_pose_is_raw_exactly() -> None:
    raw, _ = _moving_run("raw", False)
    guarded, _ = _moving_run("guarded", False)
    assert np.array_equal(raw, guarded)


def test_guarded_averages_aligned_frames_without_lag() -> None:
    """With the camera's motion the guarded mode averages the node over frames: no lag (the paper's
    per-node chain without it lags a camera driving at the ball), less error than raw, a smaller
    reported sigma that still covers the error."""
    e_raw, s_raw, e_g, s_g, e_pn = [], [], [], [], []
    for seed in range(4):
        a, sa = _moving_run("raw", False, seed)
        b, sb = _moving_run("guarded", True, seed)
        c, _ = _moving_run("per_node", False, seed)
        e_raw.append(a[-4:])
        s_raw.append(sa[-4:])
        e_g.append(b[-4:])
        s_g.append(sb[-4:])
        e_pn.append(c[-4:])
    e_raw, e_g, e_pn = np.concatenate(e_raw), np.concatenate(e_g), np.concatenate(e_pn)
    assert np.sqrt(np.mean(e_g**2)) < 0.8 * np.sqrt(np.mean(e_raw**2))
    assert np.mean(np.concatenate(s_g)) < np.mean(np.concatenate(s_raw))
    assert abs(np.mean(e_g)) < 0.3 * np.mean(np.concatenate(s_g))
    assert np.mean(e_pn) > abs(np.mean(e_g)) + 0.01  # the unaligned average lags (reads too far)


def test_guarded_restarts_a_node_that_leaves_its_prediction() -> None:
    """The innovation gate: a ball that jumped 30 cm (the prediction says it stayed) is taken as
    measured, not averaged with where it was."""
    from minebl_ros.core.ranging import NodeRanger
    from minebl_ros.core.transforms import Transform

    params = RangingParams(ball_radius=R, estimate_offset=False, denoise_mode="guarded")
    ranger = NodeRanger(params)
    rng = np.random.default_rng(0)
    still = Transform(np.eye(3), np.zeros(3))
    for k, dist in enumerate((4.0, 4.0, 4.0, 3.7)):
        depth, uv, r_px = _sphere_patch(np.array([0.1, 0.0, dist]), 6.0, rng, params)
        (m,) = ranger.measure([(uv[0], uv[1], r_px)], depth, INTR, k / 30.0, still if k else None)
    ref = RangingParams(ball_radius=R, estimate_offset=False, denoise_mode="raw")
    (m_raw,) = NodeRanger(ref).measure([(uv[0], uv[1], r_px)], depth, INTR, 0.0)
    assert np.allclose(m.position, m_raw.position)


def test_the_detectors_centre_model_sets_the_lateral_covariance() -> None:
    from minebl_ros.core.detection import CENTRE_ERROR_MODELS
    from minebl_ros.core.ranging import NodeRanger

    params = RangingParams(ball_radius=R, estimate_offset=False, denoise_mode="raw")
    depth, uv, r_px = _sphere_patch(np.array([0.1, 0.0, 3.0]), 5.0, np.random.default_rng(1), params)
    det = [(uv[0], uv[1], r_px)]
    (base,) = NodeRanger(params).measure(det, depth, INTR, 0.0)
    (classical,) = NodeRanger(params).measure(det, depth, INTR, 0.0, centre_model=CENTRE_ERROR_MODELS["classical"])
    (onnx,) = NodeRanger(params).measure(det, depth, INTR, 0.0, centre_model=CENTRE_ERROR_MODELS["onnx"])
    assert np.allclose(base.covariance, classical.covariance)  # the params' defaults are the classical model
    lateral = np.linalg.eigvalsh(onnx.covariance)[:2].mean() / np.linalg.eigvalsh(base.covariance)[:2].mean()
    want = CENTRE_ERROR_MODELS["onnx"].variance_px(r_px) / params.centre_variance_px(r_px)
    assert lateral == pytest.approx(want, rel=0.05)


def test_heldout_checks_flag_a_method_worse_than_raw_or_biased() -> None:
    from minebl_tools.benchmarks import ranging_heldout as rh

    rng = np.random.default_rng(0)
    true = rng.uniform(2.0, 10.0, 4000)
    sig = 0.003 * true**2
    noise = rng.normal(size=true.size) * sig
    raw = [(t, e, s * s, 1.0) for t, e, s in zip(true, noise, sig, strict=True)]
    good = [(t, 0.9 * e, s * s, 1.0) for t, e, s in zip(true, noise, sig, strict=True)]
    biased = [(t, e + 0.5 * s, s * s, 1.0) for t, e, s in zip(true, noise, sig, strict=True)]
    rows = {"1": {"raw": rh.bin_stats(raw), "guarded": rh.bin_stats(good), "guarded + pose": rh.bin_stats(biased)}}
    c = rh.checks(rows, rows["1"])
    assert all(c["guarded"]["bias_within_0.3_sigma"].values()) and not c["guarded"]["rmse_over_1.1x_raw"]
    assert not c["guarded + pose"]["bias_within_0.3_sigma"]["8-10m"]
    assert c["guarded + pose"]["rmse_over_1.1x_raw"]  # 1.12x raw
