"""A 10,000-anchor map: the pose solver's parameter call, and the ranging node's per-frame cost against 40 anchors.

The map is a 5 km drift with anchors every 0.5 m (walls and roof, hand-placed jitter). The parameter
call is timed on a pose_solver_node in this process (set_parameters with the map, through validation
to the map in force); RSS growth is the process's resident set after minus before. The per-frame
cost is the identifier's tracked path (a prediction from the last pose) on frames seeing the same
anchors, with the 10,000-anchor map and with a 40-anchor stretch of it around the camera.
"""

from __future__ import annotations

import os
import time

import numpy as np

from minebl_ros.core.anchors import AnchorMap
from minebl_ros.core.association import identify_tracked
from minebl_ros.core.camera_model import CameraIntrinsics
from minebl_ros.core.global_search import MapIndex
from minebl_ros.core.identification import IdentifierConfig
from minebl_ros.core.transforms import OPTICAL_IN_BODY, Transform, yaw_to_rotation
from minebl_ros.core.types import NodeMeasurement, PosePrior
from minebl_ros.sim.layouts import N, long_mine


def _rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return float(line.split()[1]) / 1024.0
    return float("nan")


def parameter_call(amap: AnchorMap) -> dict[str, float]:
    """Seconds from set_parameters to the call's return (map validated and in force), and RSS growth (MB)."""
    import rclpy
    from rclpy.context import Context
    from rclpy.parameter import Parameter

    from minebl_ros.nodes.pose_solver_node import PoseSolverNode

    ctx = Context()
    rclpy.init(args=[], context=ctx, domain_id=int(os.environ.get("ROS_DOMAIN_ID", "44")))
    node = PoseSolverNode(
        context=ctx,
        parameter_overrides=[
            Parameter("anchor_ids", value=["a", "b", "c", "d"]),
            Parameter("anchor_positions", value=[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]),
        ],
    )
    try:
        ids, flat = list(amap.ids), amap.positions.ravel().tolist()
        params = [Parameter("anchor_ids", value=ids), Parameter("anchor_positions", value=flat)]
        rss0 = _rss_mb()
        t0 = time.perf_counter()
        res = node.set_parameters_atomically(params)
        dt = time.perf_counter() - t0
        rss1 = _rss_mb()
        if not res.successful:
            raise RuntimeError(f"the map was refused: {res.reason}")
        t1 = time.perf_counter()
        while not node._map_publisher.idle():  # the map and its markers, built off the executor
            time.sleep(0.01)  # polling a worker thread's flag, for its duration only
        published = time.perf_counter() - t1 + dt
        rss2 = _rss_mb()
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    return {
        "parameter_call_s": dt,
        "rss_growth_mb": rss1 - rss0,
        "map_and_markers_published_s": published,
        "rss_growth_after_publishing_mb": rss2 - rss0,
    }


def _frames(amap: AnchorMap, intr: CameraIntrinsics, n: int, rng) -> list[tuple[Transform, list]]:
    out = []
    for k in range(n):
        x = 2500.0 + 0.1 * k
        cam = Transform(yaw_to_rotation(0.05) @ OPTICAL_IN_BODY, np.array([x, 0.3, 1.4]))
        pc = cam.inverse().apply(amap.positions)
        meas = []
        for p in pc:
            if 0.5 < p[2] < 9.0:
                u, v = intr.fx * p[0] / p[2] + intr.cx, intr.fy * p[1] / p[2] + intr.cy
                if 5 < u < intr.width - 5 and 5 < v < intr.height - 5:
                    C = np.eye(3) * (0.003 + 0.001 * p[2] ** 2) ** 2
                    meas.append(NodeMeasurement(u, v, rng.multivariate_normal(p, C), C, 20))
        out.append((cam, meas))
    return out


def per_frame(amap: AnchorMap, frames: int = 20) -> dict[str, float]:
    """Median ms per tracked identification with the whole map and with a 40-anchor stretch around the camera."""
    intr = CameraIntrinsics(fx=425.0, fy=425.0, cx=424.0, cy=240.0, width=848, height=480)
    rng = np.random.default_rng(3)
    shots = _frames(amap, intr, frames, rng)
    cfg = IdentifierConfig(max_pair_distance=20.0)
    sel = np.sort(np.argsort(np.abs(amap.positions[:, 0] - 2506.0))[:40])  # every anchor those frames see
    small = AnchorMap(tuple(amap.ids[i] for i in sel), amap.positions[sel])
    out = {}
    for name, m in (("10000_anchors", amap), ("40_anchors", small)):
        index = MapIndex(m, cfg.max_pair_distance)
        times = []
        for cam, meas in shots * 5:
            pred = PosePrior(cam, np.diag([0.05**2] * 3 + [0.01**2] * 3), 0.03)
            t0 = time.perf_counter()
            got, _ = identify_tracked(meas, m, pred, cfg, index)
            times.append(time.perf_counter() - t0)
            if not got.ok:
                raise RuntimeError(f"{name}: frame not identified: {got.reason}")
        out[f"tracked_ms_{name}"] = 1e3 * float(np.median(times))
    out["ratio"] = out["tracked_ms_10000_anchors"] / out["tracked_ms_40_anchors"]
    return out


def run() -> dict:
    amap = long_mine()
    return {"anchors": N, **parameter_call(amap), **per_frame(amap)}


def markdown(results: dict) -> list[str]:
    r = results
    return [
        "## A 10,000-anchor map",
        "",
        f"pose_solver_node parameter call with {r['anchors']} anchors: {r['parameter_call_s']:.2f} s, RSS growth "
        f"{r['rss_growth_mb']:.0f} MB; the map and its markers published {r['map_and_markers_published_s']:.1f} s "
        f"after the call (off the executor; RSS growth then {r['rss_growth_after_publishing_mb']:.0f} MB). "
        f"Tracked identification per frame: {r['tracked_ms_10000_anchors']:.2f} "
        f"ms with the whole map, {r['tracked_ms_40_anchors']:.2f} ms with 40 anchors ({r['ratio']:.2f}x).",
        "",
    ]


if __name__ == "__main__":
    import json

    print(json.dumps(run(), indent=1))
