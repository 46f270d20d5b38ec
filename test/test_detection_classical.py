"""Tests of the classical ball detector on synthetic discs and on simulated tunnel frames."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from minebl_ros.core.detection import ClassicalParams, Detection, DetectionError, classical, detect_nodes
from minebl_ros.sim import Scenario, TunnelSimulator

DEFAULT_YAML = Path(__file__).resolve().parents[1] / "params" / "scenarios" / "default.yaml"


def wall_anchors(n: int = 20) -> tuple[list[int], np.ndarray]:
    """n anchors on the walls (y = +-2.45) and roof (z = 2.95) of a 40 x 5 x 3 tunnel, x from 1 to 39 m."""
    pos = []
    for i, x in enumerate(np.linspace(1.0, 39.0, n)):
        pos.append([x, 2.45, 2.0] if i % 3 == 0 else [x, 0.3, 2.95] if i % 3 == 1 else [x, -2.45, 1.8])
    return list(range(1, n + 1)), np.array(pos)


def background(h: int = 240, w: int = 320, seed: int = 0) -> np.ndarray:
    """Mid-grey textured, noisy float background."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w]
    return 70.0 + 15.0 * np.sin(xx / 17.0) * np.cos(yy / 11.0) + rng.normal(0.0, 3.0, (h, w))


def paint_disc(img: np.ndarray, u: float, v: float, r: float, level: float = 245.0, ss: int = 8) -> None:
    """Add an anti-aliased disc (coverage by ss x ss supersampling) in place."""
    h, w = img.shape
    u0, u1 = max(int(u - r) - 2, 0), min(int(u + r) + 3, w)
    v0, v1 = max(int(v - r) - 2, 0), min(int(v + r) + 3, h)
    offs = (np.arange(ss) + 0.5) / ss - 0.5
    yy, xx = np.mgrid[v0:v1, u0:u1]
    sx = xx[..., None, None] + offs[None, None, None, :]
    sy = yy[..., None, None] + offs[None, None, :, None]
    cov = ((sx - u) ** 2 + (sy - v) ** 2 <= r * r).mean(axis=(-1, -2))
    img[v0:v1, u0:u1] = img[v0:v1, u0:u1] * (1.0 - cov) + level * cov


def to_rgb(grey: np.ndarray) -> np.ndarray:
    g = np.clip(np.rint(grey), 0, 255).astype(np.uint8)
    return np.repeat(g[..., None], 3, axis=2)


@pytest.mark.parametrize("radius", [2.0, 3.3, 6.0, 12.5, 25.0, 40.0])
def test_single_disc_centre_and_radius(radius: float) -> None:
    h, w = (240, 320) if radius < 30 else (200, 200)
    img = background(h, w)
    u, v = w / 2 + 0.37, h / 2 - 0.21
    paint_disc(img, u, v, radius)
    dets = detect_nodes(to_rgb(img))
    assert len(dets) == 1
    d = dets[0]
    assert isinstance(d, Detection) and d.label == "node"
    assert np.hypot(d.u - u, d.v - v) < 0.25
    assert d.radius == pytest.approx(radius, rel=0.15)
    assert 0.3 < d.score <= 1.0


def test_many_discs_and_rejections() -> None:
    img = background(300, 400, seed=1)
    discs = [(40.3, 50.6, 2.2), (120.0, 60.5, 4.0), (300.7, 80.2, 9.0), (200.2, 220.9, 15.0)]
    for u, v, r in discs:
        paint_disc(img, u, v, r)
    img[150:154, 20:120] = 240.0  # bright bar: too elongated
    img[200:290, 300:395] = 240.0  # bright panel: too big
    img[30:42, 250:262] = 240.0  # bright square: fills its bounding box
    dets = detect_nodes(to_rgb(img))
    assert len(dets) == len(discs)
    for u, v, _ in discs:
        assert min(np.hypot(d.u - u, d.v - v) for d in dets) < 0.25
    assert all(not (20 <= d.u <= 120 and 148 <= d.v <= 156) for d in dets)
    assert all(not (300 <= d.u <= 395 and 200 <= d.v <= 290) for d in dets)


def test_ring_and_bright_surround_are_rejected() -> None:
    img = background(200, 200, seed=2)
    paint_disc(img, 60.0, 60.0, 14.0)
    paint_disc(img, 60.0, 60.0, 10.0, level=70.0)  # hollow ring: not a ball
    img[120:190, 110:190] = 200.0  # bright patch ...
    paint_disc(img, 150.0, 155.0, 5.0, level=230.0)  # ... with a faint highlight on it
    assert detect_nodes(to_rgb(img)) == []


def test_blank_and_saturated_images_give_nothing() -> None:
    assert detect_nodes(np.zeros((120, 160, 3), np.uint8)) == []
    assert detect_nodes(np.full((120, 160, 3), 255, np.uint8)) == []
    assert detect_nodes(to_rgb(background(120, 160))) == []


def test_grey_input_and_determinism() -> None:
    img = background()
    paint_disc(img, 100.4, 90.8, 5.0)
    rgb = to_rgb(img)
    a, b = detect_nodes(rgb), detect_nodes(rgb.copy())
    assert a == b and len(a) == 1
    assert detect_nodes(rgb[..., 0]) == a


def test_bad_images_and_params_are_named() -> None:
    with pytest.raises(DetectionError, match="float32"):
        detect_nodes(np.zeros((10, 10, 3), np.float32))
    with pytest.raises(DetectionError, match=r"\(10, 10, 4\)"):
        detect_nodes(np.zeros((10, 10, 4), np.uint8))
    with pytest.raises(DetectionError, match="list"):
        detect_nodes([[0, 0], [0, 0]])  # type: ignore[arg-type]
    with pytest.raises(DetectionError, match="threshold_fraction"):
        ClassicalParams(threshold_fraction=1.5)


def _match(dets: list[Detection], uv: np.ndarray, gate: np.ndarray) -> np.ndarray:
    """Index of the nearest detection within gate for each truth point (-1 if none)."""
    if not dets or len(uv) == 0:
        return np.full(len(uv), -1)
    du = np.array([[d.u, d.v] for d in dets])
    dist = np.linalg.norm(uv[:, None, :] - du[None, :, :], axis=-1)
    j = dist.argmin(axis=1)
    return np.where(dist[np.arange(len(uv)), j] <= gate, j, -1)


def test_detector_on_simulated_frames() -> None:
    with open(DEFAULT_YAML) as fh:
        sc = Scenario.from_dict(yaml.safe_load(fh))
    sim = TunnelSimulator(sc, *wall_anchors())
    intr = sim.intrinsics
    tp = fn = fp = n_det = 0
    errors = []
    for k in range(0, sim.num_frames, 40):
        f = sim.frame(k)
        dets = detect_nodes(f.color)
        n_det += len(dets)
        near = [n for n in f.visible if n.range_m <= 8.0]
        uv = np.array([[n.u, n.v] for n in near]).reshape(-1, 2)
        idx = _match(dets, uv, np.array([max(3.0, n.radius_px) for n in near]))
        tp += int(np.sum(idx >= 0))
        fn += int(np.sum(idx < 0))
        errors += [np.hypot(dets[j].u - n.u, dets[j].v - n.v) for j, n in zip(idx, near, strict=True) if j >= 0]
        # Precision: a detection is right if it lies on any ball in front of the camera (any range).
        world = np.vstack([sim.anchor_positions, *(t.position[None] for t in f.targets)])
        pc = f.camera_in_map.inverse().apply(world)
        pc = pc[pc[:, 2] > 0.1]
        proj = np.c_[intr.fx * pc[:, 0] / pc[:, 2] + intr.cx, intr.fy * pc[:, 1] / pc[:, 2] + intr.cy]
        gate = np.maximum(3.0, 1.5 * intr.fx * sc.ball_radius / pc[:, 2])  # balls cut by the border too
        for d in dets:
            if not np.any(np.hypot(proj[:, 0] - d.u, proj[:, 1] - d.v) <= gate):
                fp += 1
    recall = tp / (tp + fn)
    precision = (n_det - fp) / n_det
    assert tp + fn >= 50
    assert recall >= 0.9, recall
    assert precision >= 0.9, precision
    assert np.median(errors) < 1.0


def test_component_stats_match_opencv() -> None:
    """The sparse-mask stats are OpenCV's: same labels, boxes and areas (blobs touching the border too)."""
    rng = np.random.default_rng(4)
    for _ in range(30):
        mask = (rng.random((60, 90)) < rng.uniform(0.001, 0.3)).astype(np.uint8)
        mask[0, :3] = 1
        mask[-1, -2:] = 1
        n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        n2, labels2, stats2 = classical._components(mask)
        assert n2 == n
        np.testing.assert_array_equal(labels2, labels)
        np.testing.assert_array_equal(stats2[1:], stats[1:, :5])
    n, _, stats = classical._components(np.zeros((5, 5), np.uint8))
    assert n == 1 and stats.shape == (1, 5)


def test_histogram_percentiles_are_numpys() -> None:
    """The threshold's percentiles from the histogram are np.percentile's floats, edge ranks included."""
    rng = np.random.default_rng(3)
    for _ in range(2000):
        n = int(rng.integers(1, 300))
        x = rng.integers(0, int(rng.integers(1, 257)), n).astype(np.uint8)
        qs = (50.0, float(rng.choice([0.0, 12.345, 90.0, 99.9, 100.0])))
        assert classical._percentiles_u8(x, qs) == [float(v) for v in np.percentile(x, qs)]
    grey = rng.integers(0, 256, (480, 848)).astype(np.uint8)
    sub = grey[::4, ::4]
    assert classical._percentiles_u8(sub, (50.0, 90.0)) == [float(v) for v in np.percentile(sub, [50.0, 90.0])]


def test_centre_error_models_and_their_fit() -> None:
    from minebl_ros.core.detection import CENTRE_ERROR_MODELS, CentreErrorModel
    from minebl_tools.benchmarks.centre_error import fit_model

    m = CentreErrorModel(0.2, 0.1, 4.0)
    assert m.variance_px(3.0) == pytest.approx(0.04) and m.variance_px(8.0) == pytest.approx(0.04 + 0.16)
    assert set(CENTRE_ERROR_MODELS) == {"classical", "onnx"}
    rng = np.random.default_rng(0)
    r = rng.uniform(1.0, 14.0, 20000)
    sd = np.sqrt([m.variance_px(x) for x in r])
    errors = np.stack([r, np.full_like(r, 5.0), rng.normal(size=r.size) * sd, rng.normal(size=r.size) * sd], axis=1)
    fit = fit_model(errors)
    assert fit.sigma_px == pytest.approx(0.2, rel=0.1)
    assert fit.variance_px(12.0) == pytest.approx(m.variance_px(12.0), rel=0.1)
