"""Continuous localization (issue 19): the estimator on the sparse scenarios, rendered, in process.

Each scenario run is rendered once per processed frame (every ``STEP``-th camera frame) and fed to
several pipelines side by side, each with its own ranging state, from a cold start without any
prior: the estimator with the simulated wheel odometry and gyro, the estimator with the gyro only
(no odometry), and per-frame poses from four or more identified anchors (the peer: the paper's
multilateration; on the dense default scenario also today's default rigid fit). The tuning scenario
``sparse`` and the held-out ``sparse_heldout`` seeds (never tuned on) are reported apart, the
held-out pooled over its seeds.

"In view" and "anchor-free" follow the rendered truth: a frame with at least one anchor visible in
the image, or none. Figures per run (issue 19's done-when): availability after the first fix;
median and p95 position error on frames with anchors in view; NEES per degree of freedom (6-dof
pose and position) over posed frames; time to the first fix from the first frame with three
anchors in view; over the longest anchor-free stretch, the error at its end against the drift of
the odometry alone over it (dead-reckoned from the true pose where the stretch starts) and the
p95 inside it; the error 1 s after the anchors return, and the time until it is under 3 cm.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np
import yaml

from minebl_ros.core.anchors import AnchorMap
from minebl_ros.core.estimator import EstimatorConfig
from minebl_ros.core.metrics import RECOVERED_M, continuity
from minebl_ros.core.pose import pose_error
from minebl_ros.core.transforms import Transform
from minebl_ros.offline import OfflineConfig, OfflinePipeline, depth_mm_to_m
from minebl_ros.resources import params_dir, scenario_path
from minebl_ros.sim.odometry import ImuSpec, OdometrySpec, SimRobotData
from minebl_ros.sim.render import TunnelSimulator
from minebl_ros.sim.scenario import Scenario

STEP = 10
"""Every 10th camera frame of the 30 Hz scenarios (a 3 Hz camera, as the regression corpus): rendering
costs about 0.1 s a frame, so the section stays within minutes."""

TUNING = ("sparse", (41,))
HELD_OUT = ("sparse_heldout", (51, 52, 53, 54, 55))
DENSE = ("default", (7,))
FIRST_FIX_ANCHORS = 3
AFTER_S = 1.0

ESTIMATOR_ODOM = "estimator, odometry + gyro"
ESTIMATOR_GYRO = "estimator, gyro only (no odometry)"
PEER = "per-frame multilateration (>= 4 anchors)"
TODAY = "per-frame rigid fit (>= 4 anchors, today's default)"


def _scene(name: str, seed: int) -> tuple[TunnelSimulator, AnchorMap, Scenario]:
    sc = Scenario.from_dict(yaml.safe_load(scenario_path(name).read_text()))
    sc = replace(sc, seed=seed)
    p = yaml.safe_load((params_dir() / sc.anchor_map).read_text())["/**"]["ros__parameters"]
    amap = AnchorMap.from_flat(p["anchor_ids"], p["anchor_positions"], radius=p["anchor_radius"])
    return TunnelSimulator(sc, list(amap.ids), amap.positions), amap, sc


def _variants(dense: bool) -> dict[str, tuple[OfflineConfig, bool, bool]]:
    """name -> (config, feed odometry, feed gyro)."""
    est = OfflineConfig(estimator=EstimatorConfig())
    out = {
        ESTIMATOR_ODOM: (est, True, True),
        ESTIMATOR_GYRO: (est, False, True),
        PEER: (OfflineConfig(pose_method="multilateration", method="robust"), False, False),
    }
    if dense:
        out[TODAY] = (OfflineConfig(), False, False)
    return out


class _Fed:
    """Feeds one pipeline's estimator the streams it is given, up to each frame."""

    def __init__(self, pipe: OfflinePipeline, robot: SimRobotData, odometry: bool, gyro: bool) -> None:
        self.pipe, self.robot, self.odometry, self.gyro = pipe, robot, odometry, gyro
        self.t = -math.inf

    def until(self, t1: float) -> None:
        est = self.pipe.estimator
        if est is None:
            return
        if self.odometry:
            for s in self.robot.odometry_between(self.t, t1):
                if s.t > self.t:
                    est.add_odometry(s.t, s.pose, s.twist_covariance)
        if self.gyro:
            R = self.robot.imu_in_base.rotation
            for s in self.robot.imu_between(self.t, t1):
                if s.t > self.t:
                    est.add_imu(s.t, R @ s.angular_velocity, float(np.mean(np.diag(s.angular_velocity_covariance))))
        self.t = t1


def run_scene(name: str, seed: int, step: int = STEP) -> dict[str, Any]:
    """Per-frame records of every variant on one scenario run (see the module docstring)."""
    sim, amap, sc = _scene(name, seed)
    # A scenario without odometry or IMU (the dense default) gets the sparse scenarios' sensor models.
    robot = SimRobotData(sc, sc.odometry or OdometrySpec(), sc.imu or ImuSpec())
    variants = _variants(dense=name == DENSE[0])
    pipes = {}
    for v, (cfg, odo, gyro) in variants.items():
        pipe = OfflinePipeline(amap, sim.camera_in_base, None, cfg, sim.intrinsics)
        pipes[v] = (pipe, _Fed(pipe, robot, odo, gyro))
    from minebl_ros.core.detection.classical import detect_nodes

    rec: dict[str, list] = {v: [] for v in variants}
    truth: list[dict[str, Any]] = []
    for k in range(0, sim.num_frames, step):
        f = sim.frame(k)
        anchors = sum(1 for n in f.visible if n.kind == "anchor")
        truth.append({"t": f.stamp, "pose": f.base_in_map, "anchors": anchors})
        dets = detect_nodes(f.color)
        uvr = [(d.u, d.v, d.radius) for d in dets]
        depth = depth_mm_to_m(f.depth_mm)
        for v, (pipe, fed) in pipes.items():
            fed.until(f.stamp)
            step_ = pipe.process(f.stamp, pipe.measure(uvr, depth, sim.intrinsics, f.stamp))
            rec[v].append(step_.pose)
    return {"truth": truth, "records": rec, "robot": robot}


def _odom_at(robot: SimRobotData, t: float) -> Transform:
    s = robot.odometry_between(t - 0.1, t + 1e-6)
    return min(s, key=lambda x: abs(x.t - t)).pose


def figures(run: dict[str, Any], variant: str) -> dict[str, Any]:
    """Issue 19's figures of one variant on one run, plus the per-frame series the pooled rows use."""
    truth, poses = run["truth"], run["records"][variant]
    t = np.array([x["t"] for x in truth])
    anchors = np.array([x["anchors"] for x in truth])
    posed = np.array([p is not None for p in poses])
    err = np.full(t.size, np.nan)
    nees6, nees3 = [], []
    for i, (p, x) in enumerate(zip(poses, truth, strict=True)):
        if p is None:
            continue
        e = pose_error(p.base_in_map, x["pose"])
        err[i] = float(np.linalg.norm(e[:3]))
        try:
            nees6.append(float(e @ np.linalg.solve(p.covariance, e)) / 6.0)
            nees3.append(float(e[:3] @ np.linalg.solve(p.covariance[:3, :3], e[:3])) / 3.0)
        except np.linalg.LinAlgError:
            pass
    c = continuity(t, posed, anchors == 0, err, min_stretch_s=1.0, after_s=AFTER_S)
    in_view = (anchors > 0) & posed
    ev = err[in_view]
    seen3 = np.flatnonzero(anchors >= FIRST_FIX_ANCHORS)
    first = np.flatnonzero(posed)
    first_fix = float(t[first[0]] - t[seen3[0]]) if first.size and seen3.size else None
    out: dict[str, Any] = {
        "frames": int(t.size),
        "availability_after_first_fix": c.availability_after_first_fix,
        "median_in_view_m": float(np.median(ev)) if ev.size else None,
        "p95_in_view_m": float(np.percentile(ev, 95)) if ev.size else None,
        "nees_per_dof": float(np.mean(nees6)) if nees6 else None,
        "nees_position_per_dof": float(np.mean(nees3)) if nees3 else None,
        "first_fix_after_3_anchors_s": first_fix,
        "longest_gap_s": c.longest_gap_s,
    }
    s = c.longest_stretch
    if s is not None:
        i0 = int(np.searchsorted(t, t[0] + s.start_s - 1e-9))
        i1 = i0 + s.frames - 1
        robot = run["robot"]
        dead = truth[i0]["pose"] @ _odom_at(robot, t[i0]).inverse() @ _odom_at(robot, t[i1])
        drift = float(np.linalg.norm(dead.translation - truth[i1]["pose"].translation))
        out |= {
            "anchor_free_s": s.duration_s,
            "anchor_free_p95_m": s.error_p95_m,
            "anchor_free_end_error_m": s.error_at_end_m,
            "odometry_drift_m": drift,
            "end_error_vs_odometry_drift": (
                s.error_at_end_m / drift if s.error_at_end_m is not None and drift else None
            ),
            f"error_{AFTER_S:g}s_after_return_m": s.error_after_m,
            "back_under_3cm_s": s.recovery_s if s.returned else None,
        }
    after_fix = posed[first[0] :].tolist() if first.size else []
    out["_series"] = {"in_view_errors": ev.tolist(), "nees6": nees6, "nees3": nees3, "posed_after_fix": after_fix}
    return out


def _pooled(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The held-out seeds together: errors and NEES pooled over their frames, the worst of the rest."""
    ev = np.concatenate([r["_series"]["in_view_errors"] for r in rows]) if rows else np.zeros(0)
    n6 = [x for r in rows for x in r["_series"]["nees6"]]
    n3 = [x for r in rows for x in r["_series"]["nees3"]]
    posed = [x for r in rows for x in r["_series"]["posed_after_fix"]]

    def worst(key: str) -> float | None:
        v = [r.get(key) for r in rows]
        return None if any(x is None for x in v) or not v else max(v)

    return {
        "frames": sum(r["frames"] for r in rows),
        "availability_after_first_fix": float(np.mean(posed)) if posed else None,
        "median_in_view_m": float(np.median(ev)) if ev.size else None,
        "p95_in_view_m": float(np.percentile(ev, 95)) if ev.size else None,
        "nees_per_dof": float(np.mean(n6)) if n6 else None,
        "nees_position_per_dof": float(np.mean(n3)) if n3 else None,
        **{
            k: worst(k)
            for k in (
                "first_fix_after_3_anchors_s",
                "longest_gap_s",
                "anchor_free_s",
                "anchor_free_p95_m",
                "anchor_free_end_error_m",
                "end_error_vs_odometry_drift",
                f"error_{AFTER_S:g}s_after_return_m",
                "back_under_3cm_s",
            )
        },
    }


def _with_peer(rows: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    peer = rows[PEER]
    for v, r in rows.items():
        if v == PEER:
            continue
        for key in ("median_in_view_m", "p95_in_view_m", "availability_after_first_fix"):
            a, b = r.get(key), peer.get(key)
            r[f"{key.removesuffix('_m')}_ratio_vs_multilateration"] = a / b if a is not None and b else None
    return rows


def run(step: int = STEP) -> dict[str, Any]:
    """Every scenario run and variant (see the module docstring); the held-out seeds also pooled."""
    out: dict[str, Any] = {"step": step, "camera_hz": 30.0 / step, "scenarios": {}}
    for name, seeds in (TUNING, HELD_OUT, DENSE):
        per_seed = {}
        for seed in seeds:
            r = run_scene(name, seed, step)
            per_seed[seed] = {v: figures(r, v) for v in r["records"]}
        variants = next(iter(per_seed.values())).keys()
        if len(seeds) > 1:
            rows = {v: _pooled([per_seed[s][v] for s in seeds]) for v in variants}
        else:
            rows = {v: dict(per_seed[seeds[0]][v]) for v in variants}
        block = {
            "seeds": list(seeds),
            "held_out": name == HELD_OUT[0],
            "rows": _with_peer({v: {k: x for k, x in r.items() if k != "_series"} for v, r in rows.items()}),
        }
        if len(seeds) > 1:
            block["per_seed"] = {
                str(s): {v: {k: x for k, x in per_seed[s][v].items() if k != "_series"} for v in variants}
                for s in seeds
            }
        out["scenarios"][name] = block
    return out


def _f(v: Any, scale: float = 1.0, fmt: str = ".1f", unit: str = "") -> str:
    return "" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{scale * v:{fmt}}{unit}"


def markdown(res: dict[str, Any]) -> list[str]:
    out = [
        "## Continuous localization (issue 19): the estimator on sparse anchors, rendered, in process",
        "",
        f"Cold start without a prior, every {res['step']}th frame ({res['camera_hz']:g} Hz camera). `sparse` is the",
        "tuning scenario; `sparse_heldout` (never tuned on) pooled over its seeds; `default` is the dense",
        "scenario (no odometry recorded: the sparse scenarios' odometry and gyro models are simulated for it).",
        "In view: an anchor visible in the rendered frame. Anchor-free: the longest stretch with none;",
        "drift ratio: the error at its end over the odometry's own drift over it (dead-reckoned from the true",
        f"pose). Back: from the anchors' return to an error under {100 * RECOVERED_M:g} cm. Peer: per-frame",
        "multilateration of frames with four or more identified anchors; ratios are ours over it.",
        "",
        "| scenario | pipeline | availability after first fix | median / p95 in view (mm) | NEES/dof pose / position "
        "| first fix after 3 anchors (s) | longest gap (s) | anchor-free (s): p95 / end error (mm), drift ratio "
        f"| error {AFTER_S:g} s after (mm) | back under 3 cm (s) | median / availability ratio vs peer |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, block in res["scenarios"].items():
        label = f"{name} ({'held out, ' if block['held_out'] else ''}seeds {', '.join(map(str, block['seeds']))})"
        for v, r in block["rows"].items():
            free = ""
            if r.get("anchor_free_s") is not None:
                free = (
                    f"{r['anchor_free_s']:.1f}: {_f(r['anchor_free_p95_m'], 1000, '.0f')} / "
                    f"{_f(r['anchor_free_end_error_m'], 1000, '.0f')}, {_f(r['end_error_vs_odometry_drift'], 1, '.2f')}"
                )
            ratio = ""
            if "median_in_view_ratio_vs_multilateration" in r:
                ratio = (
                    f"{_f(r['median_in_view_ratio_vs_multilateration'], 1, '.2f')} / "
                    f"{_f(r['availability_after_first_fix_ratio_vs_multilateration'], 1, '.2f')}"
                )
            out.append(
                f"| {label} | {v} | {_f(r['availability_after_first_fix'], 100, '.1f', ' %')} "
                f"| {_f(r['median_in_view_m'], 1000)} / {_f(r['p95_in_view_m'], 1000)} "
                f"| {_f(r['nees_per_dof'], 1, '.2f')} / {_f(r['nees_position_per_dof'], 1, '.2f')} "
                f"| {_f(r['first_fix_after_3_anchors_s'], 1, '.2f')} | {_f(r['longest_gap_s'], 1, '.2f')} | {free} "
                f"| {_f(r.get(f'error_{AFTER_S:g}s_after_return_m'), 1000)} "
                f"| {_f(r.get('back_under_3cm_s'), 1, '.2f')} "
                f"| {ratio} |"
            )
    out.append("")
    return out


def main() -> None:
    import json
    import sys

    step = int(sys.argv[1]) if len(sys.argv) > 1 else STEP
    res = run(step)
    print(json.dumps(res, indent=1))
    print("\n".join(markdown(res)))


if __name__ == "__main__":
    main()
