"""`make bench`: solver, pose-method and per-stage latency benchmarks -> BENCHMARKS.md, bench/results.json.

Peers, each reported as a ratio in the same run: the paper's linear least squares (Eq. 11) for the
solvers; multilateration of the camera-to-anchor ranges for the pose; the paper's 85 ms per
localization for latency. Medians throughout; the machine is shared and noisy.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import cv2
import numpy as np
import yaml

from minebl_ros.core.anchors import AnchorMap
from minebl_ros.core.errors import MineblError
from minebl_ros.core.solver import METHODS, locate
from minebl_ros.core.transforms import Transform
from minebl_ros.offline import OfflineConfig, labels_verdict, pnp_errors, run_offline
from minebl_ros.resources import node_params, params_dir, scenario_path
from minebl_ros.sim.render import TunnelSimulator
from minebl_ros.sim.scenario import Scenario
from minebl_tools.benchmarks import centre_error as centre_error_benchmark
from minebl_tools.benchmarks import continuous as continuous_benchmark
from minebl_tools.benchmarks import detection as detection_benchmark
from minebl_tools.benchmarks import family_pose as family_pose_benchmark
from minebl_tools.benchmarks import guided as guided_benchmark
from minebl_tools.benchmarks import large_map as large_map_benchmark
from minebl_tools.benchmarks import live as live_benchmark
from minebl_tools.benchmarks import ranging as ranging_benchmark
from minebl_tools.benchmarks import ranging_heldout as ranging_heldout_benchmark
from minebl_tools.benchmarks import restart as restart_benchmark
from minebl_tools.benchmarks import solvers as solver_benchmarks
from minebl_tools.benchmarks import survey as survey_benchmark

PAPER_LOCALIZATION_MS = 85.0


class BenchError(MineblError, ValueError):
    """A section to rerun that does not exist, or no earlier results to put it into."""


def _machine() -> dict[str, str]:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "cpu": cpu,
        "cores": str(os.cpu_count()),
        "python": platform.python_version(),
        "os": platform.platform(),
    }


def bench_solvers(trials: int = 400, seed: int = 1) -> dict[str, dict[str, float]]:
    """Camera-to-anchor multilateration in tunnel geometry with stereo range noise."""
    rng = np.random.default_rng(seed)
    fb = 424.0 * 0.095 / 0.08
    errors: dict[str, list[float]] = {m: [] for m in METHODS}
    times: dict[str, list[float]] = {m: [] for m in METHODS}
    for _ in range(trials):
        n = int(rng.integers(5, 9))
        cam = np.array([rng.uniform(0, 30), rng.uniform(-0.5, 0.5), 0.5])
        anchors = np.c_[
            cam[0] + rng.uniform(1.0, 9.0, n),
            rng.choice([-2.45, 2.45], n) * rng.uniform(0.3, 1.0, n),
            rng.uniform(0.8, 2.95, n),
        ]
        true_r = np.linalg.norm(anchors - cam, axis=1)
        sigma = np.maximum(true_r**2 / fb / 3.0, 0.005)
        ranges = true_r + rng.normal(size=n) * sigma
        for m in METHODS:
            t0 = time.perf_counter()
            fix = locate(anchors, ranges, sigma**2, method=m)
            times[m].append(time.perf_counter() - t0)
            errors[m].append(float(np.linalg.norm(fix.position - cam)))
    out = {}
    ref = np.median(errors["ls"])
    ref_t = np.median(times["ls"])
    for m in METHODS:
        e = np.array(errors[m])
        out[m] = {
            "median_error_m": float(np.median(e)),
            "p95_error_m": float(np.percentile(e, 95)),
            "median_time_us": float(np.median(times[m]) * 1e6),
            "error_ratio_vs_ls": float(np.median(e) / ref),
            "time_ratio_vs_ls": float(np.median(times[m]) / ref_t),
        }
    return out


SIM_TARGET_FPS = 15.0


def bench_simulator(frames: int = 20) -> dict[str, dict[str, float]]:
    """Render time per 848x480 frame of every bundled scenario, one thread (the issue asks >= 15 fps)."""
    out = {}
    for path in sorted((params_dir() / "scenarios").glob("*.yaml")):
        sc = Scenario.from_dict(yaml.safe_load(path.read_text()))
        p = node_params([params_dir() / sc.anchor_map])
        sim = TunnelSimulator(sc, p["anchor_ids"], np.reshape(p["anchor_positions"], (-1, 3)))
        sim.frame(0)
        ks = np.linspace(0, sim.num_frames - 1, frames).astype(int)
        times = []
        for k in ks:
            t0 = time.perf_counter()
            sim.frame(int(k))
            times.append(time.perf_counter() - t0)
        ms = float(np.median(times) * 1e3)
        out[path.stem] = {
            "width": sc.width,
            "height": sc.height,
            "median_ms": ms,
            "p99_ms": float(np.percentile(times, 99) * 1e3),
            "fps": 1e3 / ms,
            "ratio_vs_15fps": (1e3 / ms) / SIM_TARGET_FPS,
        }
    return out


def _offline_errors(results) -> np.ndarray:
    return np.array(
        [np.linalg.norm(r.pose.base_in_map.translation - r.frame.base_in_map.translation) for r in results if r.pose]
    )


def _load_scene(name: str) -> tuple[TunnelSimulator, AnchorMap]:
    sc = Scenario.from_dict(yaml.safe_load(scenario_path(name).read_text()))
    p = node_params([params_dir() / sc.anchor_map])
    amap = AnchorMap.from_flat(p["anchor_ids"], p["anchor_positions"], radius=p["anchor_radius"])
    return TunnelSimulator(sc, list(amap.ids), amap.positions), amap


def bench_pipeline(scene: str = "tunnel", frames: range = range(0, 600, 3)) -> tuple[dict, dict, dict]:
    """Pose methods, solvePnPRansac and per-stage latency on a scenario, in process."""
    sim, amap = _load_scene(scene)
    start = sim.base_pose(0.0)
    variants = {
        "rigid (default)": OfflineConfig(pose_method="rigid"),
        "multilateration robust": OfflineConfig(pose_method="multilateration", method="robust"),
        "multilateration ls (paper Eq. 11)": OfflineConfig(pose_method="multilateration", method="ls"),
    }
    poses = {}
    timings = None
    pnp = {}
    for name, cfg in variants.items():
        res = run_offline(sim, amap, Transform(start.rotation, start.translation), cfg, frames)
        e = _offline_errors(res)
        poses[name] = {
            "frames": len(res),
            "availability": float(len(e) / len(res)),
            "median_error_m": float(np.median(e)) if e.size else float("nan"),
            "p90_error_m": float(np.percentile(e, 90)) if e.size else float("nan"),
            "p95_error_m": float(np.percentile(e, 95)) if e.size else float("nan"),
        }
        if timings is None:
            timings = {k: np.array([r.timings[k] for r in res]) for k in res[0].timings}
            e_pnp, e_ours = pnp_errors(res, sim, amap)
            pnp = {
                "frames": int(e_pnp.size),
                "ours_median_m": float(np.median(e_ours)),
                "pnp_median_m": float(np.median(e_pnp)),
                "ours_p95_m": float(np.percentile(e_ours, 95)),
                "pnp_p95_m": float(np.percentile(e_pnp, 95)),
                "error_ratio_ours_vs_pnp": float(np.median(e_ours) / np.median(e_pnp)),
            }
    ref = poses["multilateration ls (paper Eq. 11)"]["median_error_m"]
    for v in poses.values():
        v["error_ratio_vs_ls"] = v["median_error_m"] / ref
    stages = {k: _ms(v) for k, v in timings.items()}
    loc = timings["detect"] + timings["range"] + timings["solve"]
    stages["localization (detect+range+solve)"] = {
        **_ms(loc),
        "ratio_vs_paper_85ms": float(np.median(loc) * 1e3 / PAPER_LOCALIZATION_MS),
    }
    return poses, stages, pnp


POSE_NEES_SCENES = ("default", "tunnel", "corridor", "far", "dark", "clutter")


def bench_pose_nees(frames: range | None = None) -> dict[str, dict[str, float]]:
    """Calibration of the published robot-position covariance on every scenario, in process at 30 Hz
    (as the nodes run: the temporal filter and the offset estimate see every frame): normalised
    squared errors per map axis (e_i^2 / P_ii) and over the three axes (e^T P^-1 e / 3)."""
    out = {}
    for scene in POSE_NEES_SCENES:
        sim, amap = _load_scene(scene)
        start = sim.base_pose(0.0)
        res = run_offline(sim, amap, Transform(start.rotation, start.translation), OfflineConfig(), frames)
        out[scene] = _calibration_row(res, amap)  # every frame of the run unless frames says otherwise
    return out


PHANTOM_TARGET_M = 0.5
"""A published target fix further than this from every true target is a phantom (a lamp taken for a ball)."""


def _calibration_row(res, amap: AnchorMap) -> dict[str, float]:
    """Pose NEES per axis and per dof, median error and identification of one offline run."""
    axis, full, err = [], [], []
    ident = {"frames_4plus": 0, "correct": 0, "wrong": 0, "none": 0}
    fixes, phantom = 0, 0
    for r in res:
        truth = [t.position for t in r.frame.targets]
        for t in r.targets:
            fixes += 1
            phantom += not any(np.linalg.norm(t.position - q) <= PHANTOM_TARGET_M for q in truth)
        verdict = labels_verdict(r, amap)
        if verdict is not None:
            ident["frames_4plus"] += 1
            ident[verdict] += 1
        if r.pose is None:
            continue
        e = r.pose.base_in_map.translation - r.frame.base_in_map.translation
        P = r.pose.covariance[:3, :3]
        axis.append(e * e / np.diag(P))
        full.append(float(e @ np.linalg.solve(P, e)) / 3.0)
        err.append(float(np.linalg.norm(e)))
    a = np.array(axis).reshape(-1, 3)
    nees = float(np.mean(full)) if full else float("nan")
    return {
        "frames": len(res),
        "poses": len(full),
        "median_error_m": float(np.median(err)) if err else float("nan"),
        "nees_x": float(a[:, 0].mean()) if len(a) else float("nan"),
        "nees_y": float(a[:, 1].mean()) if len(a) else float("nan"),
        "nees_z": float(a[:, 2].mean()) if len(a) else float("nan"),
        "nees_per_dof": nees,
        "calibrated_0.5_to_2": bool(0.5 <= nees <= 2.0),
        "frames_4_anchors": ident["frames_4plus"],
        "identification_correct": ident["correct"] / max(ident["frames_4plus"], 1),
        "identification_wrong_frames": ident["wrong"],
        "target_fixes": fixes,
        "phantom_target_share": phantom / fixes if fixes else 0.0,
    }


UNSEEN_SCENES = (("clutter", 301), ("default", 302), ("tunnel", 303), ("dark", 304))
"""Bases and seeds of the scenes :func:`bench_unseen` makes; no development run used these seeds."""


def unseen_scene(base: str, seed: int, duration_s: float = 10.0) -> tuple[TunnelSimulator, AnchorMap]:
    """A bundled scenario made new: its seed, its workers' start, side and speed (plus one more
    worker), and its anchor layout (each anchor moved up to 0.4 m along the tunnel, one in eight
    dropped from the map and the scene), all drawn from ``seed``."""
    rng = np.random.default_rng(seed)
    d = yaml.safe_load(scenario_path(base).read_text())
    d.update(seed=seed, duration_s=duration_s)
    workers = d.setdefault("distractors", {}).setdefault("workers", [])
    for w in workers:
        w.update(start_x=float(rng.uniform(3, 16)), start_y=float(rng.uniform(-1.9, 1.9)))
        w["speed"] = float(rng.uniform(0.2, 0.6))
    workers.append(
        {"start_x": float(rng.uniform(3, 10)), "start_y": float(rng.uniform(-1, 1)), "height": 1.6, "speed": 0.35}
    )
    sc = Scenario.from_dict(d)
    p = node_params([params_dir() / sc.anchor_map])
    amap = AnchorMap.from_flat(p["anchor_ids"], p["anchor_positions"], radius=p["anchor_radius"])
    keep = rng.uniform(size=len(amap.ids)) >= 0.125
    pos = amap.positions[keep].copy()
    pos[:, 0] += rng.uniform(-0.4, 0.4, len(pos))
    ids = [i for i, k in zip(amap.ids, keep, strict=True) if k]
    amap = AnchorMap.from_flat(ids, pos.ravel().tolist(), radius=amap.radius)
    return TunnelSimulator(sc, ids, amap.positions), amap


def bench_unseen(cold_starts: int = 5, cold_frames: int = 20) -> dict[str, dict[str, float]]:
    """Identification, pose accuracy and covariance calibration on UNSEEN_SCENES (every frame, from
    the start with the start-up prior, as :func:`bench_pose_nees`), and ``cold_starts`` starts at
    random times with a 1 m / 0.35 rad prior centred 0.5 m off the truth, ``cold_frames`` frames
    each: poses published more than 0.2 m off (wrong identifications), and the share posed."""
    out = {}
    for base, seed in UNSEEN_SCENES:
        sim, amap = unseen_scene(base, seed)
        start = sim.base_pose(0.0)
        res = run_offline(sim, amap, Transform(start.rotation, start.translation), OfflineConfig())
        row = _calibration_row(res, amap)
        rng = np.random.default_rng([seed, 7])
        wrong = posed = total = 0
        for _ in range(cold_starts):
            k0 = int(rng.integers(0, sim.num_frames - cold_frames))
            truth = sim.base_pose(k0 / sim.scenario.rate_hz)
            off = rng.normal(size=3)
            prior = Transform(truth.rotation, truth.translation + 0.5 * off / np.linalg.norm(off))
            for r in run_offline(sim, amap, prior, OfflineConfig(), range(k0, k0 + cold_frames)):
                total += 1
                if r.pose is not None:
                    posed += 1
                    wrong += int(np.linalg.norm(r.pose.base_in_map.translation - r.frame.base_in_map.translation) > 0.2)
        out[f"{base} (seed {seed})"] = {
            **row,
            "anchors": len(amap.ids),
            "cold_start_posed": posed / max(total, 1),
            "cold_start_wrong_poses": wrong,
        }
    return out


def bench_live(duration: float = 20.0) -> dict[str, float]:
    """The four nodes as processes over DDS on the default scenario, as `make demo` runs them."""
    from minebl_ros.launch.live import run_live  # noqa: PLC0415
    from minebl_ros.launch.pipeline import Pipeline  # noqa: PLC0415 - rclpy only for this benchmark

    run = run_live(Pipeline(), duration)
    lat = run.latencies * 1e3

    def stat(fn, a: np.ndarray) -> float:
        return float(fn(a)) if a.size else float("nan")

    return {
        "duration_s": run.duration,
        "ground_truth_hz": run.frames / run.duration,
        "poses_hz": run.poses / run.duration,
        "availability": len(run.errors) / max(run.frames, 1),
        "median_error_m": stat(np.median, run.errors),
        "p95_error_m": stat(lambda a: np.percentile(a, 95), run.errors),
        "latency_median_ms": stat(np.median, lat),
        "latency_p99_ms": stat(lambda a: np.percentile(a, 99), lat),
        "latency_ratio_vs_paper_85ms": stat(np.median, lat) / PAPER_LOCALIZATION_MS,
        "mean_nees_per_axis": stat(np.mean, run.nees) / 3.0,
    }


def _paper_tables(paper: dict) -> str:
    """The paper-simulation figures as tables: methods by statistic, and by the swept variable."""
    methods = list(paper["fig8"]["mean_error_m"])
    stats = ["mean_error_m", "rms_error_m", "median_error_m", "p95_error_m", "rms_over_crb"]
    fig8 = {m: {c: paper["fig8"][c][m] for c in stats} for m in methods}
    crb8 = paper["fig8"]
    fig8["Cramer-Rao bound"] = {"rms_error_m": crb8["crb_rms_m"], "median_error_m": crb8["crb_median_m"]}
    out = ["### Figure 8: 6 anchors, 10 nodes, sigma 10 cm\n", _table(fig8, stats)]
    for key, sweep, label in (("fig9", "sigma_m", "range sigma (m)"), ("fig10", "anchors_used", "anchors used")):
        block = paper[key]
        cols = [f"{x:g}" for x in block[sweep]]
        rows = {m: dict(zip(cols, block["mean_error_m"][m], strict=True)) for m in methods}
        rows["Cramer-Rao bound (median)"] = dict(zip(cols, block["crb_median_m"], strict=True))
        out += [f"### {'Figure 9' if key == 'fig9' else 'Figure 10'}: mean error (m) by {label}\n", _table(rows, cols)]
    ratio = paper["outliers"]["p95_ratio"]
    out += ["### 5% of ranges wrong by 0.3 to 1 m: p95 error, corrupted over clean\n"]
    out.append(_table({m: {"p95_ratio": ratio[m]} for m in methods}, ["p95_ratio"]))
    t = paper["timing"]["median_us"]
    out += [f"### Microseconds per solve, {paper['timing']['anchors']} anchors (median)\n"]
    out.append(_table({m: {case: t[case][m] for case in t} for m in methods}, list(t)))
    return "\n".join(out)


def _pose_nees_section(nees: dict | None) -> list[str]:
    if not nees:
        return []
    cols = [
        "poses",
        "median_error_m",
        "nees_x",
        "nees_y",
        "nees_z",
        "nees_per_dof",
        "identification_correct",
        "identification_wrong_frames",
        "target_fixes",
        "phantom_target_share",
    ]
    met = [k for k, v in nees.items() if v["calibrated_0.5_to_2"]]
    return [
        "## Robot-position covariance calibration and identification (in process, every frame of each scenario, 30 Hz)",
        "",
        "NEES: mean normalised squared error of the published base_link position, per map axis",
        "(e_i^2 / P_ii) and over the three axes (e^T P^-1 e / 3); calibrated: 0.5 to 2 (issue 6).",
        "Identification: share of the frames with four or more anchors measured (a centre within 15 cm)",
        "whose anchor labels are all the true anchors nearest the measured centres (target: 99.9 %);",
        "wrong frames: any anchor mislabelled. Targets: fixes published over the run, and the share of",
        f"them more than {PHANTOM_TARGET_M:g} m from every true target (phantoms: a lamp or a glare taken for a ball).",
        f"Within 0.5 to 2: {', '.join(met) or 'none'} of {len(nees)}.",
        "",
        _table(nees, cols),
    ]


def _unseen_section(unseen: dict | None) -> list[str]:
    if not unseen:
        return []
    cols = [
        "anchors",
        "frames_4_anchors",
        "poses",
        "median_error_m",
        "nees_per_dof",
        "identification_correct",
        "identification_wrong_frames",
        "cold_start_posed",
        "cold_start_wrong_poses",
        "phantom_target_share",
    ]
    return [
        "## Unseen scenes and anchor layouts (in process, 10 s at 30 Hz each)",
        "",
        "Bundled scenarios made new by seeds no development run used (`bench.unseen_scene`): workers",
        "placed and paced afresh plus one more, each anchor moved up to 0.4 m along the tunnel and one",
        "in eight dropped. Columns as above (frames_4_anchors: frames with four or more anchors measured;",
        "with fewer no pose is possible); cold starts: 5 starts at random times with a",
        "1 m / 0.35 rad prior centred 0.5 m off the truth, 20 frames each: share of frames posed, and",
        "poses more than 0.2 m off (none allowed).",
        "",
        _table(unseen, cols),
    ]


def _ms(seconds: np.ndarray) -> dict[str, float]:
    return {"median_ms": float(np.median(seconds) * 1e3), "p99_ms": float(np.percentile(seconds, 99) * 1e3)}


def _table(rows: dict[str, dict[str, float]], cols: list[str]) -> str:
    head = "| | " + " | ".join(cols) + " |\n|---|" + "---|" * len(cols) + "\n"
    body = ""
    for name, r in rows.items():
        body += f"| {name} | " + " | ".join(f"{r[c]:.4g}" if c in r else "" for c in cols) + " |\n"
    return head + body


def _commit(root: Path) -> str:
    try:
        return subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=root, check=False
        ).stdout.strip()
    except OSError:
        return ""


def run(out_root: Path) -> int:
    cv2.setNumThreads(1)
    started = datetime.now(UTC)
    solvers = bench_solvers()
    poses, stages, pnp = bench_pipeline()
    pose_nees = bench_pose_nees()
    unseen = bench_unseen()
    paper = solver_benchmarks.run(out_root / "bench")
    live = bench_live()
    simulator = bench_simulator()
    detection = detection_benchmark.run()
    ranging = ranging_benchmark.bench()
    ranging_heldout = ranging_heldout_benchmark.run()
    centre_error = centre_error_benchmark.run()
    guided = guided_benchmark.run()
    family_pose = family_pose_benchmark.run()
    transport_soak = live_benchmark.run()
    restart = restart_benchmark.run()
    large_map = large_map_benchmark.run()
    survey = survey_benchmark.run()
    continuous = continuous_benchmark.run()
    machine = _machine()
    commit = _commit(out_root)
    results = {
        "meta": {
            "date": started.isoformat(timespec="seconds"),
            "command": "make bench",
            "commit": commit,
            "machine": machine,
        },
        "solver_multilateration": solvers,
        "pose_method_tunnel": poses,
        "pose_vs_solvepnp_tunnel": pnp,
        "pose_covariance_calibration": pose_nees,
        "unseen_scenes": unseen,
        "paper_simulations": paper,
        "stage_latency_848x480": stages,
        "live_pipeline_dds": live,
        "simulator_render": simulator,
        "detection_heldout": detection,
        "ranging_denoise": ranging,
        "ranging_heldout": ranging_heldout,
        "centre_error": centre_error,
        "guided_detection": guided,
        "family_pose": family_pose,
        "transport_soak_dds": transport_soak,
        "restart_sigkill": restart,
        "large_anchor_map": large_map,
        "survey": survey,
        "continuous": continuous,
    }
    (out_root / "bench").mkdir(exist_ok=True)
    (out_root / "bench" / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    write_markdown(results, out_root)
    return 0


NOTES = [
    "## Notes",
    "",
    "Findings behind defaults, measured once when the code was written (not re-run by `make bench`).",
    "",
    "- Global identification without a pose prior, four anchors (`global_min_anchors` 4,",
    "  `minebl_ros.core.identification`): in the clutter scenario, lamps every 4 m made four-point",
    "  coincidences with the regularly spaced anchors in 6 frames, 11 and 28 m from the truth, at",
    "  chi-square 10 to 22 (6 dof); five anchors (9 dof) removed them, hence the default of 5.",
    "- The map index of all anchor pairs (`minebl_ros.core.global_search.MapIndex` without `max_distance`):",
    "  10,000 anchors give 50 million pairs, 4 GB and 48 s to build; with `max_pair_distance` (twice",
    "  `max_depth` in the ranging node) the index holds O(N) pairs.",
    "",
]
"""Written at the end of BENCHMARKS.md: the experiment notes that used to live in docstrings."""


def write_markdown(results: dict, out_root: Path) -> None:
    """BENCHMARKS.md from the figures (also usable on an existing bench/results.json)."""
    meta = results["meta"]
    machine, commit = meta["machine"], meta["commit"]
    started = datetime.fromisoformat(meta["date"])
    solvers = results["solver_multilateration"]
    paper = results["paper_simulations"]
    pnp = results["pose_vs_solvepnp_tunnel"]
    poses = results["pose_method_tunnel"]
    stages = results["stage_latency_848x480"]
    simulator = results["simulator_render"]
    live = results["live_pipeline_dds"]
    md = [
        "# Benchmarks",
        "",
        f"Written by `make bench` on {started:%Y-%m-%d %H:%M} UTC, commit `{commit}`; "
        f"{machine['cpu']}, {machine['cores']} cores, Python {machine['python']}. "
        "Medians; single-threaded OpenCV. Figures also in `bench/results.json`.",
        *[
            f"Measured again alone since: `{k}` on {datetime.fromisoformat(v['date']):%Y-%m-%d %H:%M} UTC, commit "
            f"`{v['commit']}` (`{v['command']}`)."
            for k, v in meta.get("reruns", {}).items()
        ],
        "",
        "## Multilateration solvers (`minebl_ros.core.solver.locate`)",
        "",
        "400 random camera positions in a 5 m x 3 m tunnel, 5 to 8 anchors 1 to 9 m ahead on walls and",
        "roof, range noise from the stereo model (sigma grows with z^2).",
        "Peer: the paper's linear least squares (Eq. 11).",
        "",
        _table(
            solvers,
            ["median_error_m", "p95_error_m", "median_time_us", "error_ratio_vs_ls", "time_ratio_vs_ls"],
        ),
        "## The paper's simulations (section 4.1), reproduced",
        "",
        "Figures 8 to 10 (40 x 5 x 3 m area, 500 runs) with the solvers side by side and the Cramer-Rao",
        "bound; plots in `bench/solvers_fig8.png`, `solvers_fig9.png`, `solvers_fig10.png`,",
        "`solvers_outliers.png`, `solvers_timing.png`; numbers in `bench/results.json` under",
        "`paper_simulations`.",
        "",
        _paper_tables(paper),
        "### Design notes (one-off measurements behind solver constants; not re-run by `make bench`)",
        "",
        "- `_groups` (`core/solver/linear.py`): with 1-dof groups of five anchors the weighted centroid",
        "  follows one arbitrary group, 2.4 times the Cramer-Rao bound against 1.5 with leave-one-out",
        "  groups, on 8 random anchors with 3 cm noise (the plain centroid of either: 1.5 to 1.7).",
        "- `MIRROR_COST_GAP` (`core/solver/robust.py`): with a gap of 9 instead of 4, random thin anchor",
        "  geometries with decimetre noise took the conventional mirror side against 2-sigma evidence:",
        "  RMS 1.06 times the bound.",
        "- `FLOAT_REFINE_MAX_ANCHORS` (`core/solver/robust.py`): the Newton steps on Python floats were",
        "  40 % faster than the numpy loop with 6 anchors.",
        "- `MARKER_PERIOD_S` (`nodes/pose_solver_node.py`): building /minebl/markers every frame took 0.6",
        "  of a frame's 2.7 ms in the pose solver, after the pose but before the next frame.",
        "",
        "## Robot pose against solvePnPRansac (tunnel scenario, same frames, same identified anchors)",
        "",
        "solvePnPRansac gets the anchors' pixel centres and map positions (correct correspondences),",
        "as an AprilTag-style localizer would; ours adds each anchor's measured depth.",
        "",
        _table({"tunnel": pnp}, list(pnp)),
        "## Robot pose on the tunnel scenario (in process, every 3rd frame)",
        "",
        "Peer: camera position by the paper's Eq. 11 multilateration of the camera-to-anchor ranges.",
        "",
        _table(
            poses,
            ["availability", "median_error_m", "p90_error_m", "p95_error_m", "error_ratio_vs_ls"],
        ),
        *_pose_nees_section(results.get("pose_covariance_calibration")),
        *_unseen_section(results.get("unseen_scenes")),
        "## Per-frame latency, 848x480, one process",
        "",
        f"Peer: the paper's {PAPER_LOCALIZATION_MS:.0f} ms per localization (Intel Core i5, 2.3 GHz).",
        "",
        _table(stages, ["median_ms", "p99_ms", "ratio_vs_paper_85ms"]),
        "## Simulator frame rate (one thread, 848x480 unless the scenario says otherwise)",
        "",
        f"Peer: the {SIM_TARGET_FPS:.0f} frames/s the live simulator must sustain on one core.",
        "",
        _table(simulator, ["width", "height", "median_ms", "p99_ms", "fps", "ratio_vs_15fps"]),
        "## Live pipeline: four processes over DDS, 848x480 at 30 Hz, 20 s",
        "",
        "Latency is from the camera frame's stamp to the pose's arrival in a subscriber; the simulator's",
        "rendering shares the 2 cores with the nodes, so the camera runs below 30 Hz.",
        "",
        _table({"default scenario": live}, list(live)),
        "",
        *(detection_benchmark.markdown(results["detection_heldout"]) if "detection_heldout" in results else []),
        *(ranging_benchmark.markdown(results["ranging_denoise"]) if "ranging_denoise" in results else []),
        *(ranging_heldout_benchmark.markdown(results["ranging_heldout"]) if "ranging_heldout" in results else []),
        *(centre_error_benchmark.markdown(results["centre_error"]) if "centre_error" in results else []),
        *(guided_benchmark.markdown(results["guided_detection"]) if "guided_detection" in results else []),
        *(family_pose_benchmark.markdown(results["family_pose"]) if "family_pose" in results else []),
        *(live_benchmark.markdown(results["transport_soak_dds"]) if "transport_soak_dds" in results else []),
        *(restart_benchmark.markdown(results["restart_sigkill"]) if "restart_sigkill" in results else []),
        *(large_map_benchmark.markdown(results["large_anchor_map"]) if "large_anchor_map" in results else []),
        *(survey_benchmark.markdown(results["survey"]) if "survey" in results else []),
        *(continuous_benchmark.markdown(results["continuous"]) if "continuous" in results else []),
        *NOTES,
    ]
    (out_root / "BENCHMARKS.md").write_text("\n".join(md))
    print("\n".join(md))


# Sections that one call measures, so that one can be measured again alone after a change that only it
# sees (a new detector model: ``detection_heldout``) and merged into an existing bench/results.json.
RERUNNABLE = {
    "detection_heldout": detection_benchmark.run,
    "ranging_denoise": ranging_benchmark.bench,
    "transport_soak_dds": live_benchmark.run,
    "restart_sigkill": restart_benchmark.run,
    "large_anchor_map": large_map_benchmark.run,
    "ranging_heldout": ranging_heldout_benchmark.run,
    "centre_error": centre_error_benchmark.run,
    "guided_detection": guided_benchmark.run,
    "family_pose": family_pose_benchmark.run,
    "survey": survey_benchmark.run,
    "continuous": continuous_benchmark.run,
}


def rerun(out_root: Path, section: str) -> int:
    """Measure one section again into the existing bench/results.json; meta.reruns records when and where."""
    sections = RERUNNABLE
    if section not in sections:
        raise BenchError(f"section {section!r} cannot be rerun alone; one of {sorted(sections)}")
    path = out_root / "bench" / "results.json"
    if not path.is_file():
        raise BenchError(f"{path} does not exist: run the whole of make bench first")
    results = json.loads(path.read_text())
    cv2.setNumThreads(1)
    started = datetime.now(UTC)
    results[section] = sections[section]()
    results["meta"].setdefault("reruns", {})[section] = {
        "date": started.isoformat(timespec="seconds"),
        "commit": _commit(out_root),
        "command": f"make bench BENCH_ARGS='--only {section}'",
    }
    path.write_text(json.dumps(results, indent=2) + "\n")
    write_markdown(results, out_root)
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m minebl_tools.bench", description=__doc__.splitlines()[0])
    p.add_argument("--out", default=".", help="directory to write BENCHMARKS.md and bench/ into")
    p.add_argument(
        "--only",
        default=None,
        metavar="SECTION",
        help="measure one section again (" + ", ".join(RERUNNABLE) + ") into the existing bench/results.json",
    )
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return rerun(Path(args.out), args.only) if args.only else run(Path(args.out))
    except BenchError as exc:
        print(f"bench: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
