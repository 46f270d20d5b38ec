"""Transport and soak benchmarks over DDS on this machine: 848x480 frames at 30 Hz.

``transport()``: one rclpy process publishes 848x480 rgb8 images at 30 Hz, stamped at publish time,
to another that records the delay from stamp to arrival; Fast DDS's defaults against the shipped
profile (params/fastdds_localhost.xml: shared memory with 32 MB segments, UDP on loopback only),
reliable and best effort. ``soak()``: detector, ranging and pose solver as processes (as `minebl run`
starts them), fed at 30 Hz by a process that publishes pre-rendered simulator frames (rendered once,
played forwards and backwards so the robot's motion has no jump, stamped at publish time: the
simulator alone renders 17-30 frames/s on one core); latency from the image stamp to the pose's
arrival here, sustained rate, frames dropped (published but never ranged), pose availability, CPU
per process and memory growth (RSS after warm-up against the end of the run).

``make bench`` runs both (``run()``: 10 s per transport case, 600 s of soak); the test runs a few
seconds. Each endpoint is a child process: ``python -m minebl_tools.benchmarks.live pub|sub|feed``.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from minebl_ros.core.errors import MineblError

WIDTH, HEIGHT, RATE_HZ = 848, 480, 30.0
TARGETS = {"latency_p50_ms": 15.0, "latency_p99_ms": 40.0, "dropped_fraction": 0.01, "memory_growth_pct": 5.0}
"""Issue 8's done-when figures for the soak."""
HOP_RATIO_TARGETS = {"p50": 3.5, "p99": 6.0}
"""Issue 24's: end-to-end latency (image stamp to the pose's publication) over the bare 848x480 image
hop (shm profile, best effort: what the camera topics use) measured in the same run."""
BARE_HOP = "shm_profile best_effort"

PROFILES = ("fastdds_defaults", "shm_profile")
PROC = "processing median (ms)"
"""The NodeHealth value the soak reads from each node's /diagnostics."""
RELIABILITY = ("reliable", "best_effort")


class LiveBenchError(MineblError, RuntimeError):
    """A benchmark process failed or never matched its peer."""


# ---------------------------------------------------------------------------------------------
# Child processes


def _qos(reliability: str):
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    rel = ReliabilityPolicy.RELIABLE if reliability == "reliable" else ReliabilityPolicy.BEST_EFFORT
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5, reliability=rel)


def _stdin_closed() -> threading.Event:
    """Set when stdin reaches end of file (the parent's way of saying stop)."""
    done = threading.Event()

    def watch() -> None:
        for _ in sys.stdin:
            pass
        done.set()

    threading.Thread(target=watch, daemon=True).start()
    return done


def _pace(k: int, t0: float, rate: float) -> None:
    """Sleep until frame k's slot (a frame rate, not a synchronisation)."""
    delay = t0 + k / rate - time.monotonic()
    if delay > 0:
        time.sleep(delay)


def _role_pub(args: argparse.Namespace) -> int:
    import rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import Image

    from minebl_ros.ros.convert import ns_to_stamp

    rclpy.init(args=[])
    node = Node("bench_image_pub")
    pub = node.create_publisher(Image, "/minebl_bench/image", _qos(args.reliability))
    rgb = np.random.default_rng(0).integers(0, 255, (HEIGHT, WIDTH, 3), dtype=np.uint8)
    msg = Image(height=HEIGHT, width=WIDTH, encoding="rgb8", step=3 * WIDTH, data=rgb.tobytes())
    deadline = time.monotonic() + 20.0
    while pub.get_subscription_count() < 1:
        if time.monotonic() > deadline:
            print(json.dumps({"error": "no subscriber matched in 20 s"}), flush=True)
            return 1
        time.sleep(0.01)  # polling the match count; rclpy offers no wait for it
    print(json.dumps({"matched": True}), flush=True)
    if sys.stdin.readline().strip() != "go":  # the parent says go once the reader has matched too
        return 0
    n = int(args.seconds * RATE_HZ)
    t0 = time.monotonic()
    for k in range(n):
        _pace(k, t0, RATE_HZ)
        msg.header.stamp = ns_to_stamp(time.time_ns())
        pub.publish(msg)
    print(json.dumps({"sent": n, "seconds": time.monotonic() - t0}), flush=True)
    node.destroy_node()
    rclpy.shutdown()
    return 0


def _role_sub(args: argparse.Namespace) -> int:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from sensor_msgs.msg import Image

    from minebl_ros.ros.convert import stamp_to_ns

    rclpy.init(args=[])
    node = Node("bench_image_sub")
    lat: list[float] = []
    node.create_subscription(
        Image,
        "/minebl_bench/image",
        lambda m: lat.append((time.time_ns() - stamp_to_ns(m.header.stamp)) * 1e-6),
        _qos(args.reliability),
    )
    stop = _stdin_closed()
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    print(json.dumps({"ready": True}), flush=True)
    matched = False
    while not stop.is_set():
        ex.spin_once(timeout_sec=0.05)
        if not matched and node.count_publishers("/minebl_bench/image") >= 1:
            matched = True
            print(json.dumps({"matched": True}), flush=True)
    print(json.dumps({"received": len(lat), "latencies_ms": lat}), flush=True)
    node.destroy_node()
    rclpy.shutdown()
    return 0


def _role_feed(args: argparse.Namespace) -> int:
    """Publish pre-rendered frames of the default scenario on camera_node's topics at RATE_HZ."""
    import rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import CameraInfo, Image
    from std_msgs.msg import Header

    from minebl_ros.launch.pipeline import default_param_files
    from minebl_ros.nodes.camera_node import COLOR_NS, DEPTH_NS, _simulator
    from minebl_ros.ros import qos
    from minebl_ros.ros.convert import intrinsics_to_camera_info, ns_to_stamp, numpy_to_image

    sim = _simulator(_sim_params(default_param_files()))
    frames = []
    for k in range(args.start, args.start + args.frames):
        f = sim.frame(k)
        h = Header(frame_id="camera_color_optical_frame")
        frames.append(
            (
                numpy_to_image(f.color, "rgb8", h),
                numpy_to_image(f.depth_mm, "16UC1", Header(frame_id=h.frame_id)),
                intrinsics_to_camera_info(sim.intrinsics, Header(frame_id=h.frame_id)),
                intrinsics_to_camera_info(sim.intrinsics, Header(frame_id=h.frame_id)),
            )
        )
    order = list(range(len(frames))) + list(range(len(frames) - 2, 0, -1))  # forwards and back: no jump
    rclpy.init(args=[])
    node = Node("bench_feeder")
    color = node.create_publisher(Image, f"{COLOR_NS}/image_raw", qos.SENSOR)
    color_info = node.create_publisher(CameraInfo, f"{COLOR_NS}/camera_info", qos.SENSOR)
    depth = node.create_publisher(Image, f"{DEPTH_NS}/image_raw", qos.SENSOR)
    depth_info = node.create_publisher(CameraInfo, f"{DEPTH_NS}/camera_info", qos.SENSOR)
    print(json.dumps({"ready": True, "frames": len(frames)}), flush=True)
    if sys.stdin.readline().strip() != "go":
        return 0
    stop = _stdin_closed()
    stamps: list[int] = []
    t0 = time.monotonic()
    k = 0
    while not stop.is_set() and time.monotonic() - t0 < args.seconds:
        _pace(k, t0, RATE_HZ)
        c, d, ci, di = frames[order[k % len(order)]]
        now = time.time_ns()
        st = ns_to_stamp(now)
        for m in (c, d, ci, di):
            m.header.stamp = st
        depth.publish(d)
        depth_info.publish(di)
        color_info.publish(ci)
        color.publish(c)
        stamps.append(now)
        k += 1
    print(json.dumps({"sent": len(stamps), "stamps": stamps}), flush=True)
    node.destroy_node()
    rclpy.shutdown()
    return 0


def _sim_params(files: list[Path]) -> dict:
    """camera_node's parameter values for the default scenario from the parameter files."""
    from minebl_ros.resources import node_params
    from minebl_ros.ros.params import DEFAULT_CAMERA_IN_BASE

    v = {"scenario": "default", "seed": -1, "rate_hz": 0.0, "anchor_radius": 0.035}
    v["camera_in_base"] = list(DEFAULT_CAMERA_IN_BASE)
    v.update(node_params(files, "camera_node"))
    return v


# ---------------------------------------------------------------------------------------------
# Parent side


def _env(profile: str) -> dict[str, str]:
    from minebl_ros.resources import params_dir

    own = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")
    env = {"PYTHONFAULTHANDLER": "1"} | {k: v for k, v in os.environ.items() if k not in own}
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["PYTHONUNBUFFERED"] = "1"
    if profile == "shm_profile":
        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(params_dir() / "fastdds_localhost.xml")
    return env


def _child(role: str, env: dict[str, str], *extra: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "minebl_tools.benchmarks.live", role, *extra]
    tools = str(Path(__file__).resolve().parents[2])  # the child imports this module from tools/
    env = env | {"PYTHONPATH": os.pathsep.join(p for p in (tools, env.get("PYTHONPATH", "")) if p)}
    return subprocess.Popen(cmd, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)


def _json_line(proc: subprocess.Popen, what: str, timeout: float) -> dict:
    result: list[str] = []
    t = threading.Thread(target=lambda: result.append(proc.stdout.readline()), daemon=True)
    t.start()
    t.join(timeout)
    if not result or not result[0].strip():
        _abort(proc)
        raise LiveBenchError(f"{what}: no answer within {timeout:.0f} s (exit code {proc.poll()})")
    out = json.loads(result[0])
    if "error" in out:
        raise LiveBenchError(f"{what}: {out['error']}")
    return out


def _abort(proc: subprocess.Popen, grace_s: float = 5.0) -> None:
    """Stop a hung child: SIGABRT first (with PYTHONFAULTHANDLER set its stacks go to stderr), SIGKILL
    if it has not died ``grace_s`` later."""
    if proc.poll() is not None:
        return
    proc.send_signal(signal.SIGABRT)
    try:
        proc.wait(timeout=grace_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def _percentiles(ms: np.ndarray) -> dict[str, float]:
    if ms.size == 0:
        return {"p50_ms": float("nan"), "p99_ms": float("nan"), "max_ms": float("nan")}
    return {
        "p50_ms": float(np.percentile(ms, 50)),
        "p99_ms": float(np.percentile(ms, 99)),
        "max_ms": float(ms.max()),
    }


def transport_case(profile: str, reliability: str, seconds: float) -> dict[str, float]:
    """One publisher and one subscriber process; latency percentiles and delivered fraction."""
    env = _env(profile)
    sub = _child("sub", env, "--reliability", reliability)
    pub = None
    try:
        _json_line(sub, f"subscriber ({profile}, {reliability})", 30.0)
        pub = _child("pub", env, "--reliability", reliability, "--seconds", str(seconds))
        _json_line(pub, f"publisher ({profile}, {reliability})", 30.0)
        _json_line(sub, f"subscriber ({profile}, {reliability}) matching", 30.0)
        pub.stdin.write("go\n")
        pub.stdin.flush()
        sent = _json_line(pub, f"publisher ({profile}, {reliability})", seconds + 40.0)
        pub.wait(timeout=10)
        # Frames still in flight: give the subscriber one more second, then stop it.
        time.sleep(1.0)  # a drain period (what is late by then counts as lost), not a synchronisation
        sub.stdin.close()
        got = _json_line(sub, f"subscriber ({profile}, {reliability})", 30.0)
        sub.wait(timeout=10)
    finally:
        for p in (pub, sub):
            if p is not None:
                _abort(p)
    ms = np.asarray(got["latencies_ms"], dtype=float)
    return {"sent": sent["sent"], "delivered_fraction": got["received"] / max(sent["sent"], 1), **_percentiles(ms)}


def transport(seconds: float = 10.0) -> dict[str, dict[str, float]]:
    return {f"{p} {r}": transport_case(p, r, seconds) for p in PROFILES for r in RELIABILITY}


def _loadavg() -> float:
    """The machine's 1-minute load average (others share it: the figures depend on it)."""
    try:
        return float(Path("/proc/loadavg").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return float("nan")


def _proc_cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _proc_rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


@dataclass
class _Sampler:
    """CPU time and RSS of some processes, sampled every period_s."""

    pids: dict[str, int]
    period_s: float = 5.0

    def __post_init__(self) -> None:
        self.rss: dict[str, list[tuple[float, float]]] = {n: [] for n in self.pids}
        self.cpu0: dict[str, float] = {}
        self.t0 = 0.0
        self.next = 0.0

    def start(self) -> None:
        self.t0 = time.monotonic()
        self.cpu0 = {n: _proc_cpu_s(p) for n, p in self.pids.items()}
        self.next = self.t0
        self.sample()

    def sample(self) -> None:
        now = time.monotonic()
        if now < self.next:
            return
        self.next = now + self.period_s
        for n, p in self.pids.items():
            self.rss[n].append((now - self.t0, _proc_rss_mb(p)))

    def cpu_percent(self) -> dict[str, float]:
        wall = time.monotonic() - self.t0
        return {n: 100.0 * (_proc_cpu_s(p) - self.cpu0[n]) / wall for n, p in self.pids.items()}

    def growth_percent(self) -> dict[str, float]:
        out = {}
        for n, s in self.rss.items():
            v = np.array([m for _, m in s])
            k = max(1, min(3, len(v) // 3))
            first, last = float(np.median(v[:k])), float(np.median(v[-k:]))
            out[n] = 100.0 * (last - first) / first
        return out


def soak(
    seconds: float = 600.0,
    warmup_s: float = 10.0,
    frames: int = 60,
    start: int = 0,
    log_dir: Path | None = None,
    node_env: dict[str, str] | None = None,
    stages: bool = False,
) -> dict:
    """The pipeline without camera_node, fed at 30 Hz with pre-rendered frames; see the module docstring.

    ``stages``: also subscribe to /minebl/detections and report the median latency to each stage's
    output as it arrives here (detections, ranges, pose; one more subscriber on the detector), and to
    the pose's publication (``pose_published``: the DDS source timestamp of the pose writer, without
    this process's own receive and dispatch), to see where the time goes.
    """
    import rclpy
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    from minebl_msgs.msg import RangeArray
    from minebl_ros.launch.live import stop_run, wait_nodes_answer
    from minebl_ros.launch.pipeline import NODES, Pipeline, ros_env, scenario_setup
    from minebl_ros.ros import qos
    from minebl_ros.ros.convert import stamp_to_ns

    files, overrides = scenario_setup("default")
    overrides.pop("camera_node", None)
    env = ros_env()
    pipe = Pipeline(
        param_files=files, overrides=overrides, nodes=NODES[1:], env={**env, **(node_env or {})}, log_dir=log_dir
    )
    feeder = _child("feed", env, "--frames", str(frames), "--start", str(start), "--seconds", str(seconds + warmup_s))
    ctx = Context()
    rclpy.init(args=[], context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    probe = Node("bench_soak_probe", context=ctx)
    executor.add_node(probe)
    poses: list[tuple[int, int]] = []  # (stamp ns, arrival ns)
    published: list[tuple[int, int]] = []  # (stamp ns, the pose writer's source timestamp ns)
    ranged: list[tuple[int, int]] = []
    detected: list[tuple[int, int]] = []

    def on_pose(m: PoseWithCovarianceStamped, info: dict) -> None:
        poses.append((stamp_to_ns(m.header.stamp), time.time_ns()))
        published.append((stamp_to_ns(m.header.stamp), int(info["source_timestamp"])))

    probe.create_subscription(PoseWithCovarianceStamped, "/minebl/pose", on_pose, qos.RELIABLE)
    probe.create_subscription(
        RangeArray,
        "/minebl/ranges",
        lambda m: ranged.append((stamp_to_ns(m.header.stamp), time.time_ns())),
        qos.RELIABLE,
    )
    if stages:
        from minebl_msgs.msg import NodeDetectionArray

        probe.create_subscription(
            NodeDetectionArray,
            "/minebl/detections",
            lambda m: detected.append((stamp_to_ns(m.header.stamp), time.time_ns())),
            qos.RELIABLE,
        )
    from diagnostic_msgs.msg import DiagnosticArray

    status: dict[str, dict[str, str]] = {}

    def on_diag(msg: DiagnosticArray) -> None:
        for st in msg.status:
            status[st.name] = {kv.key: kv.value for kv in st.values} | {"message": st.message}

    probe.create_subscription(DiagnosticArray, "/diagnostics", on_diag, qos.RELIABLE)
    sent: dict = {}
    load0 = _loadavg()
    try:
        pipe.start()
        _json_line(feeder, "frame feeder", 120.0)
        wait_nodes_answer(probe, list(pipe.nodes), lambda: executor.spin_once(timeout_sec=0.05))
        feeder.stdin.write("go\n")
        feeder.stdin.flush()
        t_go = time.monotonic()
        pids = {n: p.pid for n, p in pipe.procs.items()} | {"frame feeder": feeder.pid, "collector": os.getpid()}
        sampler = _Sampler(pids, period_s=max(1.0, seconds / 60.0))
        started = False
        window_ns = [0, 0]
        while time.monotonic() - t_go < seconds + warmup_s:
            executor.spin_once(timeout_sec=0.05)
            if pipe.dead():
                raise LiveBenchError(f"node exited during the soak: {pipe.dead()}")
            if not started and time.monotonic() - t_go >= warmup_s:
                started, window_ns[0] = True, time.time_ns()
                sampler.start()
            if started:
                sampler.sample()
        window_ns[1] = time.time_ns()
        cpu = sampler.cpu_percent()
        sampler.next = 0.0
        sampler.sample()
        feeder.stdin.close()
        sent = _json_line(feeder, "frame feeder", 60.0)
        drain = time.monotonic() + 2.0
        while time.monotonic() < drain:  # poses of the last frames still in flight
            executor.spin_once(timeout_sec=0.05)
    finally:
        _abort(feeder)
        feeder.wait()
        codes = stop_run(pipe, executor, ctx, probe)
    lo, hi = window_ns
    stamps = [s for s in sent.get("stamps", []) if lo <= s <= hi]
    in_window = set(stamps)
    ranged_w = {s for s, _ in ranged if s in in_window}
    pose_lat = np.array([(a - s) * 1e-6 for s, a in poses if s in in_window])
    dur = (hi - lo) * 1e-9
    lat = _percentiles(pose_lat)
    pub = _percentiles(np.array([(a - s) * 1e-6 for s, a in published if s in in_window]))
    stage_ms = {}
    if stages:
        stages_in = (("detections", detected), ("ranges", ranged), ("pose", poses), ("pose_published", published))
        for name, arrivals in stages_in:
            ms = np.array([(a - s) * 1e-6 for s, a in arrivals if s in in_window])
            stage_ms[name] = {"p50_ms": float(np.median(ms)) if ms.size else float("nan"), "n": int(ms.size)}
    return {
        "load_average_1min": [load0, _loadavg()],
        "duration_s": dur,
        "frames_sent": len(stamps),
        "sent_rate_hz": len(stamps) / dur if dur > 0 else 0.0,
        "frames_ranged": len(ranged_w),
        "sustained_rate_hz": len(ranged_w) / dur if dur > 0 else 0.0,
        "dropped_fraction": 1.0 - len(ranged_w) / max(len(stamps), 1),
        "poses": int(pose_lat.size),
        "pose_availability": pose_lat.size / max(len(stamps), 1),
        "latency_p50_ms": lat["p50_ms"],
        "latency_p99_ms": lat["p99_ms"],
        "latency_max_ms": lat["max_ms"],
        "publication_latency_p50_ms": pub["p50_ms"],
        "publication_latency_p99_ms": pub["p99_ms"],
        "cpu_percent": cpu,
        "processing_median_ms": {
            n.split(":")[0]: float(v[PROC]) for n, v in status.items() if PROC in v and n.split(":")[0] in pipe.procs
        },
        "rss_mb_start": {n: s[0][1] for n, s in sampler.rss.items()},
        "rss_mb_end": {n: s[-1][1] for n, s in sampler.rss.items()},
        "memory_growth_pct": sampler.growth_percent(),
        "rss_mb_series": {n: [[round(t, 1), round(m, 1)] for t, m in s] for n, s in sampler.rss.items()},
        "exit_codes": codes,
        **({"stage_latency_ms": stage_ms} if stages else {}),
    }


def run(transport_s: float = 10.0, soak_s: float = 600.0) -> dict:
    """`make bench`: every transport case, then the soak; with the issue's targets and a verdict each."""
    results = {"transport_848x480_30hz": transport(transport_s), "soak_e2e_30hz": soak(soak_s)}
    s = results["soak_e2e_30hz"]
    growth = max(s["memory_growth_pct"][n] for n in s["memory_growth_pct"] if n != "collector")
    # The latency is to the pose's publication (the pose writer's DDS source timestamp); to
    # its arrival in a subscriber is what a consumer sees, one more hop and that process's dispatch.
    results["targets"] = {
        "publication_latency_p50_ms": {
            "target": TARGETS["latency_p50_ms"],
            "measured": s["publication_latency_p50_ms"],
        },
        "publication_latency_p99_ms": {
            "target": TARGETS["latency_p99_ms"],
            "measured": s["publication_latency_p99_ms"],
        },
        "latency_p50_ms": {"target": TARGETS["latency_p50_ms"], "measured": s["latency_p50_ms"]},
        "latency_p99_ms": {"target": TARGETS["latency_p99_ms"], "measured": s["latency_p99_ms"]},
        "dropped_fraction": {"target": TARGETS["dropped_fraction"], "measured": s["dropped_fraction"]},
        "memory_growth_pct": {"target": TARGETS["memory_growth_pct"], "measured": growth},
    }
    results["targets"].update(hop_ratios(results["transport_848x480_30hz"][BARE_HOP], s))
    for v in results["targets"].values():
        v["met"] = bool(v["measured"] <= v["target"])
    return results


def hop_ratios(hop: dict[str, float], soak_result: dict) -> dict[str, dict[str, float]]:
    """End-to-end latency to the pose's publication over the bare image hop, p50 and p99 each."""
    return {
        f"publication_latency_{q}_over_bare_hop": {
            "target": HOP_RATIO_TARGETS[q],
            "measured": soak_result[f"publication_latency_{q}_ms"] / hop[f"{q}_ms"],
        }
        for q in ("p50", "p99")
    }


def markdown(results: dict) -> list[str]:
    """BENCHMARKS.md section for run()'s results."""
    t = results["transport_848x480_30hz"]
    s = results["soak_e2e_30hz"]
    lines = [
        "## DDS transport and 30 Hz soak (`minebl_tools.benchmarks.live`)",
        "",
        "Image transport between two rclpy processes, 848x480 rgb8 at 30 Hz, stamped at publish time:",
        "Fast DDS's defaults against the shipped `params/fastdds_localhost.xml` (shared memory).",
        "",
        "| case | sent | delivered | p50 (ms) | p99 (ms) | max (ms) |",
        "|---|---|---|---|---|---|",
        *(
            f"| {k} | {v['sent']} | {v['delivered_fraction']:.1%} | {v['p50_ms']:.1f} | {v['p99_ms']:.1f} "
            f"| {v['max_ms']:.1f} |"
            for k, v in t.items()
        ),
        "",
        f"Soak: detector, ranging and pose solver as processes, fed {s['sent_rate_hz']:.1f} frames/s of",
        f"pre-rendered 848x480 frames for {s['duration_s']:.0f} s; latency from the image stamp to the pose's",
        "publication (`publication_latency_*`, the pose writer's DDS source timestamp) and to its arrival",
        "in a subscriber (`latency_*`). The robot stands at its dock in these frames (looped without a jump);",
        f"load average {s['load_average_1min'][0]:.1f} at the start, {s['load_average_1min'][1]:.1f} at the end",
        f"on {os.cpu_count()} cores shared with other work. The bare hop the ratios divide by is the",
        f"`{BARE_HOP}` case above, measured in the same run.",
        "",
        "| figure | target | measured | met |",
        "|---|---|---|---|",
        *(
            f"| {k} | {v['target']:g} | {v['measured']:.3g} | {'yes' if v['met'] else 'no'} |"
            for k, v in results.get("targets", {}).items()
        ),
        "",
        f"Sustained {s['sustained_rate_hz']:.1f} frames/s ranged, {s['poses']} poses "
        f"({s['pose_availability']:.0%} of frames), latency max {s['latency_max_ms']:.0f} ms. Processing per",
        "frame inside each node (median, from its /diagnostics): "
        + ", ".join(f"{n} {v:.1f} ms" for n, v in s.get("processing_median_ms", {}).items())
        + ".",
        "",
        "| process | CPU (% of a core) | RSS start (MB) | RSS end (MB) | growth |",
        "|---|---|---|---|---|",
        *(
            f"| {n} | {s['cpu_percent'][n]:.0f} | {s['rss_mb_start'][n]:.0f} | {s['rss_mb_end'][n]:.0f} "
            f"| {s['memory_growth_pct'][n]:+.1f}% |"
            for n in s["cpu_percent"]
        ),
        "",
    ]
    return lines


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m minebl_tools.benchmarks.live", description=__doc__)
    sub = p.add_subparsers(dest="role", required=True)
    for role in ("pub", "sub"):
        sp = sub.add_parser(role)
        sp.add_argument("--reliability", choices=RELIABILITY, default="best_effort")
        sp.add_argument("--seconds", type=float, default=10.0)
    feed = sub.add_parser("feed")
    feed.add_argument("--frames", type=int, default=90)
    feed.add_argument("--start", type=int, default=90)
    feed.add_argument("--seconds", type=float, default=600.0)
    bench = sub.add_parser("bench", help="run() and print the results as JSON")
    bench.add_argument("--transport-s", type=float, default=10.0)
    bench.add_argument("--soak-s", type=float, default=600.0)
    one = sub.add_parser("soak", help="soak() alone (no transport cases) and print its results as JSON")
    one.add_argument("--seconds", type=float, default=60.0)
    one.add_argument("--stages", action="store_true", help="latency to each stage's output as well")
    args = p.parse_args(argv)
    if args.role == "bench":
        print(json.dumps(run(args.transport_s, args.soak_s), indent=2))
        return 0
    if args.role == "soak":
        res = soak(args.seconds, stages=args.stages)
        res.pop("rss_mb_series", None)
        print(json.dumps(res, indent=2))
        return 0
    return {"pub": _role_pub, "sub": _role_sub, "feed": _role_feed}[args.role](args)


if __name__ == "__main__":
    raise SystemExit(main())
