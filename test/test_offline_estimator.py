"""The offline pipeline with the estimator (OfflineConfig.estimator): one prediction for identification,
frames with fewer anchors than a fix needs still posed, the estimator's pose published.

Fed with measured balls directly (OfflinePipeline.process), no rendering, so it runs in a second.
"""

from __future__ import annotations

import numpy as np

from minebl_ros.core.anchors import AnchorMap
from minebl_ros.core.association import AnchorIdentifier
from minebl_ros.core.estimator import Estimator, EstimatorConfig, EstimatorPrediction
from minebl_ros.core.motion import MotionPredictor
from minebl_ros.core.transforms import Transform, yaw_to_rotation
from minebl_ros.core.types import NodeMeasurement
from minebl_ros.offline import PREDICTED, OfflineConfig, OfflinePipeline
from minebl_ros.sim.estimator_harness import CAMERA_IN_BASE

# Sparse: a dense dock of six anchors at the start, then single anchors every few metres on alternate walls.
POS = np.array(
    [
        [3.0, 2.2, 1.0],
        [3.6, -2.2, 2.0],
        [4.3, 2.2, 2.5],
        [5.1, -2.2, 0.9],
        [4.6, 0.4, 3.0],
        [5.6, -0.8, 3.0],
        [9.0, 2.2, 1.8],
        [12.5, -2.2, 1.2],
        [16.0, 2.2, 2.2],
    ]
)
AMAP = AnchorMap.from_flat([f"a{i}" for i in range(len(POS))], POS.ravel().tolist())


def base_at(t: float) -> Transform:
    return Transform(yaw_to_rotation(0.02 * t), np.array([0.5 * t, 0.0, 0.0]))


def measured(t: float, keep: list[int], rng) -> list[NodeMeasurement]:
    cam = base_at(t) @ CAMERA_IN_BASE
    pc = cam.inverse().apply(POS[keep])
    cov = np.eye(3) * 0.003**2
    return [NodeMeasurement(0.0, 0.0, p + rng.normal(0.0, 0.003, 3), cov, 30) for p in pc]


def test_three_and_fewer_anchors_are_posed_after_the_fix_through_the_prediction() -> None:
    pipe = OfflinePipeline(AMAP, CAMERA_IN_BASE, base_at(0.0), OfflineConfig(estimator=EstimatorConfig()))
    assert isinstance(pipe.identifier.predictor, EstimatorPrediction)
    rng = np.random.default_rng(7)
    for k in range(0, 110):  # wheel odometry (odom = map here) at 50 Hz, 2 % scale error
        pose = base_at(k / 50.0)
        pipe.estimator.add_odometry(k / 50.0, Transform(pose.rotation, 1.02 * pose.translation))
    first = pipe.process(0.0, measured(0.0, [0, 1, 2, 3, 4, 5], rng))
    assert first.pose is not None and first.identification.method == "global"
    results = []
    for k in range(1, 31):
        t = k / 15.0
        keep = [3, 4, 6] if k < 15 else [6, 7]  # three anchors, then two: no geometric fix
        results.append((t, pipe.process(t, measured(t, keep, rng))))
    for t, r in results:
        assert r.pose is not None, r.reason
        assert np.linalg.norm(r.pose.base_in_map.translation - base_at(t).translation) < 0.02
    assert all(r.identification.method == PREDICTED for t, r in results if t > 1.0)
    labels = results[-1][1].identification.labels
    assert labels == ["a6", "a7"]


def test_without_the_estimator_identification_keeps_its_constant_velocity_model() -> None:
    pipe = OfflinePipeline(AMAP, CAMERA_IN_BASE, base_at(0.0), OfflineConfig())
    assert type(pipe.identifier.predictor) is MotionPredictor and pipe.estimator is None
    rng = np.random.default_rng(8)
    pipe.process(0.0, measured(0.0, [0, 1, 2, 3, 4, 5], rng))
    r = pipe.process(1.0, measured(1.0, [6, 7], rng))
    assert r.pose is None


def test_estimator_prediction_is_the_identifiers_prior() -> None:
    est = Estimator(CAMERA_IN_BASE)
    ident = AnchorIdentifier(AMAP, CAMERA_IN_BASE, predictor=EstimatorPrediction(est))
    assert ident.predict(0.5) is None  # nothing before the estimator has a fix
    est.initialize(0.0, base_at(0.0), np.eye(6) * 1e-4)
    prior = ident.predict(0.1)
    assert np.allclose(prior.camera_in_map.translation, (base_at(0.0) @ CAMERA_IN_BASE).translation)
    assert ident.predict(10.0) is None  # beyond max_age of anything known
    # The identifier's own alignments do not move the estimate (the anchors do, once).
    ident.update_pose(base_at(5.0), None, 0.05)
    assert np.allclose(est.state_at(0.05).base_in_map.translation, base_at(0.0).translation, atol=1e-3)


def _with_odometry(pipe: OfflinePipeline, t_end: float) -> None:
    for k in range(int(t_end * 50) + 1):
        pose = base_at(k / 50.0)
        pipe.estimator.add_odometry(k / 50.0, Transform(pose.rotation, 1.02 * pose.translation))


def test_cold_start_with_odometry_fixes_from_three_anchors_over_two_frames() -> None:
    rng = np.random.default_rng(9)
    pipe = OfflinePipeline(AMAP, CAMERA_IN_BASE, None, OfflineConfig(estimator=EstimatorConfig()))
    _with_odometry(pipe, 2.0)
    out = [(k / 15.0, pipe.process(k / 15.0, measured(k / 15.0, [3, 4, 6], rng))) for k in range(15)]
    first = next(i for i, (_, r) in enumerate(out) if r.pose is not None)
    assert out[0][1].pose is None  # one frame of three anchors is not enough without a prior
    assert out[first][0] <= 1.0
    for t, r in out[first:]:
        assert r.pose is not None, r.reason
        assert np.linalg.norm(r.pose.base_in_map.translation - base_at(t).translation) < 0.02
    # Without odometry the frames cannot be combined: three anchors never fix.
    plain = OfflinePipeline(AMAP, CAMERA_IN_BASE, None, OfflineConfig(estimator=EstimatorConfig()))
    assert all(plain.process(k / 15.0, measured(k / 15.0, [3, 4, 6], rng)).pose is None for k in range(15))
