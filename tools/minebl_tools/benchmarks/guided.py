"""Recall and false detections with and without prediction-guided detection, by range.

Per frame of each family condition: the classical detector over the whole frame, then
:func:`minebl_ros.core.detection.guided.detect_near` round every anchor's pixel predicted from a
pose with the error of a tracked pose (``POSE_SIGMA_M`` and ``POSE_SIGMA_RAD`` per axis, drawn
per frame). A wholly visible anchor inside the image counts as found when a detection lies within
half its radius (at least 1.5 px); a detection near no visible ball is false.
"""

from __future__ import annotations

import math

import numpy as np

from minebl_ros.core.camera_model import project
from minebl_ros.core.detection.classical import detect_nodes
from minebl_ros.core.detection.guided import detect_near
from minebl_ros.core.transforms import Transform
from minebl_ros.sim.family import HELD_OUT_SEEDS, SceneFamily
from minebl_tools.benchmarks.ranging_heldout import BINS

POSE_SIGMA_M = 0.01
POSE_SIGMA_RAD = 0.003
FRAMES = 10


def _rotvec(w: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(w).as_matrix()


def _predictions(sim, cam: Transform, rng: np.random.Generator) -> list[tuple[float, float, float]]:
    noisy = cam @ Transform(_rotvec(rng.normal(size=3) * POSE_SIGMA_RAD), rng.normal(size=3) * POSE_SIGMA_M)
    pc = noisy.inverse().apply(sim.anchor_positions)
    intr = sim.intrinsics
    out = []
    for p in pc:
        if not 0.5 < p[2] < 10.5:
            continue
        u, v = project(p[None], intr)[0]
        r = intr.fx * sim.scenario.ball_radius / p[2]
        if -r <= u < intr.width + r and -r <= v < intr.height + r:
            out.append((float(u), float(v), float(r)))
    return out


def run(seeds: tuple[int, ...] = HELD_OUT_SEEDS, frames: int = FRAMES) -> dict:
    fam = SceneFamily()
    counts = {
        mode: {f"{lo:g}-{hi:g}m": [0, 0] for lo, hi in BINS} | {"false": 0, "frames": 0}
        for mode in ("whole frame", "whole frame + guided")
    }
    for seed in seeds:
        sim = fam.condition(seed).simulator()
        h, w = sim.intrinsics.height, sim.intrinsics.width
        rng = np.random.default_rng([seed, 77])
        for k in np.linspace(0, sim.num_frames - 1, frames).astype(int):
            f = sim.frame(int(k))
            base = detect_nodes(f.color)
            guided = base + detect_near(f.color, _predictions(sim, f.camera_in_map, rng), base)
            for mode, dets in (("whole frame", base), ("whole frame + guided", guided)):
                c = counts[mode]
                c["frames"] += 1
                for d in dets:
                    if not any(math.hypot(d.u - t.u, d.v - t.v) <= max(1.5, 0.5 * t.radius_px) for t in f.visible):
                        c["false"] += 1
                for t in f.visible:
                    r = t.radius_px
                    inside = r + 1 <= t.u <= w - 2 - r and r + 1 <= t.v <= h - 2 - r
                    if t.kind != "anchor" or t.visible_fraction <= 0.9 or not inside:
                        continue
                    z = float(np.linalg.norm(t.position_cam))
                    for lo, hi in BINS:
                        if lo <= z < hi:
                            found = any(math.hypot(d.u - t.u, d.v - t.v) <= max(1.5, 0.5 * r) for d in dets)
                            c[f"{lo:g}-{hi:g}m"][0] += int(found)
                            c[f"{lo:g}-{hi:g}m"][1] += 1
    out = {}
    for mode, c in counts.items():
        row = {"false_per_frame": c["false"] / max(c["frames"], 1), "frames": c["frames"]}
        for key, (hit, n) in ((k, v) for k, v in c.items() if k.endswith("m")):
            row[f"recall_{key}"] = hit / n if n else float("nan")
            row[f"n_{key}"] = n
        hit = sum(c[k][0] for k in ("5-8m", "8-10m"))
        n = sum(c[k][1] for k in ("5-8m", "8-10m"))
        row["recall_5-10m"] = hit / n if n else float("nan")
        out[mode] = row
    return {"pose_sigma_m": POSE_SIGMA_M, "pose_sigma_rad": POSE_SIGMA_RAD, "seeds": list(seeds), "rows": out}


def markdown(res: dict) -> list[str]:
    rows = res["rows"]
    keys = [k for k in next(iter(rows.values())) if k.startswith("recall_")]
    out = [
        "## Prediction-guided detection (classical detector, held-out families)",
        "",
        f"Anchor recall by true range over {len(res['seeds'])} held-out conditions, {FRAMES} frames each; guided "
        "windows",
        f"round each anchor's pixel predicted from a pose off by {100 * res['pose_sigma_m']:g} cm and "
        f"{math.degrees(res['pose_sigma_rad']):.2g} deg per axis.",
        "",
        "| detection | " + " | ".join(k.removeprefix("recall_") for k in keys) + " | false detections per frame |",
        "|---|" + "---|" * (len(keys) + 1),
    ]
    for mode, r in rows.items():
        out.append(
            f"| {mode} | " + " | ".join(f"{100 * r[k]:.1f} %" for k in keys) + f" | {r['false_per_frame']:.2f} |"
        )
    out.append("")
    return out


def main() -> None:
    import json
    import sys

    from minebl_ros.sim.family import TUNING_SEEDS

    print(json.dumps(run(TUNING_SEEDS if "tuning" in sys.argv else HELD_OUT_SEEDS), indent=1))


if __name__ == "__main__":
    main()
