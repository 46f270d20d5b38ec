"""The MineBL paper's Sec. 4.1 simulations for every multilateration method, and microseconds per solve.

Set-up (the paper's Sec. 4.1, what it leaves open chosen here and stated):

- The area is 40 m x 5 m x 3 m (x along the tunnel, y across from -2.5 to 2.5, z up from 0); it is
  also the ``workspace`` given to every method (only "trilateration" and "robust" use it, to drop
  mirror roots).
- Anchors ("base stations") on the two walls, zig-zag: evenly spaced along x from 2 to 38 m,
  alternating wall, heights 0.8 and 2.6 m alternating by pairs (:func:`anchor_layout`); 6 of them
  for Figures 8 and 9, 10 for Figure 10. The paper does not give its layout.
- Ten unknown nodes drawn once, uniformly in the area (fixed seed), then ``runs`` (500) noise
  draws per set-up. Ranges are the true distances plus independent N(0, sigma^2) noise, clipped
  at 0; every method gets the variances sigma^2 (None for sigma = 0).
- Figure 8: sigma = 10 cm (the paper's text says "10 m", a slip: its errors are 25 to 34 cm).
  Figure 9: sigma from 0 to 21 cm in 3 cm steps (sigma 0 is exact and deterministic: one run).
  Figure 10: 10 anchors deployed, 4 to 9 of them
  used, a fresh random subset per run (the same for every method and the bound).
- Beside the paper: the Figure 8 set-up with 5 % of the ranges made 0.3 to 1 m too long.
- Methods: the paper's traditional centroid ("centroid", the plain mean of the group solutions),
  its weighted centroid (Eq. 12 to 14), the VLC paper's trilateration, Eq. 11 ("ls") and
  "robust"; the groups are those of :func:`minebl_ros.core.solver.linear._groups`. The Cramer-Rao bound
  is computed for the same geometry (node and anchors used) and noise: its RMS is
  sqrt(mean trace CRB) over the same draws.
- Errors are Euclidean (the paper's Eq. 22 of the VLC paper, MineBL's "localization error");
  reported as mean (what the paper plots), RMS, median and 95th percentile.
- Microseconds per solve: every method on the same 6-anchor inputs, methods interleaved call by
  call so that machine load hits them alike; median and 90th percentile over all calls, in the
  main process after the simulations' workers have exited. Two cases (TIMING_CASES): the
  camera's usual view in the tunnel (anchors 2.5 to 8 m ahead on walls and roof) and the Figure 8
  layout, whose anchors are thin (strung along 40 m), so "robust" solves both sides of their plane.

``run(out_dir)`` returns the numbers (see its docstring for the keys) and writes
``solvers_fig8.png``, ``solvers_fig9.png``, ``solvers_fig10.png``, ``solvers_outliers.png`` and
``solvers_timing.png`` into out_dir. ``python -m minebl_tools.benchmarks.solvers [out_dir]`` runs it
(default out_dir ``bench``) and prints the numbers as JSON.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from minebl_ros.core.solver import crb, locate
from minebl_ros.sim.layouts import tunnel_view

AREA_LO = np.array([0.0, -2.5, 0.0])
AREA_HI = np.array([40.0, 2.5, 3.0])
WORKSPACE = (AREA_LO, AREA_HI)

METHODS = ("centroid", "weighted_centroid", "trilateration", "ls", "robust")
LABELS = {
    "centroid": "traditional centroid (Sec. 3.3.2)",
    "weighted_centroid": "weighted centroid (Eq. 12-14)",
    "trilateration": "trilateration (VLC Sec. 4)",
    "ls": "ls (Eq. 11)",
    "robust": "robust",
}
COLOURS = {
    "centroid": "tab:orange",
    "weighted_centroid": "tab:green",
    "trilateration": "tab:purple",
    "ls": "tab:red",
    "robust": "tab:blue",
}

ANCHORS_FIG8 = 6
SIGMA_FIG8 = 0.10
SIGMAS_FIG9 = (0.0, 0.03, 0.06, 0.09, 0.12, 0.15, 0.18, 0.21)
DEPLOYED_FIG10 = 10
ANCHOR_COUNTS_FIG10 = (4, 5, 6, 7, 8, 9)
OUTLIER_FRACTION = 0.05
OUTLIER_EXCESS = (0.3, 1.0)
SEED = 2022


def anchor_layout(n: int) -> np.ndarray:
    """n anchors (n, 3) on the walls of the area: x evenly from 2 to 38 m, alternating walls,
    heights 0.8 and 2.6 m alternating by pairs, so that no four are coplanar by construction."""
    i = np.arange(n)
    x = np.linspace(2.0, 38.0, n)
    y = np.where(i % 2 == 0, AREA_LO[1], AREA_HI[1])
    z = np.where((i // 2) % 2 == 0, 0.8, 2.6)
    return np.c_[x, y, z]


def node_positions(n: int, seed: int = SEED) -> np.ndarray:
    """n unknown nodes (n, 3) uniformly in the area, from a fixed seed."""
    return np.random.default_rng([seed, 0]).uniform(AREA_LO, AREA_HI, size=(n, 3))


def _simulate(spec: dict) -> dict:
    """One set-up: errors (runs, nodes) of every method and trace(CRB) (runs, nodes)."""
    rng = np.random.default_rng(spec["seed"])
    deployed = np.asarray(spec["anchors"], dtype=float)
    nodes = np.asarray(spec["nodes"], dtype=float)
    sigma, select, runs = spec["sigma"], spec["select"], spec["runs"]
    lo, hi = spec["corrupt"]
    errors = {m: np.empty((runs, len(nodes))) for m in METHODS}
    bounds = np.zeros((runs, len(nodes)))
    fixed = None  # the bound of a fixed geometry, computed once per node
    if select is None and sigma > 0.0:
        fixed = np.array([np.trace(crb(deployed, node, sigma**2)) for node in nodes])
    for i in range(runs):
        anchors = deployed
        if select is not None:
            anchors = deployed[np.sort(rng.choice(len(deployed), select, replace=False))]
        n = len(anchors)
        var = np.full(n, sigma**2) if sigma > 0.0 else None
        for j, node in enumerate(nodes):
            truth = np.linalg.norm(anchors - node, axis=1)
            r = truth + rng.normal(0.0, sigma, n) if sigma > 0.0 else truth.copy()
            if spec["fraction"] > 0.0:
                r = r + (rng.random(n) < spec["fraction"]) * rng.uniform(lo, hi, n)
            r = np.maximum(r, 0.0)
            for m in METHODS:
                fix = locate(anchors, r, var, method=m, workspace=WORKSPACE)
                errors[m][i, j] = np.linalg.norm(fix.position - node)
            if fixed is not None:
                bounds[i, j] = fixed[j]
            elif sigma > 0.0:
                bounds[i, j] = np.trace(crb(anchors, node, sigma**2))
    return {"key": spec["key"], "errors": errors, "bounds": bounds}


STATISTICS = ("mean_error_m", "rms_error_m", "median_error_m", "p95_error_m")


def _stats(errors: dict[str, np.ndarray], bounds: np.ndarray) -> dict:
    crb_rms = float(np.sqrt(np.mean(bounds)))
    out = {"crb_rms_m": crb_rms, "crb_median_m": float(np.median(np.sqrt(bounds)))}
    for name, fn in (
        ("mean_error_m", np.mean),
        ("rms_error_m", lambda e: np.sqrt(np.mean(e**2))),
        ("median_error_m", np.median),
        ("p95_error_m", lambda e: np.percentile(e, 95)),
    ):
        out[name] = {m: float(fn(errors[m])) for m in METHODS}
    out["rms_over_crb"] = {m: (out["rms_error_m"][m] / crb_rms if crb_rms > 0 else None) for m in METHODS}
    med = out["crb_median_m"]
    out["median_over_crb_median"] = {m: (out["median_error_m"][m] / med if med > 0 else None) for m in METHODS}
    return out


def _timing_inputs(case: str, calls: int, rng: np.random.Generator) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    out = []
    for _ in range(calls):
        if case == "tunnel_view":
            x = rng.uniform(0.0, 30.0)
            anchors = tunnel_view(x)
            node = np.array([x + rng.uniform(-0.5, 0.5), rng.uniform(-1.0, 1.0), rng.uniform(0.3, 1.5)])
            truth = np.linalg.norm(anchors - node, axis=1)
            sigma = 0.01 * truth
        else:
            anchors = anchor_layout(ANCHORS_FIG8)
            node = rng.uniform(AREA_LO, AREA_HI)
            truth = np.linalg.norm(anchors - node, axis=1)
            sigma = np.full(len(anchors), SIGMA_FIG8)
        out.append((anchors, np.maximum(truth + rng.normal(0.0, 1.0, len(truth)) * sigma, 0.0), sigma**2))
    return out


TIMING_CASES = {
    "tunnel_view": "6 anchors 2.5 to 8 m ahead of a camera in the tunnel, sigma 1 % of the range",
    "paper_fig8": "the Figure 8 layout (6 anchors along 40 m, thin: both sides of their plane solved), sigma 10 cm",
}


def time_methods(calls: int = 2000, seed: int = SEED) -> dict:
    """Microseconds per ``locate`` call with 6 anchors and the workspace set, for each of
    TIMING_CASES: median and 90th percentile per method over ``calls`` inputs, the methods
    interleaved input by input so that machine load hits them alike."""
    clock = time.perf_counter
    median, p90 = {}, {}
    for k, case in enumerate(TIMING_CASES):
        inputs = _timing_inputs(case, calls, np.random.default_rng([seed, 99, k]))
        for a, r, v in inputs[:50]:  # warm-up
            for m in METHODS:
                locate(a, r, v, method=m, workspace=WORKSPACE)
        times = {m: np.empty(calls) for m in METHODS}
        for i, (a, r, v) in enumerate(inputs):
            for m in METHODS:
                t0 = clock()
                locate(a, r, v, method=m, workspace=WORKSPACE)
                times[m][i] = clock() - t0
        median[case] = {m: float(np.median(times[m]) * 1e6) for m in METHODS}
        p90[case] = {m: float(np.percentile(times[m], 90) * 1e6) for m in METHODS}
    return {
        "anchors": ANCHORS_FIG8,
        "calls": calls,
        "cases": dict(TIMING_CASES),
        "median_us": median,
        "p90_us": p90,
        "median_over_ls": {c: {m: median[c][m] / median[c]["ls"] for m in METHODS} for c in median},
        "load_average_1min": float(os.getloadavg()[0]) if hasattr(os, "getloadavg") else None,
    }


def run(
    out_dir: Path,
    runs: int = 500,
    nodes: int = 10,
    timing_calls: int = 2000,
    sigmas: tuple[float, ...] = SIGMAS_FIG9,
    anchor_counts: tuple[int, ...] = ANCHOR_COUNTS_FIG10,
    workers: int = 2,
    seed: int = SEED,
) -> dict:
    """Run the simulations and the timing; write the PNG plots into ``out_dir``; return the numbers.

    Keys of the result:

    - ``setup``: area, workspace, ``anchors_fig8`` (6, 3), ``anchors_fig10`` (10, 3), ``nodes``,
      ``runs``, ``sigma_fig8_m``, ``outlier_fraction``, ``outlier_excess_m``, ``seed``, ``methods``.
    - ``fig8``: statistics at sigma 10 cm with 6 anchors over runs x nodes: ``mean_error_m``,
      ``rms_error_m``, ``median_error_m``, ``p95_error_m``, ``rms_over_crb``,
      ``median_over_crb_median`` (dicts by method), ``crb_rms_m`` (sqrt of the mean trace of the
      bound) and ``crb_median_m`` (median of its square root: near-degenerate draws, e.g. four
      nearly coplanar anchors of Figure 10, dominate the RMS); and ``per_node_mean_error_m`` (by
      method, one per node), ``per_node_crb_rms_m``.
    - ``fig9``: ``sigma_m`` (list) and, per sigma, lists of the same statistics: ``mean_error_m``,
      ``rms_error_m``, ``median_error_m``, ``p95_error_m``, ``rms_over_crb``, ``median_over_crb_median``
      (by method), ``crb_rms_m``, ``crb_median_m``.
    - ``fig10``: ``anchors_used`` (list), ``deployed``, ``sigma_m`` and the same lists per count.
    - ``outliers``: the Figure 8 set-up clean and with 5 % of ranges 0.3 to 1 m long: ``clean`` and
      ``corrupted`` statistics, and ``p95_ratio`` (corrupted / clean p95, by method).
    - ``timing``: ``anchors``, ``calls``, ``cases`` (name: description), ``median_us``, ``p90_us`` and
      ``median_over_ls`` (by case, then by method; the ratio to "ls" in the same run is what machine
      load changes least), ``load_average_1min``.
    - ``plots``: file names written into out_dir; ``elapsed_s``.
    """
    started = time.perf_counter()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    six = anchor_layout(ANCHORS_FIG8)
    ten = anchor_layout(DEPLOYED_FIG10)
    pts = node_positions(nodes, seed)
    base = {"nodes": pts.tolist(), "runs": runs, "corrupt": OUTLIER_EXCESS, "fraction": 0.0, "select": None}
    specs = [dict(base, key=("fig8",), anchors=six.tolist(), sigma=SIGMA_FIG8, seed=[seed, 8])]
    specs += [
        dict(base, key=("fig9", k), anchors=six.tolist(), sigma=float(s), seed=[seed, 9, k], runs=runs if s > 0 else 1)
        for k, s in enumerate(sigmas)
    ]
    specs += [
        dict(base, key=("fig10", k), anchors=ten.tolist(), sigma=SIGMA_FIG8, select=int(c), seed=[seed, 10, k])
        for k, c in enumerate(anchor_counts)
    ]
    specs.append(
        dict(base, key=("outliers",), anchors=six.tolist(), sigma=SIGMA_FIG8, fraction=OUTLIER_FRACTION, seed=[seed, 8])
    )
    results = _run_all(specs, workers)

    fig8 = results[("fig8",)]
    summary8 = _stats(fig8["errors"], fig8["bounds"])
    summary8["sigma_m"] = SIGMA_FIG8
    summary8["per_node_mean_error_m"] = {m: fig8["errors"][m].mean(axis=0).tolist() for m in METHODS}
    summary8["per_node_crb_rms_m"] = np.sqrt(fig8["bounds"].mean(axis=0)).tolist()
    fig9 = _sweep([results[("fig9", k)] for k in range(len(sigmas))])
    fig9["sigma_m"] = [float(s) for s in sigmas]
    fig10 = _sweep([results[("fig10", k)] for k in range(len(anchor_counts))])
    fig10.update(anchors_used=[int(c) for c in anchor_counts], deployed=DEPLOYED_FIG10, sigma_m=SIGMA_FIG8)
    corrupted = _stats(results[("outliers",)]["errors"], results[("outliers",)]["bounds"])
    outliers = {
        "clean": {k: v for k, v in summary8.items() if not k.startswith("per_node")},
        "corrupted": corrupted,
        "p95_ratio": {m: corrupted["p95_error_m"][m] / summary8["p95_error_m"][m] for m in METHODS},
        "fraction": OUTLIER_FRACTION,
        "excess_m": list(OUTLIER_EXCESS),
    }
    timing = time_methods(timing_calls, seed)

    plots = _plot(out_dir, six, ten, pts, results, summary8, fig9, fig10, timing)
    return {
        "setup": {
            "area_lo_m": AREA_LO.tolist(),
            "area_hi_m": AREA_HI.tolist(),
            "anchors_fig8": six.tolist(),
            "anchors_fig10": ten.tolist(),
            "nodes": pts.tolist(),
            "runs": runs,
            "sigma_fig8_m": SIGMA_FIG8,
            "outlier_fraction": OUTLIER_FRACTION,
            "outlier_excess_m": list(OUTLIER_EXCESS),
            "seed": seed,
            "methods": list(METHODS),
        },
        "fig8": summary8,
        "fig9": fig9,
        "fig10": fig10,
        "outliers": outliers,
        "timing": timing,
        "plots": plots,
        "elapsed_s": time.perf_counter() - started,
    }


def _run_all(specs: list[dict], workers: int) -> dict:
    """Every set-up, in ``workers`` processes (spawned: no state forked from the caller) or here."""
    if workers <= 1:
        return {tuple(s["key"]): _simulate(s) for s in specs}
    # the costliest set-ups (most anchors) first, so that the workers finish together
    order = sorted(specs, key=lambda s: -(s["select"] or len(s["anchors"])))
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        done = list(pool.map(_simulate, order))
    return {tuple(d["key"]): d for d in done}


def _sweep(parts: list[dict]) -> dict:
    stats = [_stats(p["errors"], p["bounds"]) for p in parts]
    out = {"crb_rms_m": [s["crb_rms_m"] for s in stats], "crb_median_m": [s["crb_median_m"] for s in stats]}
    for name in (*STATISTICS, "rms_over_crb", "median_over_crb_median"):
        out[name] = {m: [s[name][m] for s in stats] for m in METHODS}
    return out


def _plot(out_dir, six, ten, pts, results, summary8, fig9, fig10, timing) -> dict[str, str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = {}

    # Figure 8: layout and per-node mean error
    fig, (ax0, ax1) = plt.subplots(2, 1, figsize=(10, 7.5), gridspec_kw={"height_ratios": [1, 1.6]})
    ax0.scatter(six[:, 0], six[:, 1], marker="^", s=80, c="k", label="anchors (6)")
    for a in six:
        ax0.annotate(f"z={a[2]:.1f}", (a[0], a[1]), textcoords="offset points", xytext=(4, -12 if a[1] > 0 else 6))
    ax0.scatter(pts[:, 0], pts[:, 1], c="tab:gray", s=30, label="unknown nodes")
    for k, p in enumerate(pts):
        ax0.annotate(str(k), (p[0], p[1]), textcoords="offset points", xytext=(3, 3), fontsize=8)
    ax0.set(xlim=(-1, 41), ylim=(-3.2, 3.2), xlabel="x (m)", ylabel="y (m)", title="40 x 5 x 3 m area, top view")
    ax0.legend(loc="upper right", fontsize=8, ncol=2)
    runs = results[("fig8",)]["errors"]["ls"].shape[0]
    width = 0.8 / len(METHODS)
    idx = np.arange(len(pts))
    for k, m in enumerate(METHODS):
        mean = summary8["mean_error_m"][m]
        ax1.bar(
            idx + (k - 2) * width,
            np.array(summary8["per_node_mean_error_m"][m]) * 100,
            width,
            color=COLOURS[m],
            label=f"{LABELS[m]}: mean {mean * 100:.1f} cm",
        )
    ax1.scatter(idx, np.array(summary8["per_node_crb_rms_m"]) * 100, marker="_", s=300, c="k", label="CRB (RMS)")
    ax1.set(
        xticks=idx,
        xlabel="unknown node",
        ylabel="mean error (cm)",
        title=f"Figure 8 set-up: 6 anchors, sigma {SIGMA_FIG8 * 100:.0f} cm, {runs} runs",
    )
    top = max(max(v) for v in summary8["per_node_mean_error_m"].values()) * 100
    ax1.set_ylim(0, top * 1.45)
    ax1.legend(fontsize=8, ncol=2, loc="upper left")
    fig.tight_layout()
    names["fig8"] = "solvers_fig8.png"
    fig.savefig(out_dir / names["fig8"], dpi=110)
    plt.close(fig)

    # Figure 9 and Figure 10: mean error and RMS / CRB against the swept quantity
    for key, xs, xlabel, title in (
        ("fig9", np.array(fig9["sigma_m"]) * 100, "range error sigma (cm)", "Figure 9: range error, 6 anchors"),
        (
            "fig10",
            np.array(fig10["anchors_used"]),
            f"anchors used (of {DEPLOYED_FIG10} deployed)",
            f"Figure 10: anchors used, sigma {SIGMA_FIG8 * 100:.0f} cm",
        ),
    ):
        data = fig9 if key == "fig9" else fig10
        fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(12, 4.8))
        # Figure 10's random 4- and 5-anchor subsets are now and then nearly coplanar, and those
        # draws dominate an RMS of the bound: compare medians there
        stat = "rms_over_crb" if key == "fig9" else "median_over_crb_median"
        for m in METHODS:
            ax0.plot(xs, np.array(data["mean_error_m"][m]) * 100, "o-", color=COLOURS[m], label=LABELS[m])
            ratio = [np.nan if v is None else v for v in data[stat][m]]
            ax1.plot(xs, ratio, "o-", color=COLOURS[m], label=LABELS[m])
        ax0.plot(xs, np.array(data["crb_rms_m"]) * 100, "k--", label="CRB (RMS)")
        ax0.plot(xs, np.array(data["crb_median_m"]) * 100, "k:", label="CRB (median)")
        top = max(max(data["mean_error_m"][m]) for m in METHODS) * 100 * 1.15
        ax0.set(xlabel=xlabel, ylabel="mean error (cm)", title=title, ylim=(0, top))
        ax0.legend(fontsize=8)
        ax1.axhline(1.0, color="k", ls="--", lw=1)
        ylabel = "RMS error / CRB (RMS)" if key == "fig9" else "median error / CRB (median)"
        ax1.set(xlabel=xlabel, ylabel=ylabel, yscale="log", title="against the Cramer-Rao bound")
        fig.tight_layout()
        names[key] = f"solvers_{key}.png"
        fig.savefig(out_dir / names[key], dpi=110)
        plt.close(fig)

    # wrong ranges: error CDFs clean and corrupted
    fig, ax = plt.subplots(figsize=(8, 5))
    for m in METHODS:
        for res, ls in ((results[("fig8",)], "-"), (results[("outliers",)], ":")):
            e = np.sort(res["errors"][m].ravel()) * 100
            ax.plot(e, np.arange(1, len(e) + 1) / len(e), ls, color=COLOURS[m], label=LABELS[m] if ls == "-" else None)
    ax.plot([], [], "k-", label="clean")
    ax.plot([], [], "k:", label=f"{OUTLIER_FRACTION:.0%} ranges +{OUTLIER_EXCESS[0]}..{OUTLIER_EXCESS[1]} m")
    ax.set(xscale="log", xlabel="error (cm)", ylabel="fraction of fixes", title="Figure 8 set-up with wrong ranges")
    ax.axhline(0.95, color="gray", lw=0.5)
    ax.legend(fontsize=8)
    fig.tight_layout()
    names["outliers"] = "solvers_outliers.png"
    fig.savefig(out_dir / names["outliers"], dpi=110)
    plt.close(fig)

    # microseconds per solve
    fig, axes = plt.subplots(1, len(TIMING_CASES), figsize=(13, 3.8), sharex=True)
    y = np.arange(len(METHODS))
    for ax, case in zip(np.atleast_1d(axes), TIMING_CASES, strict=True):
        med = [timing["median_us"][case][m] for m in METHODS]
        p90 = [timing["p90_us"][case][m] for m in METHODS]
        ax.barh(y, med, color=[COLOURS[m] for m in METHODS], xerr=[np.zeros(len(med)), np.subtract(p90, med)])
        for k, v in enumerate(med):
            ax.annotate(f"{v:.0f} us", (v, k), textcoords="offset points", xytext=(6, -12), fontsize=8)
        ax.axvline(200.0, color="k", ls="--", lw=1, label="200 us")
        ax.set(yticks=y, xlabel="microseconds per solve (median, bar to p90)", title=case.replace("_", " "))
        ax.set_yticklabels([LABELS[m] for m in METHODS] if case == next(iter(TIMING_CASES)) else [])
        ax.legend(fontsize=8, loc="lower right")
    fig.suptitle(f"locate() with {timing['anchors']} anchors, {timing['calls']} calls per method and case", fontsize=10)
    fig.tight_layout()
    names["timing"] = "solvers_timing.png"
    fig.savefig(out_dir / names["timing"], dpi=110)
    plt.close(fig)
    return names


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    out = run(Path(args[0]) if args else Path("bench"))
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
