"""Anchor map validation, degeneracy checks and the claims made about the bundled params/anchors.yaml."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from minebl_ros.core.anchors import AnchorMap, AnchorMapError, degeneracy, validate_anchor_map
from minebl_ros.core.camera_model import CameraIntrinsics, project
from minebl_ros.core.transforms import OPTICAL_IN_BODY, Transform, yaw_to_rotation

ANCHORS_YAML = Path(__file__).resolve().parents[1] / "params" / "anchors.yaml"
IDS = ["A1", "A2", "A3", "A4"]
FLAT = [0.0, 0.0, 0.0, 4.0, 0.0, 0.5, 0.0, 3.0, 1.0, 2.0, 1.0, 2.5]


def load_bundled() -> tuple[list[str], list[float], float]:
    params = yaml.safe_load(ANCHORS_YAML.read_text())["/**"]["ros__parameters"]
    return params["anchor_ids"], params["anchor_positions"], params["anchor_radius"]


def test_from_flat_builds_a_read_only_map_with_lookups() -> None:
    m = AnchorMap.from_flat(IDS, FLAT, radius=0.04)
    assert len(m) == 4 and m.ids == tuple(IDS) and m.radius == 0.04
    assert m.positions.shape == (4, 3)
    assert m.index("A3") == 2
    np.testing.assert_array_equal(m.position("A2"), [4.0, 0.0, 0.5])
    with pytest.raises(ValueError):
        m.positions[0, 0] = 1.0
    with pytest.raises(AnchorMapError, match="'B9'"):
        m.index("B9")
    assert m == AnchorMap.from_flat(IDS, FLAT, radius=0.04)
    assert hash(m) == hash(AnchorMap.from_flat(IDS, FLAT, radius=0.04))
    assert m != AnchorMap.from_flat(IDS, FLAT)


@pytest.mark.parametrize(
    ("ids", "flat", "radius", "match"),
    [
        (IDS, FLAT[:-1], 0.035, "11 values, not a multiple of 3"),
        (IDS + ["A5"], FLAT, 0.035, "12 values = 4 anchors but anchor_ids has 5 ids"),
        (IDS, FLAT[:4] + [float("nan")] + FLAT[5:], 0.035, r"anchor A2 .*nan"),
        (IDS, FLAT[:-1] + [float("inf")], 0.035, r"anchor A4 .*inf"),
        (["A1", "A2", "A1", "A2"], FLAT, 0.035, "duplicate anchor ids: A1, A2"),
        (["A1", "", "A3", "A4"], FLAT, 0.035, r"non-empty .*index \[1\]"),
        (IDS[:3], FLAT[:9], 0.035, "at least 4 anchors, got 3"),
        ([], [], 0.035, "at least 4 anchors, got 0"),
        (IDS, FLAT, 0.0, "anchor_radius must be finite and positive, got 0.0"),
        (IDS, FLAT, float("nan"), "anchor_radius .* got nan"),
        (IDS, FLAT[:9] + [0.0, 0.0, 0.0005], 0.035, "anchors A1 and A4 are 0.5 mm apart"),
        (IDS, FLAT[:-1] + ["x"], 0.035, "must be numbers"),
    ],
)
def test_from_flat_rejects_with_a_reason_naming_the_fault(ids, flat, radius, match) -> None:
    with pytest.raises(AnchorMapError, match=match):
        AnchorMap.from_flat(ids, flat, radius)
    reason = validate_anchor_map(ids, flat, radius)
    assert reason is not None and reason


def test_validate_anchor_map_accepts_a_good_map() -> None:
    assert validate_anchor_map(IDS, FLAT, 0.035) is None


def test_direct_construction_is_validated_too() -> None:
    with pytest.raises(AnchorMapError, match=r"shape \(N, 3\)"):
        AnchorMap(tuple(IDS), np.zeros((4, 2)))
    with pytest.raises(AnchorMapError, match="duplicate"):
        AnchorMap(("a", "a", "b", "c"), np.eye(4, 3) + np.arange(4)[:, None])


def test_degeneracy_classifies_spread_coplanar_and_collinear_points() -> None:
    rng = np.random.default_rng(3)
    spread = rng.uniform(-5, 5, size=(8, 3))
    assert degeneracy(spread).kind == "ok"
    roof = np.column_stack([rng.uniform(0, 20, 8), rng.uniform(-2, 2, 8), np.full(8, 2.95)])
    d = degeneracy(roof + rng.normal(scale=1e-4, size=roof.shape))
    assert d.kind == "coplanar" and "coplanar" in d.message
    assert d.singular_values.shape == (3,) and d.singular_values[2] < 1e-3
    line = np.outer(np.linspace(0, 10, 6), [1.0, 0.5, 0.2])
    assert degeneracy(line).kind == "collinear"
    assert degeneracy(np.ones((3, 3))).kind == "collinear"
    assert degeneracy(spread[:2]).kind == "collinear"
    with pytest.raises(AnchorMapError, match="shape"):
        degeneracy(np.zeros((4, 2)))


def test_degenerate_maps_are_accepted_with_a_warning_kind() -> None:
    m = AnchorMap.from_flat(IDS, [0, 0, 3, 1, 0, 3, 0, 1, 3, 1, 1, 3])
    assert m.degeneracy().kind == "coplanar"


def test_bundled_map_loads_and_lies_inside_the_tunnel() -> None:
    ids, flat, radius = load_bundled()
    m = AnchorMap.from_flat(ids, flat, radius)
    assert m.ids[0] == "A01" and all(a == f"A{i + 1:02d}" for i, a in enumerate(m.ids))
    p = m.positions
    assert np.all((p[:, 0] >= 1.0) & (p[:, 0] <= 39.0))
    on_wall = np.isclose(np.abs(p[:, 1]), 2.45)
    on_roof = np.isclose(p[:, 2], 2.95)
    assert np.all(on_wall | on_roof) and on_wall.any() and on_roof.any()
    assert p[on_wall, 2].min() >= 0.8 and p[on_wall, 2].max() <= 2.6
    assert np.ptp(p[on_wall, 2]) > 1.5
    assert np.all(np.abs(p[on_roof, 1]) <= 2.45)
    assert m.degeneracy().kind == "ok"


def _visible(positions: np.ndarray, camera_in_map: Transform, intr: CameraIntrinsics) -> np.ndarray:
    pc = camera_in_map.inverse().apply(positions)
    uv = project(pc, intr)
    dist = np.linalg.norm(pc, axis=1)
    in_image = (uv[:, 0] >= 0) & (uv[:, 0] <= intr.width - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= intr.height - 1)
    return (pc[:, 2] > 0) & in_image & (dist >= 0.5) & (dist <= 9.0)


@pytest.mark.parametrize("pitch_deg", [5.0, 7.5, 10.0])
def test_bundled_map_keeps_five_non_coplanar_anchors_in_view(pitch_deg: float) -> None:
    """The camera of params/minebl.yaml (0.2 m ahead, 0.5 m up, pitched up 5..10 degrees, 90 x 59 deg)."""
    ids, flat, radius = load_bundled()
    positions = AnchorMap.from_flat(ids, flat, radius).positions
    intr = CameraIntrinsics.d455()
    camera_in_base = Transform(yaw_to_rotation(0.0, np.radians(-pitch_deg)) @ OPTICAL_IN_BODY, np.array([0.2, 0, 0.5]))
    worst = (np.inf, None)
    for y in (-0.3, 0.0, 0.3):
        for yaw in np.radians([-4.0, 0.0, 4.0]):
            for x in np.arange(0.0, 30.0 + 1e-9, 0.05):
                cam = Transform(yaw_to_rotation(yaw), np.array([x, y, 0.0])) @ camera_in_base
                seen = _visible(positions, cam, intr)
                assert degeneracy(positions[seen]).kind == "ok", (x, y, yaw)
                if seen.sum() < worst[0]:
                    worst = (seen.sum(), (x, y, yaw))
    assert worst[0] >= 5, f"only {worst[0]} anchors in view at (x, y, yaw) = {worst[1]}"
