"""Large anchor maps: a 10,000-anchor mine is checked, indexed and used without any N x N array.

The memory and complexity properties are asserted here (peak Python allocation, pairs held);
the timings (parameter call, per-frame cost against a 40-anchor map) are measured in the benchmark.
"""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest
from test_association import camera, synth

from minebl_ros.core.anchors import AnchorMap, AnchorMapError, degeneracy
from minebl_ros.core.association import AnchorIdentifier, identify_tracked
from minebl_ros.core.global_search import MapIndex
from minebl_ros.core.identification import IdentifierConfig
from minebl_ros.core.types import PosePrior
from minebl_ros.sim.layouts import N, long_mine  # the 5 km drift the large-map benchmark uses

MB = 1e6


def peak_mb(fn):
    """(fn's result, the peak of Python allocations while it ran, MB)."""
    tracemalloc.start()
    try:
        out = fn()
        return out, tracemalloc.get_traced_memory()[1] / MB
    finally:
        tracemalloc.stop()


def test_a_10000_anchor_map_is_checked_without_an_n_by_n_array() -> None:
    amap = long_mine()
    flat = amap.positions.ravel().tolist()
    (m, deg), peak = peak_mb(lambda: (AnchorMap.from_flat(amap.ids, flat), degeneracy(amap.positions)))
    assert len(m) == N and deg.singular_values[0] > 1000  # (a 5 km drift is "coplanar" by the relative test)
    assert peak < 50, f"{peak:.0f} MB to check {N} anchors (an N x N x 3 distance tensor is 2400 MB)"
    assert "A00003" in m.ids and "B1" not in m.ids and m.index("A09999") == N - 1


def test_two_anchors_at_one_position_in_a_large_map_are_named() -> None:
    pos = long_mine().positions.copy()
    pos[7777] = pos[1234] + [0.0004, 0.0, 0.0]
    with pytest.raises(AnchorMapError, match="anchors A01234 and A07777 are 0.4 mm apart"):
        AnchorMap(tuple(f"A{i:05d}" for i in range(N)), pos)


def test_map_id_names_the_map() -> None:
    a, b = long_mine(100), long_mine(100)
    moved = AnchorMap(a.ids, a.positions + [0, 0, 1e-6])
    assert a.map_id == b.map_id and a.map_id != moved.map_id
    assert a.map_id != AnchorMap(a.ids, a.positions, radius=0.04).map_id


def test_the_map_index_of_a_long_mine_holds_the_pairs_near_each_other_only() -> None:
    amap = long_mine()
    index, peak = peak_mb(lambda: MapIndex(amap, max_distance=20.0))
    assert len(index.distance) < 200 * N, f"{len(index.distance)} pairs (all of them: {N * (N - 1) // 2})"
    assert index.distance.max() <= 20.0
    assert peak < 200, f"{peak:.0f} MB to index {N} anchors"
    # every pair within 20 m is there: the same lookup as the full index on a 400-anchor stretch
    small = AnchorMap(amap.ids[:400], amap.positions[:400])
    full, near = MapIndex(small), MapIndex(small, max_distance=20.0)
    lo, hi = np.array([3.0, 11.0]), np.array([3.05, 11.1])
    q_f, a_f, b_f = full.pairs(lo, hi)
    q_n, a_n, b_n = near.pairs(lo, hi)
    assert sorted(zip(q_f, a_f, b_f, strict=True)) == sorted(zip(q_n, a_n, b_n, strict=True))


def _view(amap: AnchorMap, x: float, seed: int = 1):
    cam = camera(x, 0.3, 1.4, 0.05)
    meas, truth = synth(amap, cam, np.random.default_rng(seed))
    return cam, meas, truth


def test_tracked_identification_on_a_10000_anchor_map_equals_the_dense_search() -> None:
    amap = long_mine()
    cfg = IdentifierConfig(max_pair_distance=20.0)
    index = MapIndex(amap, cfg.max_pair_distance)
    cam, meas, truth = _view(amap, 2500.0)
    assert len(meas) >= 6
    pred = PosePrior(cam, np.diag([0.05**2] * 3 + [0.01**2] * 3), 0.03)
    fast, decisive_f = identify_tracked(meas, amap, pred, cfg, index)
    dense, decisive_d = identify_tracked(meas, amap, pred, cfg)
    assert fast.ok and fast.labels == dense.labels and decisive_f == decisive_d
    assert [lab for lab in fast.labels if lab is not None] == [
        t for t, lab in zip(truth, fast.labels, strict=True) if lab
    ]


def test_an_identifier_on_a_10000_anchor_map_finds_the_anchors_from_a_start_up_prior() -> None:
    amap = long_mine()
    cam, meas, truth = _view(amap, 1200.0, seed=2)
    cam_in_base = camera(0.0, 0.0, 0.0, 0.0)
    ident, peak = peak_mb(
        lambda: AnchorIdentifier(
            amap, cam_in_base, IdentifierConfig(max_pair_distance=20.0), initial_pose=cam @ cam_in_base.inverse()
        )
    )
    assert peak < 200, f"{peak:.0f} MB to take in a {N}-anchor map"
    got = ident.identify(meas, 0.0)
    assert got.ok, got.reason
    right = sum(1 for t, lab in zip(truth, got.labels, strict=True) if lab is not None and lab == t)
    assert right == got.num_anchors >= 4
    tracked = ident.identify(meas, 0.05)
    assert tracked.ok and tracked.labels == got.labels
