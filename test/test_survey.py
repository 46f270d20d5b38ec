"""core.survey on synthetic drives with known truth: new balls, a moving target, a lamp."""

from __future__ import annotations

import numpy as np
import pytest

from minebl_ros.core.anchors import AnchorMap
from minebl_ros.core.pose import estimate_camera_pose
from minebl_ros.core.survey import BallObservation, SurveyConfig, SurveyError, SurveyFrame, survey
from minebl_ros.core.transforms import Transform, yaw_to_rotation

# Optical frame (x right, y down, z forward) in a base looking along +x.
CAM_IN_BASE = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def _wall_points(rng: np.random.Generator, xs: np.ndarray) -> np.ndarray:
    side = np.where(np.arange(len(xs)) % 3 == 0, 0, np.where(np.arange(len(xs)) % 3 == 1, 1, -1))
    y = np.where(side == 0, rng.uniform(-1.0, 1.0, len(xs)), side * 2.45)
    z = np.where(side == 0, 2.95, rng.uniform(0.7, 2.0, len(xs)))
    return np.column_stack([xs, y, z])


def _cov(p: np.ndarray) -> np.ndarray:
    """Stereo-like covariance: lateral 1 mrad, along the ray 3 mm + 0.8 mm/m^2."""
    r = float(np.linalg.norm(p))
    d = p / r
    sl, sr = 0.001 * r, 0.003 + 0.0008 * r * r
    return sl * sl * (np.eye(3) - np.outer(d, d)) + sr * sr * np.outer(d, d)


class Scene:
    """Anchors (some hidden from the map), a walking target, a lamp, and drives past them."""

    def __init__(self, seed: int, length: float = 24.0) -> None:
        rng = np.random.default_rng(seed)
        xs = np.arange(1.0, length, 0.9) + rng.uniform(-0.2, 0.2, len(np.arange(1.0, length, 0.9)))
        self.balls = _wall_points(rng, xs)
        hidden = np.zeros(len(xs), bool)
        hidden[rng.choice(len(xs), len(xs) // 3, replace=False)] = True
        self.hidden = hidden
        ids = [f"A{i:02d}" for i in range(len(xs))]
        self.ids = ids
        known = [i for i in range(len(xs)) if not hidden[i]]
        self.map = AnchorMap.from_flat([ids[i] for i in known], self.balls[known].ravel().tolist(), radius=0.035)
        self.lamp = np.array([rng.uniform(8, 14), 0.0, 3.0])
        self.rng = rng

    def target(self, t: float) -> np.ndarray:
        return np.array([3.0 + 0.5 * t, 0.8, 1.4])

    def drive(self, x0: float, x1: float, y: float, drive: int = 0, rate: float = 10.0, speed: float = 0.8):
        rng = self.rng
        n = int((x1 - x0) / speed * rate)
        frames = []
        for k in range(n):
            t = k / rate
            yaw = 0.08 * np.sin(0.6 * t)
            R = yaw_to_rotation(yaw) @ CAM_IN_BASE
            cam = Transform(R, np.array([x0 + speed * t, y, 0.5]))
            inv = cam.inverse()
            obs, truth = [], []
            pts = np.vstack([self.balls, self.target(t)[None], self.lamp[None]])
            kinds = ["ball"] * len(self.balls) + ["target", "lamp"]
            for i, (P, kind) in enumerate(zip(pts, kinds, strict=True)):
                p = inv.apply(P[None])[0]
                if not (0.5 < p[2] < 10.0 and abs(p[0]) < p[2] and abs(p[1]) < 0.6 * p[2]):
                    continue
                C = _cov(p)
                m = rng.multivariate_normal(p, C)
                radius = 0.035 * np.exp(rng.normal(0, 0.05))
                if kind == "lamp":
                    d = p / np.linalg.norm(p)
                    m = m - d * (0.03 + 0.12 * abs(d[0]))  # the dome's surface, nearer as the view turns
                    radius = 0.07 * np.exp(rng.normal(0, 0.05))
                label = self.ids[i] if kind == "ball" and not self.hidden[i] else None
                obs.append(BallObservation(m, C, label, radius))
                truth.append(p)
            lab = [j for j, o in enumerate(obs) if o.label is not None]
            if len(lab) < 4:
                continue
            est = estimate_camera_pose(
                np.array([obs[j].position for j in lab]),
                np.array([self.map.position(obs[j].label) for j in lab]),
                np.array([obs[j].covariance for j in lab]),
            )
            frames.append(SurveyFrame(t, est.transform, est.covariance, tuple(obs), drive))
        return frames

    def truth_of(self, position: np.ndarray) -> tuple[int, float]:
        d = np.linalg.norm(self.balls - position, axis=1)
        i = int(np.argmin(d))
        return i, float(d[i])


def _errors(scene: Scene, result, min_baseline: float = 2.0):
    err, nees = [], []
    for b in result.balls:
        i, d = scene.truth_of(b.position)
        assert d < 0.2, f"{b.id} at {b.position} is no ball"
        assert scene.hidden[i], f"{b.id} duplicates map anchor {scene.ids[i]}"
        if b.baseline_m >= min_baseline:
            e = b.position - scene.balls[i]
            err.append(float(np.linalg.norm(e)))
            nees.append(e * e / np.diag(b.covariance))
    return np.array(err), np.array(nees).reshape(-1, 3)


@pytest.mark.parametrize("seeds", [(101, 102, 103, 104, 105, 106)])
def test_survey_accuracy_and_calibrated_sigmas(seeds):
    """Held-out seeds (development used 1 to 3): median <= 1.5 cm, p95 <= 4 cm, NEES per axis in [0.5, 2]."""
    err, nees = [], []
    for seed in seeds:
        scene = Scene(seed)
        frames = scene.drive(0.0, 22.0, 0.3)
        res = survey(frames, scene.map)
        e, n = _errors(scene, res)
        err += e.tolist()
        nees.append(n)
        # Every hidden ball the drive saw (those within the view's reach: 4.5 m ahead of the start) is found.
        found = {scene.truth_of(b.position)[0] for b in res.balls}
        seen = [i for i in np.flatnonzero(scene.hidden) if scene.balls[i, 0] > 4.5]
        assert set(seen) <= found
        assert res.moving, "the walking target was not excluded by its motion"
        assert any(np.linalg.norm(d.position - scene.lamp) < 0.3 for d in res.distractors), "the lamp is not mapped"
        assert not any(np.linalg.norm(b.position - scene.lamp) < 0.3 for b in res.balls)
        assert all(b.id == f"S{i + 1:03d}" for i, b in enumerate(res.balls))
    err = np.array(err)
    nees = np.vstack(nees).mean(axis=0)
    assert np.median(err) <= 0.015
    assert np.percentile(err, 95) <= 0.04
    assert np.all((nees >= 0.5) & (nees <= 2.0)), nees


def test_two_drives_merge_and_shrink_sigma():
    scene = Scene(7)
    one = survey(scene.drive(0.0, 22.0, 0.3), scene.map)
    both = survey(scene.drive(0.0, 22.0, 0.3) + scene.drive(0.0, 22.0, -0.6, drive=1), scene.map)
    # The same balls (not twice as many), each better determined with two drives.
    assert len(both.balls) <= len(one.balls) + 2
    pairs = [(a, min(both.balls, key=lambda b: np.linalg.norm(b.position - a.position))) for a in one.balls]
    same = [(a, b) for a, b in pairs if np.linalg.norm(a.position - b.position) < 0.05]
    assert len(same) >= 0.8 * len(one.balls)
    assert np.median([b.sigma / a.sigma for a, b in same]) < 0.9
    ext = both.extended_map(scene.map)
    assert ext.ids[: len(scene.map.ids)] == scene.map.ids
    assert np.array_equal(ext.positions[: len(scene.map.ids)], scene.map.positions)


def test_anchor_with_survey_sigma_is_free():
    scene = Scene(8)
    frames = scene.drive(0.0, 22.0, 0.3)
    sig = {scene.map.ids[0]: 0.01, scene.map.ids[3]: 0.01}
    res = survey(frames, scene.map, anchor_sigmas=sig)
    err, _ = _errors(scene, res)
    assert np.median(err) <= 0.015
    with pytest.raises(SurveyError, match="not in the anchor map"):
        survey(frames, scene.map, anchor_sigmas={"nope": 0.01})


def test_well_determined_flag_follows_max_sigma():
    scene = Scene(9)
    frames = scene.drive(0.0, 22.0, 0.3)
    res = survey(frames, scene.map, SurveyConfig(max_sigma=0.004))
    assert all(b.well_determined == (b.sigma < 0.004) for b in res.balls)
    assert any(not b.well_determined for b in res.balls)


def test_bad_input_is_named():
    scene = Scene(10)
    frames = scene.drive(0.0, 6.0, 0.3)
    f = frames[0]
    bad = BallObservation(np.array([0.0, 0.0, np.nan]), np.eye(3), None)
    with pytest.raises(SurveyError, match="frame 0, ball 0"):
        survey([SurveyFrame(f.stamp, f.camera_in_map, f.camera_covariance, (bad,))], scene.map)
    with pytest.raises(SurveyError, match="no frames"):
        survey([], scene.map)
    with pytest.raises(SurveyError, match="6x6"):
        survey([SurveyFrame(0.0, f.camera_in_map, np.eye(3), ())], scene.map)
    with pytest.raises(SurveyError, match="max_sigma"):
        SurveyConfig(max_sigma=0.0)
