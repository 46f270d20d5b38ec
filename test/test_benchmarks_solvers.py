"""The solver benchmark (the MineBL paper's Sec. 4.1 simulations, microseconds per solve) on reduced counts."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from minebl_ros.core import solver
from minebl_tools.benchmarks import solvers as bench

STATS = ("mean_error_m", "rms_error_m", "median_error_m", "p95_error_m", "rms_over_crb", "median_over_crb_median")


def test_layout_and_nodes_are_inside_the_area_and_not_degenerate() -> None:
    for n in (bench.ANCHORS_FIG8, bench.DEPLOYED_FIG10):
        a = bench.anchor_layout(n)
        assert a.shape == (n, 3)
        assert np.all(a >= bench.AREA_LO) and np.all(a <= bench.AREA_HI)
        assert np.linalg.matrix_rank(a - a.mean(axis=0)) == 3
    nodes = bench.node_positions(10)
    assert np.all(nodes >= bench.AREA_LO) and np.all(nodes <= bench.AREA_HI)
    np.testing.assert_array_equal(nodes, bench.node_positions(10))
    assert set(bench.METHODS) == set(solver.METHODS)
    assert bench.SIGMAS_FIG9[0] == 0.0 and abs(bench.SIGMAS_FIG9[-1] - 0.21) < 1e-12


def test_run_with_reduced_counts_returns_every_key_and_writes_the_plots(tmp_path: Path) -> None:
    sigmas = (0.0, 0.06, 0.12)
    counts = (4, 6)
    out = bench.run(tmp_path, runs=8, nodes=4, timing_calls=30, sigmas=sigmas, anchor_counts=counts, workers=1)
    assert set(out) == {"setup", "fig8", "fig9", "fig10", "outliers", "timing", "plots", "elapsed_s"}
    json.dumps(out)  # plain numbers and lists only

    setup = out["setup"]
    assert setup["runs"] == 8 and len(setup["nodes"]) == 4 and setup["methods"] == list(bench.METHODS)
    assert np.shape(setup["anchors_fig8"]) == (6, 3) and np.shape(setup["anchors_fig10"]) == (10, 3)

    fig8 = out["fig8"]
    for key in STATS:
        assert set(fig8[key]) == set(bench.METHODS)
    assert fig8["crb_rms_m"] > 0.0 and fig8["sigma_m"] == bench.SIGMA_FIG8
    assert all(len(v) == 4 for v in fig8["per_node_mean_error_m"].values())
    assert len(fig8["per_node_crb_rms_m"]) == 4
    # the headline: robust is more accurate than the paper's Eq. 11
    assert fig8["mean_error_m"]["robust"] <= fig8["mean_error_m"]["ls"]
    assert fig8["rms_error_m"]["robust"] <= fig8["rms_error_m"]["ls"]

    for key, xs, name in (("fig9", sigmas, "sigma_m"), ("fig10", counts, "anchors_used")):
        part = out[key]
        assert part[name] == list(xs)
        assert len(part["crb_rms_m"]) == len(xs)
        for stat in STATS:
            assert all(len(part[stat][m]) == len(xs) for m in bench.METHODS)
    fig9 = out["fig9"]
    assert fig9["crb_rms_m"][0] == 0.0
    assert all(fig9["mean_error_m"][m][0] < 1e-6 for m in bench.METHODS)  # exact ranges: exact fixes
    assert all(np.diff(fig9["crb_rms_m"]) > 0)
    assert all(r <= e for r, e in zip(fig9["mean_error_m"]["robust"][1:], fig9["mean_error_m"]["ls"][1:], strict=True))
    assert out["fig10"]["deployed"] == 10

    outliers = out["outliers"]
    assert set(outliers) >= {"clean", "corrupted", "p95_ratio"}
    assert outliers["corrupted"]["p95_error_m"]["robust"] < outliers["corrupted"]["p95_error_m"]["ls"]

    timing = out["timing"]
    assert timing["anchors"] == 6 and timing["calls"] == 30
    for stat in ("median_us", "p90_us"):
        assert set(timing[stat]) == set(bench.TIMING_CASES)
        for case in bench.TIMING_CASES:
            assert all(timing[stat][case][m] > 0.0 for m in bench.METHODS)

    assert set(out["plots"]) == {"fig8", "fig9", "fig10", "outliers", "timing"}
    for name in out["plots"].values():
        png = tmp_path / name
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000


def test_workers_give_the_same_numbers_as_one_process(tmp_path: Path) -> None:
    args = {"runs": 3, "nodes": 2, "timing_calls": 5, "sigmas": (0.03, 0.12), "anchor_counts": (5,)}
    one = bench.run(tmp_path / "one", workers=1, **args)
    two = bench.run(tmp_path / "two", workers=2, **args)
    for key in ("fig8", "fig9", "fig10", "outliers"):
        assert json.dumps(one[key], sort_keys=True) == json.dumps(two[key], sort_keys=True)
