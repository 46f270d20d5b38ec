"""Survey from drives, localization on the surveyed map, and phantom targets with and without a distractor map.

In the simulator, a third of a scenario's anchors beyond the dock's view are left out of the map
(the scene still holds them), the rest is the surveyed map. Drive 1 is the scenario itself, drive 2
the same tunnel driven 0.6 m to the side with another noise seed. Each rendered frame is detected
once and fed to several in-process pipelines (:class:`~minebl_ros.offline.OfflinePipeline`,
each with its own state), so the variants see the same frames:

- survey: drive 1 alone and drives 1 + 2 through :func:`minebl_ros.core.survey.survey` on the
  partial map; position error of each new ball against the hidden truth (median, p95, over the
  balls seen from at least 2 m of baseline), NEES per axis, and every ball written to the map
  checked against the truth (a hidden anchor within 10 cm, never a lamp or a target);
- localization of drive 1 on the extended map against the full map (median pose error ratio);
- phantom targets of drive 1 on the full map: published target fixes more than 0.5 m from every
  true target, with today's M-of-N confirmation, with the evidence rule, with the evidence
  rule plus the distractor map surveyed from drive 2, and each of the two with the size test
  (``TrackerConfig.size_gate``; the survey and localization runs use it too); recall: the share
  of true targets within 10 m in view of which a fix lies within 0.5 m. The size test's bias and
  spread were measured on drive 2 of the tunnel and clutter scenarios (the survey drives), never
  on drive 1.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import yaml

from minebl_ros.core.anchors import AnchorMap
from minebl_ros.core.detection.classical import detect_nodes
from minebl_ros.core.labelling import DistractorMap
from minebl_ros.core.survey import SurveyFrame, SurveyResult, survey
from minebl_ros.core.tracking import TrackerConfig
from minebl_ros.core.transforms import Transform
from minebl_ros.offline import OfflineConfig, OfflinePipeline, depth_mm_to_m
from minebl_ros.resources import node_params, params_dir, scenario_path
from minebl_ros.sim.render import TunnelSimulator
from minebl_ros.sim.scenario import Scenario
from minebl_ros.survey_cli import frame_observations

PHANTOM_M = 0.5
RECALL_RANGE_M = 10.0
MIN_BASELINE_M = 2.0
DOCK_VIEW_M = 5.0
"""Anchors within this distance ahead of the dock stay in the map: the start-up identification needs them."""

SURVEY_SCENES = ("tunnel", "clutter")
PHANTOM_SCENES = ("tunnel", "clutter", "default", "corridor", "far", "dark")


def _scene(name: str, second: bool = False) -> tuple[TunnelSimulator, AnchorMap]:
    d = yaml.safe_load(scenario_path(name).read_text())
    if second:
        d["seed"] = int(d.get("seed", 0)) + 1000
        robot = d.setdefault("robot", {})
        robot["start_y"] = float(robot.get("start_y", 0.0)) + (0.6 if float(robot.get("start_y", 0.0)) <= 0 else -0.6)
    sc = Scenario.from_dict(d)
    p = node_params([params_dir() / sc.anchor_map])
    amap = AnchorMap.from_flat(p["anchor_ids"], p["anchor_positions"], radius=p["anchor_radius"])
    return TunnelSimulator(sc, list(amap.ids), amap.positions), amap


def hide_third(amap: AnchorMap, dock_x: float) -> tuple[AnchorMap, list[str]]:
    """Every third anchor beyond the dock's view left out: (the partial map, the hidden ids)."""
    far = [i for i, p in enumerate(amap.positions) if p[0] > dock_x + DOCK_VIEW_M]
    hidden = [amap.ids[i] for i in far[1::3]]
    keep = [i for i, a in enumerate(amap.ids) if a not in hidden]
    part = AnchorMap.from_flat([amap.ids[i] for i in keep], amap.positions[keep].ravel().tolist(), amap.radius)
    return part, hidden


@dataclass(eq=False)
class _Variant:
    """One pipeline over the drive and what it produced."""

    pipe: OfflinePipeline
    frames: list[SurveyFrame]
    pose_errors: list[float]
    fixes: int = 0
    phantoms: int = 0
    in_range: int = 0
    recalled: int = 0


def _drive(sim: TunnelSimulator, variants: dict[str, _Variant], frames: Sequence[int], drive: int) -> None:
    intr = sim.intrinsics
    for k in frames:
        f = sim.frame(k)
        dets = detect_nodes(f.color)
        depth = depth_mm_to_m(f.depth_mm)
        truth = [t.position for t in f.targets]
        near = [
            t.position
            for t in f.targets
            if any(n.kind == "target" and str(n.id) == str(t.id) and n.range_m <= RECALL_RANGE_M for n in f.visible)
        ]
        for v in variants.values():
            step, sf = frame_observations(v.pipe, dets, depth, intr, f.stamp, drive)
            if sf is not None:
                v.frames.append(sf)
            if step.pose is None:
                continue
            v.pose_errors.append(float(np.linalg.norm(step.pose.base_in_map.translation - f.base_in_map.translation)))
            fixes = [np.asarray(t.position) for t in step.targets]
            v.fixes += len(fixes)
            v.phantoms += sum(not any(np.linalg.norm(x - q) <= PHANTOM_M for q in truth) for x in fixes)
            v.in_range += len(near)
            v.recalled += sum(any(np.linalg.norm(x - q) <= PHANTOM_M for x in fixes) for q in near)


def _variant(sim: TunnelSimulator, amap: AnchorMap, config: OfflineConfig, distractors=None) -> _Variant:
    start = sim.base_pose(0.0)
    pipe = OfflinePipeline(
        amap, sim.camera_in_base, Transform(start.rotation, start.translation), config, sim.intrinsics, distractors
    )
    return _Variant(pipe, [], [])


def _survey_row(res: SurveyResult, sim: TunnelSimulator, hidden: list[str]) -> dict:
    truth = {a: sim.anchor_positions[sim.anchor_ids.index(a)] for a in hidden}
    lamps = [s.centre for s in sim._static if s.kind == "lamp" and hasattr(s, "centre")]
    err, nees, wrong = [], [], 0
    for b in res.balls:
        d = {a: float(np.linalg.norm(b.position - p)) for a, p in truth.items()}
        best = min(d, key=d.get) if d else None
        if best is None or d[best] > 0.1:
            wrong += b.well_determined
            continue
        if b.baseline_m >= MIN_BASELINE_M:
            e = b.position - truth[best]
            err.append(float(np.linalg.norm(e)))
            nees.append(e * e / np.diag(b.covariance))
    nees = np.array(nees).reshape(-1, 3)
    lamp_dist = [min((float(np.linalg.norm(d.position - q)) for q in lamps), default=np.inf) for d in res.distractors]
    return {
        "hidden_anchors": len(hidden),
        "new_balls": len(res.balls),
        "well_determined": int(sum(b.well_determined for b in res.balls)),
        "balls_2m_baseline": len(err),
        "median_error_m": float(np.median(err)) if err else float("nan"),
        "p95_error_m": float(np.percentile(err, 95)) if err else float("nan"),
        "nees_x": float(nees[:, 0].mean()) if len(nees) else float("nan"),
        "nees_y": float(nees[:, 1].mean()) if len(nees) else float("nan"),
        "nees_z": float(nees[:, 2].mean()) if len(nees) else float("nan"),
        "written_not_a_hidden_anchor": int(wrong),
        "distractors": len(res.distractors),
        "distractors_at_a_lamp": int(sum(x < 0.3 for x in lamp_dist)),
        "moving_excluded": len(res.moving),
        "error_correlation": float(res.correlation),
        "median_sigma_m": float(np.median([b.sigma for b in res.balls])) if res.balls else float("nan"),
    }


def _phantom(v: _Variant) -> dict:
    return {
        "target_fixes": v.fixes,
        "phantom_share": v.phantoms / v.fixes if v.fixes else 0.0,
        "recall_10m": v.recalled / v.in_range if v.in_range else float("nan"),
    }


def bench_scene(name: str, frames: Sequence[int] | None = None, with_survey: bool = True) -> dict:
    """One scenario: the survey rows (when ``with_survey``) and the phantom rows."""
    sim, full = _scene(name)
    sim2, _ = _scene(name, second=True)
    frames = range(sim.num_frames) if frames is None else frames
    part, hidden = hide_third(full, sim.base_pose(0.0).translation[0])
    today = OfflineConfig(tracker=TrackerConfig(require_evidence=False, size_gate=False))
    no_size = OfflineConfig(tracker=TrackerConfig(size_gate=False))
    # The size test is off by default (it costs the tunnel's recall); the survey and localization runs use it.
    base = OfflineConfig(tracker=TrackerConfig(size_gate=True))
    # Drive 2: the survey of the distractors (on the full map) and of the new balls (partial map).
    v2 = {"full": _variant(sim2, full, base)}
    if with_survey:
        v2["part"] = _variant(sim2, part, base)
    _drive(sim2, v2, frames, drive=1)
    distractor_survey = survey(v2["full"].frames, full)
    dmap = DistractorMap(np.array([d.position for d in distractor_survey.distractors]).reshape(-1, 3))
    v1 = {
        "today": _variant(sim, full, today),
        "evidence": _variant(sim, full, no_size),
        "evidence+map": _variant(sim, full, no_size, dmap),
        "size": _variant(sim, full, base),
        "size+map": _variant(sim, full, base, dmap),
    }
    if with_survey:
        v1["part"] = _variant(sim, part, base)
    _drive(sim, v1, frames, drive=0)
    out = {
        "phantom": {
            "M-of-N (today)": _phantom(v1["today"]),
            "evidence rule, no map": _phantom(v1["evidence"]),
            "evidence rule + distractor map": {
                **_phantom(v1["evidence+map"]),
                "mapped_distractors": len(dmap.positions),
            },
            "evidence + size, no map": _phantom(v1["size"]),
            "evidence + size + distractor map": _phantom(v1["size+map"]),
        }
    }
    if not with_survey:
        return out
    one = survey(v1["part"].frames, part)
    two = survey(v1["part"].frames + v2["part"].frames, part)
    out["survey"] = {"one drive": _survey_row(one, sim, hidden), "two drives": _survey_row(two, sim, hidden)}
    # Localize drive 1 again on the extended maps; the full map's run is v1["size"] (same config as theirs).
    v3 = {
        "one": _variant(sim, one.extended_map(part), base),
        "two": _variant(sim, two.extended_map(part), base),
    }
    _drive(sim, v3, frames, drive=0)
    ref = float(np.median(v1["size"].pose_errors))
    out["localization"] = {
        "full map": {"median_error_m": ref, "poses": len(v1["size"].pose_errors), "ratio_vs_full": 1.0},
        "partial map": _loc(v1["part"], ref),
        "extended, one drive": _loc(v3["one"], ref),
        "extended, two drives": _loc(v3["two"], ref),
    }
    return out


def _loc(v: _Variant, ref: float) -> dict:
    m = float(np.median(v.pose_errors)) if v.pose_errors else float("nan")
    return {"median_error_m": m, "poses": len(v.pose_errors), "ratio_vs_full": m / ref}


def run(survey_scenes: Sequence[str] = SURVEY_SCENES, phantom_scenes: Sequence[str] = PHANTOM_SCENES) -> dict:
    """What `make bench` records under ``survey``."""
    out = {}
    for name in phantom_scenes:
        out[name] = bench_scene(name, with_survey=name in survey_scenes)
        print(f"survey benchmark, {name}: {json.dumps(out[name])}", flush=True)
    return out


def markdown(res: dict) -> list[str]:
    """BENCHMARKS.md section for :func:`run`'s figures."""
    md = [
        "## Survey from a drive, and phantom targets (`minebl survey`, `distractor_positions`)",
        "",
        "A third of the anchors beyond the dock's view hidden from the map (still in the scene), surveyed",
        "from drive 1 (the scenario) and drives 1 + 2 (0.6 m to the side, another seed). Errors against the",
        f"hidden truth over the balls seen from >= {MIN_BASELINE_M:g} m of baseline. Target: median <= 1.5 cm,",
        "p95 <= 4 cm, NEES per axis 0.5 to 2; pose on the extended map within 1.3x the full map's.",
        "",
        "| scene | drives | hidden | new | well det. | >=2 m | median cm | p95 cm | NEES x/y/z | not an anchor | "
        "distractors (at a lamp) | moving |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for scene, r in res.items():
        for drives, s in r.get("survey", {}).items():
            md.append(
                f"| {scene} | {drives} | {s['hidden_anchors']} | {s['new_balls']} | {s['well_determined']} | "
                f"{s['balls_2m_baseline']} | {100 * s['median_error_m']:.2f} | {100 * s['p95_error_m']:.2f} | "
                f"{s['nees_x']:.2f}/{s['nees_y']:.2f}/{s['nees_z']:.2f} | {s['written_not_a_hidden_anchor']} | "
                f"{s['distractors']} ({s['distractors_at_a_lamp']}) | {s['moving_excluded']} |"
            )
    md += ["", "| scene | map | poses | median pose error (mm) | ratio to full map |", "|---|---|---|---|---|"]
    for scene, r in res.items():
        for k, s in r.get("localization", {}).items():
            md.append(f"| {scene} | {k} | {s['poses']} | {1000 * s['median_error_m']:.1f} | {s['ratio_vs_full']:.2f} |")
    md += [
        "",
        f"Phantom target fixes (> {PHANTOM_M:g} m from every true target) and recall (true targets within",
        f"{RECALL_RANGE_M:g} m in view with a fix within {PHANTOM_M:g} m), drive 1 on the full map; the distractor",
        "map is surveyed from drive 2. Target: <= 1 % with a map, <= 5 % without, recall no lower than today's.",
        "The size test's detector bias and spread come from drive 2 of tunnel and clutter (tuning); the other",
        "scenes were not used to tune it.",
        "",
        "| scene | confirmation | fixes | phantom share | recall within 10 m |",
        "|---|---|---|---|---|",
    ]
    for scene, r in res.items():
        for k, s in r["phantom"].items():
            md.append(
                f"| {scene} | {k} | {s['target_fixes']} | {100 * s['phantom_share']:.1f} % | "
                f"{100 * s['recall_10m']:.1f} % |"
            )
    return md + [""]
