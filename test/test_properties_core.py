"""Property-based tests (hypothesis) of the ROS-free core.

- ``locate`` is equivariant under rigid motions of the whole scene (anchors and point move together,
  the fix moves with them), for every method; invariant to the order of the anchors with noisy
  ranges for "robust" (the default), with exact ranges for the closed forms (CLOSED_FORM_METHODS);
- no input makes ``locate``, ``AnchorMap.from_flat``, ``CameraIntrinsics`` or ``measure_nodes`` raise
  anything but their documented ValueError subclass (SolverError, AnchorMapError, CameraModelError,
  RangingError).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from scipy.spatial.transform import Rotation

from minebl_ros.core.anchors import AnchorMap, AnchorMapError
from minebl_ros.core.camera_model import CameraIntrinsics, CameraModelError
from minebl_ros.core.ranging import RangingError, RangingParams, measure_nodes
from minebl_ros.core.solver import METHODS, SolverError, locate

SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])

coord = st.floats(-20.0, 20.0, allow_nan=False, allow_infinity=False)


@st.composite
def scenes(draw):
    """A located point and 5 to 8 anchors around it, spread in 3-D, with noisy ranges and their variances."""
    n = draw(st.integers(5, 8))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    point = np.array([draw(coord), draw(coord), draw(coord)])
    anchors = point + rng.uniform(-8.0, 8.0, size=(n, 3))
    d = np.linalg.norm(anchors - point, axis=1)
    assume(d.min() > 1.0)
    centred = anchors - anchors.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False)
    assume(sv[-1] > 1.0)  # well spread: no near-plane or near-line anchor sets (unique, mirror-free fix)
    sigma = rng.uniform(0.005, 0.05, size=n)
    ranges = d + rng.normal(size=n) * sigma
    return anchors, ranges, sigma**2


rotations = st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1)).filter(
    lambda q: np.linalg.norm(q) > 0.1
)


@pytest.mark.parametrize("method", list(METHODS))
@SETTINGS
@given(scene=scenes(), q=rotations, t=st.tuples(coord, coord, coord))
def test_locate_moves_with_a_rigid_motion_of_the_scene(method, scene, q, t) -> None:
    anchors, ranges, var = scene
    R = Rotation.from_quat(np.asarray(q) / np.linalg.norm(q)).as_matrix()
    moved = anchors @ R.T + np.asarray(t)
    a = locate(anchors, ranges, var, method=method)
    b = locate(moved, ranges, var, method=method)
    scale = 1e-6 * (1.0 + np.abs(anchors).max() + np.linalg.norm(t))
    np.testing.assert_allclose(b.position, R @ a.position + np.asarray(t), atol=1e-5 + scale)
    np.testing.assert_allclose(b.covariance, R @ a.covariance @ R.T, atol=1e-4 * np.abs(a.covariance).max())
    assert b.inliers.tolist() == a.inliers.tolist()
    assert b.residual == pytest.approx(a.residual, rel=1e-5, abs=1e-9)


CLOSED_FORM_METHODS = ("ls", "centroid", "weighted_centroid", "trilateration")
"""Order matters to these with noisy ranges, by construction: the paper's Eq. 9-11 (and the centroids
of its groups) subtract a reference anchor's equation from the others, unweighted; the VLC paper's
trilateration places a triple's first anchor at the origin and, when noisy spheres miss each other,
clips z^2 < 0 to the tangent point, which depends on that anchor. With exact ranges all agree."""


@pytest.mark.parametrize("method", [m for m in METHODS if m not in CLOSED_FORM_METHODS])
@SETTINGS
@given(scene=scenes(), data=st.data())
def test_locate_ignores_the_order_of_the_anchors(method, scene, data) -> None:
    anchors, ranges, var = scene
    perm = np.array(data.draw(st.permutations(range(len(anchors)))))
    a = locate(anchors, ranges, var, method=method)
    b = locate(anchors[perm], ranges[perm], var[perm], method=method)
    np.testing.assert_allclose(b.position, a.position, atol=1e-6)
    np.testing.assert_allclose(b.covariance, a.covariance, rtol=1e-4, atol=1e-10)
    assert b.inliers.tolist() == a.inliers[perm].tolist()


@pytest.mark.parametrize("method", CLOSED_FORM_METHODS)
@SETTINGS
@given(scene=scenes(), data=st.data())
def test_closed_forms_ignore_order_with_exact_ranges(method, scene, data) -> None:
    anchors, _, var = scene
    point = anchors.mean(axis=0) + data.draw(st.tuples(coord, coord, coord).map(np.array)) * 0.1
    exact = np.linalg.norm(anchors - point, axis=1)
    perm = np.array(data.draw(st.permutations(range(len(anchors)))))
    a = locate(anchors, exact, var, method=method)
    b = locate(anchors[perm], exact[perm], var[perm], method=method)
    np.testing.assert_allclose(a.position, point, atol=1e-6)
    np.testing.assert_allclose(b.position, a.position, atol=1e-6)


# ---------------------------------------------------------------------------------------------
# No input raises anything but the documented ValueError subclass.

wild = st.floats(allow_nan=True, allow_infinity=True, width=64)
wild_arrays = hnp.arrays(
    np.float64,
    st.one_of(hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=6), st.just((5, 3))),
    elements=st.one_of(wild, st.floats(-10, 10)),
)


@FUZZ
@given(
    anchors=st.one_of(wild_arrays, hnp.arrays(np.float64, st.tuples(st.integers(0, 7), st.just(3)), elements=wild)),
    ranges=st.one_of(wild_arrays, st.lists(wild, max_size=8)),
    variances=st.one_of(st.none(), wild_arrays, st.lists(wild, max_size=8)),
    method=st.one_of(st.sampled_from(list(METHODS) + ["wls", "nope", ""]), st.integers()),
    workspace=st.one_of(st.none(), st.tuples(st.lists(wild, max_size=4), st.lists(wild, max_size=4))),
)
def test_locate_raises_only_solver_error(anchors, ranges, variances, method, workspace) -> None:
    try:
        fix = locate(anchors, ranges, variances, method=method, workspace=workspace)
    except SolverError:
        return
    assert fix.position.shape == (3,) and fix.covariance.shape == (3, 3)
    assert np.all(np.isfinite(fix.position)), f"{fix.method} returned {fix.position} without raising"


@FUZZ
@given(
    ids=st.lists(st.one_of(st.text(max_size=4), st.sampled_from(["A1", "A2", "A3", "A4", "A5"])), max_size=7),
    flat=st.lists(st.one_of(wild, st.floats(-50, 50), st.text(max_size=2)), max_size=22),
    radius=st.one_of(wild, st.floats(0.001, 1.0)),
)
def test_anchor_map_raises_only_anchor_map_error(ids, flat, radius) -> None:
    try:
        amap = AnchorMap.from_flat(ids, flat, radius=radius)
    except AnchorMapError:
        return
    assert len(amap) == len(ids) >= 4
    assert np.all(np.isfinite(amap.positions))


@FUZZ
@given(
    w=st.integers(-5, 5000),
    h=st.integers(-5, 5000),
    fx=wild,
    fy=wild,
    cx=wild,
    cy=wild,
    dist=st.lists(wild, max_size=7),
)
def test_camera_intrinsics_raise_only_camera_model_error(w, h, fx, fy, cx, cy, dist) -> None:
    try:
        intr = CameraIntrinsics(w, h, fx, fy, cx, cy, tuple(dist))
    except CameraModelError:
        return
    assert intr.width > 0 and intr.height > 0 and intr.fx > 0 and intr.fy > 0
    assert np.all(np.isfinite(intr.K))


NAN = float("nan")
INTR = CameraIntrinsics(64, 48, 40.0, 40.0, 31.5, 23.5)


@FUZZ
@given(
    dets=st.lists(st.tuples(wild, wild, wild), max_size=4),
    depth=st.one_of(
        hnp.arrays(np.float32, st.just((48, 64)), elements=st.one_of(st.floats(0.125, 12.0, width=32), st.just(NAN))),
        hnp.arrays(np.float32, st.just((48, 64)), elements=st.floats(width=32)),
        hnp.arrays(np.float64, hnp.array_shapes(min_dims=1, max_dims=3, max_side=8), elements=st.floats(0, 5)),
    ),
)
def test_measure_nodes_raises_only_ranging_error(dets, depth) -> None:
    try:
        out = measure_nodes(dets, depth, INTR, RangingParams())
    except RangingError:
        return
    assert len(out) == len(dets)
    for m in out:
        if m is not None:
            assert np.all(np.isfinite(m.position)) and np.all(np.isfinite(m.covariance))
