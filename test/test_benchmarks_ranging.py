"""The ranging benchmark in small: per-distance camera-range RMSE of the default ranging against the
figures make bench measured (README), and against librealsense's filters on the same frames."""

from __future__ import annotations

import math

import pytest
from simdata import gate, stated

from minebl_tools.benchmarks import ranging as rb

OURS = "guarded + centre + offset (default)"
LIBREALSENSE = "librealsense chain + centre"
BINS = ("2-5m", "5-8m", "8-10m")
RANGE_GATE_FACTOR = 2.0


@pytest.fixture(scope="module")
def rows() -> dict[str, dict[str, float]]:
    """Two scenes, three runs of six frames each (about 25 s): every distance bin has 60 or more ranges."""
    try:
        import pyrealsense2  # noqa: F401
    except ImportError as exc:  # the declared optional extra (requirements.txt pins it; a bare checkout may lack it)
        from conftest import REQUIRE_ROS

        if REQUIRE_ROS:
            raise
        pytest.skip(f"pyrealsense2 cannot be imported: {exc}")
    methods = [m for m in rb.default_methods() if m.name in (OURS, LIBREALSENSE)]
    return rb.summarise(rb.evaluate(methods, rb.sequences(("default", "corridor"), segments=3, length=6)))


@pytest.mark.parametrize("band", BINS)
def test_camera_range_rmse_per_distance_within_the_stated_figures(rows, band: str) -> None:
    ours = rows[OURS]
    assert ours[f"cam_n_{band}"] >= 30, ours
    key = f"cam_rmse_{band}"
    # Twice the stated figure: 3 cm added to every ranged centre gives 2.0 cm at 2-5 m (stated 0.88),
    # which three times would let through; the 8-10 m bin of these frames reads 1.3 times the stated.
    limit = gate("ranging_denoise", "ranges", OURS, key, factor=RANGE_GATE_FACTOR)
    assert ours[key] < limit, f"{band}: {ours[key] * 100:.2f} cm, stated {limit / RANGE_GATE_FACTOR * 100:.2f} cm"


def test_ranges_beat_librealsense_filters_on_the_same_frames(rows) -> None:
    ours, lrs = rows[OURS], rows[LIBREALSENSE]
    for band in ("2-5m", "5-8m"):  # where the README's figures differ 3-5 fold (8-10 m: 6.8 against 9.4 cm)
        key = f"cam_rmse_{band}"
        assert ours[key] < lrs[key], (band, ours[key], lrs[key])

    # the stated relation holds over all bands together, weighted by samples
    def total(r: dict[str, float]) -> float:
        n = [r[f"cam_n_{b}"] for b in BINS]
        return math.sqrt(sum(r[f"cam_rmse_{b}"] ** 2 * k for b, k in zip(BINS, n, strict=True)) / sum(n))

    assert total(ours) < total(lrs)
    assert stated("ranging_denoise", "ranges", OURS, "cam_rmse_5-8m") < stated(
        "ranging_denoise", "ranges", LIBREALSENSE, "cam_rmse_5-8m"
    )


def test_range_variances_are_calibrated(rows) -> None:
    """Camera-range NEES near 1 (make bench: 0.77), neither over- nor under-confident by 2.5 times."""
    assert 0.4 < rows[OURS]["cam_nees"] < 2.5, rows[OURS]
    # 3-D points (the lateral centre error included; make bench: 1.2 per axis)
    assert 0.4 < rows[OURS]["point_nees_per_dof"] < 2.5, rows[OURS]
