"""Each detector's ball-centre error against the simulator's truth, by image radius and by range.

The ranging propagates a detector's centre error into every ball's covariance (lateral, and radial
through the sphere model), so each detector needs its own measured model: sigma per image axis
sqrt(s0^2 + (g max(r - knee, 0))^2) px for a ball of image radius r px
(:class:`minebl_ros.core.detection.CentreErrorModel`). Measured on the tuning seeds of the scene
families (never the held-out ones), every wholly visible ball matched to the nearest detection
within half its radius (at least 1.5 px) and of its size (within a factor 1.6).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from minebl_ros.core.detection import CentreErrorModel
from minebl_ros.sim.family import TUNING_SEEDS, SceneFamily

RADIUS_BINS = ((0.0, 2.5), (2.5, 3.5), (3.5, 5.0), (5.0, 7.0), (7.0, 10.0), (10.0, 15.0), (15.0, 40.0))
RANGE_BINS = ((0.5, 2.0), (2.0, 5.0), (5.0, 8.0), (8.0, 10.0))
KNEES = (3.0, 4.0, 5.0, 6.0, 8.0, 10.0)


def detector(name: str) -> Callable[[np.ndarray], list]:
    if name == "classical":
        from minebl_ros.core.detection.classical import detect_nodes

        return detect_nodes
    if name == "onnx":
        from minebl_ros.core.detection.onnx_detector import OnnxDetector

        return OnnxDetector().detect
    raise ValueError(f"unknown detector {name!r}: classical or onnx")


def centre_errors(name: str, seeds: tuple[int, ...], frames: int = 8) -> np.ndarray:
    """(N, 4): true radius px, true range m, du, dv of every matched ball."""
    detect = detector(name)
    fam = SceneFamily()
    rows = []
    for seed in seeds:
        sim = fam.condition(seed).simulator()
        h, w = sim.intrinsics.height, sim.intrinsics.width
        for k in np.linspace(0, sim.num_frames - 1, frames).astype(int):
            f = sim.frame(int(k))
            dets = detect(f.color)
            for t in f.visible:
                r = t.radius_px
                inside = r + 1 <= t.u <= w - 2 - r and r + 1 <= t.v <= h - 2 - r
                if t.visible_fraction <= 0.9 or not inside:
                    continue
                best, bd = None, max(1.5, 0.5 * r)
                for d in dets:
                    dist = math.hypot(d.u - t.u, d.v - t.v)
                    if dist < bd and 0.6 < d.radius / max(r, 1e-6) < 1.6:
                        best, bd = d, dist
                if best is not None:
                    rows.append((r, float(np.linalg.norm(t.position_cam)), best.u - t.u, best.v - t.v))
    return np.array(rows, float).reshape(-1, 4)


def fit_model(errors: np.ndarray) -> CentreErrorModel:
    """The model whose variance fits the per-radius-bin mean squared error per axis (weighted by count)."""
    r, var = errors[:, 0], 0.5 * (errors[:, 2] ** 2 + errors[:, 3] ** 2)
    best, best_cost = CentreErrorModel(float(np.sqrt(np.mean(var))), 0.0, 0.0), math.inf
    for knee in KNEES:
        x = np.maximum(r - knee, 0.0) ** 2
        a = np.stack([np.ones_like(x), x], axis=1)
        coef, *_ = np.linalg.lstsq(a, var, rcond=None)
        s0, g2 = max(coef[0], 1e-6), max(coef[1], 0.0)
        cost = float(np.sum((s0 + g2 * x - var) ** 2))
        if cost < best_cost:
            best, best_cost = CentreErrorModel(float(math.sqrt(s0)), float(math.sqrt(g2)), knee), cost
    return best


def summarise(errors: np.ndarray, model: CentreErrorModel) -> dict:
    out: dict = {"model": model._asdict(), "n": int(len(errors)), "by_radius_px": {}, "by_range_m": {}}
    for key, col, bins in (("by_radius_px", 0, RADIUS_BINS), ("by_range_m", 1, RANGE_BINS)):
        for lo, hi in bins:
            sel = errors[(errors[:, col] >= lo) & (errors[:, col] < hi)]
            if not len(sel):
                continue
            rms = float(np.sqrt(np.mean(0.5 * (sel[:, 2] ** 2 + sel[:, 3] ** 2))))
            pred = float(np.sqrt(np.mean([model.variance_px(r) for r in sel[:, 0]])))
            bias = (float(np.mean(sel[:, 2])), float(np.mean(sel[:, 3])))
            out[key][f"{lo:g}-{hi:g}"] = {"n": int(len(sel)), "rms_px": rms, "model_px": pred, "bias_px": bias}
    return out


def run(seeds: tuple[int, ...] = TUNING_SEEDS, frames: int = 8) -> dict:
    """Per detector: fitted model and measured RMS against it, by radius and by range."""
    out = {}
    for name in ("classical", "onnx"):
        e = centre_errors(name, seeds, frames)
        out[name] = summarise(e, fit_model(e))
    return out


def markdown(res: dict) -> list[str]:
    """BENCHMARKS.md section of :func:`run`'s figures."""
    from minebl_ros.core.detection import CENTRE_ERROR_MODELS

    out = [
        "## Ball-centre error per detector (scene families, tuning seeds)",
        "",
        "RMS per image axis (px) of each detector's centre against the truth, by the ball's image radius;",
        "'fit': the model fitted here; 'used': the model the ranging uses for that detector",
        "(`CENTRE_ERROR_MODELS`, ranging_node's `centre_error_model`).",
        "",
        "| detector | n | fit s0 / growth / knee | used s0 / growth / knee | "
        + " | ".join(f"r {lo:g}-{hi:g} px" for lo, hi in RADIUS_BINS)
        + " |",
        "|---|---|---|---|" + "---|" * len(RADIUS_BINS),
    ]
    for name, r in res.items():
        m, used = r["model"], CENTRE_ERROR_MODELS.get(name)
        cells = []
        for lo, hi in RADIUS_BINS:
            x = r["by_radius_px"].get(f"{lo:g}-{hi:g}")
            cells.append("" if x is None else f"{x['rms_px']:.2f} (n {x['n']})")
        u = "" if used is None else f"{used.sigma_px:.3g} / {used.growth:.3g} / {used.knee_px:g}"
        fit = f"{m['sigma_px']:.3g} / {m['growth']:.3g} / {m['knee_px']:g}"
        out.append(f"| {name} | {r['n']} | {fit} | {u} | " + " | ".join(cells) + " |")
    out.append("")
    return out


def main() -> None:
    import json

    print(json.dumps(run(), indent=1))


if __name__ == "__main__":
    main()
