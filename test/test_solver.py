"""Range multilateration: every method's exact recovery, the robust solver against the Cramer-Rao
bound and wrong ranges, mirror solutions, consistency of the covariances, degenerate geometry and
input checks."""

from __future__ import annotations

from itertools import combinations

import numpy as np
import pytest

from minebl_ros.core import solver
from minebl_ros.core.solver import METHODS, LocateResult, SolverError, crb, linear, locate, robust, trilateration
from minebl_ros.sim.layouts import tunnel_view

TUNNEL = (np.array([0.0, -2.5, 0.0]), np.array([40.0, 2.5, 3.0]))
ROOF_Z = 2.95


def spread_anchors(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.uniform([-6.0, -6.0, -3.0], [6.0, 6.0, 3.0], size=(n, 3))


tunnel_anchors_ahead = tunnel_view


def roof_anchors() -> np.ndarray:
    return np.array(
        [[3.0, -1.0, ROOF_Z], [5.0, 1.0, ROOF_Z], [7.0, 0.0, ROOF_Z], [9.0, -1.5, ROOF_Z], [4.0, 2.0, ROOF_Z]]
    )


def ranges_to(point: np.ndarray, anchors: np.ndarray) -> np.ndarray:
    return np.linalg.norm(anchors - point, axis=1)


def rms(errors: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(errors**2, axis=-1))))


def monte_carlo(
    method: str, point: np.ndarray, anchors: np.ndarray, sigma: np.ndarray, trials: int, seed: int, **kwargs
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Errors (T, 3), mean reported covariance and per-trial NEES / 3."""
    rng = np.random.default_rng(seed)
    truth = ranges_to(point, anchors)
    errors, covs, nees = [], [], []
    for _ in range(trials):
        res = locate(anchors, truth + rng.normal(scale=sigma), sigma**2, method=method, **kwargs)
        e = res.position - point
        errors.append(e)
        covs.append(res.covariance)
        nees.append(e @ np.linalg.solve(res.covariance, e) / 3.0)
    return np.array(errors), np.mean(covs, axis=0), np.array(nees)


# --- names ------------------------------------------------------------------------------------


def test_methods_have_one_name_each_and_removed_aliases_are_rejected() -> None:
    assert METHODS == ("robust", "ls", "weighted_centroid", "centroid", "trilateration")
    assert "gauss" not in METHODS
    rng = np.random.default_rng(0)
    anchors = spread_anchors(rng, 6)
    r = ranges_to(np.zeros(3), anchors)
    assert locate(anchors, r).method == "robust"
    for removed in ("wls", "wcentroid"):  # the 0.1.0 aliases of "robust" and "weighted_centroid"
        assert removed not in METHODS
        with pytest.raises(SolverError, match=f"unknown method '{removed}'; valid methods are 'robust', 'ls', "):
            locate(anchors, r, method=removed)


# --- exact data ---------------------------------------------------------------------------------


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("with_variances", [True, False])
def test_noiseless_ranges_recover_the_point_exactly(method: str, with_variances: bool) -> None:
    rng = np.random.default_rng(11)
    for n in (4, 5, 6, 8, 12):
        anchors = spread_anchors(rng, n) + np.array([100.0, -40.0, 5.0])
        point = anchors.mean(axis=0) + rng.uniform(-3.0, 3.0, 3)
        var = rng.uniform(1e-4, 1e-3, n) if with_variances else None
        res = locate(anchors, ranges_to(point, anchors), var, method=method)
        assert isinstance(res, LocateResult)
        np.testing.assert_allclose(res.position, point, atol=1e-7)
        assert res.residual < 1e-7
        assert res.method == method and res.num_anchors == n and res.rank == 3
        assert res.inliers.shape == (n,) and res.inliers.dtype == bool and res.inliers.all()
        assert res.in_workspace
        assert res.covariance.shape == (3, 3)
        np.testing.assert_allclose(res.covariance, res.covariance.T)
        assert np.all(np.linalg.eigvalsh(res.covariance) > 0.0)


def test_tunnel_geometry_is_recovered_exactly_by_every_method() -> None:
    point = np.array([12.3, 0.2, 0.5])
    anchors = tunnel_anchors_ahead(12.0)
    for method in METHODS:
        res = locate(anchors, ranges_to(point, anchors), np.full(6, 1e-4), method=method, workspace=TUNNEL)
        np.testing.assert_allclose(res.position, point, atol=1e-7)


# --- trilateration ----------------------------------------------------------------------------


def test_sphere_intersection_roots_are_the_mirror_pair_of_the_triple() -> None:
    rng = np.random.default_rng(3)
    p = rng.uniform(-5.0, 5.0, (20, 3, 3))
    x = rng.uniform(-5.0, 5.0, (20, 3))
    r = np.linalg.norm(p - x[:, None, :], axis=2)
    roots, ez, usable, z = trilateration._sphere_intersections(p, r)
    assert usable.all()
    for k in range(2):
        np.testing.assert_allclose(np.linalg.norm(p - roots[:, k, None, :], axis=2), r, atol=1e-9)
    # one root is the point, the other its reflection in the plane of the three centres
    hit = np.minimum(np.linalg.norm(roots[:, 0] - x, axis=1), np.linalg.norm(roots[:, 1] - x, axis=1))
    np.testing.assert_allclose(hit, 0.0, atol=1e-9)
    mid = roots.mean(axis=1)
    np.testing.assert_allclose(np.einsum("mi,mi->m", mid - p[:, 0], ez), 0.0, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(ez, axis=1), 1.0)
    np.testing.assert_allclose(np.linalg.norm(roots[:, 0] - roots[:, 1], axis=1), 2.0 * z, atol=1e-9)


def test_sphere_intersection_skips_collinear_triples_and_clips_missing_spheres() -> None:
    p = np.array([[[0.0, 0, 0], [2, 0, 0], [4, 0.01, 0]], [[0.0, 0, 0], [2, 0, 0], [0, 2, 0]]])
    r = np.array([[1.0, 1.0, 3.0], [0.5, 0.5, 0.5]])  # second: the spheres do not meet (noise)
    roots, _, usable, z = trilateration._sphere_intersections(p, r)
    assert usable.tolist() == [False, True]
    assert z[1] == 0.0 and np.all(np.isfinite(roots[1]))


def test_trilateration_with_three_anchors_is_exact_and_the_workspace_removes_the_mirror() -> None:
    anchors = np.array([[1.0, 1.0, 5.0], [4.0, 1.0, 5.0], [3.0, 4.0, 5.0]])  # VLC Table 1, scenario 2
    point = np.array([2.5, 2.5, 2.0])
    room = (np.zeros(3), np.full(3, 5.0))
    res = locate(anchors, ranges_to(point, anchors), method="trilateration", workspace=room)
    np.testing.assert_allclose(res.position, point, atol=1e-9)
    assert res.rank == 3 and res.in_workspace and res.num_anchors == 3
    above = (np.array([0.0, 0.0, 5.0]), np.array([5.0, 5.0, 10.0]))
    mirror = locate(anchors, ranges_to(point, anchors), method="trilateration", workspace=above)
    np.testing.assert_allclose(mirror.position, [2.5, 2.5, 8.0], atol=1e-9)
    # without a workspace: the side of the map origin
    np.testing.assert_allclose(locate(anchors, ranges_to(point, anchors), method="trilateration").position, point)


def test_trilateration_with_four_anchors_is_exact_and_the_fourth_picks_the_root() -> None:
    rng = np.random.default_rng(8)
    for _ in range(20):
        anchors = spread_anchors(rng, 4)
        point = rng.uniform(-4.0, 4.0, 3)
        for var in (None, np.full(4, 1e-4)):
            res = locate(anchors, ranges_to(point, anchors), var, method="trilateration")
            np.testing.assert_allclose(res.position, point, atol=1e-7)
            assert res.rank == 3


def test_trilateration_never_returns_the_mirror_below_a_roof_with_a_workspace() -> None:
    rng = np.random.default_rng(12)
    anchors = roof_anchors()
    for _ in range(200):
        point = np.array([rng.uniform(2.0, 10.0), rng.uniform(-2.3, 2.3), rng.uniform(0.2, 2.5)])
        sigma = np.full(5, 0.02)
        r = ranges_to(point, anchors) + rng.normal(scale=sigma)
        res = locate(anchors, r, sigma**2, method="trilateration", workspace=TUNNEL)
        assert res.position[2] < ROOF_Z


def test_trilateration_is_unbiased_enough_and_its_covariance_first_order() -> None:
    point = np.array([0.5, -1.0, 0.3])
    anchors = spread_anchors(np.random.default_rng(21), 7)
    sigma = np.full(7, 0.02)
    errors, cov, nees = monte_carlo("trilateration", point, anchors, sigma, trials=400, seed=3)
    assert rms(errors) < 1.5 * np.sqrt(np.trace(crb(anchors, point, sigma**2)))
    assert 0.5 < np.trace(cov) / np.trace(np.cov(errors.T)) < 3.0
    assert 0.4 < np.median(nees) < 2.0


# --- centroids --------------------------------------------------------------------------------


def test_centroid_groups_leave_one_out_and_are_single_for_few_anchors() -> None:
    assert linear._groups(4).tolist() == [[0, 1, 2, 3]]
    assert linear._groups(5).tolist() == [[0, 1, 2, 3, 4]]
    assert linear._groups(6).shape == (6, 5)
    assert sorted(map(tuple, linear._groups(7))) == sorted(combinations(range(7), 6))
    assert len(trilateration._triples(6)) == 20
    assert len(trilateration._triples(14)) == linear.MAX_SUBSETS
    np.testing.assert_array_equal(trilateration._triples(14), trilateration._triples(14))


def test_few_anchors_make_both_centroids_equal_ls() -> None:
    rng = np.random.default_rng(6)
    for n in (4, 5):
        anchors = spread_anchors(rng, n)
        r = ranges_to(np.zeros(3), anchors) + rng.normal(scale=0.03, size=n)
        ls = locate(anchors, r, method="ls").position
        np.testing.assert_allclose(locate(anchors, r, method="centroid").position, ls, atol=1e-9)
        np.testing.assert_allclose(locate(anchors, r, method="weighted_centroid").position, ls, atol=1e-9)


def test_centroids_follow_eq_12_to_14_on_the_groups() -> None:
    """An independent loop over the groups: Eq. 10 per group, its least-squares solution, the
    weight 1 / norm(A_i x_i - b_i), the (weighted) mean."""
    rng = np.random.default_rng(14)
    anchors = spread_anchors(rng, 8)
    r = ranges_to(np.array([0.4, -0.2, 0.1]), anchors) + rng.normal(scale=0.05, size=8)
    xs, ws = [], []
    for group in combinations(range(8), 7):
        a, rho = anchors[list(group)], r[list(group)]
        A = 2.0 * (a[:-1] - a[-1])
        b = rho[-1] ** 2 - rho[:-1] ** 2 + np.sum(a[:-1] ** 2, axis=1) - np.sum(a[-1] ** 2)
        x = np.linalg.lstsq(A, b, rcond=None)[0]
        xs.append(x)
        ws.append(1.0 / np.linalg.norm(A @ x - b))
    xs, ws = np.array(xs), np.array(ws)
    np.testing.assert_allclose(locate(anchors, r, method="centroid").position, xs.mean(axis=0), atol=1e-9)
    np.testing.assert_allclose(locate(anchors, r, method="weighted_centroid").position, ws @ xs / ws.sum(), atol=1e-9)


def test_weighted_centroid_covariance_is_conservative_and_centroid_consistent() -> None:
    point = np.array([0.5, -1.0, 0.3])
    anchors = spread_anchors(np.random.default_rng(21), 8)
    sigma = np.full(8, 0.03)
    errors, cov, nees = monte_carlo("weighted_centroid", point, anchors, sigma, trials=300, seed=8)
    assert np.trace(cov) >= np.trace(np.cov(errors.T))
    assert nees.mean() < 1.0
    errors, cov, nees = monte_carlo("centroid", point, anchors, sigma, trials=300, seed=8)
    assert abs(np.trace(cov) / np.trace(np.cov(errors.T)) - 1.0) < 0.3
    assert 0.6 < nees.mean() < 1.5


def test_subsets_beyond_the_cap_are_a_fixed_sample() -> None:
    rng = np.random.default_rng(4)
    anchors = spread_anchors(rng, 14)
    ranges = ranges_to(np.zeros(3), anchors) + rng.normal(scale=0.02, size=14)
    for method in ("trilateration", "weighted_centroid"):
        first = locate(anchors, ranges, method=method)
        second = locate(anchors, ranges, method=method)
        np.testing.assert_array_equal(first.position, second.position)
        assert np.linalg.norm(first.position) < 0.1


# --- robust against the Cramer-Rao bound ------------------------------------------------------


def test_crb_is_the_inverse_fisher_information() -> None:
    rng = np.random.default_rng(1)
    anchors = spread_anchors(rng, 6)
    point = np.array([0.3, 0.2, -0.1])
    var = rng.uniform(1e-4, 1e-3, 6)
    u = (point - anchors) / ranges_to(point, anchors)[:, None]
    np.testing.assert_allclose(crb(anchors, point, var), np.linalg.inv((u / var[:, None]).T @ u), rtol=1e-10)
    np.testing.assert_allclose(crb(anchors, point, 1e-4), crb(anchors, point, np.full(6, 1e-4)))
    flat = roof_anchors()
    in_plane = crb(flat, np.array([5.0, 0.0, ROOF_Z]), 1e-4)  # a point in the anchors' plane: no height
    assert in_plane[2, 2] >= solver.UNOBSERVABLE_VARIANCE


def crb_ratio(geometries, sigma_of, trials: int, seed: int, corrupt: float = 0.0, workspace=None):
    """RMS error of robust over the RMS Cramer-Rao bound, and the errors, over random draws of
    (anchors, point) from ``geometries``; ``corrupt`` adds +0.3..1 m to that fraction of ranges."""
    rng = np.random.default_rng(seed)
    errors, bounds = [], []
    for _ in range(trials):
        anchors, point = geometries(rng)
        truth = ranges_to(point, anchors)
        sigma = sigma_of(truth)
        r = truth + rng.normal(size=len(truth)) * sigma
        bad = rng.random(len(truth)) < corrupt
        r = r + bad * rng.uniform(0.3, 1.0, len(truth))
        res = locate(anchors, r, sigma**2, workspace=workspace)
        errors.append(np.linalg.norm(res.position - point))
        bounds.append(np.trace(crb(anchors, point, sigma**2)))
    errors = np.array(errors)
    return float(np.sqrt(np.mean(errors**2) / np.mean(bounds))), errors


def tunnel_view(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A camera somewhere in the tunnel, six anchors ahead of it on the walls and roof."""
    x = rng.uniform(0.0, 30.0)
    point = np.array([x + rng.uniform(-0.5, 0.5), rng.uniform(-1.0, 1.0), rng.uniform(0.3, 1.5)])
    return tunnel_anchors_ahead(x), point


def random_view(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    n = int(rng.integers(5, 9))
    return spread_anchors(rng, n), rng.uniform([-3.0, -3.0, -1.5], [3.0, 3.0, 1.5])


def fixed(anchors: np.ndarray, point: np.ndarray):
    return lambda rng: (anchors, point)


GEOMETRIES = {
    "tunnel views, 1% of range": (tunnel_view, lambda r: 0.01 * r),
    "tunnel views, stereo r^2 noise": (tunnel_view, lambda r: np.maximum(0.002 * r**2, 0.005)),
    "one tunnel view, 1% of range": (fixed(tunnel_anchors_ahead(10.0), np.array([10.2, 0.1, 0.5])), lambda r: 0.01 * r),
    "random anchors, 3 cm": (random_view, lambda r: np.full(len(r), 0.03)),
    "random anchors, 1% of range": (random_view, lambda r: 0.01 * r),
    "one random geometry, mixed sigma": (
        fixed(spread_anchors(np.random.default_rng(21), 7), np.array([0.5, -1.0, 0.3])),
        lambda r: np.array([0.01, 0.05, 0.02, 0.03, 0.015, 0.04, 0.025]),
    ),
}


@pytest.mark.parametrize("name", list(GEOMETRIES))
def test_robust_rms_error_is_within_1_1_times_the_cramer_rao_bound(name: str) -> None:
    geometries, sigma_of = GEOMETRIES[name]
    ratio, _ = crb_ratio(geometries, sigma_of, trials=600, seed=17)
    assert ratio < 1.1, f"{name}: RMS / CRB = {ratio:.3f}"


@pytest.mark.parametrize("name", ["tunnel views, 1% of range", "random anchors, 3 cm", "one tunnel view, 1% of range"])
def test_robust_p95_error_at_most_doubles_with_5_percent_of_ranges_wrong(name: str) -> None:
    geometries, sigma_of = GEOMETRIES[name]
    _, clean = crb_ratio(geometries, sigma_of, trials=1500, seed=23)
    _, corrupted = crb_ratio(geometries, sigma_of, trials=1500, seed=23, corrupt=0.05)
    ratio = np.percentile(corrupted, 95) / np.percentile(clean, 95)
    assert ratio <= 2.0, f"{name}: p95 corrupted / clean = {ratio:.2f}"


def test_robust_rejects_a_wrong_range_and_reports_it() -> None:
    """One range 1 m long among six with variances (1 % of the range), or among eight, 3 cm, without
    (then the deletion residual is judged against Student's t with the others' few degrees of
    freedom: 10.5 for 4, so a 1 m error among 9 cm ones is not significant). One-sided views leave
    a wrong range now and then explainable by another (two fits of five ranges), so the test asks
    for 48 of 50."""
    rng = np.random.default_rng(31)
    right = {True: 0, False: 0}
    for _ in range(50):
        anchors, point = tunnel_view(rng)
        extra = anchors[:2] + np.array([5.0, 0.0, -0.5])
        for with_variances in (True, False):
            a = anchors if with_variances else np.vstack([anchors, extra])
            sigma = 0.01 * ranges_to(point, a) if with_variances else np.full(len(a), 0.03)
            r = ranges_to(point, a) + rng.normal(scale=sigma)
            k = int(rng.integers(len(a)))
            r[k] += 1.0
            res = locate(a, r, sigma**2 if with_variances else None)
            if not res.inliers[k] and res.inliers.sum() == len(a) - 1:
                right[with_variances] += 1
                assert np.linalg.norm(res.position - point) < 0.6
                assert res.residual < 0.2  # over the inliers
    assert right[True] >= 48 and right[False] >= 48, right
    # ls has no rejection: the same wrong range drags it
    assert locate(a, r, method="ls").inliers.all()


def test_robust_keeps_at_least_four_ranges() -> None:
    rng = np.random.default_rng(2)
    anchors = spread_anchors(rng, 5)
    r = ranges_to(np.zeros(3), anchors) + np.array([0.0, 2.0, -1.5, 0.7, 3.0])
    res = locate(anchors, r, np.full(5, 1e-4))
    assert res.inliers.sum() >= robust.MIN_INLIERS
    res = locate(anchors[:4], r[:4], np.full(4, 1e-4))
    assert res.inliers.all()


def test_robust_covariance_matches_monte_carlo() -> None:
    point = np.array([10.2, 0.1, 0.5])
    anchors = tunnel_anchors_ahead(10.0)
    sigma = 0.01 * ranges_to(point, anchors)
    errors, cov, nees = monte_carlo("robust", point, anchors, sigma, trials=600, seed=5)
    empirical = np.cov(errors.T)
    assert abs(np.trace(cov) / np.trace(empirical) - 1.0) < 0.3
    assert abs(np.trace(crb(anchors, point, sigma**2)) / np.trace(empirical) - 1.0) < 0.3
    assert 0.5 < nees.mean() < 2.0
    assert np.linalg.norm(errors.mean(axis=0)) < 3.0 * np.sqrt(np.trace(empirical) / len(errors)) + 0.01


def test_robust_without_variances_estimates_them_from_the_residuals() -> None:
    point = np.array([0.5, -1.0, 0.3])
    anchors = spread_anchors(np.random.default_rng(21), 8)
    rng = np.random.default_rng(6)
    truth = ranges_to(point, anchors)
    errors, covs = [], []
    for _ in range(400):
        res = locate(anchors, truth + rng.normal(scale=0.03, size=8))
        errors.append(res.position - point)
        covs.append(res.covariance)
    errors = np.array(errors)
    assert abs(np.trace(np.mean(covs, axis=0)) / np.trace(np.cov(errors.T)) - 1.0) < 0.3
    assert rms(errors) < 1.1 * np.sqrt(np.trace(crb(anchors, point, 0.03**2)))


def test_ls_covariance_propagation_is_consistent_and_no_better_than_the_bound() -> None:
    point = np.array([20.2, -0.2, 0.5])
    anchors = tunnel_anchors_ahead(20.0)
    sigma = 0.01 * ranges_to(point, anchors)
    errors, cov, nees = monte_carlo("ls", point, anchors, sigma, trials=600, seed=7)
    assert abs(np.trace(cov) / np.trace(np.cov(errors.T)) - 1.0) < 0.3
    assert 0.5 < nees.mean() < 2.0
    assert np.trace(cov) >= np.trace(crb(anchors, point, sigma**2))


def test_ls_estimated_variance_without_variances() -> None:
    rng = np.random.default_rng(9)
    anchors = spread_anchors(rng, 4)
    point = np.array([0.3, 0.2, -0.1])
    r = ranges_to(point, anchors) + 0.01
    res = locate(anchors, r, method="ls")
    ref = locate(anchors, r, np.full(4, solver.DEFAULT_RANGE_VARIANCE), method="ls")
    np.testing.assert_allclose(res.covariance, ref.covariance)
    anchors = spread_anchors(rng, 10)
    for method in METHODS:
        res = locate(anchors, ranges_to(point, anchors), method=method)
        assert np.all(np.diag(res.covariance) > 0.0)


# --- coplanar and collinear anchors -----------------------------------------------------------


def test_coplanar_anchors_give_ls_and_centroids_a_huge_variance_normal_to_their_plane() -> None:
    anchors = roof_anchors()
    point = np.array([4.0, 0.3, 0.5])
    res = locate(anchors, ranges_to(point, anchors), np.full(5, 1e-4), method="ls")
    assert res.rank == 2
    np.testing.assert_allclose(res.position[:2], point[:2], atol=1e-7)
    assert res.covariance[2, 2] >= solver.UNOBSERVABLE_VARIANCE
    assert np.all(np.diag(res.covariance)[:2] < 1e-2)
    assert np.isfinite(res.residual)
    more = np.vstack([anchors, [[6.0, -2.0, ROOF_Z], [8.0, 2.0, ROOF_Z]]])
    for method in ("weighted_centroid", "centroid"):
        for a in (anchors, more):
            wc = locate(a, ranges_to(point, a), method=method)
            assert wc.rank == 2 and wc.covariance[2, 2] >= solver.UNOBSERVABLE_VARIANCE
            np.testing.assert_allclose(wc.position[:2], point[:2], atol=1e-7)


def test_coplanar_anchors_robust_takes_the_side_of_the_workspace_or_map_origin() -> None:
    anchors = roof_anchors()
    below = np.array([4.0, 0.3, 0.5])
    res = locate(anchors, ranges_to(below, anchors), np.full(5, 1e-4), workspace=TUNNEL)
    np.testing.assert_allclose(res.position, below, atol=1e-6)
    assert res.rank == 3 and res.in_workspace
    assert res.covariance[2, 2] < 1e-2
    res = locate(anchors, ranges_to(below, anchors), np.full(5, 1e-4))
    np.testing.assert_allclose(res.position, below, atol=1e-6)
    above = np.array([4.0, 0.3, 5.0])
    box = (np.array([0.0, -3.0, 3.0]), np.array([10.0, 3.0, 6.0]))
    for method in ("robust", "trilateration"):
        res = locate(anchors, ranges_to(above, anchors), np.full(5, 1e-4), method=method, workspace=box)
        np.testing.assert_allclose(res.position, above, atol=1e-6)


@pytest.mark.parametrize("jitter", [0.0, 0.01, 0.05])
@pytest.mark.parametrize("with_variances", [True, False])
def test_robust_never_returns_the_mirror_of_roof_anchors_with_a_workspace(jitter: float, with_variances: bool) -> None:
    """All anchors in (or within a few cm of) the roof plane; points anywhere below, down from
    0.3 m under the roof, with noisy ranges and, where enough anchors can outvote it (five with
    variances, seven without), now and then a wrong one. Exactly coplanar anchors: the result is
    never above their plane. Jittered ones: wherever the ranges determine the height (its bound
    at most a quarter of the depth under the roof, so that the mirror is a distinct solution), the
    result is nearer the point than its mirror."""
    rng = np.random.default_rng(40)
    base = np.array([[x, y, ROOF_Z] for x in (2.0, 5.0, 8.0, 11.0) for y in (-2.0, 0.5, 2.2)])
    checked = 0
    for trial in range(300):
        n = int(rng.integers(4, 9))
        anchors = base[rng.choice(len(base), n, replace=False)]
        while np.linalg.svd(anchors - anchors.mean(axis=0), compute_uv=False)[1] < 1.0:  # not collinear
            anchors = base[rng.choice(len(base), n, replace=False)]
        anchors = anchors + np.c_[np.zeros((n, 2)), rng.normal(0, jitter, n)]
        point = np.array([rng.uniform(1.0, 12.0), rng.uniform(-2.4, 2.4), rng.uniform(0.05, ROOF_Z - 0.3)])
        sigma = rng.uniform(0.005, 0.03, n)
        r = ranges_to(point, anchors) + rng.normal(scale=sigma)
        good = np.ones(n, dtype=bool)
        if trial % 5 == 0 and n >= (5 if with_variances else 7):  # a wrong range the others can outvote
            k = rng.integers(n)
            r[k] += rng.uniform(0.3, 1.0)
            good[k] = False
        res = locate(anchors, r, sigma**2 if with_variances else None, workspace=TUNNEL)
        if jitter == 0.0:
            assert res.position[2] <= ROOF_Z + 1e-9, (trial, res.position, point)
            continue
        depth = anchors[:, 2].mean() - point[2]
        if np.sqrt(crb(anchors[good], point, sigma[good] ** 2)[2, 2]) > depth / 4:
            continue
        checked += 1
        mirror = point.copy()
        mirror[2] += 2 * depth
        assert np.linalg.norm(res.position - point) < np.linalg.norm(res.position - mirror), (
            trial,
            res.position,
            point,
        )
    assert jitter == 0.0 or checked > 200


def test_collinear_anchors_do_not_crash() -> None:
    anchors = np.outer(np.arange(5.0), [1.0, 0.0, 0.0]) + np.array([1.0, 2.45, 1.5])
    point = np.array([2.0, 0.0, 0.5])
    for method in METHODS:
        res = locate(anchors, ranges_to(point, anchors), method=method, workspace=TUNNEL)
        assert res.rank < 3
        assert np.max(np.linalg.eigvalsh(res.covariance)) >= solver.UNOBSERVABLE_VARIANCE
        assert abs(res.position[0] - point[0]) < 1e-6


def test_workspace_flags_results_outside_it() -> None:
    rng = np.random.default_rng(2)
    anchors = spread_anchors(rng, 6)
    point = np.array([1.0, 1.0, 1.0])
    r = ranges_to(point, anchors)
    inside = (np.array([0.0, 0.0, 0.0]), np.array([2.0, 2.0, 2.0]))
    near = (np.array([1.3, 0.0, 0.0]), np.array([2.0, 2.0, 2.0]))
    away = (np.array([1.6, 0.0, 0.0]), np.array([2.0, 2.0, 2.0]))
    for method in METHODS:
        assert locate(anchors, r, method=method, workspace=inside).in_workspace
        assert locate(anchors, r, method=method, workspace=near).in_workspace
        assert not locate(anchors, r, method=method, workspace=away).in_workspace
        assert locate(anchors, r, method=method).in_workspace


# --- bad input --------------------------------------------------------------------------------

GOOD_ANCHORS = np.array([[0.0, 0, 0], [4, 0, 0], [0, 4, 0], [0, 0, 3], [2, 2, 2]])
GOOD_RANGES = np.array([2.0, 3.0, 3.0, 2.5, 1.8])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"anchors": GOOD_ANCHORS[:, :2]}, r"anchors must have shape \(N, 3\), got \(5, 2\)"),
        ({"anchors": GOOD_ANCHORS.ravel()}, r"anchors must have shape \(N, 3\), got \(15,\)"),
        ({"ranges": GOOD_RANGES[:4]}, r"ranges must have shape \(5,\) to match 5 anchors, got \(4,\)"),
        ({"ranges": GOOD_RANGES[:, None]}, r"got \(5, 1\)"),
        (
            {"anchors": GOOD_ANCHORS[:3], "ranges": GOOD_RANGES[:3], "method": "ls"},
            "'ls' needs at least 4 anchors, got 3",
        ),
        ({"anchors": GOOD_ANCHORS[:3], "ranges": GOOD_RANGES[:3], "method": "robust"}, "'robust' needs at least 4"),
        ({"method": "wls"}, "unknown method 'wls'; valid methods are 'robust', 'ls'"),
        ({"anchors": GOOD_ANCHORS[:3], "ranges": GOOD_RANGES[:3], "method": "centroid"}, "needs at least 4"),
        (
            {"anchors": GOOD_ANCHORS[:2], "ranges": GOOD_RANGES[:2], "method": "trilateration"},
            "at least 3 anchors, got 2",
        ),
        ({"anchors": np.zeros((0, 3)), "ranges": np.zeros(0)}, "needs at least 4 anchors, got 0"),
        ({"anchors": np.where(np.eye(5, 3, k=1) > 0, np.nan, GOOD_ANCHORS)}, r"anchors\[0\] .* is not finite"),
        ({"anchors": np.where(np.eye(5, 3, k=-3) > 0, np.inf, GOOD_ANCHORS)}, r"anchors\[3\] .* is not finite"),
        ({"anchors": np.ones((5, 3))}, "all 5 anchors coincide"),
        ({"ranges": np.array([2.0, 3.0, np.inf, 2.5, 1.8])}, r"ranges\[2\] = inf is not finite"),
        ({"ranges": np.array([2.0, 3.0, 3.0, -0.5, 1.8])}, r"ranges\[3\] = -0.5 is negative"),
        ({"ranges": np.array([2.0, np.nan, 3.0, 2.5, 1.8])}, r"ranges\[1\] = nan is not finite"),
        ({"variances": np.ones(4)}, r"variances must have shape \(5,\)"),
        ({"variances": np.array([1.0, 1.0, 0.0, 1.0, 1.0])}, r"variances\[2\] = 0.0 is not positive"),
        ({"variances": np.array([1.0, -1.0, 1.0, 1.0, 1.0])}, r"variances\[1\] = -1.0 is not positive"),
        ({"variances": np.array([1.0, 1.0, 1.0, 1.0, np.nan])}, r"variances\[4\] = nan is not finite"),
        ({"variances": np.array([1.0, 1.0, 1.0, np.inf, 1.0])}, r"variances\[3\] = inf is not finite"),
        ({"method": "gauss"}, "unknown method 'gauss'; valid methods are 'robust', 'ls', 'weighted_centroid'"),
        ({"method": None}, "unknown method None"),
        ({"ranges": ["a", 1, 2, 3, 4]}, "ranges must be numeric"),
        ({"anchors": [[0, 0, "x"]] * 5}, "anchors must be numeric"),
        ({"variances": ["v"] * 5}, "variances must be numeric"),
        ({"workspace": (np.zeros(3), np.ones(2))}, "workspace must be"),
        ({"workspace": (np.ones(3), np.zeros(3))}, "lo must be below hi"),
        ({"workspace": (np.zeros(3), np.array([1.0, np.nan, 1.0]))}, "workspace must be finite"),
    ],
)
@pytest.mark.parametrize("method", METHODS)
def test_bad_input_raises_solver_error_naming_the_fault(kwargs: dict, match: str, method: str) -> None:
    args = {"anchors": GOOD_ANCHORS, "ranges": GOOD_RANGES, "variances": None, "method": method}
    args.update(kwargs)
    if "needs at least" in match and "method" not in kwargs and method == "trilateration":
        args["anchors"], args["ranges"] = args["anchors"][:2], args["ranges"][:2]
        match = "at least 3 anchors"
    with pytest.raises(SolverError, match=match):
        locate(**args)
    assert issubclass(SolverError, ValueError)


@pytest.mark.parametrize(
    ("args", "match"),
    [
        ((GOOD_ANCHORS[:, :2], np.zeros(3), 1.0), r"anchors must have shape \(N, 3\)"),
        ((GOOD_ANCHORS, np.zeros(2), 1.0), r"position must have shape \(3,\)"),
        ((GOOD_ANCHORS, np.array([0.0, np.nan, 0.0]), 1.0), r"position\[1\] = nan is not finite"),
        ((GOOD_ANCHORS, np.ones(3), np.ones(4)), r"variances must have shape \(5,\)"),
        ((GOOD_ANCHORS, np.ones(3), 0.0), r"variances\[0\] = 0.0 is not positive"),
        ((GOOD_ANCHORS, np.ones(3), "x"), "variances must be numeric"),
        ((GOOD_ANCHORS, np.zeros(3), 1.0), r"position coincides with anchors\[0\]"),
    ],
)
def test_crb_bad_input_raises_solver_error(args: tuple, match: str) -> None:
    with pytest.raises(SolverError, match=match):
        crb(*args)


def test_deletion_gate_is_students_t_at_the_normal_gates_p() -> None:
    from math import erfc, sqrt

    from scipy.special import stdtrit

    p = erfc(robust.GATE / sqrt(2.0))
    expected = [float(stdtrit(dof, 1.0 - p / 2.0)) for dof in range(1, len(robust.T_GATE) + 1)]
    np.testing.assert_allclose(robust.T_GATE, expected, rtol=1e-3)


@pytest.mark.parametrize("weighted", [True, False])
def test_float_refinement_takes_the_numpy_steps(weighted: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    """Few anchors are refined on Python floats; the numpy loop (used for many) takes the same steps."""
    rng = np.random.default_rng(21)
    for _ in range(200):
        n = int(rng.integers(4, 9))
        anchors = spread_anchors(rng, n)
        point = rng.uniform(-8.0, 8.0, 3)
        sigma = rng.uniform(0.01, 0.3, n)
        rho = np.abs(ranges_to(point, anchors) + rng.normal(0.0, 1.0, n) * sigma)
        inv_var = 1.0 / sigma**2 if weighted else None
        start = point + rng.normal(0.0, 1.0, 3)
        for iterations in (1, 2, robust.GN_ITERATIONS):
            fast = robust._refine(start, anchors, rho, inv_var, False, iterations)
            monkeypatch.setattr(robust, "FLOAT_REFINE_MAX_ANCHORS", 0)
            slow = robust._refine(start, anchors, rho, inv_var, False, iterations)
            monkeypatch.undo()
            np.testing.assert_allclose(fast, slow, rtol=0, atol=1e-9)


def test_cached_anchor_geometry_follows_the_anchors() -> None:
    """Solving again with changed anchors (the same array edited in place) uses the new anchors."""
    anchors = roof_anchors().copy()
    anchors[:, 2] += np.array([0.0, 0.4, -0.3, 0.2, 0.5])
    point = np.array([5.0, 0.3, 1.0])
    first = locate(anchors, ranges_to(point, anchors))
    anchors[:, 0] += 1.0
    second = locate(anchors, ranges_to(point, anchors))
    np.testing.assert_allclose(first.position, point, atol=1e-6)
    np.testing.assert_allclose(second.position, point, atol=1e-6)


def test_range_sensitivity_matches_finite_differences_at_the_optimum(monkeypatch: pytest.MonkeyPatch) -> None:
    """Implicit differentiation of "robust" against central differences of a fully converged solve
    (tolerance and iteration cap opened up), with and without Huber-capped ranges."""
    monkeypatch.setattr(robust, "GN_TOLERANCE", 1e-13)
    monkeypatch.setattr(robust, "GN_RELATIVE_TOLERANCE", 0.0)
    refine = robust._refine

    def to_convergence(x, a, rho, inv_var, huber, iterations=robust.GN_ITERATIONS):  # the mirror probe keeps its 3
        return refine(x, a, rho, inv_var, huber, 200 if iterations == robust.GN_ITERATIONS else iterations)

    monkeypatch.setattr(robust, "_refine", to_convergence)
    rng = np.random.default_rng(8)
    capped = 0
    for _ in range(60):
        anchors = spread_anchors(rng, 7)
        point = rng.uniform(-4.0, 4.0, 3)
        sigma = rng.uniform(0.01, 0.1, 7)
        rho = ranges_to(point, anchors) + rng.normal(0.0, 1.0, 7) * sigma * 1.8
        res = locate(anchors, rho, sigma**2)
        z = (ranges_to(res.position, anchors) - rho) / sigma
        capped += int(np.any(np.abs(z) > robust.HUBER_K))
        L = solver.range_sensitivity(anchors, rho, sigma**2, res)
        h = 1e-6
        up = solver.locate_batch(anchors, rho + h * np.eye(7), sigma**2)
        down = solver.locate_batch(anchors, rho - h * np.eye(7), sigma**2)
        fd = (np.array([u.position for u in up]) - np.array([d.position for d in down])).T / (2 * h)
        np.testing.assert_allclose(L, fd, atol=1e-4)
    assert capped > 0
    assert solver.range_sensitivity(anchors, rho, sigma**2, locate(anchors, rho, sigma**2, method="ls")) is None
