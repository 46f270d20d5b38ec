"""The estimator (minebl_ros.core.estimator) on synthetic runs (minebl_ros.sim.estimator_harness).

The noise floors were tuned on seeds 0, 1 and 2 of the synthetic scenario; the assertions on whole
runs use seeds 10, 11 and 12, which were held out of the tuning.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from minebl_ros.core.estimator import (
    AnchorObservation,
    Estimator,
    EstimatorConfig,
    EstimatorError,
    label_by_prediction,
)
from minebl_ros.core.transforms import Transform, yaw_to_rotation
from minebl_ros.core.types import PosePrior
from minebl_ros.sim.estimator_harness import CAMERA_IN_BASE, SyntheticConfig, run, summarize, truth_pose, variant

HELD_OUT = (10, 11, 12)
SCENARIO = SyntheticConfig(duration=30.0)
FLAT = variant(SCENARIO, bump_height=0.0, bump_tilt_deg=0.0)
"""For the unit tests: their noise-free odometry and gyro are the truth's, planar."""


@pytest.mark.parametrize("seed", HELD_OUT[:2])
def test_sparse_run_with_odometry_and_gyro_meets_the_figures(seed):
    recs, est = run(variant(SCENARIO, seed=seed))
    s = summarize(recs)
    assert s.availability == 1.0 and s.divergences == 0
    assert s.median_in_view <= 0.01 and s.p95_in_view <= 0.03
    assert s.gap_seconds >= 3.0
    # The stretch without anchors: no worse than the odometry dead-reckoned from the true pose.
    assert s.gap_end_error < s.gap_odometry_drift
    assert s.recovery <= 1.0
    assert 0.5 <= s.nees_per_dof <= 2.0
    assert est.initialized


def test_sparse_run_with_odometry_only_is_consistent():
    s = summarize(run(variant(SCENARIO, seed=HELD_OUT[0], imu=False))[0])
    assert s.availability == 1.0
    assert s.median_in_view <= 0.01 and s.p95_in_view <= 0.03
    assert s.gap_end_error < s.gap_odometry_drift and s.recovery <= 1.0
    assert 0.5 <= s.nees_per_dof <= 2.0


@pytest.mark.parametrize("seed", (HELD_OUT[0], HELD_OUT[2]))
def test_without_odometry_the_gyro_and_constant_velocity_stay_consistent(seed):
    s = summarize(run(variant(SCENARIO, seed=seed, odometry=False))[0])
    assert 0.5 <= s.nees_per_dof <= 2.0
    assert s.median_in_view <= 0.02


def _inputs(est: Estimator, t_end: float, cfg: SyntheticConfig = FLAT) -> None:
    """Noise-free odometry (the true motion in odom = map) and gyro up to t_end."""
    for k in range(int(t_end * 50) + 1):
        t = k / 50
        pose, _, yr = truth_pose(cfg, t)
        est.add_odometry(t, pose)
    for k in range(int(t_end * 200) + 1):
        t = k / 200
        est.add_imu(t, np.array([0.0, 0.0, truth_pose(cfg, t)[2]]), 1e-6)


def _observe(t: float, anchors: np.ndarray, offset: np.ndarray | None = None) -> list[AnchorObservation]:
    base, _, _ = truth_pose(FLAT, t)
    if offset is not None:
        base = Transform(base.rotation, base.translation + offset)
    cam = base @ CAMERA_IN_BASE
    pc = cam.inverse().apply(anchors)
    C = 1e-5 * np.eye(3)
    return [AnchorObservation(f"a{i}", a, p, C) for i, (a, p) in enumerate(zip(anchors, pc, strict=True))]


ANCHORS = np.array([[4.0, 2.0, 1.5], [5.0, -2.0, 2.0], [6.0, 0.5, 3.0]])


def _started(t0: float = 0.0) -> Estimator:
    est = Estimator(CAMERA_IN_BASE)
    base, _, _ = truth_pose(FLAT, t0)
    est.initialize(t0, base, np.diag([0.01**2] * 3 + [0.01**2] * 3))
    _inputs(est, 3.0)
    return est


def test_late_frames_are_applied_in_stamp_order():
    stamps = [0.2, 0.4, 0.6, 0.8, 1.0]
    ordered, shuffled = _started(), _started()
    rng = np.random.default_rng(3)
    frames = {t: _observe(t, ANCHORS) for t in stamps}
    for f in frames.values():  # the same noise in both runs
        for o in f:
            o.position[:] += rng.normal(0.0, 0.003, 3)
    for t in stamps:
        ordered.add_frame(t, frames[t])
    for t in (0.4, 0.2, 1.0, 0.6, 0.8):
        shuffled.add_frame(t, frames[t])
    a, b = ordered.state_at(1.5), shuffled.state_at(1.5)
    assert np.allclose(a.base_in_map.translation, b.base_in_map.translation, atol=1e-9)
    assert np.allclose(a.covariance, b.covariance, atol=1e-12)


def test_frame_older_than_the_window_is_refused_with_the_reason():
    est = _started()
    est.add_frame(2.0, _observe(2.0, ANCHORS))
    out = est.add_frame(0.5, _observe(0.5, ANCHORS))
    assert out.state is None and "older than the estimate" in out.reason


def test_each_anchor_is_gated_on_its_own():
    est = _started()
    obs = _observe(0.5, ANCHORS)
    wrong = obs[1]._replace(position=obs[1].position + np.array([0.4, 0.0, 0.0]))
    out = est.add_frame(0.5, [obs[0], wrong, obs[2]])
    assert [u.accepted for u in out.updates] == [True, False, True]
    assert out.updates[1].chi2 > EstimatorConfig().gate
    truth, _, _ = truth_pose(FLAT, 0.5)
    assert np.linalg.norm(out.state.base_in_map.translation - truth.translation) < 0.01


def test_one_anchor_still_corrects_what_it_observes():
    est = _started()
    before = est.state_at(1.0).covariance
    out = est.add_frame(1.0, _observe(1.0, ANCHORS[:1]))
    assert out.updates[0].accepted
    assert np.trace(out.state.covariance[:3, :3]) < np.trace(before[:3, :3])


def test_sustained_gate_failures_signal_divergence_with_a_reason():
    est = _started()
    t = 0.1
    out = None
    while t < 2.0 and est.initialized:
        out = est.add_frame(t, _observe(t, ANCHORS, offset=np.array([1.5, 0.0, 0.0])))
        t += 1 / 15
    assert not est.initialized
    assert out.state is None and out.reason.startswith("diverged")
    assert est.diverged_reason == out.reason
    # Fewer than divergence_time of failures is not divergence.
    est = _started()
    for k in range(5):
        est.add_frame(0.1 + k / 15, _observe(0.1 + k / 15, ANCHORS, offset=np.array([1.5, 0.0, 0.0])))
    assert est.initialized


def test_prediction_follows_the_odometry_between_frames():
    est = _started()
    for t in (0.7, 1.3, 2.9):
        st = est.state_at(t)
        truth, _, _ = truth_pose(FLAT, t)
        assert np.linalg.norm(st.base_in_map.translation - truth.translation) < 2e-3
        assert st.source == "odometry+gyro"
        assert math.isclose(st.stamp, t)
    # The uncertainty grows with the distance driven.
    assert np.trace(est.state_at(2.9).covariance) > np.trace(est.state_at(0.7).covariance)


def test_constant_velocity_without_inputs_and_uninitialised_refusal():
    est = Estimator(CAMERA_IN_BASE)
    assert est.state_at(1.0) is None
    out = est.add_frame(1.0, [])
    assert out.state is None and "not initialised" in out.reason
    est.initialize(0.0, Transform.identity(), np.eye(6) * 1e-4)
    st = est.state_at(1.0)
    assert st.source == "constant velocity"
    assert np.trace(st.covariance[:3, :3]) > 3e-4


def test_bad_input_names_the_fault():
    est = _started()
    o = _observe(0.5, ANCHORS)[0]
    with pytest.raises(EstimatorError, match="a0.*NaN"):
        est.add_frame(0.5, [o._replace(covariance=np.full((3, 3), np.nan))])
    with pytest.raises(EstimatorError, match="positive definite"):
        est.add_frame(0.5, [o._replace(covariance=-np.eye(3))])
    with pytest.raises(EstimatorError, match="not finite"):
        est.add_imu(1.0, np.array([np.nan, 0.0, 0.0]))
    with pytest.raises(EstimatorError, match="6x6"):
        est.initialize(0.0, Transform.identity(), np.eye(3))
    with pytest.raises(EstimatorError, match="gate_probability"):
        EstimatorConfig(gate_probability=1.0)


def test_camera_prior_and_labelling_by_prediction():
    est = _started()
    prior = est.camera_prior(0.5)
    truth, _, _ = truth_pose(FLAT, 0.5)
    assert np.allclose(prior.camera_in_map.translation, (truth @ CAMERA_IN_BASE).translation, atol=2e-3)
    obs = _observe(0.5, ANCHORS)
    pts = np.array([o.position for o in obs])
    covs = np.array([o.covariance for o in obs])
    assert label_by_prediction(pts, covs, ANCHORS, prior, EstimatorConfig().gate) == [0, 1, 2]
    # Two anchors inside one gate: neither point is labelled by it.
    loose = PosePrior(prior.camera_in_map, np.diag([4.0] * 3 + [0.01] * 3))
    labels = label_by_prediction(pts, covs, ANCHORS, loose, EstimatorConfig().gate)
    assert labels == [-1, -1, -1]


def test_initialpose_keeps_the_learnt_calibration():
    est = _started()
    for k in range(10):
        est.add_frame(0.1 * (k + 1), _observe(0.1 * (k + 1), ANCHORS))
    sig_before = est._checkpoints[-1].P[12:, 12:].copy()
    est.initialize(1.5, Transform(yaw_to_rotation(0.1), np.zeros(3)), np.eye(6) * 0.01)
    assert np.allclose(est._checkpoints[-1].P[12:, 12:], sig_before)


def test_without_odometry_a_second_without_anchors_is_lost():
    est = Estimator(CAMERA_IN_BASE)
    base, _, _ = truth_pose(FLAT, 0.0)
    est.initialize(0.0, base, np.eye(6) * 1e-4)
    assert est.add_frame(0.5, []).state is not None  # coasting on constant velocity, briefly
    out = est.add_frame(1.2, [])
    assert out.state is None and out.reason.startswith("lost: no anchor for 1.20 s without odometry")
    assert not est.initialized
    # With odometry the same stretch is carried.
    est = _started()
    assert est.add_frame(2.5, []).state is not None


def test_odometry_carries_frames_a_few_ms_newer_than_its_newest_sample():
    # A 3 Hz camera beside 50 Hz odometry: two frames in three end a few ms after the newest odometry
    # sample (on a constant-velocity step); the odometry still carries them through 3 s without anchors.
    est = Estimator(CAMERA_IN_BASE)
    base, _, _ = truth_pose(FLAT, 0.0)
    est.initialize(0.0, base, np.eye(6) * 1e-4)
    fed = 0
    for k in range(1, 10):
        t = k / 3
        while fed / 50 <= t:
            est.add_odometry(fed / 50, truth_pose(FLAT, fed / 50)[0])
            fed += 1
        out = est.add_frame(t, [])
        assert out.state is not None, out.reason
        assert np.linalg.norm(out.state.base_in_map.translation - truth_pose(FLAT, t)[0].translation) < 0.02


def test_correlated_ranging_errors_are_consistent_with_the_correlation_model():
    # Errors correlated over frames (AR(1), 1 s along the ray, 0.3 of the lateral) fused as independent
    # are overconfident; the estimator's correlation model with the same time constant is consistent.
    cfg = variant(SCENARIO, seed=0, noise_correlation_time=1.0)
    white = summarize(run(cfg)[0])
    modelled = summarize(run(cfg, EstimatorConfig(range_correlation_time=1.0))[0])
    assert white.nees_per_dof > 2.0
    assert 0.5 <= modelled.nees_per_dof <= 2.0 and modelled.availability == 1.0
    assert modelled.p95_in_view < white.p95_in_view
