"""The whole pipeline in one process, without DDS: simulator frame -> detection -> ranging -> pose.

Runs the same core functions the nodes call, in the same order, with the latest pose feeding
the next frame's anchor prediction as /minebl/pose feeds the ranging node. Deterministic; used by
the benchmarks and for checking the live pipeline against.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from minebl_ros.core.anchors import AnchorMap
from minebl_ros.core.association import PosePredictor, TargetTracker
from minebl_ros.core.detection.classical import ClassicalParams, detect_nodes
from minebl_ros.core.localizer import (
    LocalizerError,
    PoseSolution,
    TargetSolution,
    label_nodes,
    node_ranges,
    solve_pose,
    solve_targets,
)
from minebl_ros.core.ranging import RangingParams, measure_nodes
from minebl_ros.core.sim.render import SimFrame, TunnelSimulator
from minebl_ros.core.transforms import Transform


@dataclass(frozen=True)
class OfflineConfig:
    """The nodes' parameters that matter to the computation, with the nodes' defaults."""

    ranging: RangingParams = field(default_factory=RangingParams)
    detector: ClassicalParams = field(default_factory=ClassicalParams)
    association_gate: float = 0.6
    max_speed: float = 1.0
    reinit_after_s: float = 2.0
    target_gate: float = 0.6
    method: str = "wls"
    pose_method: str = "rigid"
    min_anchors: int = 4


@dataclass(frozen=True, eq=False)
class FrameResult:
    """One frame's outcome, its ground truth and per-stage times (s)."""

    frame: SimFrame
    pose: PoseSolution | None
    reason: str
    targets: list[TargetSolution]
    timings: dict[str, float]


def depth_mm_to_m(depth_mm: np.ndarray) -> np.ndarray:
    """16UC1 millimetres to float metres, NaN where there is no reading (as the ranging node converts)."""
    d = depth_mm.astype(np.float32) * np.float32(0.001)
    d[depth_mm == 0] = np.nan
    return d


def run_offline(
    sim: TunnelSimulator,
    anchors: AnchorMap,
    initial_pose: Transform,
    config: OfflineConfig = OfflineConfig(),
    frames: Iterable[int] | None = None,
) -> list[FrameResult]:
    """Process frames (default: all) in order; returns one FrameResult per frame."""
    predictor = PosePredictor(initial_pose, config.reinit_after_s)
    tracker = TargetTracker(gate=config.target_gate, prefix="target_")
    camera_in_base = sim.camera_in_base
    intr = sim.intrinsics
    out = []
    for k in range(sim.num_frames) if frames is None else frames:
        t0 = time.perf_counter()
        f = sim.frame(k)
        t1 = time.perf_counter()
        dets = detect_nodes(f.color, config.detector)
        t2 = time.perf_counter()
        measured = measure_nodes([(d.u, d.v, d.radius) for d in dets], depth_mm_to_m(f.depth_mm), intr, config.ranging)
        measured = [m for m in measured if m is not None]
        base, age, dropped = predictor.predict(f.stamp)
        if dropped:
            tracker.reset()
        gate = config.association_gate + config.max_speed * age
        nodes = label_nodes(measured, base @ camera_in_base, anchors, gate, tracker, f.stamp)
        ranges = node_ranges(nodes, set(anchors.ids))
        t3 = time.perf_counter()
        pose, reason, targets = None, "", []
        try:
            pose = solve_pose(
                nodes,
                ranges,
                anchors,
                camera_in_base,
                method=config.method,
                pose_method=config.pose_method,
                min_anchors=config.min_anchors,
            )
            targets = solve_targets(ranges, anchors, method=config.method, min_anchors=config.min_anchors)
            predictor.update(pose.base_in_map, f.stamp)
        except (LocalizerError, ValueError) as exc:
            reason = str(exc)
        t4 = time.perf_counter()
        timings = {"render": t1 - t0, "detect": t2 - t1, "range": t3 - t2, "solve": t4 - t3}
        out.append(FrameResult(f, pose, reason, targets, timings))
    return out
