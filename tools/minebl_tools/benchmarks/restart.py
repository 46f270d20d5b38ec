"""Restart after SIGKILL: each node of the live pipeline killed again and again, under load.

The four nodes run as processes under :class:`~minebl_ros.launch.supervisor.Supervisor` (warm spares)
on the default simulator scenario, publishing poses at full rate (the load: every core busy with
rendering, detection and ranging). Each trial waits until the pipeline is steady (poses arriving, a
spare imported for every node), SIGKILLs one node and measures the time from the kill to the first
/minebl/pose computed from a camera frame taken after the kill (its stamp is later than the kill):
every node lies on the path from the camera to the pose, so that pose proves the killed node is
back and working. Phases, from the kill: the supervisor noticing the exit, the spare told to go,
the new node seen in the ROS graph (its DDS participant discovered), the first pose.
"""

from __future__ import annotations

import os
import signal
import tempfile
import time
from pathlib import Path

import numpy as np

from minebl_ros.launch.pipeline import NODES, Pipeline, ros_env, scenario_setup

TARGET_S = 1.0
OUTPUT = {
    "camera_node": "/camera/camera/aligned_depth_to_color/camera_info",
    "detector_node": "/minebl/detections",
    "ranging_node": "/minebl/ranges",
    "pose_solver_node": "/minebl/pose",
}
"""A topic each node publishes: its new publisher there shows the restarted node has been discovered."""


def _stats(values: list[float]) -> dict[str, float]:
    a = np.asarray([v for v in values if np.isfinite(v)], dtype=float)
    if a.size == 0:
        return {"median": float("nan"), "p90": float("nan"), "max": float("inf")}
    return {
        "median": float(np.median(a)),
        "p90": float(np.percentile(a, 90)),
        "max": float(a.max()) if a.size == len(values) else float("inf"),
    }


def run(trials: int = 20, nodes: tuple[str, ...] = NODES, domain_id: int | None = None) -> dict:
    """``trials`` SIGKILLs of each node; per node the recovery times and their phases (s)."""
    import rclpy
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    from minebl_ros.launch.supervisor import RestartPolicy, Supervisor
    from minebl_ros.ros import qos
    from minebl_ros.ros.convert import stamp_to_ns

    domain = domain_id if domain_id is not None else int(os.environ.get("ROS_DOMAIN_ID", "44"))
    files, overrides = scenario_setup("default")
    log_dir = Path(tempfile.mkdtemp(prefix="minebl_restart_bench_"))
    pipe = Pipeline(param_files=files, overrides=overrides, env=ros_env(domain), log_dir=log_dir, warm_spares=True)
    lines: list[str] = []
    sup = Supervisor(pipe, RestartPolicy(), log=lines.append)
    ctx = Context()
    rclpy.init(args=[], context=ctx, domain_id=domain)
    executor = SingleThreadedExecutor(context=ctx)
    probe = Node("restart_bench_probe", context=ctx)
    executor.add_node(probe)
    # the first message of each stage stamped after the kill: which stage the restart waits on
    stage_first: dict[str, float] = {}
    kill_ns = [0]
    from sensor_msgs.msg import CameraInfo

    from minebl_msgs.msg import NodeDetectionArray, RangeArray

    def stage(name: str):
        def cb(m) -> None:
            if name not in stage_first and stamp_to_ns(m.header.stamp) > kill_ns[0]:
                stage_first[name] = time.monotonic()

        return cb

    probe.create_subscription(CameraInfo, OUTPUT["camera_node"], stage("camera"), qos.SENSOR)
    probe.create_subscription(NodeDetectionArray, OUTPUT["detector_node"], stage("detections"), qos.RELIABLE)
    probe.create_subscription(RangeArray, OUTPUT["ranging_node"], stage("ranges"), qos.RELIABLE)
    poses: list[tuple[float, int]] = []
    probe.create_subscription(
        PoseWithCovarianceStamped,
        "/minebl/pose",
        lambda m: poses.append((time.monotonic(), stamp_to_ns(m.header.stamp))),
        qos.RELIABLE,
    )

    def spin_until(cond, timeout: float, each=None) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if cond():
                return True
            executor.spin_once(timeout_sec=0.005)
            sup.poll()
            if each is not None:
                each()
        return cond()

    out: dict[str, dict] = {}
    load_start = os.getloadavg()[0]
    try:
        sup.start()
        if not spin_until(lambda: len(poses) >= 10, 90.0):
            raise RuntimeError(f"no poses from the pipeline (logs in {log_dir})")
        phases = ("exit_seen", "go", "in_graph", "camera", "detections", "ranges")
        recs: dict[str, dict[str, list[float]]] = {n: {"recovery": [], **{p: [] for p in phases}} for n in nodes}
        for _ in range(trials):
            # round robin, each node's kills at least stable_s apart: every kill is a first crash, not a crash loop
            for node in nodes:
                rec = recs[node]
                last = max((e.restarted for e in sup.events if e.node == node), default=-1e9)
                spin_until(lambda last=last: time.monotonic() - last >= sup.policy.stable_s, 60.0)
                spin_until(pipe.spares_ready, 60.0)
                spin_until(lambda: bool(poses) and time.monotonic() - poses[-1][0] < 0.2, 20.0)
                pid = sup.pids()[node]
                n_events = len(sup.events)
                seen: list[float] = []
                topic = OUTPUT[node]
                before = probe.count_publishers(topic)

                def watch_graph(seen: list[float] = seen, topic: str = topic, before: int = before) -> None:
                    # the new process's publisher discovered (the dead one's stays listed until its lease ends)
                    if not seen and probe.count_publishers(topic) > before:
                        seen.append(time.monotonic())

                stage_first.clear()
                kill_wall_ns, t_kill = time.time_ns(), time.monotonic()
                kill_ns[0] = kill_wall_ns
                os.kill(pid, signal.SIGKILL)
                back = spin_until(lambda k=kill_wall_ns: any(s > k for _, s in poses[-5:]), 15.0, watch_graph)
                first = next((t for t, s in poses if s > kill_wall_ns), None)
                ev = sup.events[n_events] if len(sup.events) > n_events else None
                rec["recovery"].append((first - t_kill) if back and first is not None else float("inf"))
                rec["exit_seen"].append(ev.exited - t_kill if ev else float("nan"))
                rec["go"].append(ev.restarted - t_kill if ev else float("nan"))
                rec["in_graph"].append(seen[0] - t_kill if seen else float("nan"))
                for name in ("camera", "detections", "ranges"):
                    rec[name].append(stage_first[name] - t_kill if name in stage_first else float("nan"))
        for node in nodes:
            rec = recs[node]
            within = sum(1 for v in rec["recovery"] if v <= TARGET_S)
            out[node] = {
                "trials": trials,
                "within_1s": within,
                "recovery_s": _stats(rec["recovery"]),
                "phases_median_s": {k: float(np.nanmedian(v)) for k, v in rec.items() if k != "recovery"},
                "recovery_all_s": [round(v, 3) for v in rec["recovery"]],
            }
    finally:
        sup.stop()
        executor.remove_node(probe)
        probe.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown(context=ctx)
    return {
        "target_s": TARGET_S,
        "nodes": out,
        "load": "the four nodes live on the default scenario",
        "loadavg_start": load_start,
        "loadavg_end": os.getloadavg()[0],
    }


WARM_SPARES_NOTE = (
    "Why warm spares (`minebl_ros.launch.warm`), as measured when they were added: Python's start-up and the "
    "imports (numpy, scipy, OpenCV, rclpy) took about 1 s of a node's 1.2 s start, and participant discovery "
    "0.4 to 1 s of a 1.4 to 2.7 s restart; a spare has paid both before it is told to go, which leaves endpoint "
    "discovery (tens of ms)."
)
"""Experiment note kept with the restart figures (it was in launch/warm.py's docstring)."""


def _load_line(results: dict) -> str:
    if "loadavg_start" in results:
        return (
            f"Load average {results['loadavg_start']:.1f} at the start, {results['loadavg_end']:.1f} at the end, "
            "on 2 cores (1 s is for a machine the pipeline has to itself)."
        )
    return results.get("load_note", "")


def markdown(results: dict) -> list[str]:
    """The restart section of BENCHMARKS.md."""
    head = (
        "| node | within 1 s | median (s) | p90 (s) | max (s) | exit seen (s) | spare told (s) | in graph (s) "
        "| camera (s) | detections (s) | ranges (s) |"
    )
    rows = [
        "## Restart after SIGKILL, under load",
        "",
        "Each node SIGKILLed in turn, 20 times, while the pipeline runs the default scenario; time from the kill to "
        "the first pose computed from a frame taken after it (phases: medians from the kill; camera, detections, "
        "ranges: the first message of that stage stamped after the kill).",
        "",
        WARM_SPARES_NOTE,
        "",
        _load_line(results),
        "",
        head,
        "|" + "---|" * 11,
    ]
    for node, r in results["nodes"].items():
        s, p = r["recovery_s"], r["phases_median_s"]
        rows.append(
            f"| {node} | {r['within_1s']} of {r['trials']} | {s['median']:.2f} | {s['p90']:.2f} | {s['max']:.2f} "
            f"| {p['exit_seen']:.3f} | {p['go']:.3f} | {p['in_graph']:.2f} | {p['camera']:.2f} "
            f"| {p['detections']:.2f} | {p['ranges']:.2f} |"
        )
    return [*rows, ""]


def main(argv: list[str] | None = None) -> int:
    import argparse
    import json

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--nodes", nargs="+", default=list(NODES))
    a = ap.parse_args(argv)
    res = run(a.trials, tuple(a.nodes))
    print("\n".join(markdown(res)))
    print(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
