"""Scoring of a replayed bag against its ground truth (ROS-free): pairing, statistics, summary.json, plots.

Inputs are plain samples (stamps in ns, positions in the map frame), built from the recorded
outputs (live) or the in-process pipeline (offline) and from the bag's ground truth. The set-up of
a replay (the last section: ``replay_inputs``, ``offline_setup``, ``bag_pipeline``, ``eval_live``) is
here too, so ``minebl eval``, ``minebl demo --bag`` and ``minebl survey`` only parse their arguments.
Plots use matplotlib's Agg backend, so no display is needed; ROS is imported only by the live run.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from scipy.optimize import linear_sum_assignment

from minebl_ros.core.errors import MineblError
from minebl_ros.core.metrics import continuity, pair_by_stamp, wrap_angle

PAPER_REFERENCES = {
    "corridor": {"median": 0.127, "p90": 0.256},
    "underground": {"median": 0.148, "p90": 0.276},
}
"""MineBL (Qu et al., Sensors 2022), Figures 13 and 14: robot position error (m)."""

PAIR_TOLERANCE_NS = 1_000_000
"""Estimates and truths pair when their header stamps agree within 1 ms (the pipeline keeps stamps)."""

TRUTH_MAX_GAP_NS = 200_000_000
"""An estimate between two truth samples at most this far apart is scored against their interpolation."""

TARGET_GATE_M = 1.0
"""An estimated target further than this from every true target at its stamp is a false target."""


@dataclass(frozen=True)
class PoseSample:
    stamp_ns: int
    position: np.ndarray
    yaw: float
    cov: np.ndarray | None = None  # 6x6 (x y z roll pitch yaw) or None


@dataclass(frozen=True)
class TargetSample:
    stamp_ns: int
    target_id: str
    position: np.ndarray


@dataclass
class EvalInput:
    """Everything one evaluation scores; truths empty when the bag has no ground truth."""

    frames: Sequence[int]  # stamps of the camera frames replayed
    poses: Sequence[PoseSample]
    truths: Sequence[PoseSample] = ()
    targets: Sequence[TargetSample] = ()
    target_truths: Sequence[TargetSample] = ()
    visible_anchors: dict[int, int] = field(default_factory=dict)  # frame stamp -> anchors in view (truth)
    latencies: Sequence[float] = ()  # s, camera frame published -> pose received (live only)
    range_frames: int = 0
    duration_s: float = 0.0  # bag duration
    truth_source: str = "/minebl/ground_truth/pose"
    truth_max_gap_ns: int = TRUTH_MAX_GAP_NS


def stats(values: Sequence[float] | np.ndarray) -> dict[str, float | int | None]:
    """count, median, p90, p95, max, mean of values (None when there are none)."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {"count": 0, "median": None, "p90": None, "p95": None, "max": None, "mean": None}
    return {
        "count": int(v.size),
        "median": float(np.median(v)),
        "p90": float(np.percentile(v, 90)),
        "p95": float(np.percentile(v, 95)),
        "max": float(np.max(v)),
        "mean": float(np.mean(v)),
    }


def pair_poses(
    poses: Sequence[PoseSample], truths: Sequence[PoseSample], tolerance_ns: int = PAIR_TOLERANCE_NS
) -> list[tuple[int, int]]:
    """Index pairs (pose, truth) by header stamp; each truth used once (the first pose at a stamp)."""
    pairs, used = [], set()
    for i, j in pair_by_stamp([p.stamp_ns for p in poses], [t.stamp_ns for t in truths], tolerance_ns):
        if j not in used:
            used.add(j)
            pairs.append((i, j))
    return pairs


def truth_at(
    truths: Sequence[PoseSample],
    stamps: Sequence[int],
    max_gap_ns: int = TRUTH_MAX_GAP_NS,
    tolerance_ns: int = PAIR_TOLERANCE_NS,
) -> list[PoseSample]:
    """Truth at each stamp: the sample within tolerance_ns, else the linear interpolation (position,
    shortest-way yaw) of the two samples around it when they are at most max_gap_ns apart; stamps
    with neither get no truth. A sample within tolerance comes back unchanged (once)."""
    ordered = sorted(truths, key=lambda t: t.stamp_ns)
    ts = np.array([t.stamp_ns for t in ordered], dtype=np.int64)
    out, used = [], set()
    for s in sorted(set(int(x) for x in stamps)):
        if ts.size == 0:
            break
        k = int(np.searchsorted(ts, s))
        near = min((c for c in (k - 1, k) if 0 <= c < ts.size), key=lambda c: abs(int(ts[c]) - s))
        if abs(int(ts[near]) - s) <= tolerance_ns:
            if near not in used:  # the sample itself, so pair_poses still uses each truth once
                used.add(near)
                out.append(ordered[near])
            continue
        if 0 < k < ts.size and ts[k] - ts[k - 1] <= max_gap_ns:
            a, b = ordered[k - 1], ordered[k]
            w = (s - int(ts[k - 1])) / float(ts[k] - ts[k - 1])
            yaw = a.yaw + w * float(wrap_angle([b.yaw - a.yaw])[0])
            out.append(PoseSample(s, (1 - w) * a.position + w * b.position, float(wrap_angle([yaw])[0])))
    return out


def pose_errors(
    poses: Sequence[PoseSample], truths: Sequence[PoseSample], max_gap_ns: int = TRUTH_MAX_GAP_NS
) -> dict[str, np.ndarray]:
    """Per paired pose: stamp, position error (m), absolute yaw error (rad), position NEES (NaN without cov).

    Poses pair with the truth at their header stamp (:func:`truth_at`: interpolated between truth
    samples for truth recorded at another rate)."""
    truths = truth_at(truths, [p.stamp_ns for p in poses], max_gap_ns)
    pairs = pair_poses(poses, truths)
    stamps = np.array([poses[i].stamp_ns for i, _ in pairs], dtype=np.int64)
    diffs = np.array([poses[i].position - truths[j].position for i, j in pairs]).reshape(-1, 3)
    yaw = np.abs(wrap_angle([poses[i].yaw - truths[j].yaw for i, j in pairs])).reshape(-1)
    nees = []
    for d, (i, _) in zip(diffs, pairs, strict=True):
        cov = poses[i].cov
        try:
            nees.append(float(d @ np.linalg.solve(cov[:3, :3], d)) if cov is not None else np.nan)
        except np.linalg.LinAlgError:
            nees.append(np.nan)
    return {"stamps": stamps, "errors": np.linalg.norm(diffs, axis=1), "yaw": yaw, "nees": np.array(nees)}


def target_errors(
    targets: Sequence[TargetSample], truths: Sequence[TargetSample], gate: float = TARGET_GATE_M
) -> tuple[np.ndarray, int]:
    """Errors (m) of estimated targets matched to true ones at the same stamp (minimum-cost, gated).

    Estimated ids (from tracking) and true ids differ, so targets are matched by position per
    stamp. Returns the matched errors and the number of estimates that matched no true target.
    """
    by_stamp: dict[int, list[np.ndarray]] = {}
    for t in truths:
        by_stamp.setdefault(t.stamp_ns, []).append(np.asarray(t.position, dtype=float))
    truth_stamps = sorted(by_stamp)
    est_by_stamp: dict[int, list[np.ndarray]] = {}
    for t in targets:
        est_by_stamp.setdefault(t.stamp_ns, []).append(np.asarray(t.position, dtype=float))
    errors, unmatched = [], 0
    est_stamps = sorted(est_by_stamp)
    pairs = pair_by_stamp(est_stamps, truth_stamps, PAIR_TOLERANCE_NS)
    paired = dict(pairs)
    for i, s in enumerate(est_stamps):
        est = np.array(est_by_stamp[s])
        if i not in paired:
            unmatched += len(est)
            continue
        tru = np.array(by_stamp[truth_stamps[paired[i]]])
        cost = np.linalg.norm(est[:, None, :] - tru[None, :, :], axis=2)
        rows, cols = linear_sum_assignment(cost)
        ok = cost[rows, cols] <= gate
        errors.extend(cost[rows, cols][ok].tolist())
        unmatched += len(est) - int(ok.sum())
    return np.array(errors), unmatched


def evaluate(data: EvalInput, name: str = "", mode: str = "") -> dict[str, Any]:
    """The summary (what summary.json holds) of one evaluation."""
    frames = len(data.frames)
    poses = len(data.poses)
    summary: dict[str, Any] = {
        "bag": name,
        "mode": mode,
        "frames": frames,
        "poses": poses,
        "range_frames": int(data.range_frames),
        "target_estimates": len(data.targets),
        "duration_s": float(data.duration_s),
        "pose_rate_hz": poses / data.duration_s if data.duration_s > 0 else None,
        "availability": None,
        "availability_4_anchors": None,
        "ground_truth": bool(data.truths),
        "position_error_m": stats([]),
        "yaw_error_deg": stats([]),
        "nees_per_axis_mean": None,
        "target_error_m": stats([]),
        "false_targets": None,
        "latency_s": stats(data.latencies),
        "position_sigma_m": stats([np.sqrt(np.trace(p.cov[:3, :3])) for p in data.poses if p.cov is not None]),
        "paper_references_m": PAPER_REFERENCES,
        "note": "",
    }
    pose_stamps = np.array(sorted({p.stamp_ns for p in data.poses}), dtype=np.int64)
    if frames:
        with_pose = [s for s in data.frames if _has(pose_stamps, s)]
        summary["availability"] = len(with_pose) / frames
        seen4 = [s for s in data.frames if data.visible_anchors.get(s, 0) >= 4]
        if seen4:
            summary["availability_4_anchors"] = sum(_has(pose_stamps, s) for s in seen4) / len(seen4)
        summary["frames_4_anchors"] = len(seen4)
    if not data.truths:
        summary["note"] = f"the bag has no ground truth ({data.truth_source}): no error can be computed"
        summary["continuity"] = _continuity(data, pose_stamps, None)
        return summary
    summary["truth_source"] = data.truth_source
    pe = pose_errors(data.poses, data.truths, data.truth_max_gap_ns)
    summary["position_error_m"] = stats(pe["errors"])
    summary["yaw_error_deg"] = stats(np.degrees(pe["yaw"]))
    finite = pe["nees"][np.isfinite(pe["nees"])]
    summary["nees_per_axis_mean"] = float(np.mean(finite) / 3) if finite.size else None
    summary["series"] = {
        "t_s": ((pe["stamps"] - min(data.frames)) * 1e-9).tolist() if frames else [],
        "position_error_m": pe["errors"].tolist(),
    }
    summary["continuity"] = _continuity(data, pose_stamps, pe)
    if data.target_truths:
        te, false_targets = target_errors(data.targets, data.target_truths)
        summary["target_error_m"] = stats(te)
        summary["false_targets"] = false_targets
    return summary


def _continuity(data: EvalInput, pose_stamps: np.ndarray, pe: dict[str, np.ndarray] | None) -> dict[str, Any]:
    """Availability over all frames, first fix, longest gap and the anchor-free stretches (core.metrics.continuity).

    A frame is anchor-free when the bag's ground-truth detections put no anchor in the camera's view
    (``visible_anchors``; what the simulator records): the stretches the estimator must carry the robot
    through whatever the pipeline detects. Bags without them get no stretches (``anchor_free_from`` None).
    """
    frames = np.array(sorted(data.frames), dtype=np.int64)
    errors = np.full(frames.size, np.nan)
    if pe is not None:
        for i, j in pair_by_stamp(frames, pe["stamps"], PAIR_TOLERANCE_NS):
            errors[i] = pe["errors"][j]
    posed = np.array([_has(pose_stamps, int(s)) for s in frames], dtype=bool)
    known = bool(data.visible_anchors)
    free = np.array([known and data.visible_anchors.get(int(s), 0) == 0 for s in frames], dtype=bool)
    t = (frames - frames[0]) * 1e-9 if frames.size else np.zeros(0)
    out = continuity(t, posed, free, errors).as_dict()
    out["anchor_free_from"] = "ground-truth anchors in view" if known else None
    return out


def _has(sorted_stamps: np.ndarray, s: int, tolerance_ns: int = PAIR_TOLERANCE_NS) -> bool:
    k = int(np.searchsorted(sorted_stamps, s))
    return any(0 <= c < sorted_stamps.size and abs(int(sorted_stamps[c]) - s) <= tolerance_ns for c in (k - 1, k))


def check_bounds(summary: dict[str, Any], max_median: float | None, max_p95: float | None) -> list[str]:
    """One message per bound the summary exceeds (an error statistic that is missing exceeds it)."""
    out = []
    pe = summary["position_error_m"]
    for key, bound in (("median", max_median), ("p95", max_p95)):
        if bound is None:
            continue
        value = pe.get(key)
        if value is None:
            out.append(f"{key} position error unavailable (no paired poses), bound {bound:.3f} m")
        elif value > bound:
            out.append(f"{key} position error {value:.3f} m exceeds {bound:.3f} m")
    return out


def write_summary(summary: dict[str, Any], path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(summary, indent=2, sort_keys=True) + "\n")
    return path


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_cdf(errors: Sequence[float], path: Path, title: str = "") -> Path:
    """Empirical CDF of position errors (cm) with the paper's median and p90 reference points."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 4), dpi=100)
    e = np.sort(np.asarray(errors, dtype=float)) * 100
    if e.size:
        ax.step(
            np.concatenate([[0], e]),
            np.concatenate([[0], np.arange(1, e.size + 1) / e.size]),
            where="post",
            label=f"this run (n={e.size})",
        )
    else:
        ax.text(0.5, 0.5, "no paired poses", transform=ax.transAxes, ha="center")
    for (name, ref), marker in zip(PAPER_REFERENCES.items(), ("o", "s"), strict=True):
        ax.plot(
            [ref["median"] * 100, ref["p90"] * 100],
            [0.5, 0.9],
            marker=marker,
            linestyle="none",
            label=f"paper {name} (median {ref['median'] * 100:.1f}, p90 {ref['p90'] * 100:.1f} cm)",
        )
    ax.set_xlabel("robot position error (cm)")
    ax.set_ylabel("CDF")
    ax.set_ylim(0, 1.02)
    ax.set_xlim(left=0)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    ax.set_title(title or "position error CDF")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return Path(path)


def plot_over_time(t_s: Sequence[float], errors: Sequence[float], path: Path, title: str = "") -> Path:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 3), dpi=100)
    if len(errors):
        ax.plot(np.asarray(t_s), np.asarray(errors) * 100, marker=".", linewidth=1)
    else:
        ax.text(0.5, 0.5, "no paired poses", transform=ax.transAxes, ha="center")
    ax.set_xlabel("time since first frame (s)")
    ax.set_ylabel("position error (cm)")
    ax.set_ylim(bottom=0)
    ax.grid(True, alpha=0.3)
    ax.set_title(title or "position error over time")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return Path(path)


def write_report(summary: dict[str, Any], out: Path) -> dict[str, Path]:
    """summary.json, error_cdf.png and error_over_time.png in out."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    series = summary.get("series", {"t_s": [], "position_error_m": []})
    title = f"{summary.get('bag', '')} ({summary.get('mode', '')})"
    return {
        "summary": write_summary(summary, out / "summary.json"),
        "cdf": plot_cdf(series["position_error_m"], out / "error_cdf.png", title),
        "over_time": plot_over_time(series["t_s"], series["position_error_m"], out / "error_over_time.png", title),
    }


def format_summary(summary: dict[str, Any]) -> str:
    """A few lines for the terminal."""
    lines = [f"frames {summary['frames']}, poses {summary['poses']}"]
    if summary["availability"] is not None:
        lines[0] += f", availability {summary['availability']:.0%}"
    if summary.get("availability_4_anchors") is not None:
        lines[0] += f" ({summary['availability_4_anchors']:.0%} of frames seeing >= 4 anchors)"
    pe = summary["position_error_m"]
    if pe["count"]:
        y = summary["yaw_error_deg"]
        lines.append(
            f"position error: median {pe['median']:.3f} m, p90 {pe['p90']:.3f} m, p95 {pe['p95']:.3f} m, "
            f"max {pe['max']:.3f} m; yaw median {y['median']:.2f} deg"
        )
    c = summary.get("continuity")
    if c and c["first_fix_s"] is not None:
        lines.append(
            f"continuity: first fix after {c['first_fix_s']:.2f} s, {c['availability_after_first_fix']:.1%} of "
            f"frames posed after it, longest gap between poses {c['longest_gap_s']:.2f} s"
        )
    if c and c["anchor_free_stretches"]:
        mm = lambda v: "n/a" if v is None else f"{1000 * v:.0f} mm"  # noqa: E731
        rec = "never" if c["recovery_s"] is None else f"{c['recovery_s']:.2f} s"
        lines.append(
            f"anchor-free: {c['anchor_free_stretches']} stretch(es), longest {c['longest_anchor_free_s']:.1f} s; "
            f"error p95 in them {mm(c['anchor_free_error_p95_m'])}, 1 s after anchors return "
            f"{mm(c['error_1s_after_anchors_m'])}, back under 3 cm in {rec}"
        )
    if summary["target_error_m"]["count"]:
        te = summary["target_error_m"]
        lines.append(
            f"targets: {te['count']} matched, median {te['median']:.3f} m, p95 {te['p95']:.3f} m, "
            f"{summary['false_targets']} unmatched"
        )
    if summary["latency_s"]["count"]:
        lines.append(f"latency camera-to-pose: median {1000 * summary['latency_s']['median']:.0f} ms")
    if summary["note"]:
        lines.append(f"note: {summary['note']}")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------
# From bags (rosbags only, no rclpy)

POSE_TOPIC = "/minebl/pose"
TARGETS_TOPIC = "/minebl/targets"
RANGES_TOPIC = "/minebl/ranges"
DETECTIONS_TOPIC = "/minebl/detections"
OUTPUT_TOPICS = (POSE_TOPIC, TARGETS_TOPIC, RANGES_TOPIC, DETECTIONS_TOPIC)
"""What the pipeline publishes and ``minebl eval`` records."""


def _pose_sample(stamp: int, transform: Any, cov: np.ndarray | None = None) -> PoseSample:
    return PoseSample(stamp, np.asarray(transform.translation, dtype=float), float(transform.yaw()), cov)


def bag_ground_truth(bag: Path, remap: dict[str, str] | None = None, truth: Any = None) -> EvalInput:
    """Frame stamps (colour images) and ground truth of a bag, as an EvalInput without estimates.

    ``remap`` maps bag topics onto the pipeline's (the colour topic is read under its bag name);
    ``truth`` is ``(source label, [replay.TruthSample])`` from --truth-topic / --truth-file, else
    the bag's /minebl/ground_truth/pose is the truth (and targets, detections where recorded).
    """
    from minebl_ros.bag import topics as T
    from minebl_ros.bag.convert import detections_from_msg, pose_to_transform, stamp_ns, targets_from_msg
    from minebl_ros.bag.reader import BagError, bag_info, read_bag
    from minebl_ros.core.transforms import Transform
    from minebl_ros.replay import bag_topic_for

    remap = remap or {}
    info = bag_info(bag)
    color = bag_topic_for(remap, T.COLOR_IMAGE)
    depth = bag_topic_for(remap, T.DEPTH_IMAGE)
    if color not in info.topics or depth not in info.topics:
        raise BagError(f"bag '{bag}' has no {color} and {depth}: nothing to replay")
    data = EvalInput(frames=[], poses=[], truths=[], duration_s=info.duration_s)
    frames, truths, target_truths = [], [], []
    gt = [T.GT_TARGETS, T.GT_DETECTIONS] + ([T.GT_POSE] if truth is None else [])
    for m in read_bag(bag, [t for t in gt if t in info.topics]):
        s = stamp_ns(m.msg.header)
        if m.topic == T.GT_POSE:
            truths.append(_pose_sample(s, pose_to_transform(m.msg)))
        elif m.topic == T.GT_TARGETS:
            target_truths += [TargetSample(s, t.id, t.position) for t in targets_from_msg(m.msg)]
        else:
            data.visible_anchors[s] = sum(1 for n in detections_from_msg(m.msg) if n.kind == "anchor")
    if truth is not None:
        data.truth_source, samples = truth
        truths = [_pose_sample(t.stamp_ns, Transform.from_xyzquat(t.xyzquat)) for t in samples]
    # Colour stamps only: the headers are what pair, so skip deserialising the images.
    for m in read_bag(bag, [color], raw=True):
        frames.append(cdr_header_stamp(m.msg))
    data.frames, data.truths, data.target_truths = frames, truths, target_truths
    return data


def cdr_header_stamp(raw: bytes) -> int:
    """Header stamp (ns) of a little- or big-endian CDR message that starts with std_msgs/Header."""
    little = raw[1] == 1
    sec = int.from_bytes(raw[4:8], "little" if little else "big", signed=True)
    nsec = int.from_bytes(raw[8:12], "little" if little else "big")
    return sec * 1_000_000_000 + nsec


def recorded_outputs(bag: Path) -> tuple[list[PoseSample], list[TargetSample], int]:
    """Poses, targets and the number of range frames in a bag recorded from the pipeline."""
    from minebl_ros.bag.convert import pose_to_transform, stamp_ns
    from minebl_ros.bag.reader import bag_info, read_bag

    have = bag_info(bag).topics
    poses, targets, ranges = [], [], 0
    for m in read_bag(bag, [t for t in (POSE_TOPIC, TARGETS_TOPIC, RANGES_TOPIC) if t in have]):
        s = stamp_ns(m.msg.header)
        if m.topic == POSE_TOPIC:
            cov = np.reshape(np.asarray(m.msg.pose.covariance, dtype=float), (6, 6))
            poses.append(_pose_sample(s, pose_to_transform(m.msg), cov))
        elif m.topic == TARGETS_TOPIC:
            for t in m.msg.targets:
                targets.append(TargetSample(s, str(t.id), np.array([t.position.x, t.position.y, t.position.z])))
        else:
            ranges += 1
    return poses, targets, ranges


@dataclass(frozen=True)
class OfflineSetup:
    """What the nodes are parameterised with, for the in-process run."""

    anchors: Any  # core AnchorMap
    initial_pose: Any  # Transform, base_link in map
    camera_in_base: Any  # Transform
    min_score: float = 0.2
    max_detections: int = 64


def run_offline_bag(
    bag: Path, setup: OfflineSetup, config: Any = None, remap: dict[str, str] | None = None
) -> tuple[list[PoseSample], list[TargetSample], int]:
    """The nodes' core pipeline in this process on a bag's frames (detector -> ranging -> solver).

    Detection and ranging as the detector and ranging nodes call them, then
    :class:`minebl_ros.offline.OfflinePipeline` (identification, tracking, pose and targets,
    each pose fed back as /minebl/pose feeds the ranging node). Deterministic.
    """
    from minebl_ros import offline
    from minebl_ros.bag.reader import iter_frames
    from minebl_ros.core.detection.classical import detect_nodes

    cfg = config if config is not None else offline.OfflineConfig()
    pipe = None
    poses, targets, ranges_count = [], [], 0
    for f in iter_frames(bag, remap=remap):
        dets = [d for d in detect_nodes(f.color, cfg.detector) if d.score >= setup.min_score]
        dets = sorted(dets, key=lambda d: -d.score)[: setup.max_detections]
        uvr = np.array([(d.u, d.v, d.radius) for d in dets], dtype=float).reshape(-1, 3)
        if pipe is None:
            pipe = offline.OfflinePipeline(setup.anchors, setup.camera_in_base, setup.initial_pose, cfg, f.intrinsics)
        measured = pipe.measure(uvr, offline.depth_mm_to_m(f.depth_mm), f.intrinsics, f.stamp_ns * 1e-9)
        pose, sols = _from_step(pipe.process(f.stamp_ns * 1e-9, measured))
        ranges_count += 1
        if pose is None:
            continue
        poses.append(_pose_sample(f.stamp_ns, pose.base_in_map, np.asarray(pose.covariance, dtype=float)))
        targets += [TargetSample(f.stamp_ns, str(s.id), np.asarray(s.position, dtype=float)) for s in sols]
    return poses, targets, ranges_count


def _from_step(result: Any) -> tuple[Any, list]:
    return result.pose, list(result.targets) if result.pose is not None else []


# ---------------------------------------------------------------------------------------------
# Set-up of a replay: what `minebl eval`, `minebl demo --bag` and `minebl survey` run a bag with


class EvalSetupError(MineblError, ValueError):
    """A bag, parameter set or ground truth a replay cannot use, or a live replay whose nodes failed."""


@dataclass(frozen=True)
class ReplayInputs:
    """What a replay of one bag uses: its summary, the topic remaps and the anchor map (with its origin)."""

    bag: Path
    info: Any  # bag.reader.BagSummary
    remap: dict[str, str]
    source: Any  # replay.AnchorSource


def replay_inputs(
    bag: Path,
    params: Sequence[Path] | None = None,
    anchors: Path | None = None,
    camera_ns: str | None = None,
    remaps: Sequence[str] | None = None,
) -> ReplayInputs:
    """The bag (which must exist), its remaps and the anchor map: ``anchors``, else the ``params``
    files', else the bag's /minebl/anchors. The bag must hold colour and aligned depth once remapped."""
    from minebl_ros import replay
    from minebl_ros.bag.reader import bag_info, read_anchor_map

    bag = replay.require_bag(Path(bag))
    info = bag_info(bag)
    remap = replay.topic_map(info.topics, camera_ns, remaps)
    replay.require_camera(bag, info.topics, remap)
    source = replay.choose_anchors(anchors, list(params) if params else None, lambda: read_anchor_map(bag))
    return ReplayInputs(bag, info, remap, source)


def replay_params(
    inputs: ReplayInputs, params: Sequence[Path] | None = None, scenario: str | None = None
) -> tuple[list[Path], dict[str, dict[str, Any]]]:
    """Parameter files and overrides for the nodes on this bag: ``params`` (else the bundled
    minebl.yaml), and the scenario's dock pose as the ranging node's initial_pose when the bag (or
    ``scenario``) names a scenario; without either, the files must set initial_pose."""
    from minebl_ros.launch.pipeline import default_param_files, scenario_dock
    from minebl_ros.resources import node_params

    scenario = scenario or inputs.info.custom_data.get("minebl.scenario")
    overrides: dict[str, dict[str, Any]] = (
        {"ranging_node": {"initial_pose": scenario_dock(scenario)}} if scenario else {}
    )
    files = [Path(p) for p in params] if params else [default_param_files()[1]]
    if not overrides and node_params(files, "ranging_node").get("initial_pose") is None:
        raise EvalSetupError(
            f"bag '{inputs.bag}' names no scenario and the parameter files set no ranging_node initial_pose;"
            " pass --scenario for its dock pose or --params with initial_pose"
        )
    return files, overrides


def offline_setup(
    inputs: ReplayInputs, params: Sequence[Path] | None = None, scenario: str | None = None
) -> OfflineSetup:
    """The in-process run's parameters, as the nodes would get them (``replay_params``): initial
    pose, camera_in_base (else the bag's recorded one, else the default) and the detector's min_score."""
    from minebl_ros.core.transforms import Transform
    from minebl_ros.resources import node_params

    files, overrides = replay_params(inputs, params, scenario)
    ranging = node_params(files, "ranging_node")
    initial = overrides.get("ranging_node", {}).get("initial_pose", ranging.get("initial_pose"))
    cib = ranging.get("camera_in_base")
    if cib is None and "minebl.camera_in_base" in inputs.info.custom_data:
        cib = [float(x) for x in inputs.info.custom_data["minebl.camera_in_base"].split()]
    if cib is None:
        from minebl_ros.ros.params import DEFAULT_CAMERA_IN_BASE

        cib = DEFAULT_CAMERA_IN_BASE
    min_score = node_params(files, "detector_node").get("min_score")
    try:
        return OfflineSetup(
            anchors=inputs.source.anchors,
            initial_pose=Transform.from_xyzquat([float(x) for x in initial]),
            camera_in_base=Transform.from_xyzquat([float(x) for x in cib]),
            min_score=0.2 if min_score is None else float(min_score),
        )
    except (TypeError, ValueError) as exc:
        raise EvalSetupError(f"initial_pose {initial}, camera_in_base {cib} or min_score {min_score}: {exc}") from exc


def ground_truth_source(
    bag: Path, truth_topic: str | None = None, truth_frame: str | None = None, truth_file: Path | None = None
) -> tuple[str, list] | None:
    """(label, samples) from a truth topic (``/tf`` when only ``truth_frame`` is given) or a truth CSV;
    None for the bag's /minebl/ground_truth/pose."""
    from minebl_ros import replay

    if truth_topic and truth_file:
        raise EvalSetupError("give --truth-topic or --truth-file, not both")
    if truth_file:
        return f"file {truth_file}", replay.truth_from_csv(Path(truth_file))
    topic = truth_topic or ("/tf" if truth_frame else None)
    if topic:
        label = f"{topic}{f' ({truth_frame} in map)' if truth_frame else ''}"
        return label, replay.truth_from_topic(bag, topic, truth_frame)
    return None


def live_outputs(data: EvalInput, player: Any, recorder: Any, recorded: Path) -> None:
    """Fill ``data`` from a live replay's recording: poses, targets, range frames, and each pose's
    latency from its colour frame's publication (the recorded bag must open)."""
    from minebl_ros.bag.reader import bag_info

    data.poses, data.targets, data.range_frames = recorded_outputs(recorded)
    data.latencies = [
        t_recv - player.frame_times[s]
        for t_recv, s in recorder.receive_times.get(POSE_TOPIC, [])
        if s in player.frame_times
    ]
    bag_info(recorded)


class BagRun(NamedTuple):
    """The pipeline without camera_node, parameterised for a bag, its timeout and its player."""

    pipeline: Any  # launch.pipeline.Pipeline
    timeout: float
    player_factory: Callable[[Any], Any]  # rclpy Context -> ros.player.BagPlayer


def bag_pipeline(
    inputs: ReplayInputs,
    log_dir: Path,
    rate: float = 1.0,
    params: Sequence[Path] | None = None,
    scenario: str | None = None,
    note: Callable[[str], None] = print,
) -> BagRun:
    """The detector, ranging and pose-solver processes on the bag's clock, fed by a player of the bag.

    The chosen anchor map is written to ``log_dir/anchors.yaml`` and passed last, so it is the one in
    force whatever the other files say. The nodes run on the bag's clock and the player waits for each
    frame's ranges before the next (BagPlayer wait_for): lateness is judged in bag time, so any rate
    and any load give the same poses. ``note`` gets the player's note on topics it cannot play.
    """
    from minebl_ros import replay
    from minebl_ros.launch.pipeline import NODES, Pipeline

    files, overrides = replay_params(inputs, params, scenario)
    log_dir = Path(log_dir)
    log_dir.mkdir(parents=True, exist_ok=True)
    anchors_file = log_dir / "anchors.yaml"
    anchors_file.write_text(replay.anchor_map_yaml(inputs.source.anchors))
    files = [*files, anchors_file]
    for node in NODES[1:]:
        overrides.setdefault(node, {})["use_sim_time"] = True
    pipe = Pipeline(param_files=files, overrides=overrides, nodes=NODES[1:], log_dir=log_dir)
    noted: list[str] = []

    def player(ctx: Any) -> Any:
        from minebl_ros.ros.player import BagPlayer

        p = BagPlayer(inputs.bag, rate=rate, clock=True, remap=inputs.remap, wait_for="/minebl/ranges", context=ctx)
        if p.skipped and not noted:
            noted.append(p.skipped_note())
            note(noted[0])
        return p

    return BagRun(pipe, inputs.info.duration_ns * 1e-9 / rate + 60.0, player)


def eval_live(data: EvalInput, run: BagRun, work: Path, domain_id: int | None = None) -> float:
    """Replay the bag through ``run``'s node processes, record their outputs to ``work/recorded`` and
    fill ``data`` from the recording (``live_outputs``); returns the wall time (s) of the replay."""
    import time

    from minebl_ros.launch.live import replay_and_record
    from minebl_ros.launch.pipeline import ros_env

    if domain_id is not None:
        run.pipeline.env = ros_env(domain_id)
    recorded = Path(work) / "recorded"
    t0 = time.monotonic()
    player, recorder, codes = replay_and_record(
        run.pipeline, run.player_factory, recorded, OUTPUT_TOPICS, run.timeout, domain_id=domain_id
    )
    wall = time.monotonic() - t0
    bad = {n: c for n, c in codes.items() if c != 0}
    if bad:
        raise EvalSetupError(f"node exit codes {bad} (logs in {run.pipeline.log_dir})")
    live_outputs(data, player, recorder, recorded)
    return wall
