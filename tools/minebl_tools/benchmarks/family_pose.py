"""Robot pose and anchor identification on the scene families' held-out conditions, both detectors.

Each condition (:mod:`minebl_ros.sim.family`) is driven for its first ``FRAMES`` frames at its own
frame rate, from the dock: the identifier's start-up prior is the true start pose with the nodes'
default uncertainty (1 m, 0.35 rad). Every frame is rendered once and fed to one offline pipeline
per detector (:class:`minebl_ros.offline.OfflinePipeline`, the loop of
:func:`minebl_ros.offline.run_offline` with the detector as a parameter): the nodes' defaults,
except what a user sets for their hardware: the balls' radius, and the ranging's centre-error
model of the detector that runs (``CENTRE_ERROR_MODELS``, as ranging_node's ``centre_error_model``).

Counted per frame (:class:`FrameRecord`): anchors in view by the simulator's truth (centre at
0.4-10 m, inside the image, centre ray unoccluded); whether a pose came; its base_link position
error, position NEES per dof (e^T P^-1 e / 3) and pose NEES per dof over the six ([x y z rx ry rz],
left perturbation as the covariance); the identification verdict of
:func:`minebl_ros.offline.labels_verdict` on frames with four or more anchors measured, and, on every
frame, the anchor labels whose measured centre is nearer another anchor (:func:`wrong_labels`: a
wrong label on a frame with three anchors measured well and one badly escapes the verdict).
Held-out seeds and tuning seeds are pooled in separate rows and never mixed.
"""

from __future__ import annotations

import math
import multiprocessing
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from typing import NamedTuple

import numpy as np

from minebl_ros.core.anchors import AnchorMap
from minebl_ros.core.detection import CENTRE_ERROR_MODELS, detect_nodes
from minebl_ros.core.pose import matrix_to_rotvec
from minebl_ros.core.ranging import RangingParams
from minebl_ros.core.transforms import Transform
from minebl_ros.offline import FrameResult, OfflineConfig, OfflinePipeline, depth_mm_to_m, labels_verdict
from minebl_ros.sim.family import HELD_OUT_SEEDS, TUNING_SEEDS, Condition, SceneFamily

FRAMES = 48
DETECTORS = ("classical", "onnx")
TUNING_ROW_SEEDS: tuple[int, ...] = TUNING_SEEDS
"""Tuning seeds reported in their own row (may be looked at; the held-out ones may not)."""
MIN_IN_VIEW = 4
WORKERS = 2
NEES_RANGE = (0.5, 2.0)
MEDIAN_LIMIT_M = 0.01


class FrameRecord(NamedTuple):
    """One frame's outcome for one detector (NaN where no pose came)."""

    in_view: int
    posed: bool
    error_m: float
    nees_position: float
    nees_pose: float
    verdict: str | None
    wrong_labels: int = 0


def config_for(detector: str, ball_radius: float) -> OfflineConfig:
    """The nodes' defaults with this ball radius and the detector's own centre-error model."""
    m = CENTRE_ERROR_MODELS[detector]
    ranging = replace(
        RangingParams(),
        ball_radius=ball_radius,
        centre_sigma_px=m.sigma_px,
        centre_sigma_growth=m.growth,
        centre_sigma_knee_px=m.knee_px,
    )
    return OfflineConfig(ranging=ranging)


def detector_fn(name: str) -> Callable[[np.ndarray], list]:
    """A detector by name: the classical one with its defaults, or the ONNX one on one thread."""
    if name == "classical":
        return detect_nodes
    if name == "onnx":
        from minebl_ros.core.detection.onnx_detector import OnnxDetector, OnnxParams

        return OnnxDetector(params=OnnxParams(num_threads=1)).detect
    raise ValueError(f"unknown detector {name!r}: one of {DETECTORS}")


def wrong_labels(r: FrameResult, amap: AnchorMap) -> int:
    """Anchor labels of a frame whose measured centre is nearer another map anchor (true camera pose),
    on any frame: labels_verdict judges only frames with four or more anchors measured."""
    nodes = [n for n in (r.labels.nodes if r.labels is not None else ()) if n.id in amap.ids]
    if not nodes:
        return 0
    pts = r.frame.camera_in_map.inverse().apply(amap.positions)
    return sum(amap.ids[int(np.argmin(np.linalg.norm(pts - n.measurement.position, axis=1)))] != n.id for n in nodes)


def frame_record(r: FrameResult, amap: AnchorMap) -> FrameRecord:
    """Count one frame (see the module docstring)."""
    in_view = sum(1 for t in r.frame.visible if t.kind == "anchor")
    verdict = labels_verdict(r, amap)
    wrong = wrong_labels(r, amap)
    if r.pose is None:
        return FrameRecord(in_view, False, math.nan, math.nan, math.nan, verdict, wrong)
    est, true = r.pose.base_in_map, r.frame.base_in_map
    e = np.concatenate([est.translation - true.translation, matrix_to_rotvec(est.rotation @ true.rotation.T)])
    P = np.asarray(r.pose.covariance, float)
    nees3 = float(e[:3] @ np.linalg.solve(P[:3, :3], e[:3])) / 3.0
    nees6 = float(e @ np.linalg.solve(P, e)) / 6.0
    return FrameRecord(in_view, True, float(np.linalg.norm(e[:3])), nees3, nees6, verdict, wrong)


def summarise(records: Sequence[FrameRecord]) -> dict:
    """Availability on frames with MIN_IN_VIEW or more anchors in view, error and NEES of every pose,
    identification verdicts."""
    many = [r for r in records if r.in_view >= MIN_IN_VIEW]
    posed = [r for r in records if r.posed]
    err = np.array([r.error_m for r in posed])
    judged = [r for r in records if r.verdict is not None]

    def stat(fn: Callable, a: np.ndarray) -> float:
        return float(fn(a)) if a.size else math.nan

    return {
        "frames": len(records),
        "frames_4_in_view": len(many),
        "poses_4_in_view": sum(r.posed for r in many),
        "availability": sum(r.posed for r in many) / len(many) if many else math.nan,
        "unposed_4_in_view_under_4_measured": sum(not r.posed and r.verdict is None for r in many),
        "poses": len(posed),
        "median_error_m": stat(np.median, err),
        "p95_error_m": stat(lambda a: np.percentile(a, 95), err),
        "nees_per_dof": stat(np.mean, np.array([r.nees_position for r in posed])),
        "nees_per_dof_6": stat(np.mean, np.array([r.nees_pose for r in posed])),
        "frames_4_measured": len(judged),
        "identification_wrong_frames": sum(r.verdict == "wrong" for r in judged),
        "identification_none_frames": sum(r.verdict == "none" for r in judged),
        "wrong_label_frames_any": sum(r.wrong_labels > 0 for r in records),
        "wrong_labels_any": sum(r.wrong_labels for r in records),
        "wrong_label_frames_posed": sum(r.wrong_labels > 0 for r in posed),
    }


def run_condition(
    cond: Condition, frames: int = FRAMES, detectors: Iterable[str] = DETECTORS
) -> dict[str, list[FrameRecord]]:
    """FrameRecords of the first ``frames`` frames of a condition, per detector, same frames for each."""
    sim = cond.simulator()
    radius = cond.scenario.ball_radius
    amap = AnchorMap(cond.anchor_ids, cond.anchor_positions, radius)
    start = sim.base_pose(0.0)
    prior = Transform(start.rotation, start.translation)
    intr = sim.intrinsics
    runs = {}
    for name in detectors:
        cfg = config_for(name, radius)
        detect = detector_fn(name) if name != "classical" else (lambda img, p=cfg.detector: detect_nodes(img, p))
        runs[name] = (detect, OfflinePipeline(amap, sim.camera_in_base, prior, cfg, intr))
    out: dict[str, list[FrameRecord]] = {name: [] for name in runs}
    for k in range(min(frames, sim.num_frames)):
        f = sim.frame(k)
        depth = depth_mm_to_m(f.depth_mm)
        for name, (detect, pipe) in runs.items():
            dets = detect(f.color)
            measured = pipe.measure([(d.u, d.v, d.radius) for d in dets], depth, intr, f.stamp)
            step = pipe.process(f.stamp, measured)
            r = FrameResult(f, step.pose, step.reason, step.targets, step.timings, step.labels, tuple(measured))
            out[name].append(frame_record(r, amap))
    return out


def _seed_job(args: tuple[int, int, tuple[str, ...]]) -> tuple[int, dict, dict[str, list[FrameRecord]]]:
    import cv2

    cv2.setNumThreads(1)
    seed, frames, detectors = args
    cond = SceneFamily().condition(seed)
    info = {k: cond.info[k] for k in ("rate_hz", "layout", "noise_domain", "speed_mps", "core_fraction", "lux")}
    return seed, info, run_condition(cond, frames, detectors)


def run(
    seeds: tuple[int, ...] = HELD_OUT_SEEDS,
    tuning: tuple[int, ...] = TUNING_ROW_SEEDS,
    frames: int = FRAMES,
    detectors: tuple[str, ...] = DETECTORS,
    workers: int = WORKERS,
) -> dict:
    """Per held-out condition and pooled (held-out; tuning apart), per detector."""
    jobs = [(s, frames, detectors) for s in (*seeds, *tuning)]
    if workers > 1:
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
            done = list(pool.map(_seed_job, jobs))
    else:
        done = [_seed_job(j) for j in jobs]
    by_seed = {seed: (info, recs) for seed, info, recs in done}

    def per_condition(group: tuple[int, ...]) -> dict[str, dict]:
        return {str(s): {"info": by_seed[s][0]} | {d: summarise(by_seed[s][1][d]) for d in detectors} for s in group}

    conditions = per_condition(seeds)
    pooled = {
        row: {d: summarise([x for s in group for x in by_seed[s][1][d]]) for d in detectors}
        for row, group in (("held-out", seeds), ("tuning", tuning))
        if group
    }
    return {
        "frames_per_condition": frames,
        "seeds": list(seeds),
        "tuning_seeds": list(tuning),
        "conditions": conditions,
        "tuning_conditions": per_condition(tuning),
        "pooled": pooled,
        "checks": checks(conditions, pooled["held-out"], detectors) if seeds else {},
    }


def checks(conditions: dict[str, dict], pooled: dict[str, dict], detectors: Sequence[str]) -> dict[str, dict]:
    """The issue's Done-when on pose and identification, per detector, on the held-out conditions."""
    out = {}
    for d in detectors:
        p = pooled[d]
        lo, hi = NEES_RANGE
        missed = [s for s, c in conditions.items() if c[d]["poses_4_in_view"] < c[d]["frames_4_in_view"]]
        wrong = [
            s
            for s, c in conditions.items()
            if c[d]["identification_wrong_frames"] or c[d].get("wrong_label_frames_any", 0)
        ]
        out[d] = {
            "pose_on_every_4_in_view_frame": p["poses_4_in_view"] == p["frames_4_in_view"],
            "conditions_missing_poses": missed,
            "median_within_1cm": bool(p["median_error_m"] <= MEDIAN_LIMIT_M),
            "nees_within_0.5_2": bool(lo <= p["nees_per_dof"] <= hi),
            "identification_never_wrong": not wrong,
            "conditions_wrong": wrong,
        }
    return out


def _mm(x: float) -> str:
    return "" if not math.isfinite(x) else f"{1e3 * x:.1f}"


def _cells(r: dict) -> str:
    avail = f"{r['poses_4_in_view']}/{r['frames_4_in_view']} ({r['unposed_4_in_view_under_4_measured']})"
    return (
        f"{avail} | {r['poses']} | {_mm(r['median_error_m'])} | {_mm(r['p95_error_m'])} | "
        f"{r['nees_per_dof']:.2f} | {r['nees_per_dof_6']:.2f} | "
        f"{r['identification_wrong_frames']} ({r['wrong_label_frames_any']}, {r['wrong_label_frames_posed']}) | "
        f"{r['identification_none_frames']}/{r['frames_4_measured']}"
    )


def markdown(res: dict) -> list[str]:
    """BENCHMARKS.md section of :func:`run`'s figures."""
    dets = list(next(iter(res["pooled"].values())))
    head = (
        "| {} | detector | posed / frames with 4+ anchors in view (unposed, under 4 measured) | poses | median mm "
        "| p95 mm | NEES/dof position | NEES/dof pose (6) | wrong-label frames (any frame, posed) "
        "| no-label frames / 4+ measured |"
    )
    rule = "|---|---|---|---|---|---|---|---|---|---|"
    out = [
        "## Pose and identification on the held-out families (offline, both detectors)",
        "",
        f"First {res['frames_per_condition']} frames of each condition at its own rate, from the dock (the",
        "identifier's prior: the true start pose, 1 m / 0.35 rad); nodes' defaults with the balls' radius and",
        "the running detector's centre-error model. Availability: frames with a pose among those with four or",
        "more anchors in view (simulator truth); in brackets, those without a pose that had fewer than four",
        "anchors measured (a centre within 15 cm: balls missed or ranged far off). Error, NEES: every pose",
        "(base_link position; pose: position and rotation). Identification (`labels_verdict`, frames with four",
        "or more anchors measured): frames with a wrong anchor label, and with fewer than four labelled; in",
        "brackets, frames with a wrong anchor label among all frames and among the posed ones. Done when",
        "(issue 21): a pose on every frame with 4+ in view, median <= 1 cm, position NEES per dof in [0.5, 2],",
        "no wrong label.",
        "",
        head.format("seeds"),
        rule,
    ]
    for row, per in res["pooled"].items():
        n = len(res["seeds"] if row == "held-out" else res["tuning_seeds"])
        for d in dets:
            out.append(f"| {row} ({n}) | {d} | " + _cells(per[d]) + " |")
    out.append("")
    for d, c in res["checks"].items():

        def yn(key: str, c: dict = c) -> str:
            return "yes" if c[key] else "no"

        out.append(
            f"- {d}: pose on every 4+ frame {yn('pose_on_every_4_in_view_frame')}"
            f" (short on: {', '.join(c['conditions_missing_poses']) or 'none'}); median <= 1 cm "
            f"{yn('median_within_1cm')}; NEES in [0.5, 2] {yn('nees_within_0.5_2')};"
            f" never wrong {yn('identification_never_wrong')} (wrong on: {', '.join(c['conditions_wrong']) or 'none'})"
        )
    out += ["", "Per held-out condition:", "", head.format("seed, rate, layout, noise, speed"), rule]
    for seed, c in res["conditions"].items():
        i = c["info"]
        label = f"{seed}, {i['rate_hz']:g} Hz, {i['layout']}, {i['noise_domain']}, {i['speed_mps']:.2f} m/s"
        for d in dets:
            out.append(f"| {label} | {d} | " + _cells(c[d]) + " |")
    out.append("")
    return out


def main() -> None:
    import json
    import sys

    if "tuning" in sys.argv:
        res = run((), TUNING_SEEDS)
    else:
        res = run()
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
