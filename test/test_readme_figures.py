"""Every figure README.md and models/MODEL_CARD.md quote from the benchmarks is the one in
bench/results.json (what `make bench` wrote, with its machine and date), to the digits quoted.

Each entry renders the sentence fragment from results.json; a figure that drifts (the README edited
by hand, or results.json measured again without the README following) fails here. Rewording a
sentence means rewording its entry.
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
R = json.loads((ROOT / "bench" / "results.json").read_text())


def _text(name: str) -> str:
    return re.sub(r"\s+", " ", (ROOT / name).read_text())


def f1(x: float) -> str:
    return f"{x:.1f}"


def f2(x: float) -> str:
    return f"{x:.2f}"


def pct(x: float) -> str:
    return f"{100 * x:.1f}"


def cm(x: float) -> str:
    return f"{100 * x:.1f}"


def mm(x: float) -> str:
    return f"{1000 * x:.1f}"


PC = R["pose_covariance_calibration"]
SCENES = ("default", "tunnel", "corridor", "far", "dark", "clutter")
RANGES = R["ranging_denoise"]["ranges"]
TIMING = R["ranging_denoise"]["timing"]
SOAK = R["transport_soak_dds"]["soak_e2e_30hz"]
LS_POSE = R["pose_method_tunnel"]["multilateration ls (paper Eq. 11)"]
SOLVE_US = R["paper_simulations"]["timing"]["median_us"]
FULL = TIMING["full-frame chain (ours, bilateral spatial)"]
LRS_MS = TIMING["librealsense chain (disparity, spatial, temporal, hole fill, depth)"]
LOC = R["stage_latency_848x480"]["localization (detect+range+solve)"]
DARKEST = R["detection_heldout"]["detectors"]["onnx"]["by_lux"]["1"]
HOP = R["transport_soak_dds"]["transport_848x480_30hz"]["shm_profile best_effort"]
DET = R["detection_heldout"]["detectors"]
ONNX, CLASSICAL = DET["onnx"], DET["classical"]
UNSEEN = R["unseen_scenes"]
SURVEY = R["survey"]


def phantom(scene: str, rule: str) -> str:
    return f"{100 * SURVEY[scene]['phantom'][rule]['phantom_share']:.1f}"


SIZE, SIZE_MAP = "evidence + size, no map", "evidence + size + distractor map"
FAMILY = R["family_pose"]["pooled"]["held-out"]
NEES = {k: v["nees_per_dof"] for k, v in PC.items()}
OURS = RANGES["guarded + centre + offset (default)"]
PAPER = RANGES["raw median, no centre correction (paper)"]
LRS = RANGES["librealsense chain + centre"]


def bands(row: dict, key: str = "cam_rmse", fmt: Callable[[float], str] = cm) -> str:
    return " / ".join(fmt(row[f"{key}_{b}"]) for b in ("2-5m", "5-8m", "8-10m"))


CONT = R["continuous"]["scenarios"]
HELD = CONT["sparse_heldout"]["rows"]["estimator, odometry + gyro"]
HELD_GYRO = CONT["sparse_heldout"]["rows"]["estimator, gyro only (no odometry)"]
DENSE = CONT["default"]["rows"]
DENSE_OURS = DENSE["estimator, odometry + gyro"]
TODAY = DENSE["per-frame rigid fit (>= 4 anchors, today's default)"]


README: list[tuple[str, Callable[[], str]]] = [
    (
        "bench date and machine",
        lambda: (
            f"`make bench` on {R['meta']['date'][:10]}, {R['meta']['machine']['cpu']}, "
            f"{R['meta']['machine']['cores']} shared cores"
        ),
    ),
    (
        "rigid pose, tunnel",
        lambda: f"median error of {mm(R['pose_method_tunnel']['rigid (default)']['median_error_m'])} mm",
    ),
    (
        "solvePnP",
        lambda: (
            f"gets {mm(R['pose_vs_solvepnp_tunnel']['pnp_median_m'])} mm (ratio "
            f"{R['pose_vs_solvepnp_tunnel']['error_ratio_ours_vs_pnp']:.2f})"
        ),
    ),
    (
        "Eq. 11 multilateration",
        lambda: f"camera ranges {100 * LS_POSE['median_error_m']:.0f} cm",
    ),
    (
        "per-scenario medians",
        lambda: "median errors are " + " / ".join(mm(PC[s]["median_error_m"]) for s in SCENES) + " mm",
    ),
    ("live over DDS", lambda: f"20 s) {mm(R['live_pipeline_dds']['median_error_m'])} mm"),
    (
        "NEES range",
        lambda: (
            f"{min(v for k, v in NEES.items() if k != 'dark'):.2f} to "
            f"{max(v for k, v in NEES.items() if k != 'dark'):.2f} per degree of freedom (dark: {NEES['dark']:.2f}"
        ),
    ),
    ("NEES mean", lambda: f"{sum(NEES.values()) / len(NEES):.2f} on average"),
    (
        "identified in all six",
        lambda: "in all six" if all(PC[s]["identification_correct"] == 1.0 for s in SCENES) else "?",
    ),
    (
        "unseen identification",
        lambda: (
            f"{pct(min(v['identification_correct'] for v in UNSEEN.values()))} to "
            f"{100 * max(v['identification_correct'] for v in UNSEEN.values()):.0f} %"
        ),
    ),
    ("cold starts", lambda: "no wrong pose" if all(v["cold_start_wrong_poses"] == 0 for v in UNSEEN.values()) else "?"),
    ("continuous: bench rate", lambda: f"every {R['continuous']['step']}th frame"),
    (
        "continuous: held-out availability and errors",
        lambda: (
            f"a pose on {pct(HELD['availability_after_first_fix'])} % of frames after the first fix, median "
            f"{mm(HELD['median_in_view_m'])} mm and p95 {mm(HELD['p95_in_view_m'])} mm while anchors are in view, "
            f"NEES per degree of freedom {f2(HELD['nees_per_dof'])} (position {f2(HELD['nees_position_per_dof'])})"
        ),
    ),
    (
        "continuous: held-out anchor-free stretch",
        lambda: (
            f"{1000 * HELD['anchor_free_end_error_m']:.0f} mm at the end of the {f1(HELD['anchor_free_s'])} s "
            f"anchor-free stretch, {f2(HELD['end_error_vs_odometry_drift'])} times the odometry's own drift"
        ),
    ),
    (
        "continuous: held-out back under 3 cm at once",
        lambda: "under 3 cm on the first frame with anchors again" if HELD["back_under_3cm_s"] == 0.0 else "?",
    ),
    ("continuous: gyro only", lambda: f"(no odometry) {pct(HELD_GYRO['availability_after_first_fix'])} % of frames"),
    (
        "continuous: dense default against today",
        lambda: (
            f"median {mm(DENSE_OURS['median_in_view_m'])} mm and p95 {mm(DENSE_OURS['p95_in_view_m'])} mm against "
            f"{mm(TODAY['median_in_view_m'])} / {mm(TODAY['p95_in_view_m'])} mm"
        ),
    ),
    ("ranges, ours", lambda: f"RMSE is {bands(OURS)} cm at 2-5 / 5-8 / 8-10 m"),
    ("ranges, paper", lambda: f"{bands(PAPER)} cm for the paper's raw median"),
    ("ranges, librealsense", lambda: f"{bands(LRS)} cm for librealsense's filters"),
    (
        "range NEES",
        lambda: (
            f"normalised squared error {f1(OURS['cam_nees'])} for camera ranges, {f1(OURS['tgt_nees'])} for "
            f"target ranges, {f1(OURS['point_nees_per_dof'])} per axis for points"
        ),
    ),
    ("ranging below 2 m", lambda: f"gives {cm(OURS['cam_rmse_0-2m'])} cm RMS error"),
    (
        "Figure 8 CRB ratio",
        lambda: f"({R['paper_simulations']['fig8']['rms_over_crb']['robust']:.2f} in the paper's Figure 8",
    ),
    (
        "solve time",
        lambda: (
            f"takes {SOLVE_US['paper_fig8']['robust']:.0f} us a solve with the "
            f"paper's 6 anchors ({SOLVE_US['tunnel_view']['robust']:.0f} us for a tunnel view)"
        ),
    ),
    (
        "denoising",
        lambda: (
            f"costs {f2(TIMING['per-node filters, 12 nodes']['median_ms'])} ms per frame for 12 nodes (per node) and "
            f"{f2(FULL['median_ms'])} ms for the full frame (librealsense: "
            f"{f2(LRS_MS['median_ms'])} ms); ranging 12 nodes, "
            f"filters and centres, {f2(TIMING['per-node ranging (filters + centres), 12 nodes']['median_ms'])} ms"
        ),
    ),
    (
        "detect + range + solve",
        lambda: (
            f"take {f1(LOC['median_ms'])} ms "
            f"per 848x480 frame in one process, {LOC['ratio_vs_paper_85ms']:.2f}"
            " times the paper's 85 ms"
        ),
    ),
    (
        "soak drops",
        lambda: (
            f"dropped {SOAK['frames_sent'] - SOAK['frames_ranged']} of {SOAK['frames_sent']} frames, memory "
            f"+{max(v for n, v in SOAK['memory_growth_pct'].items() if n.endswith('_node')):.1f} % at most"
        ),
    ),
    (
        "soak latency",
        lambda: (
            f"publication p50 {f1(SOAK['publication_latency_p50_ms'])} ms, p99 {f1(SOAK['publication_latency_p99_ms'])}"
            f" ms ({f1(SOAK['latency_p50_ms'])} and {f1(SOAK['latency_p99_ms'])} ms to its arrival"
        ),
    ),
    (
        "soak CPU",
        lambda: (
            "nodes at "
            + ", ".join(f"{SOAK['cpu_percent'][n]:.0f}" for n in ("detector_node", "ranging_node"))
            + f" and {SOAK['cpu_percent']['pose_solver_node']:.0f} % of a core"
        ),
    ),
    ("bare hop", lambda: f"bare 848x480 image hop of {f1(HOP['p50_ms'])} ms in the same run"),
    (
        "latency ratio",
        lambda: (
            f"{f1(SOAK['publication_latency_p50_ms'])} ms, is {SOAK['publication_latency_p50_ms'] / HOP['p50_ms']:.1f}"
            f" times the bare 848x480 rgb8 hop ({f1(HOP['p50_ms'])} ms)"
        ),
    ),
    (
        "detector precision",
        lambda: (
            f"({pct(ONNX['overall']['precision'])} against {pct(CLASSICAL['overall']['precision'])} %, "
            f"{ONNX['overall']['false']} false detections against {CLASSICAL['overall']['false']})"
        ),
    ),
    (
        "detector recall",
        lambda: (
            f"({pct(ONNX['overall']['recall'])} against {pct(CLASSICAL['overall']['recall'])} % overall; at 8-10 m "
            f"{pct(ONNX['by_distance']['8-10']['recall'])} against {pct(CLASSICAL['by_distance']['8-10']['recall'])} %)"
        ),
    ),
    (
        "detector latency",
        lambda: (
            f"costs {f1(ONNX['latency_ms']['median'])} ms a frame against {f1(CLASSICAL['latency_ms']['median'])} ms"
        ),
    ),
    (
        "detector centres",
        lambda: (
            f"({f2(ONNX['centre_rms_px']['5-8'])} and {f2(ONNX['centre_rms_px']['8-10'])} against "
            f"{f2(CLASSICAL['centre_rms_px']['5-8'])} and {f2(CLASSICAL['centre_rms_px']['8-10'])} px at 5-8 and 8-10 m"
        ),
    ),
    (
        "detector worst light",
        lambda: (
            f"{pct(DARKEST['0-5']['recall'])} % within 5 m, "
            f"{pct(DARKEST['5-10']['recall'])} % at 5-10 m, {pct(DARKEST['all']['precision'])} % precision"
        ),
    ),
    (
        "false detections on lamps",
        lambda: f"{ONNX['false_detections_on']['lamp']} of its {ONNX['overall']['false']} false detections",
    ),
    (
        "phantom targets",
        lambda: (
            f"{100 * PC['clutter']['phantom_target_share']:.0f} % of the target fixes published in the clutter "
            f"scenario and {100 * PC['tunnel']['phantom_target_share']:.0f} % in the tunnel"
        ),
    ),
    (
        "phantom targets with the size test",
        lambda: (
            f"fits a ball: tunnel {phantom('tunnel', SIZE)} %, clutter {phantom('clutter', SIZE)} %. "
            "With a distractor map "
            f"surveyed from another drive (`distractor_positions`, from `minebl survey`): tunnel "
            f"{phantom('tunnel', SIZE_MAP)} %, clutter {phantom('clutter', SIZE_MAP)} %"
        ),
    ),
    (
        "conservative covariance",
        lambda: (
            f"(dark scenario: normalised squared error {NEES['dark']:.2f}; sideways in the tunnel "
            f"{PC['tunnel']['nees_y']:.2f})"
        ),
    ),
    (
        "unseen clutter refused",
        lambda: (
            f"one frame in {UNSEEN['clutter (seed 301)']['frames_4_anchors']} refused "
            f"({pct(UNSEEN['clutter (seed 301)']['identification_correct'])} %)"
        ),
    ),
    (
        "family pose, classical",
        lambda: (
            f"the classical detector posed {FAMILY['classical']['poses_4_in_view']} of the "
            f"{FAMILY['classical']['frames_4_in_view']} frames with four or more anchors in view, median "
            f"{mm(FAMILY['classical']['median_error_m'])} mm, p95 {mm(FAMILY['classical']['p95_error_m'])} mm, "
            f"position NEES per degree of freedom {f2(FAMILY['classical']['nees_per_dof'])}"
        ),
    ),
    (
        "family pose, onnx",
        lambda: (
            f"the ONNX detector {FAMILY['onnx']['poses_4_in_view']} of {FAMILY['onnx']['frames_4_in_view']}, "
            f"median {mm(FAMILY['onnx']['median_error_m'])} mm, p95 {mm(FAMILY['onnx']['p95_error_m'])} mm, "
            f"NEES {f2(FAMILY['onnx']['nees_per_dof'])}"
        ),
    ),
    (
        "family identification",
        lambda: (
            "no anchor label was wrong on any frame with either detector"
            if all(
                FAMILY[d]["wrong_label_frames_any"] == 0 and FAMILY[d]["identification_wrong_frames"] == 0
                for d in ("classical", "onnx")
            )
            else "some anchor label was wrong"
        ),
    ),
    (
        "family pose, misses",
        lambda: (
            f"of the frames without one, {FAMILY['classical']['unposed_4_in_view_under_4_measured']} of "
            f"{FAMILY['classical']['frames_4_in_view'] - FAMILY['classical']['poses_4_in_view']} (classical) and "
            f"{FAMILY['onnx']['unposed_4_in_view_under_4_measured']} of "
            f"{FAMILY['onnx']['frames_4_in_view'] - FAMILY['onnx']['poses_4_in_view']} (ONNX) had fewer than four "
            "anchors measured within 15 cm"
        ),
    ),
    (
        "family pose, frames",
        lambda: f"the first {R['family_pose']['frames_per_condition']} frames of each, from the dock",
    ),
]

MODEL_CARD: list[tuple[str, Callable[[], str]]] = [
    ("latency", lambda: f"costs {f1(ONNX['latency_ms']['median'])} ms per 848x480 frame"),
    (
        "latency table",
        lambda: (
            f"median {f2(ONNX['latency_ms']['median'])} ms, p99 {f2(ONNX['latency_ms']['p99'])} ms (classical: "
            f"{f2(CLASSICAL['latency_ms']['median'])} / {f2(CLASSICAL['latency_ms']['p99'])} ms)"
        ),
    ),
    ("latency budget", lambda: f"costs {f1(ONNX['latency_ms']['median'])} ms of the 10"),
]


@pytest.mark.parametrize(("what", "render"), README, ids=[w for w, _ in README])
def test_readme_quotes_results_json(what: str, render: Callable[[], str]) -> None:
    fragment = render()
    assert fragment in _text("README.md"), f"README.md should say {fragment!r} ({what}, from bench/results.json)"


@pytest.mark.parametrize(("what", "render"), MODEL_CARD, ids=[w for w, _ in MODEL_CARD])
def test_model_card_quotes_results_json(what: str, render: Callable[[], str]) -> None:
    fragment = render()
    assert fragment in _text("models/MODEL_CARD.md"), f"MODEL_CARD.md should say {fragment!r} ({what})"


def test_the_gates_are_three_times_the_quoted_figures() -> None:
    """The accuracy gates of the tests are derived from the same results (test/simdata.py)."""
    from simdata import GATE_FACTOR, gate, stated

    assert GATE_FACTOR <= 3.0
    assert gate("pose_covariance_calibration", "tunnel", "median_error_m") == pytest.approx(
        3.0 * PC["tunnel"]["median_error_m"]
    )
    assert stated("live_pipeline_dds", "median_error_m") == R["live_pipeline_dds"]["median_error_m"]
