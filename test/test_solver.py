"""Range multilateration: exact recovery, statistical consistency, degenerate geometry, input checks."""

from __future__ import annotations

import numpy as np
import pytest

from minebl_ros.core import solver
from minebl_ros.core.solver import LocateResult, SolverError, locate

METHODS = ("ls", "wls", "wcentroid")
TUNNEL = (np.array([0.0, -2.5, 0.0]), np.array([40.0, 2.5, 3.0]))


def spread_anchors(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.uniform([-6.0, -6.0, -3.0], [6.0, 6.0, 3.0], size=(n, 3))


def tunnel_anchors_ahead(x: float) -> np.ndarray:
    """Anchors 2.5..8 m ahead of x on both walls and the roof, as the camera sees them."""
    return np.array(
        [
            [x + 2.9, 2.45, 2.6],
            [x + 3.9, -2.45, 1.3],
            [x + 4.8, 0.0, 2.95],
            [x + 5.8, 2.45, 2.2],
            [x + 6.7, -2.45, 1.0],
            [x + 7.7, 2.45, 1.6],
        ]
    )


def ranges_to(point: np.ndarray, anchors: np.ndarray) -> np.ndarray:
    return np.linalg.norm(anchors - point, axis=1)


def crlb(point: np.ndarray, anchors: np.ndarray, variances: np.ndarray) -> np.ndarray:
    u = (point - anchors) / ranges_to(point, anchors)[:, None]
    return np.linalg.inv((u / variances[:, None]).T @ u)


def monte_carlo(
    method: str, point: np.ndarray, anchors: np.ndarray, sigma: np.ndarray, trials: int, seed: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Errors (T, 3), mean reported covariance and per-trial NEES / 3."""
    rng = np.random.default_rng(seed)
    truth = ranges_to(point, anchors)
    errors, covs, nees = [], [], []
    for _ in range(trials):
        res = locate(anchors, truth + rng.normal(scale=sigma), sigma**2, method=method)
        e = res.position - point
        errors.append(e)
        covs.append(res.covariance)
        nees.append(e @ np.linalg.solve(res.covariance, e) / 3.0)
    return np.array(errors), np.mean(covs, axis=0), np.array(nees)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("with_variances", [True, False])
def test_noiseless_ranges_recover_the_point_exactly(method: str, with_variances: bool) -> None:
    rng = np.random.default_rng(11)
    for n in (4, 5, 8, 12):
        anchors = spread_anchors(rng, n) + np.array([100.0, -40.0, 5.0])
        point = anchors.mean(axis=0) + rng.uniform(-3.0, 3.0, 3)
        var = rng.uniform(1e-4, 1e-3, n) if with_variances else None
        res = locate(anchors, ranges_to(point, anchors), var, method=method)
        assert isinstance(res, LocateResult)
        np.testing.assert_allclose(res.position, point, atol=1e-7)
        assert res.residual < 1e-7
        assert res.method == method and res.num_anchors == n and res.rank == 3
        assert res.inliers.shape == (n,) and res.inliers.all()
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


def test_wls_covariance_matches_monte_carlo_and_the_cramer_rao_bound() -> None:
    point = np.array([10.2, 0.1, 0.5])
    anchors = tunnel_anchors_ahead(10.0)
    sigma = 0.01 * ranges_to(point, anchors)
    errors, cov, nees = monte_carlo("wls", point, anchors, sigma, trials=600, seed=5)
    empirical = np.cov(errors.T)
    bound = crlb(point, anchors, sigma**2)
    assert abs(np.trace(cov) / np.trace(empirical) - 1.0) < 0.3
    assert abs(np.trace(bound) / np.trace(empirical) - 1.0) < 0.3
    assert 0.5 < nees.mean() < 2.0
    assert np.linalg.norm(errors.mean(axis=0)) < 3.0 * np.sqrt(np.trace(empirical) / len(errors)) + 0.01


def test_wls_is_consistent_on_random_geometry() -> None:
    rng = np.random.default_rng(21)
    anchors = spread_anchors(rng, 7)
    point = np.array([0.5, -1.0, 0.3])
    sigma = rng.uniform(0.01, 0.05, 7)
    errors, cov, nees = monte_carlo("wls", point, anchors, sigma, trials=500, seed=6)
    assert abs(np.trace(cov) / np.trace(np.cov(errors.T)) - 1.0) < 0.3
    assert 0.5 < nees.mean() < 2.0


def test_ls_covariance_propagation_is_consistent_and_no_better_than_wls() -> None:
    point = np.array([20.2, -0.2, 0.5])
    anchors = tunnel_anchors_ahead(20.0)
    sigma = 0.01 * ranges_to(point, anchors)
    errors, cov, nees = monte_carlo("ls", point, anchors, sigma, trials=600, seed=7)
    assert abs(np.trace(cov) / np.trace(np.cov(errors.T)) - 1.0) < 0.3
    assert 0.5 < nees.mean() < 2.0
    assert np.trace(cov) >= np.trace(crlb(point, anchors, sigma**2))


def test_wcentroid_covariance_is_conservative() -> None:
    point = np.array([10.2, 0.1, 0.5])
    anchors = tunnel_anchors_ahead(10.0)
    sigma = np.full(6, 0.03)
    errors, cov, nees = monte_carlo("wcentroid", point, anchors, sigma, trials=300, seed=8)
    assert np.trace(cov) >= np.trace(np.cov(errors.T))
    assert nees.mean() < 1.0


def test_wcentroid_caps_subsets_deterministically() -> None:
    rng = np.random.default_rng(4)
    anchors = spread_anchors(rng, 14)
    assert solver.comb(14, 4) > solver.MAX_SUBSETS
    ranges = ranges_to(np.zeros(3), anchors) + rng.normal(scale=0.02, size=14)
    first = locate(anchors, ranges, method="wcentroid")
    second = locate(anchors, ranges, method="wcentroid")
    np.testing.assert_array_equal(first.position, second.position)
    assert np.linalg.norm(first.position) < 0.1
    assert len(solver._subsets(14)) == solver.MAX_SUBSETS


def test_estimated_variance_without_variances() -> None:
    rng = np.random.default_rng(9)
    anchors = spread_anchors(rng, 4)
    point = np.array([0.3, 0.2, -0.1])
    res = locate(anchors, ranges_to(point, anchors) + 0.01, method="ls")
    ref = locate(anchors, ranges_to(point, anchors) + 0.01, np.full(4, solver.DEFAULT_RANGE_VARIANCE))
    np.testing.assert_allclose(res.covariance, ref.covariance)
    anchors = spread_anchors(rng, 10)
    for method in METHODS:
        res = locate(anchors, ranges_to(point, anchors), method=method)
        assert np.all(np.diag(res.covariance) > 0.0)


def roof_anchors() -> np.ndarray:
    return np.array([[3.0, -1.0, 2.95], [5.0, 1.0, 2.95], [7.0, 0.0, 2.95], [9.0, -1.5, 2.95], [4.0, 2.0, 2.95]])


def test_coplanar_anchors_give_ls_a_huge_variance_normal_to_their_plane() -> None:
    anchors = roof_anchors()
    point = np.array([4.0, 0.3, 0.5])
    res = locate(anchors, ranges_to(point, anchors), np.full(5, 1e-4), method="ls")
    assert res.rank == 2
    np.testing.assert_allclose(res.position[:2], point[:2], atol=1e-7)
    assert res.covariance[2, 2] >= solver.UNOBSERVABLE_VARIANCE
    assert np.all(np.diag(res.covariance)[:2] < 1e-2)
    assert np.isfinite(res.residual)
    wc = locate(anchors, ranges_to(point, anchors), method="wcentroid")
    assert wc.rank == 2 and wc.covariance[2, 2] >= solver.UNOBSERVABLE_VARIANCE


def test_coplanar_anchors_wls_takes_the_side_of_the_workspace_or_map_origin() -> None:
    anchors = roof_anchors()
    below = np.array([4.0, 0.3, 0.5])
    res = locate(anchors, ranges_to(below, anchors), np.full(5, 1e-4), method="wls", workspace=TUNNEL)
    np.testing.assert_allclose(res.position, below, atol=1e-6)
    assert res.rank == 3 and res.in_workspace
    assert res.covariance[2, 2] < 1e-2
    res = locate(anchors, ranges_to(below, anchors), np.full(5, 1e-4), method="wls")
    np.testing.assert_allclose(res.position, below, atol=1e-6)
    above = np.array([4.0, 0.3, 5.0])
    box = (np.array([0.0, -3.0, 3.0]), np.array([10.0, 3.0, 6.0]))
    res = locate(anchors, ranges_to(above, anchors), np.full(5, 1e-4), method="wls", workspace=box)
    np.testing.assert_allclose(res.position, above, atol=1e-6)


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
    assert locate(anchors, r, workspace=inside).in_workspace
    assert locate(anchors, r, workspace=near).in_workspace
    assert not locate(anchors, r, workspace=away).in_workspace
    assert locate(anchors, r).in_workspace


GOOD_ANCHORS = np.array([[0.0, 0, 0], [4, 0, 0], [0, 4, 0], [0, 0, 3], [2, 2, 2]])
GOOD_RANGES = np.array([2.0, 3.0, 3.0, 2.5, 1.8])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"anchors": GOOD_ANCHORS[:, :2]}, r"anchors must have shape \(N, 3\), got \(5, 2\)"),
        ({"ranges": GOOD_RANGES[:4]}, r"ranges must have shape \(5,\) to match 5 anchors, got \(4,\)"),
        ({"ranges": GOOD_RANGES[:, None]}, r"got \(5, 1\)"),
        ({"anchors": GOOD_ANCHORS[:3], "ranges": GOOD_RANGES[:3]}, "'ls' needs at least 4 anchors, got 3"),
        ({"anchors": GOOD_ANCHORS[:3], "ranges": GOOD_RANGES[:3], "method": "wls"}, "'wls' needs at least 4"),
        (
            {"anchors": np.where(np.eye(5, 3, k=1) > 0, np.nan, GOOD_ANCHORS)},
            r"anchors\[0\] .* is not finite",
        ),
        ({"ranges": np.array([2.0, 3.0, np.inf, 2.5, 1.8])}, r"ranges\[2\] = inf is not finite"),
        ({"ranges": np.array([2.0, 3.0, 3.0, -0.5, 1.8])}, r"ranges\[3\] = -0.5 is negative"),
        ({"variances": np.ones(4)}, r"variances must have shape \(5,\)"),
        ({"variances": np.array([1.0, 1.0, 0.0, 1.0, 1.0])}, r"variances\[2\] = 0.0 is not positive"),
        ({"variances": np.array([1.0, -1.0, 1.0, 1.0, 1.0])}, r"variances\[1\] = -1.0 is not positive"),
        ({"variances": np.array([1.0, 1.0, 1.0, 1.0, np.nan])}, r"variances\[4\] = nan is not finite"),
        ({"method": "gauss"}, "unknown method 'gauss'; valid methods are 'ls', 'wls', 'wcentroid'"),
        ({"ranges": ["a", 1, 2, 3, 4]}, "ranges must be numeric"),
        ({"workspace": (np.zeros(3), np.ones(2))}, "workspace must be"),
        ({"workspace": (np.ones(3), np.zeros(3))}, "lo must be below hi"),
        ({"workspace": (np.zeros(3), np.array([1.0, np.nan, 1.0]))}, "workspace must be finite"),
    ],
)
def test_bad_input_raises_solver_error_naming_the_fault(kwargs: dict, match: str) -> None:
    args = {"anchors": GOOD_ANCHORS, "ranges": GOOD_RANGES, "variances": None, "method": "ls"}
    args.update(kwargs)
    with pytest.raises(SolverError, match=match):
        locate(**args)
    assert issubclass(SolverError, ValueError)
