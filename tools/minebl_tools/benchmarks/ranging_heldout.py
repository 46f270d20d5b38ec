"""Camera-to-anchor ranging on scene and sensor families: tuning seeds and, separately, held-out seeds.

Every condition (:mod:`minebl_ros.sim.family`) is rendered as ``SEGMENTS`` runs of
``LENGTH`` consecutive frames at its own frame rate; every method sees the same frames and the same
detections (the classical detector's, matched to wholly visible balls) and keeps its own state per
run. The offset self-calibration is fed the anchors' true labels (what a correct identification
gives); "+ pose" methods also get the camera's true motion between frames (what a pose track gives),
the others none (before identification has succeeded). Errors are of the camera-to-anchor range,
binned by true range: bias, RMSE, the reported sigma (root mean reported variance) and the NEES.

The two suspected mechanisms of the far bias are measured directly: the spatial filter alone
(temporal off) against raw, by range, beside the range beyond which the ball-to-wall disparity step
falls below the filter's edge threshold; and the temporal filter alone (spatial off) without a
pose, its bias regressed on the distance the camera moves per frame (an exponential average lags
by (1 - alpha) / alpha frames).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace

import numpy as np

from minebl_ros.core.detection import CENTRE_ERROR_MODELS
from minebl_ros.core.ranging import RangingParams, point_range
from minebl_ros.sim.family import HELD_OUT_SEEDS, TUNING_SEEDS, Condition, SceneFamily
from minebl_tools.benchmarks import centre_error
from minebl_tools.benchmarks.ranging import _ranger_method, _realsense_method, matched_detections

BINS = ((0.5, 2.0), (2.0, 5.0), (5.0, 8.0), (8.0, 10.0))
SEGMENTS = 3
LENGTH = 15
MIN_SAMPLES = 8
"""A bin of one condition with fewer samples is not judged (its RMSE is too uncertain)."""
DEFAULT_METHODS = ("guarded", "guarded + pose")
RAW = "raw"


@dataclass(frozen=True)
class HeldoutMethod:
    """A ranging configuration and whether it gets the camera's motion."""

    name: str
    kind: str  # "ranger" or "librealsense"
    params: RangingParams
    pose: bool


def methods(base: RangingParams) -> list[HeldoutMethod]:
    dn = base.denoise
    no_t, no_s = replace(dn, temporal=False), replace(dn, spatial=False)
    pn = replace(base, denoise_mode="per_node")
    gd = replace(base, denoise_mode="guarded")
    return [
        HeldoutMethod(RAW, "ranger", replace(base, denoise_mode="raw"), False),
        HeldoutMethod("per_node", "ranger", pn, False),
        HeldoutMethod("per_node + pose", "ranger", pn, True),
        HeldoutMethod("per_node spatial only", "ranger", replace(pn, denoise=no_t), False),
        HeldoutMethod("per_node spatial only, silhouette", "ranger", replace(pn, denoise=no_t, silhouette=True), False),
        HeldoutMethod("per_node temporal only", "ranger", replace(pn, denoise=no_s), False),
        HeldoutMethod("per_node temporal only + pose", "ranger", replace(pn, denoise=no_s), True),
        HeldoutMethod("full_frame", "ranger", replace(base, denoise_mode="full_frame"), False),
        HeldoutMethod("librealsense", "librealsense", base, False),
        HeldoutMethod("guarded", "ranger", gd, False),
        HeldoutMethod("guarded + pose", "ranger", gd, True),
    ]


def _bin_key(lo: float, hi: float) -> str:
    return f"{lo:g}-{hi:g}m"


def onnx_methods(base: RangingParams) -> list[HeldoutMethod]:
    """On the ONNX detector's detections: raw and the default with the ONNX detector's own centre
    model, and the default with the classical one's (what the ranging used whatever the detector)."""
    onnx = CENTRE_ERROR_MODELS["onnx"]
    own = replace(
        base, centre_sigma_px=onnx.sigma_px, centre_sigma_growth=onnx.growth, centre_sigma_knee_px=onnx.knee_px
    )
    return [
        HeldoutMethod(RAW, "ranger", replace(own, denoise_mode="raw"), False),
        HeldoutMethod("guarded + pose, classical centre model", "ranger", replace(base, denoise_mode="guarded"), True),
        HeldoutMethod("guarded", "ranger", replace(own, denoise_mode="guarded"), False),
        HeldoutMethod("guarded + pose", "ranger", replace(own, denoise_mode="guarded"), True),
    ]


def run_condition(
    cond: Condition, base: RangingParams | None = None, detector: str = "classical"
) -> dict[str, list[tuple[float, float, float, float]]]:
    """(true range, error, reported variance, centre NEES per dof) of every camera-to-anchor range, per method."""
    sim = cond.simulator()
    intr = sim.intrinsics
    base = RangingParams() if base is None else base
    base = replace(base, ball_radius=cond.scenario.ball_radius)  # the user knows the balls they mounted
    ms = methods(base) if detector == "classical" else onnx_methods(base)
    detect = centre_error.detector(detector)
    anchors = dict(zip(cond.anchor_ids, cond.anchor_positions, strict=True))
    out: dict[str, list] = {m.name: [] for m in ms}
    n = sim.num_frames
    starts = np.linspace(int(0.1 * n), max(int(0.1 * n), n - LENGTH - 1), SEGMENTS).astype(int)
    for k0 in starts:
        runs = {}
        for m in ms:
            make = _realsense_method(m.params) if m.kind == "librealsense" else _ranger_method(m.params)
            runs[m.name] = (make(intr), m.pose)
        last = None
        for k in range(int(k0), int(k0) + LENGTH):
            f = sim.frame(k)
            observed = matched_detections(f, detect)
            motion = None if last is None else f.camera_in_map.inverse() @ last.camera_in_map
            last = f
            for name, (run, pose) in runs.items():
                res, _ = run(f.depth_mm, observed, f.stamp, anchors, motion if pose else None)
                for o, mm in zip(observed, res, strict=True):
                    if mm is None or o.kind != "anchor":
                        continue
                    true = float(np.linalg.norm(o.truth_cam))
                    rng = point_range(mm.position, mm.covariance)
                    e3 = mm.position - o.truth_cam
                    nees3 = float(e3 @ np.linalg.solve(mm.covariance, e3)) / 3.0
                    out[name].append((true, rng.range - true, rng.variance, nees3))
        for run, _ in runs.values():
            if hasattr(run, "close"):
                run.close()
    return out


def bin_stats(samples: list[tuple[float, float, float, float]]) -> dict[str, dict[str, float]]:
    a = np.array(samples, float).reshape(-1, 4)
    out = {}
    for lo, hi in BINS:
        sel = a[(a[:, 0] >= lo) & (a[:, 0] < hi)]
        if not len(sel):
            out[_bin_key(lo, hi)] = {"n": 0}
            continue
        e, v = sel[:, 1], sel[:, 2]
        out[_bin_key(lo, hi)] = {
            "n": int(len(sel)),
            "bias_m": float(np.mean(e)),
            "rmse_m": float(np.sqrt(np.mean(e * e))),
            "sigma_m": float(np.sqrt(np.mean(v))),
            "nees": float(np.mean(e * e / v)),
            "point_nees_per_dof": float(np.mean(sel[:, 3])),
        }
    return out


def checks(per_cond: dict[str, dict], pooled: dict[str, dict]) -> dict[str, dict]:
    """The issue's Done-when on ranging, per default method: bias within 0.3 reported sigma per bin
    (pooled), RMSE <= 1.1 raw in every judged bin of every condition, and the median condition's
    RMSE within 5 m (<= 1.5 cm) and at 5-10 m (<= 6 cm)."""
    out = {}
    for name in DEFAULT_METHODS:
        bias_ok, worst_ratio, fails = {}, {}, []
        for b in (_bin_key(lo, hi) for lo, hi in BINS):
            s = pooled[name][b]
            bias_ok[b] = bool(s.get("n", 0) == 0 or abs(s["bias_m"]) <= 0.3 * s["sigma_m"])
            ratios = []
            for seed, rows in per_cond.items():
                m, r = rows[name][b], rows[RAW][b]
                if m.get("n", 0) >= MIN_SAMPLES and r.get("n", 0) >= MIN_SAMPLES:
                    ratio = m["rmse_m"] / max(r["rmse_m"], 1e-9)
                    ratios.append(ratio)
                    if ratio > 1.1:
                        fails.append(f"{seed} {b}: {ratio:.2f}x raw")
            worst_ratio[b] = float(max(ratios)) if ratios else float("nan")
        near, far = [], []
        for rows in per_cond.values():
            near += [rows[name][b]["rmse_m"] for b in ("0.5-2m", "2-5m") if rows[name][b].get("n", 0) >= MIN_SAMPLES]
            far += [rows[name][b]["rmse_m"] for b in ("5-8m", "8-10m") if rows[name][b].get("n", 0) >= MIN_SAMPLES]
        med_near = float(np.median(near)) if near else float("nan")
        med_far = float(np.median(far)) if far else float("nan")
        out[name] = {
            "bias_within_0.3_sigma": bias_ok,
            "worst_rmse_ratio_vs_raw": worst_ratio,
            "rmse_over_1.1x_raw": fails,
            "median_condition_rmse_within_5m_m": med_near,
            "median_condition_rmse_5_10m_m": med_far,
            "pass": bool(all(bias_ok.values()) and not fails and med_near <= 0.015 and med_far <= 0.06),
        }
    return out


def worse_than_raw(per_cond: dict[str, dict]) -> dict[str, list[int]]:
    """Per method: [condition-bins with RMSE over 1.1x raw's, condition-bins judged]."""
    out: dict[str, list[int]] = {}
    for rows in per_cond.values():
        for name, row in rows.items():
            c = out.setdefault(name, [0, 0])
            for b, m in row.items():
                r = rows[RAW][b]
                if m.get("n", 0) >= MIN_SAMPLES and r.get("n", 0) >= MIN_SAMPLES:
                    c[1] += 1
                    c[0] += int(m["rmse_m"] > 1.1 * r["rmse_m"])
    return out


def mechanisms(per_cond: dict[str, dict], infos: dict[str, dict], edge_px: float, alpha: float) -> dict:
    """Evidence for the two suspected mechanisms of the far bias (see the module docstring)."""
    fb = 424.0 * 0.095  # the family's camera: 848 px over 90 degrees
    spatial, temporal = [], []
    for seed, rows in per_cond.items():
        info = infos[seed]
        step_off = info["ball_radius_m"] + info["gap_m"]
        crossover = math.sqrt(fb * step_off / edge_px)  # beyond it the ball-to-wall step < edge threshold
        for b in ("2-5m", "5-8m", "8-10m"):
            s, r = rows["per_node spatial only"][b], rows[RAW][b]
            if s.get("n", 0) >= MIN_SAMPLES and r.get("n", 0) >= MIN_SAMPLES:
                spatial.append((crossover, b, s["bias_m"] - r["bias_m"]))
        t, tp = rows["per_node temporal only"], rows["per_node temporal only + pose"]
        e = [(t[b]["bias_m"] - rows[RAW][b]["bias_m"]) for b in ("2-5m", "5-8m") if t[b].get("n", 0) >= MIN_SAMPLES]
        ep = [tp[b]["bias_m"] - rows[RAW][b]["bias_m"] for b in ("2-5m", "5-8m") if tp[b].get("n", 0) >= MIN_SAMPLES]
        if e:
            temporal.append((info["speed_mps"] / info["rate_hz"], float(np.mean(e)), float(np.mean(ep or [np.nan]))))
    out: dict = {"spatial_edge_threshold_px": edge_px, "temporal_alpha": alpha}
    sp = np.array([x[2] for x in spatial]) if spatial else np.zeros(0)
    bins = [x[1] for x in spatial]
    out["spatial_only_extra_bias_m_by_bin"] = {
        b: float(np.median(sp[[i for i, bb in enumerate(bins) if bb == b]])) if b in bins else float("nan")
        for b in ("2-5m", "5-8m", "8-10m")
    }
    out["median_crossover_range_m"] = float(np.median([x[0] for x in spatial])) if spatial else float("nan")
    if len(temporal) >= 3:
        a = np.array(temporal)
        x, y = a[:, 0], a[:, 1]
        slope = float(np.sum(x * y) / max(np.sum(x * x), 1e-12))
        out["temporal_no_pose_bias_per_m_moved_per_frame"] = slope
        out["temporal_lag_predicted_frames"] = (1.0 - alpha) / alpha
        out["temporal_no_pose_bias_corr_with_motion"] = float(np.corrcoef(x, y)[0, 1]) if np.std(x) > 0 else 0.0
        out["temporal_with_pose_median_extra_bias_m"] = float(np.nanmedian(a[:, 2]))
        out["temporal_no_pose_median_extra_bias_m"] = float(np.median(y))
    return out


def run(
    tuning: tuple[int, ...] = TUNING_SEEDS,
    held_out: tuple[int, ...] = HELD_OUT_SEEDS,
    family: SceneFamily | None = None,
    onnx: bool = True,
) -> dict:
    """What `make bench` records under ``ranging_heldout``; ``onnx``: the held-out conditions again on
    the ONNX detector's detections (raw and the default)."""
    fam = SceneFamily() if family is None else family
    base = RangingParams()
    res: dict = {
        "family": {k: v for k, v in asdict(fam).items()},
        "methods": {m.name: {"denoise_mode": m.params.denoise_mode, "pose": m.pose} for m in methods(base)},
        "bins": [_bin_key(lo, hi) for lo, hi in BINS],
    }
    for split, seeds in (("tuning", tuning), ("held_out", held_out)):
        if not seeds:
            continue
        per_cond, pooled_raw, infos = {}, {}, {}
        for seed in seeds:
            cond = fam.condition(seed)
            samples = run_condition(cond, base)
            infos[str(seed)] = cond.info
            per_cond[str(seed)] = {name: bin_stats(s) for name, s in samples.items()}
            for name, s in samples.items():
                pooled_raw.setdefault(name, []).extend(s)
        pooled = {name: bin_stats(s) for name, s in pooled_raw.items()}
        res[split] = {
            "seeds": list(seeds),
            "conditions": infos,
            "per_condition": per_cond,
            "pooled": pooled,
            "checks": checks(per_cond, pooled),
            "worse_than_raw": worse_than_raw(per_cond),
            "mechanisms": mechanisms(per_cond, infos, base.denoise.spatial_delta_px, base.denoise.temporal_alpha),
        }
    if held_out and onnx:
        res["held_out_onnx"] = onnx_split(held_out, fam, base)
    return res


def onnx_split(seeds: tuple[int, ...], fam: SceneFamily, base: RangingParams) -> dict:
    """The conditions of ``seeds`` on the ONNX detector's detections (:func:`onnx_methods`)."""
    pooled_raw, per_cond = {}, {}
    for seed in seeds:
        samples = run_condition(fam.condition(seed), base, "onnx")
        per_cond[str(seed)] = {name: bin_stats(s) for name, s in samples.items()}
        for name, s in samples.items():
            pooled_raw.setdefault(name, []).extend(s)
    pooled = {name: bin_stats(s) for name, s in pooled_raw.items()}
    return {
        "per_condition": per_cond,
        "pooled": pooled,
        "checks": checks(per_cond, pooled),
        "worse_than_raw": worse_than_raw(per_cond),
    }


def markdown(res: dict) -> list[str]:
    """BENCHMARKS.md section of :func:`run`'s figures."""
    bins = res["bins"]
    held = res.get("held_out", {}).get("seeds", [0])
    out = [
        "## Ranging on held-out scene and sensor families",
        "",
        f"`minebl_ros/sim/family.py`: {len(res.get('held_out', {}).get('seeds', []))} held-out conditions"
        f" (seeds {held[0]}-{held[-1]}, never looked at while tuning) and "
        f"{len(res.get('tuning', {}).get('seeds', []))} tuning ones, each {SEGMENTS} runs of {LENGTH} consecutive "
        "frames at its own rate; the classical detector's detections matched to wholly visible balls; "
        "offset self-calibration fed true anchor labels; '+ pose' gets the camera's true motion between frames, "
        "the others none.",
        "Camera-to-anchor range, pooled over the split's conditions: bias / RMSE / reported sigma (cm) and NEES.",
        "",
        "Default `denoise_mode: guarded` (RangingParams, ranging_node, params/minebl.yaml), chosen on the tuning",
        "conditions: the paper's chain (`per_node`, `full_frame`) and librealsense's filters made ranges worse than",
        "raw depth in most range bins, through both suspected mechanisms (below); `guarded` is raw depth per frame,",
        "each node's range averaged over frames only when the camera's motion is known (a pose), gated per node at",
        "3 sigma of its innovation. The paper's chain stays available (`denoise_mode: per_node`) and measured here.",
        "",
    ]
    titles = {
        "held_out": "Held-out conditions, classical detector",
        "held_out_onnx": "Held-out conditions, ONNX detector",
        "tuning": "Tuning conditions, classical detector",
    }
    for split, title in titles.items():
        if split not in res:
            continue
        r = res[split]
        out += [
            f"### {title}",
            "",
            "| method | "
            + " | ".join(f"{b} bias / RMSE / sigma (range NEES / point NEES per dof)" for b in bins)
            + " |",
            "|---|" + "---|" * len(bins),
        ]
        for name, row in r["pooled"].items():
            cells = []
            for b in bins:
                s = row[b]
                if not s.get("n"):
                    cells.append("")
                    continue
                cells.append(
                    f"{100 * s['bias_m']:+.2f} / {100 * s['rmse_m']:.2f} / {100 * s['sigma_m']:.2f}"
                    f" ({s['nees']:.2g} / {s.get('point_nees_per_dof', float('nan')):.2g})"
                )
            out.append(f"| {name} | " + " | ".join(cells) + " |")
        n = r["pooled"][RAW]
        out += ["", "Samples per bin: " + ", ".join(f"{b}: {n[b].get('n', 0)}" for b in bins) + ".", ""]
        worse = r.get("worse_than_raw") or worse_than_raw(r["per_condition"])
        out += [
            f"Condition-bins with RMSE over 1.1x raw's (of those with {MIN_SAMPLES} or more samples): "
            + ", ".join(f"`{k}` {v[0]}/{v[1]}" for k, v in worse.items() if k != RAW)
            + ".",
            "",
        ]
        for name, c in r["checks"].items():
            bias = ", ".join(f"{b} {'ok' if v else 'NO'}" for b, v in c["bias_within_0.3_sigma"].items())
            ratio = ", ".join(f"{b} {v:.2f}" for b, v in c["worst_rmse_ratio_vs_raw"].items())
            out.append(
                f"- `{name}`: bias within 0.3 sigma: {bias}; worst RMSE / raw per bin over conditions: {ratio}; "
                f"median condition RMSE within 5 m {100 * c['median_condition_rmse_within_5m_m']:.2f} cm, "
                f"5-10 m {100 * c['median_condition_rmse_5_10m_m']:.2f} cm; "
                f"{len(c['rmse_over_1.1x_raw'])} bins over 1.1x raw; Done-when {'met' if c['pass'] else 'NOT met'}."
            )
        if "mechanisms" not in r:
            out.append("")
            continue
        m = r["mechanisms"]
        sp = m["spatial_only_extra_bias_m_by_bin"]
        out += [
            "",
            "Mechanisms: the spatial filter alone adds a median bias of "
            + ", ".join(f"{b} {100 * v:+.2f} cm" for b, v in sp.items())
            + f" over raw (the ball-to-wall disparity step falls below its {m['spatial_edge_threshold_px']} px edge "
            f"threshold beyond a median {m['median_crossover_range_m']:.1f} m)."
            + (
                f" The temporal filter alone without a pose adds {100 * m['temporal_no_pose_median_extra_bias_m']:+.2f}"
                f" cm (median over conditions, 2-8 m), {m['temporal_no_pose_bias_per_m_moved_per_frame']:.2f} m of bias"
                f" per m the camera moves per frame (an exponential average of alpha {m['temporal_alpha']} lags"
                f" {m['temporal_lag_predicted_frames']:.2f} frames; correlation"
                f" {m['temporal_no_pose_bias_corr_with_motion']:.2f}); with the pose"
                f" {100 * m['temporal_with_pose_median_extra_bias_m']:+.2f} cm."
                if "temporal_no_pose_bias_per_m_moved_per_frame" in m
                else ""
            ),
            "",
        ]
    return out


def main() -> None:
    import json
    import sys

    n = int(sys.argv[1]) if len(sys.argv) > 1 else 2
    res = run(TUNING_SEEDS[:n], ())
    print(json.dumps(res["tuning"]["pooled"], indent=1))
    print(json.dumps(res["tuning"]["mechanisms"], indent=1))


if __name__ == "__main__":
    main()
