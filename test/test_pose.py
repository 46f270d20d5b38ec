"""Rigid alignment, camera pose with covariance, and composition through the camera extrinsic."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from minebl_ros.core import pose as pose_module
from minebl_ros.core.pose import (
    PoseError,
    PoseEstimate,
    compose_base_pose,
    estimate_camera_pose,
    pose_error,
    rigid_align,
)
from minebl_ros.core.transforms import OPTICAL_IN_BODY, Transform, yaw_to_rotation


def random_transform(rng: np.random.Generator, scale: float = 10.0) -> Transform:
    return Transform(Rotation.random(random_state=rng).as_matrix(), rng.uniform(-scale, scale, 3))


def depth_covariances(points_cam: np.ndarray, lateral: float = 0.01, depth_frac: float = 0.02) -> np.ndarray:
    """Covariances elongated along each viewing ray, as a depth camera's are."""
    rays = points_cam / np.linalg.norm(points_cam, axis=1, keepdims=True)
    z = np.linalg.norm(points_cam, axis=1)
    along = (depth_frac * z) ** 2
    outer = rays[:, :, None] * rays[:, None, :]
    return lateral**2 * (np.eye(3) - outer) + along[:, None, None] * outer


def camera_scene(rng: np.random.Generator, n: int) -> tuple[Transform, np.ndarray, np.ndarray]:
    """A camera in the tunnel looking along +x, and n anchors 2..8 m ahead in its view."""
    cam = Transform(yaw_to_rotation(0.05, -0.17) @ OPTICAL_IN_BODY, np.array([10.2, 0.1, 0.5]))
    pts_cam = np.column_stack([rng.uniform(-2.0, 2.0, n), rng.uniform(-1.0, 1.0, n), rng.uniform(2.0, 8.0, n)])
    return cam, pts_cam, cam.apply(pts_cam)


def sample(rng: np.random.Generator, covs: np.ndarray) -> np.ndarray:
    return np.einsum("nij,nj->ni", np.linalg.cholesky(covs), rng.standard_normal((len(covs), 3)))


def test_rigid_align_recovers_random_transforms_exactly() -> None:
    rng = np.random.default_rng(1)
    for n in (3, 4, 10, 50):
        truth = random_transform(rng)
        src = rng.uniform(-5.0, 5.0, (n, 3))
        est = rigid_align(src, truth.apply(src))
        np.testing.assert_allclose(est.rotation, truth.rotation, atol=1e-10)
        np.testing.assert_allclose(est.translation, truth.translation, atol=1e-9)
        assert np.isclose(np.linalg.det(est.rotation), 1.0)


def test_rigid_align_returns_a_proper_rotation_for_mirrored_data() -> None:
    rng = np.random.default_rng(2)
    src = rng.uniform(-1.0, 1.0, (6, 3))
    est = rigid_align(src, src * np.array([1.0, 1.0, -1.0]))
    assert np.isclose(np.linalg.det(est.rotation), 1.0)


def test_rigid_align_weights_ignore_a_zero_weight_outlier() -> None:
    rng = np.random.default_rng(3)
    truth = random_transform(rng)
    src = rng.uniform(-5.0, 5.0, (6, 3))
    dst = truth.apply(src)
    dst[2] += 3.0
    est = rigid_align(src, dst, weights=np.array([1.0, 2.0, 0.0, 1.0, 0.5, 1.0]))
    np.testing.assert_allclose(est.rotation, truth.rotation, atol=1e-10)
    np.testing.assert_allclose(est.translation, truth.translation, atol=1e-9)


@pytest.mark.parametrize(
    ("src", "dst", "weights", "match"),
    [
        (np.zeros((2, 3)), np.zeros((2, 3)), None, "needs at least 3"),
        (np.outer(np.arange(5.0), [1.0, 2.0, 0.5]), None, None, "src points are collinear"),
        (np.eye(3), np.outer(np.arange(3.0), [1.0, 0.0, 0.0]), None, "dst points are collinear"),
        (np.ones((4, 3)), None, None, "collinear or coincide"),
        (np.eye(4, 3), np.eye(3), None, r"src has shape \(4, 3\) but dst has shape \(3, 3\)"),
        (np.eye(3)[:, :2], None, None, r"shape \(N, 3\)"),
        (np.array([[0.0, 0, 0], [1, 0, 0], [0, np.nan, 0]]), None, None, r"src\[2\] .* not finite"),
        (np.eye(4, 3), None, np.array([1.0, 1.0, 0.0, 0.0]), "only 2 points have positive weight"),
        (np.eye(4, 3), None, np.array([1.0, -1.0, 1.0, 1.0]), "non-negative"),
        (np.eye(4, 3), None, np.ones(3), r"weights must have shape \(4,\)"),
    ],
)
def test_rigid_align_rejects_degenerate_input(src, dst, weights, match) -> None:
    with pytest.raises(PoseError, match=match):
        rigid_align(src, src if dst is None else dst, weights)


def test_estimate_camera_pose_is_exact_without_noise() -> None:
    rng = np.random.default_rng(4)
    for covs in (None, "depth"):
        cam, pts, anchors = camera_scene(rng, 6)
        est = estimate_camera_pose(pts, anchors, None if covs is None else depth_covariances(pts))
        assert isinstance(est, PoseEstimate) and est.num_points == 6
        np.testing.assert_allclose(pose_error(est.transform, cam), 0.0, atol=1e-9)
        assert est.rms_residual < 1e-9
        assert est.covariance.shape == (6, 6)
        assert np.all(np.linalg.eigvalsh(est.covariance) > 0.0)


def monte_carlo_nees(rng: np.random.Generator, trials: int, with_covariances: bool) -> tuple[float, float]:
    """Mean NEES / 6 and the trace ratio reported / empirical of the translation covariance."""
    cam, pts, anchors = camera_scene(rng, 7)
    covs = depth_covariances(pts)
    nees, errors, reported = [], [], []
    for _ in range(trials):
        noisy = pts + sample(rng, covs)
        est = estimate_camera_pose(noisy, anchors, covs if with_covariances else None)
        e = pose_error(est.transform, cam)
        nees.append(e @ np.linalg.solve(est.covariance, e) / 6.0)
        errors.append(e)
        reported.append(est.covariance)
    empirical = np.cov(np.array(errors).T)
    mean_cov = np.mean(reported, axis=0)
    return float(np.mean(nees)), float(np.trace(mean_cov[:3, :3]) / np.trace(empirical[:3, :3]))


def test_camera_pose_covariance_is_consistent_with_monte_carlo() -> None:
    nees, ratio = monte_carlo_nees(np.random.default_rng(5), trials=300, with_covariances=True)
    assert 0.5 < nees < 2.0
    assert abs(ratio - 1.0) < 0.3


def test_camera_pose_with_estimated_isotropic_variance_is_roughly_consistent() -> None:
    cam = Transform(np.eye(3), np.zeros(3))
    rng = np.random.default_rng(6)
    pts = rng.uniform(-3.0, 3.0, (8, 3))
    nees = []
    for _ in range(300):
        est = estimate_camera_pose(pts + rng.normal(scale=0.02, size=pts.shape), cam.apply(pts))
        e = pose_error(est.transform, cam)
        nees.append(e @ np.linalg.solve(est.covariance, e) / 6.0)
    assert 0.5 < np.mean(nees) < 2.0


def test_weighted_refinement_beats_plain_alignment_with_depth_noise() -> None:
    rng = np.random.default_rng(7)
    cam, pts, anchors = camera_scene(rng, 8)
    covs = depth_covariances(pts, lateral=0.005, depth_frac=0.03)
    plain, weighted = [], []
    for _ in range(200):
        noisy = pts + sample(rng, covs)
        plain.append(np.linalg.norm(pose_error(estimate_camera_pose(noisy, anchors).transform, cam)[:3]))
        weighted.append(np.linalg.norm(pose_error(estimate_camera_pose(noisy, anchors, covs).transform, cam)[:3]))
    assert np.mean(weighted) < 0.9 * np.mean(plain)


@pytest.mark.parametrize(
    ("covs", "match"),
    [
        (np.ones((4, 3, 3)), "not positive definite"),
        (np.eye(3)[None].repeat(3, axis=0), r"must have shape \(4, 3, 3\)"),
        (np.eye(3)[None].repeat(4, axis=0) + np.eye(3, k=1), "not symmetric"),
        (
            np.where(np.arange(4)[:, None, None] == 2, np.nan, np.eye(3)),
            r"point_covariances\[2\] is not finite",
        ),
    ],
)
def test_estimate_camera_pose_rejects_bad_covariances(covs: np.ndarray, match: str) -> None:
    pts = np.array([[0.0, 0, 3], [1, 0, 4], [0, 1, 5], [1, 1, 3]])
    with pytest.raises(PoseError, match=match):
        estimate_camera_pose(pts, pts, covs)


def test_estimate_camera_pose_rejects_collinear_anchors() -> None:
    pts = np.outer(np.arange(1.0, 5.0), [0.1, 0.0, 1.0])
    with pytest.raises(PoseError, match="collinear"):
        estimate_camera_pose(pts, pts + 1.0)
    with pytest.raises(PoseError, match="anchors_map has shape"):
        estimate_camera_pose(np.eye(4, 3), np.eye(3))


def test_compose_base_pose_matches_the_extrinsic_chain() -> None:
    rng = np.random.default_rng(8)
    base_in_map = Transform(yaw_to_rotation(0.3, 0.02, -0.01), np.array([12.0, 0.4, 0.0]))
    camera_in_base = Transform(yaw_to_rotation(0.0, -0.17) @ OPTICAL_IN_BODY, np.array([0.2, 0.0, 0.5]))
    camera_in_map = base_in_map @ camera_in_base
    base, cov = compose_base_pose(camera_in_map, camera_in_base, np.eye(6) * 1e-4)
    np.testing.assert_allclose(pose_error(base, base_in_map), 0.0, atol=1e-12)
    np.testing.assert_allclose(cov, cov.T)
    a = rng.normal(size=(6, 6))
    cov_cam = 1e-4 * (a @ a.T + np.eye(6))
    _, cov_base = compose_base_pose(camera_in_map, camera_in_base, cov_cam)
    np.testing.assert_allclose(cov_base[3:, 3:], cov_cam[3:, 3:])
    draws = rng.multivariate_normal(np.zeros(6), cov_cam, size=4000)
    errors = []
    for d in draws:
        cam = Transform(
            Rotation.from_rotvec(d[3:]).as_matrix() @ camera_in_map.rotation,
            camera_in_map.translation + d[:3],
        )
        errors.append(pose_error(compose_base_pose(cam, camera_in_base, cov_cam)[0], base_in_map))
    empirical = np.cov(np.array(errors).T)
    np.testing.assert_allclose(empirical, cov_base, atol=0.1 * np.max(np.abs(cov_base)))
    assert abs(np.trace(empirical) / np.trace(cov_base) - 1.0) < 0.1


def test_compose_base_pose_lever_arm_grows_translation_variance() -> None:
    camera_in_base = Transform(OPTICAL_IN_BODY, np.array([0.0, 0.0, 1.0]))
    camera_in_map = Transform(OPTICAL_IN_BODY, np.array([5.0, 0.0, 1.0]))
    cov = np.diag([0.0, 0.0, 0.0, 1e-2, 0.0, 0.0])
    base, cov_base = compose_base_pose(camera_in_map, camera_in_base, cov)
    np.testing.assert_allclose(base.translation, [5.0, 0.0, 0.0], atol=1e-12)
    # A roll of +e about map x at the camera swings the base, 1 m below it, by +e along y.
    assert np.isclose(cov_base[1, 1], 1e-2)
    assert np.isclose(cov_base[1, 3], 1e-2)
    assert np.isclose(cov_base[2, 2], 0.0)


def test_compose_base_pose_rejects_a_bad_covariance() -> None:
    with pytest.raises(PoseError, match=r"shape \(6, 6\)"):
        compose_base_pose(Transform.identity(), Transform.identity(), np.eye(3))
    with pytest.raises(PoseError, match="NaN or inf"):
        compose_base_pose(Transform.identity(), Transform.identity(), np.full((6, 6), np.nan))


def test_whitened_refinement_solves_the_weighted_normal_equations() -> None:
    """The whitened Gauss-Newton ends where sum J^T W e = 0 with W = (R C R^T)^-1, and its covariance is
    (sum J^T W J)^-1 built the direct way at that pose."""
    rng = np.random.default_rng(11)
    for _ in range(50):
        n = int(rng.integers(4, 14))
        a = rng.uniform([-2.0, -3.0, 0.0], [12.0, 3.0, 3.0], (n, 3))
        R0, t0 = Rotation.from_rotvec(rng.normal(0.0, 0.5, 3)).as_matrix(), rng.normal(0.0, 2.0, 3)
        Q = Rotation.random(n, random_state=rng.integers(1 << 30)).as_matrix()
        C = np.einsum("nij,nj,nkj->nik", Q, rng.uniform(1e-4, 3e-3, (n, 3)) ** 2, Q)
        C = 0.5 * (C + C.transpose(0, 2, 1))
        p = (a - t0) @ R0 + np.array([rng.multivariate_normal(np.zeros(3), c) for c in C])
        est = estimate_camera_pose(p, a, C)
        R, t = est.transform.rotation, est.transform.translation
        J, e = pose_module._linearise(R, t, p, a)
        H, g = pose_module._normal_equations(J, e, R @ np.linalg.inv(C) @ R.T)
        step = np.linalg.solve(H, g)
        assert float(step @ H @ step) < 1e-5  # at the optimum, to the stopping tolerance
        np.testing.assert_allclose(est.covariance, np.linalg.inv(H), rtol=1e-9, atol=1e-15)
