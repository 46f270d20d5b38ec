"""Ball detection on a held-out simulated set: recall and precision by distance and light, latency.

Held-out set: scenes 0..scenes-1 of the ``heldout`` split of ``minebl_ros.sim.dataset``
(its own seed stream and scenario seeds 2,000,000 to 3,000,000; training uses others), scene i at
the paper's light level ``LUX_LEVELS[i % 7]`` and base scenario ``BASES[(i // 7) % 6]``, so every
level meets every base, with the bases' distractors (lamps, strips, puddles, pipes, dust).

Counting: a truth is a ball the simulator reports visible (centre ray unoccluded, depth 0.4 to
10 m) with at least half of its pixels unhidden and range <= 10 m; it is found when a detection
lies within max(3 px, its radius) (one detection per truth, nearest first). A detection is false
when it lies on no ball at all: not within max(3 px, 1.5 radius) of any ball centre in front of
the camera (hidden, cut by the border or past 10 m included). Precision per distance bin assigns
false detections to the bin of the range their radius implies (fx * ball radius / radius).
False detections are told apart by what they lie on: within max(3 px, 1.5 detection radii) of the
outline of a lamp, a safety strip or a lamp's reflection in a puddle (the ellipse of its pixels'
second moments, from the simulator, so a long strip or tube lamp keeps its length), else "other"
(dust motes, rock texture, edges).
Missed balls are told apart by what they lie beside (first that applies): another ball whose disc
comes within 2 px of theirs ("ball"), a lamp, strip or lamp reflection whose outline (as above)
comes within 3 px of their disc ("distractor"), under 80 % of their pixels unhidden
("partly_hidden"), else "isolated"; each with the share of all counted balls of that kind that
was missed.
Emitter-off check: each held-out infrared image is rendered again with the projector off (the
D455's alternate-frame ``emitter_on_off`` mode, same instant); a counted ball or a lamp "dims"
when the brightest pixel of its disc (1 px margin) falls to at most half of its projector-on
value. A lamp emits the same light either way; a ball returns the projector's light and also
the robot's own lamp's near-infrared, so whether it dims says whether that cue could tell them
apart.
Operating points: the ONNX model's detections at the lowest threshold of the sweep, kept at each
higher one by score (the NMS is greedy best first, so this equals decoding at that threshold), each
counted as above: whether any threshold meets every target at the worst light level.
Single-frame cues of lamps: for each false detection on a lamp and each found ball, what one frame
shows at the detected disc: the mean grey of the colour image and of the infrared image over it,
and the ball radius its image radius and depth imply (image radius x measured range / fx, from
``ranging.measure_nodes`` on the aligned depth) over the true radius. A lamp lies "inside" on a
cue when its value falls within the 1st to 99th percentile of the found balls' values.
Latency: wall time of one ``detect`` call per 848x480 frame (grey conversion, inference on one
onnxruntime thread, decoding) over all held-out frames, median and 99th percentile.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from minebl_ros.core.detection.classical import Detection, detect_nodes
from minebl_ros.core.detection.onnx_detector import DEFAULT_MODEL, OnnxDetector, OnnxParams
from minebl_ros.core.detection.scoring import BALL_RADIUS_M, MAX_RANGE_M, MIN_VISIBLE, match_frame
from minebl_ros.core.errors import MineblError
from minebl_ros.core.ranging import RangingParams, measure_nodes
from minebl_ros.sim.dataset import LUX_LEVELS, Sample, render_split

DIST_BINS = ((0.0, 2.0), (2.0, 5.0), (5.0, 8.0), (8.0, 10.0))
TARGETS = {"recall_0_5": 0.99, "recall_5_10": 0.95, "precision": 0.99, "latency_median_ms": 10.0}
PAPER = {"recall_0_5": 0.90, "recall_5_10": 0.80, "across_light": 0.97}
# The ablation: one recipe (hard-negative weight 2, 2000 iterations), with and without reorganization,
# each arm trained with every seed, so that its effect can be set against the spread from seed to seed.
ABLATION_SEEDS = (7, 8)
ABLATION_ARMS = ("with", "without")


class BenchmarkError(MineblError, ValueError):
    """Bad held-out set size or detector name."""


def ablation_model(arm: str, seed: int) -> Path:
    """models/ballnet_ablation_{reorg,no_reorg}[_seed<seed>].onnx (seed 7, the recipe's, has no suffix)."""
    if arm not in ABLATION_ARMS:
        raise BenchmarkError(f"ablation arm must be one of {ABLATION_ARMS}, got {arm!r}")
    name = "ballnet_ablation_" + ("reorg" if arm == "with" else "no_reorg") + ("" if seed == 7 else f"_seed{seed}")
    return DEFAULT_MODEL.with_name(name + ".onnx")


ABLATION_MODELS = {arm: tuple(ablation_model(arm, seed) for seed in ABLATION_SEEDS) for arm in ABLATION_ARMS}


@dataclass
class _Tally:
    found: int = 0
    truth: int = 0
    true_det: int = 0
    false_det: int = 0

    def as_dict(self) -> dict[str, float]:
        n_det = self.true_det + self.false_det
        return {
            "recall": self.found / self.truth if self.truth else float("nan"),
            "precision": self.true_det / n_det if n_det else float("nan"),
            "truth": self.truth,
            "detections": n_det,
            "false": self.false_det,
        }


FALSE_KINDS = ("lamp", "strip", "lamp_reflection", "other")


def distractor_gap(u: float, v: float, distractor: tuple) -> float:
    """Distance (px) from (u, v) to a distractor's outline along the ray from its centre, negative
    inside: its second-moment ellipse (kind, u, v, r, major, minor, angle), or the disc of its
    equal-area radius r when only (kind, u, v, r) is known."""
    du, dv = u - distractor[1], v - distractor[2]
    rho = math.hypot(du, dv)
    if len(distractor) < 7 or not all(math.isfinite(x) for x in distractor[4:7]):
        return rho - distractor[3]
    a, b, ang = distractor[4:7]
    c, s = math.cos(ang), math.sin(ang)
    x, y = c * du + s * dv, -s * du + c * dv
    q = math.hypot(x / max(a, 1e-6), y / max(b, 1e-6))
    return rho - rho / q if q > 0 else -min(a, b)


def false_kind(det: Detection, distractors: tuple[tuple, ...]) -> str:
    """What a false detection lies on (see the module docstring): the nearest distractor in reach, or "other"."""
    best, kind = math.inf, "other"
    for dist in distractors:
        g = distractor_gap(det.u, det.v, dist)
        if g <= max(3.0, 1.5 * det.radius) and g < best:
            best, kind = g, dist[0]
    return kind if kind in FALSE_KINDS else "other"


MISSED_KINDS = ("ball", "distractor", "partly_hidden", "isolated")


def missed_kind(
    i: int,
    positives: np.ndarray,
    frac: np.ndarray,
    others: np.ndarray,
    distractors: tuple[tuple, ...],
) -> str:
    """What counted truth i lies beside (module docstring): why a miss may be hard, or "isolated"."""
    u, v, r = (float(x) for x in positives[i, :3])
    balls = np.vstack([np.delete(positives[:, :3], i, axis=0), np.asarray(others, float).reshape(-1, 3)])
    if len(balls) and (np.hypot(balls[:, 0] - u, balls[:, 1] - v) <= balls[:, 2] + r + 2.0).any():
        return "ball"
    for dist in distractors:
        if dist[0] in FALSE_KINDS and distractor_gap(u, v, dist) <= r + 3.0:
            return "distractor"
    return "partly_hidden" if frac[i] < 0.8 else "isolated"


def _bin(r: float) -> str | None:
    for lo, hi in DIST_BINS:
        if lo <= r < hi or (hi == MAX_RANGE_M and r == hi):
            return f"{lo:g}-{hi:g}"
    return None


def evaluate(detect, samples: list[Sample], stream: str = "color") -> dict:
    """Recall/precision by distance bin, by light level (within 5 m, 5-10 m, all) and latency (ms)."""
    by_dist = {f"{lo:g}-{hi:g}": _Tally() for lo, hi in DIST_BINS}
    by_lux: dict[str, dict[str, _Tally]] = {}
    total = _Tally()
    times = []
    centre: dict[str, list[np.ndarray]] = {k: [] for k in by_dist}
    false_on = dict.fromkeys(FALSE_KINDS, 0)
    beside = {k: _Tally() for k in MISSED_KINDS}
    for s in samples:
        img = s.grey if stream == "color" else s.infra
        if img is None:
            continue
        t0 = time.perf_counter()
        dets = detect(img)
        times.append(time.perf_counter() - t0)
        m = match_frame(dets, s.positives, s.visible_fraction, s.others)
        lux = by_lux.setdefault(f"{s.lux:g}", {"0-5": _Tally(), "5-10": _Tally(), "all": _Tally()})
        for i, (h, r, ce) in enumerate(zip(m.truth_hit, s.positives[:, 3], m.centre_error, strict=True)):
            if h < 0:
                continue
            tally = beside[missed_kind(i, s.positives, s.visible_fraction, s.others, s.distractors)]
            tally.truth += 1
            tally.found += int(h)
            if h:
                centre[_bin(r)].append(ce)
            b = by_dist[_bin(r)]
            near = lux["0-5" if r < 5.0 else "5-10"]
            for t in (b, near, lux["all"], total):
                t.truth += 1
                t.found += int(h)
        for det, ok in zip(dets, m.det_true, strict=True):
            if not ok:
                false_on[false_kind(det, s.distractors)] += 1
        for ok, r in zip(m.det_true, m.det_range, strict=True):
            key = _bin(float(r))
            near = lux["0-5" if r < 5.0 else "5-10"]
            for t in [lux["all"], total, near] + ([by_dist[key]] if key else []):
                t.true_det += int(ok)
                t.false_det += int(not ok)
    ms = 1e3 * np.array(times)
    pooled = [e for v in centre.values() for e in v]
    return {
        "stream": stream,
        "frames": len(times),
        "overall": total.as_dict(),
        "by_distance": {k: v.as_dict() for k, v in by_dist.items()},
        "by_lux": {
            k: {b: t.as_dict() for b, t in v.items()} for k, v in sorted(by_lux.items(), key=lambda x: float(x[0]))
        },
        "latency_ms": {"median": float(np.median(ms)), "p99": float(np.percentile(ms, 99))} if len(ms) else {},
        "centre_rms_px": {k: _axis_rms(v) for k, v in [*centre.items(), ("all", pooled)]},
        "false_detections_on": false_on,
        "missed_beside": {k: {"missed": t.truth - t.found, "balls": t.truth} for k, t in beside.items()},
    }


def _axis_rms(errors: list[np.ndarray]) -> float:
    """RMS per image axis of found balls' centre errors (px): the ranging's ``centre_sigma_px``."""
    return float(np.sqrt(np.mean(np.square(errors)))) if errors else float("nan")


def heldout_samples(scenes: int = 70, frames: int = 2, emitter_off: bool = False, depth: bool = False) -> list[Sample]:
    """The held-out set (module docstring); 70 scenes = every light level x base pair, 10 per level;
    emitter_off and depth as in :func:`render_split`."""
    if scenes < len(LUX_LEVELS):
        raise BenchmarkError(f"need at least {len(LUX_LEVELS)} scenes (one per light level), got {scenes}")
    return render_split("heldout", range(scenes), frames, emitter_off, depth)


DIM_FRACTION = 0.5


def _window(img: np.ndarray, u: float, v: float, m: int) -> tuple[np.ndarray, int, int]:
    """The (2m+1)-pixel square around (u, v), clipped to the image, and its top-left (y0, x0)."""
    h, w = img.shape
    ui, vi = int(round(u)), int(round(v))
    y0, x0 = max(vi - m, 0), max(ui - m, 0)
    return img[y0 : min(vi + m + 1, h), x0 : min(ui + m + 1, w)], y0, x0


def _disc_peak(img: np.ndarray, u: float, v: float, r: float) -> int:
    patch, _, _ = _window(img, u, v, int(math.ceil(max(r, 1.0))) + 1)
    return int(patch.max()) if patch.size else 0


def emitter_off_dimming(samples: list[Sample]) -> dict[str, dict[str, float]]:
    """Per distance bin for counted balls, and for lamps: how many dim with the projector off
    (module docstring), and how many stay saturated (255)."""
    rows: dict[str, list[tuple[bool, bool]]] = {f"{lo:g}-{hi:g}": [] for lo, hi in DIST_BINS}
    rows["lamp"] = []
    for s in samples:
        if s.infra is None or s.infra_off is None:
            continue
        for (u, v, r, rng), f in zip(s.positives, s.visible_fraction, strict=True):
            if f >= MIN_VISIBLE and rng <= MAX_RANGE_M:
                on, off = _disc_peak(s.infra, u, v, r), _disc_peak(s.infra_off, u, v, r)
                rows[_bin(float(rng))].append((off <= DIM_FRACTION * on, off >= 255))
        for kind, u, v, r in (d[:4] for d in s.distractors):
            if kind == "lamp" and 0 <= u < s.infra.shape[1] and 0 <= v < s.infra.shape[0]:
                on, off = _disc_peak(s.infra, u, v, r), _disc_peak(s.infra_off, u, v, r)
                rows["lamp"].append((off <= DIM_FRACTION * on, off >= 255))
    out = {}
    for k, xs in rows.items():
        a = np.array(xs, dtype=bool).reshape(-1, 2)
        out[k] = {
            "count": len(a),
            "dims": float(a[:, 0].mean()) if len(a) else float("nan"),
            "saturated_off": float(a[:, 1].mean()) if len(a) else float("nan"),
        }
    return out


OPERATING_THRESHOLDS = (0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)


def operating_points(
    samples: list[Sample], model: Path | None = None, thresholds: tuple[float, ...] = OPERATING_THRESHOLDS
) -> list[dict[str, float | bool]]:
    """The ONNX model at each score threshold (module docstring): overall recall and precision, and
    the worst light level's recall within 5 m, at 5-10 m and precision, with whether all three meet
    the targets."""
    if not thresholds or not all(0.0 < t < 1.0 for t in thresholds):
        raise BenchmarkError(f"thresholds must be a non-empty sequence in (0, 1), got {thresholds}")
    low = OnnxDetector(model, OnnxParams(num_threads=1, score_threshold=min(thresholds)))
    found = {id(s.grey): low.detect(s.grey) for s in samples}
    keys = ("recall_0_5", "recall_5_10", "precision")
    out = []
    for thr in sorted(thresholds):

        def detect(img: np.ndarray, thr: float = thr) -> list[Detection]:
            return [d for d in found[id(img)] if d.score > thr]

        res = evaluate(detect, samples)
        worst = check_targets(res)
        out.append(
            {
                "threshold": thr,
                "recall": res["overall"]["recall"],
                "precision": res["overall"]["precision"],
                **{f"worst_{k}": worst[k]["value"] for k in keys},
                "met": all(worst[k]["met"] for k in keys),
            }
        )
    return out


CUES = ("colour_mean", "infra_mean", "implied_radius_ratio")


def _disc_mean(img: np.ndarray, u: float, v: float, r: float) -> float:
    patch, y0, x0 = _window(img, u, v, int(math.ceil(max(r, 1.0))))
    patch = patch.astype(float)
    yy, xx = np.mgrid[y0 : y0 + patch.shape[0], x0 : x0 + patch.shape[1]]
    inside = (xx - u) ** 2 + (yy - v) ** 2 <= max(r, 1.0) ** 2
    return float(patch[inside].mean()) if inside.any() else float("nan")


def lamp_cues(detect, samples: list[Sample], ball_radius: float = BALL_RADIUS_M) -> dict:
    """Single-frame cues of found balls and of false detections on lamps (module docstring):
    percentiles per cue and class, the share of lamps inside the balls' 1-99 % range per cue, and
    how many lamps lie inside on every cue they have."""
    rows: dict[str, list[dict[str, float]]] = {"ball": [], "lamp": []}
    params = RangingParams(ball_radius=ball_radius)
    for s in samples:
        if s.depth_mm is None or s.intrinsics is None:
            continue
        dets = detect(s.grey)
        m = match_frame(dets, s.positives, s.visible_fraction, s.others)
        hit_det = set(m.truth_det[m.truth_hit == 1].tolist())
        depth_m = s.depth_mm.astype(np.float32) * np.float32(1e-3)
        meas = measure_nodes([(d.u, d.v, d.radius) for d in dets], depth_m, s.intrinsics, params)
        for j, (d, ok, nm) in enumerate(zip(dets, m.det_true, meas, strict=True)):
            kind = "ball" if j in hit_det else ("lamp" if not ok and false_kind(d, s.distractors) == "lamp" else None)
            if kind is None:
                continue
            rows[kind].append(
                {
                    "colour_mean": _disc_mean(s.grey, d.u, d.v, d.radius),
                    "infra_mean": _disc_mean(s.infra, d.u, d.v, d.radius) if s.infra is not None else math.nan,
                    "implied_radius_ratio": (
                        d.radius * float(np.linalg.norm(nm.position)) / s.intrinsics.fx / ball_radius
                        if nm is not None
                        else math.nan
                    ),
                }
            )

    def finite(kind: str, cue: str) -> np.ndarray:
        return np.array([x for r in rows[kind] if math.isfinite(x := r[cue])])

    pct = (1, 5, 50, 95, 99)
    out: dict = {"count": {k: len(v) for k, v in rows.items()}, "cues": {}}
    bounds = {}
    for c in CUES:
        b, lamps = finite("ball", c), finite("lamp", c)
        lo, hi = np.percentile(b, [1, 99]) if len(b) else (math.nan, math.nan)
        bounds[c] = (lo, hi)
        out["cues"][c] = {
            "ball": dict(zip([f"p{q}" for q in pct], np.percentile(b, pct).tolist(), strict=True)) if len(b) else {},
            "lamp": dict(zip([f"p{q}" for q in pct], np.percentile(lamps, pct).tolist(), strict=True))
            if len(lamps)
            else {},
            "lamps_measured": len(lamps),
            "lamps_inside": int(((lamps >= lo) & (lamps <= hi)).sum()) if len(lamps) else 0,
        }
    out["lamps_inside_every_cue"] = sum(
        all(bounds[c][0] <= r[c] <= bounds[c][1] for c in CUES if math.isfinite(r[c])) for r in rows["lamp"]
    )
    return out


def ablation_summary(runs: dict[str, list[dict]]) -> dict:
    """Recall and precision per distance bin of each ablation arm and seed, and the effect against the spread.

    effect: the mean over seeds of the arm with reorganization minus the one without, in recall at
    8-10 m; spread: the largest difference between two seeds of one arm there. An effect inside the
    spread is one these runs cannot show.
    """
    bins = [*runs["with"][0]["by_distance"], "all"]

    def pick(res: dict, b: str) -> dict:
        return res["overall"] if b == "all" else res["by_distance"][b]

    table = {
        b: {arm: {k: [pick(r, b)[k] for r in runs[arm]] for k in ("recall", "precision")} for arm in runs} for b in bins
    }
    far = table["8-10"]
    effect = float(np.mean(far["with"]["recall"]) - np.mean(far["without"]["recall"]))
    spread = max(float(np.ptp(far[arm]["recall"])) for arm in runs)
    return {
        "seeds": list(ABLATION_SEEDS),
        "by_distance": table,
        "effect_recall_8_10": effect,
        "seed_spread_recall_8_10": spread,
        "runs": runs,
    }


def check_targets(res: dict) -> dict[str, dict[str, float | bool]]:
    """Worst light level against the issue's targets: {target: {value, target, met}}."""
    worst = {"recall_0_5": 1.0, "recall_5_10": 1.0, "precision": 1.0}
    for lux in res["by_lux"].values():
        for key, b in (("recall_0_5", "0-5"), ("recall_5_10", "5-10")):
            if lux[b]["truth"]:
                worst[key] = min(worst[key], lux[b]["recall"])
        if lux["all"]["detections"]:
            worst["precision"] = min(worst["precision"], lux["all"]["precision"])
    out = {k: {"value": v, "target": TARGETS[k], "met": v >= TARGETS[k]} for k, v in worst.items()}
    med = res["latency_ms"].get("median", float("nan"))
    out["latency_median_ms"] = {"value": med, "target": TARGETS["latency_median_ms"], "met": med <= 10.0}
    return out


def run(
    scenes: int = 70,
    frames: int = 2,
    model: Path | None = None,
    ablation_models: dict[str, tuple[Path, ...]] | None = None,
) -> dict:
    """Held-out figures of the ONNX model (colour and infrared), the classical baseline and the ablation."""
    t0 = time.time()
    samples = heldout_samples(scenes, frames, emitter_off=True, depth=True)
    render_s = time.time() - t0
    onnx = OnnxDetector(model, OnnxParams(num_threads=1))
    onnx.detect(samples[0].grey)  # first call allocates
    results = {
        "onnx": evaluate(onnx.detect, samples, "color"),
        "classical": evaluate(detect_nodes, samples, "color"),
        "onnx_infra1": evaluate(onnx.detect, samples, "infra1"),
    }
    arms = ablation_models or ABLATION_MODELS
    ablation = {
        arm: [evaluate(OnnxDetector(p, OnnxParams(num_threads=1)).detect, samples, "color") for p in arms[arm]]
        for arm in ABLATION_ARMS
        if all(Path(p).is_file() for p in arms.get(arm, ()))
    }
    return {
        "heldout": {
            "split": "heldout",
            "scenes": scenes,
            "frames": len(samples),
            "frames_per_scene": frames,
            "light_levels_lux": list(LUX_LEVELS),
            "render_seconds": render_s,
        },
        "model": str(onnx.path.name),
        "score_threshold": onnx.score_threshold,
        "detectors": results,
        "targets": {k: check_targets(v) for k, v in results.items() if k in ("onnx", "classical")},
        "emitter_off_dimming": emitter_off_dimming(samples),
        "operating_points": operating_points(samples, model),
        "lamp_cues": lamp_cues(onnx.detect, samples),
        "ablation": ablation_summary(ablation) if len(ablation) == len(ABLATION_ARMS) else None,
        "paper": PAPER,
    }


if __name__ == "__main__":
    import json
    import sys

    n = int(sys.argv[1]) if len(sys.argv) > 1 else 70
    print(json.dumps(run(n), indent=2))


def _f(x: float, pct: bool = True) -> str:
    if x is None or (isinstance(x, float) and np.isnan(x)):
        return "-"
    return f"{100.0 * x:.1f}" if pct else f"{x:.3g}"


def _ratio(a: float, b: float) -> str:
    return "-" if not b or np.isnan(a) or np.isnan(b) else f"{a / b:.3f}"


def markdown_ablation(res: dict) -> list[str]:
    """The ablation's table and verdict (empty when the ablation models were not there)."""
    md: list[str] = []
    abl = res.get("ablation")
    if abl:
        seeds = " / ".join(str(k) for k in abl["seeds"])
        effect, spread = abl["effect_recall_8_10"], abl["seed_spread_recall_8_10"]
        verdict = (
            "larger than the seeds' spread"
            if abs(effect) > spread
            else "inside the seeds' spread, so these runs cannot show an effect either way"
        )
        md += [
            "",
            "Ablation: the shipped recipe with hard-negative weight 2 instead of 4, at 2000 iterations, with"
            " (`models/ballnet_ablation_reorg*.onnx`) and without (`models/ballnet_ablation_no_reorg*.onnx`)"
            f" small-target reorganization (copy-paste + histogram matching), each trained with seeds {seeds}"
            " and run at its own validation-chosen threshold. Cells: one figure per seed; ratio = mean with /"
            " mean without.",
            "",
            "| distance (m) | recall with | recall without | precision with | precision without | recall ratio |",
            "|---|---|---|---|---|---|",
        ]
        for b, arms in abl["by_distance"].items():
            w, o = arms["with"], arms["without"]
            md.append(
                f"| {b} | {' / '.join(_f(x) for x in w['recall'])} | {' / '.join(_f(x) for x in o['recall'])} | "
                f"{' / '.join(_f(x) for x in w['precision'])} | {' / '.join(_f(x) for x in o['precision'])} | "
                f"{_ratio(float(np.mean(w['recall'])), float(np.mean(o['recall'])))} |"
            )
        md += [
            "",
            f"At 8-10 m the reorganization changes recall by {100 * effect:+.1f} points (mean of the seeds); two seeds"
            f" of one arm differ by up to {100 * spread:.1f} points there: the effect is {verdict}.",
        ]
    return md


def markdown(res: dict) -> list[str]:
    """The BENCHMARKS.md section of :func:`run`'s results (percentages; ratios ONNX / classical)."""
    det = res["detectors"]
    onnx, cls = det["onnx"], det["classical"]
    ho = res["heldout"]
    md = [
        "## Ball detection on a held-out simulated set (`minebl_tools.benchmarks.detection`)",
        "",
        f"{ho['frames']} frames of 848x480 from {ho['scenes']} held-out scenes (seeds training never saw): every base",
        "scenario (with its lamps, strips, puddles, pipes, dust) at each of the paper's seven light levels, balls",
        "0.4 to 13 m away. ONNX = `models/" + res["model"] + f"` (score threshold {res['score_threshold']:.3f}),",
        "classical = the bright-blob baseline, both on the colour image. Recall counts balls up to 10 m with at",
        "least half of their pixels unhidden; a detection is false only when it lies on no ball at all.",
        "Percentages; ratio = ONNX / classical.",
        "",
        "| distance (m) | balls | ONNX recall | ONNX precision | classical recall | classical precision"
        " | recall ratio | target recall |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for b, o in onnx["by_distance"].items():
        c = cls["by_distance"][b]
        tgt = TARGETS["recall_0_5"] if float(b.split("-")[1]) <= 5.0 else TARGETS["recall_5_10"]
        md.append(
            f"| {b} | {o['truth']} | {_f(o['recall'])} | {_f(o['precision'])} | {_f(c['recall'])} | "
            f"{_f(c['precision'])} | {_ratio(o['recall'], c['recall'])} | {_f(tgt)} |"
        )
    md += [
        "",
        "| light (lux) | ONNX recall 0-5 m | ONNX recall 5-10 m | ONNX precision | classical recall 0-5 m"
        " | classical recall 5-10 m | classical precision |",
        "|---|---|---|---|---|---|---|",
    ]
    for lux, o in onnx["by_lux"].items():
        c = cls["by_lux"][lux]
        md.append(
            f"| {lux} | {_f(o['0-5']['recall'])} | {_f(o['5-10']['recall'])} | {_f(o['all']['precision'])} | "
            f"{_f(c['0-5']['recall'])} | {_f(c['5-10']['recall'])} | {_f(c['all']['precision'])} |"
        )
    md += [
        "",
        "Centre error of found balls, RMS per image axis (px; the ranging's `centre_sigma_px`, 0.12 by default,"
        " is the classical detector's pooled figure rounded up):",
        "",
        "| detector | " + " | ".join(f"{k} m" if k != "all" else "all" for k in cls["centre_rms_px"]) + " |",
        "|---|" + "---|" * len(cls["centre_rms_px"]),
    ]
    for name, d in (("onnx", onnx), ("classical", cls)):
        md.append(f"| {name} | " + " | ".join(f"{v:.3f}" for v in d["centre_rms_px"].values()) + " |")
    md += [
        "",
        f"Targets (worst light level; issue: recall >= {_f(TARGETS['recall_0_5'])} % within 5 m, >= "
        f"{_f(TARGETS['recall_5_10'])} % at 5-10 m, precision >= {_f(TARGETS['precision'])} %, median <= "
        f"{TARGETS['latency_median_ms']:g} ms; the paper: {_f(PAPER['recall_0_5'])} % / {_f(PAPER['recall_5_10'])} %):",
        "",
        "| detector | worst recall 0-5 m | worst recall 5-10 m | worst precision | median ms | all met |",
        "|---|---|---|---|---|---|",
    ]
    for name, t in res["targets"].items():
        cells = []
        for k in ("recall_0_5", "recall_5_10", "precision"):
            cells.append(f"{_f(t[k]['value'])}{'' if t[k]['met'] else ' (short)'}")
        lat = t["latency_median_ms"]
        cells.append(f"{lat['value']:.2f}{'' if lat['met'] else ' (short)'}")
        md.append(f"| {name} | " + " | ".join(cells) + f" | {'yes' if all(v['met'] for v in t.values()) else 'no'} |")
    ops = res.get("operating_points")
    if ops:
        met = [f"{o['threshold']:.2f}" for o in ops if o["met"]]
        verdict = f"thresholds {', '.join(met)} meet" if met else "no threshold meets"
        md += [
            "",
            f"The ONNX model at other score thresholds (worst light level; module docstring): {verdict}"
            " every target at once.",
            "",
            "| threshold | recall | precision | worst recall 0-5 m | worst recall 5-10 m | worst precision | all met |",
            "|---|---|---|---|---|---|---|",
        ]
        for o in ops:
            md.append(
                f"| {o['threshold']:.2f} | {_f(o['recall'])} | {_f(o['precision'])} | {_f(o['worst_recall_0_5'])} | "
                f"{_f(o['worst_recall_5_10'])} | {_f(o['worst_precision'])} | {'yes' if o['met'] else 'no'} |"
            )
    md += [
        "",
        "What the false detections lie on (counts over the held-out frames; module docstring):",
        "",
        "| detector | " + " | ".join(FALSE_KINDS) + " | all |",
        "|---|" + "---|" * (len(FALSE_KINDS) + 1),
    ]
    for name in ("onnx", "classical"):
        on = det[name].get("false_detections_on", {})
        md.append(f"| {name} | " + " | ".join(str(on.get(k, 0)) for k in FALSE_KINDS) + f" | {sum(on.values())} |")
    md += [
        "",
        "What the missed balls lie beside (missed / counted balls of that kind; module docstring):",
        "",
        "| detector | " + " | ".join(k.replace("_", " ") for k in MISSED_KINDS) + " | all |",
        "|---|" + "---|" * (len(MISSED_KINDS) + 1),
    ]
    for name in ("onnx", "classical"):
        mb = det[name].get("missed_beside", {})
        cells = [f"{mb[k]['missed']} / {mb[k]['balls']}" if k in mb else "-" for k in MISSED_KINDS]
        tot = sum(v["missed"] for v in mb.values()), sum(v["balls"] for v in mb.values())
        md.append(f"| {name} | " + " | ".join(cells) + f" | {tot[0]} / {tot[1]} |")
    md += markdown_ablation(res)
    cues = res.get("lamp_cues")
    if cues:
        names = {
            "colour_mean": "colour grey over the disc",
            "infra_mean": "infrared over the disc",
            "implied_radius_ratio": "implied radius / true radius (depth)",
        }
        md += [
            "",
            f"What one frame shows of the ONNX model's {cues['count']['lamp']} false detections on lamps and its"
            f" {cues['count']['ball']} found balls (module docstring): percentiles 5 / 50 / 95, and how many lamps"
            " fall within the balls' 1st to 99th percentile on that cue."
            f" {cues['lamps_inside_every_cue']} lamps fall within it on every cue they have:",
            "",
            "| cue | balls | lamps | lamps inside / measured |",
            "|---|---|---|---|",
        ]
        for c, v in cues["cues"].items():
            b, lp = v["ball"], v["lamp"]
            cell = [" / ".join(f"{x[q]:.2f}" for q in ("p5", "p50", "p95")) if x else "-" for x in (b, lp)]
            md.append(f"| {names.get(c, c)} | {cell[0]} | {cell[1]} | {v['lamps_inside']} / {v['lamps_measured']} |")
    dim = res.get("emitter_off_dimming")
    if dim is not None:
        md += [
            "",
            "With the projector off (every held-out infrared frame rendered again without it): the share of"
            f" balls and lamps whose brightest pixel falls to at most {DIM_FRACTION:g} of its projector-on value,"
            " and the share still saturated (module docstring). A lamp keeps its light; a ball keeps the robot"
            " lamp's near-infrared, which its retroreflection returns as it does the projector's:",
            "",
            "| in the image | count | dims | still saturated |",
            "|---|---|---|---|",
        ]
        for k, v in dim.items():
            name = "lamps" if k == "lamp" else f"balls at {k} m"
            md.append(f"| {name} | {v['count']} | {_f(v['dims'])} | {_f(v['saturated_off'])} |")
    ir = det.get("onnx_infra1")
    md += [
        "",
        "Latency per 848x480 frame, one thread (grey conversion, inference, decoding; the machine is shared):",
        "",
        "| detector | median ms | p99 ms | median ratio vs classical | target median ms |",
        "|---|---|---|---|---|",
    ]
    rows = [("onnx", onnx), ("classical", cls)]
    for name, r in rows:
        lat = r["latency_ms"]
        md.append(
            f"| {name} | {lat['median']:.2f} | {lat['p99']:.2f} | "
            f"{_ratio(lat['median'], cls['latency_ms']['median'])} | {TARGETS['latency_median_ms']:g} |"
        )
    if ir is not None:
        o = ir["overall"]
        md += [
            "",
            f"The same ONNX model on the infrared image (`input_stream: infra1`, {ir['frames']} frames of the"
            f" scenes that have one): recall {_f(o['recall'])} %, precision {_f(o['precision'])} %.",
        ]
    md.append("")
    return md
