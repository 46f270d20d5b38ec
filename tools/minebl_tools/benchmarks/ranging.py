"""Range accuracy at ball centres and cost per frame, for raw depth, our denoising paths and librealsense's.

Every method sees the same simulated frames (consecutive 30 Hz frames of each scenario, so the
temporal filters have history) and the same detections (the classical detector's, matched to
ground truth within half a radius); each keeps its own temporal state. Errors are of the camera
to anchor range and of the target to anchor range, binned by the true camera distance of the
farther node. The offset self-calibration is fed the anchors' true labels (what a correct
identification gives the ranging node), and the per-node temporal filter the camera's true motion
between frames (what the ranging node takes from its pose track).

librealsense's chain (disparity transform, spatial, temporal and hole filling filters with their
defaults) runs in pyrealsense2 on frames injected through a software_device; our centre
estimator then reads its output, as it reads ours.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import yaml

from minebl_ros.core.anchors import AnchorMap
from minebl_ros.core.camera_model import CameraIntrinsics, back_project
from minebl_ros.core.denoise import depth_to_disparity
from minebl_ros.core.detection.classical import detect_nodes
from minebl_ros.core.ranging import NodeRanger, RangingParams, measure_window, point_range
from minebl_ros.core.types import NodeMeasurement
from minebl_ros.resources import node_params
from minebl_ros.sim.render import SimFrame, TunnelSimulator
from minebl_ros.sim.scenario import Scenario

BINS = ((0.0, 2.0), (2.0, 5.0), (5.0, 8.0), (8.0, 10.0))
SCENES = ("default", "corridor", "tunnel", "far", "dark", "clutter")
PARAMS_DIR = Path(__file__).resolve().parents[3] / "params"


def load_scene(name: str) -> tuple[TunnelSimulator, AnchorMap]:
    sc = Scenario.from_dict(yaml.safe_load((PARAMS_DIR / "scenarios" / f"{name}.yaml").read_text()))
    p = node_params([PARAMS_DIR / sc.anchor_map])
    amap = AnchorMap.from_flat(p["anchor_ids"], p["anchor_positions"], radius=p["anchor_radius"])
    return TunnelSimulator(sc, list(amap.ids), amap.positions), amap


@dataclass(frozen=True)
class Observed:
    """One detection matched to a ball: (u, v, radius_px), its truth, kind and id."""

    det: tuple[float, float, float]
    kind: str
    id: str
    truth_cam: np.ndarray


def matched_detections(frame: SimFrame, detect: Callable[[np.ndarray], list] = detect_nodes) -> list[Observed]:
    """The detector's (default: the classical one's) detections within half a radius (at least 1.5 px) of
    a wholly visible ball inside the image, and of its size (within a factor 1.6): ranging scored given a
    correct detection."""
    dets = detect(frame.color)
    out, used = [], set()
    for d in sorted(dets, key=lambda d: -d.score):
        best, bd = None, np.inf
        for k, t in enumerate(frame.visible):
            dist = np.hypot(d.u - t.u, d.v - t.v)
            size_ok = 0.6 < d.radius / max(t.radius_px, 1e-6) < 1.6
            h, w = frame.depth_mm.shape
            inside = t.radius_px + 1 <= t.u <= w - 2 - t.radius_px and t.radius_px + 1 <= t.v <= h - 2 - t.radius_px
            near = dist < max(1.5, 0.5 * t.radius_px) and dist < bd
            if near and size_ok and inside and k not in used and t.visible_fraction > 0.9:
                best, bd = k, dist
        if best is not None:
            used.add(best)
            t = frame.visible[best]
            out.append(Observed((d.u, d.v, d.radius), t.kind, str(t.id), np.asarray(t.position_cam, float)))
    return out


def sequences(
    scenes=SCENES, segments: int = 3, length: int = 20
) -> Iterator[tuple[str, list, CameraIntrinsics, AnchorMap]]:
    """(scene, [(frame, observed)], intrinsics, anchors): `segments` runs of `length` consecutive
    frames spread over each scene's run (the time jump between runs restarts temporal state)."""
    for name in scenes:
        sim, amap = load_scene(name)
        starts = np.linspace(5, max(5, sim.num_frames - length - 1), segments).astype(int)
        frames = []
        for k0 in starts:
            for k in range(k0, k0 + length):
                f = sim.frame(int(k))
                frames.append((f, matched_detections(f)))
        yield name, frames, sim.intrinsics, amap


class RealSenseChain:
    """librealsense's post-processing (pyrealsense2) on depth injected through a software_device."""

    def __init__(self, intr: CameraIntrinsics, baseline_m: float = 0.095) -> None:
        import pyrealsense2 as rs

        self._rs = rs
        self._dev = rs.software_device()
        s = self._dev.add_sensor("Stereo Module")
        s.add_read_only_option(rs.option.depth_units, 0.001)
        s.add_read_only_option(rs.option.stereo_baseline, baseline_m * 1000.0)
        ri = rs.intrinsics()
        ri.width, ri.height = intr.width, intr.height
        ri.fx, ri.fy, ri.ppx, ri.ppy = intr.fx, intr.fy, intr.cx, intr.cy
        ri.model, ri.coeffs = rs.distortion.brown_conrady, [0.0] * 5
        vs = rs.video_stream()
        vs.type, vs.index, vs.uid, vs.fmt, vs.bpp = rs.stream.depth, 0, 1, rs.format.z16, 2
        vs.width, vs.height, vs.fps, vs.intrinsics = intr.width, intr.height, 30, ri
        self._profile = s.add_video_stream(vs)
        self._sensor = s
        self._queue = rs.frame_queue(4, keep_frames=True)
        s.open(self._profile)
        s.start(self._queue)
        self._filters = [
            rs.disparity_transform(True),
            rs.spatial_filter(),
            rs.temporal_filter(),
            rs.hole_filling_filter(),
            rs.disparity_transform(False),
        ]
        self._keep: list[np.ndarray] = []
        self._n = 0
        self.w = intr.width

    def process(self, depth_mm: np.ndarray) -> tuple[np.ndarray, float]:
        """Filtered depth (m) and the filters' CPU time in this thread (s)."""
        rs = self._rs
        px = np.ascontiguousarray(depth_mm, dtype=np.uint16)
        self._keep = [*self._keep[-7:], px]
        fr = rs.software_video_frame()
        fr.pixels, fr.stride, fr.bpp = px, self.w * 2, 2
        fr.timestamp, fr.domain, fr.frame_number = 1000.0 + self._n * 33.3, rs.timestamp_domain.hardware_clock, self._n
        fr.profile = self._profile.as_video_stream_profile()
        self._n += 1
        self._sensor.on_video_frame(fr)
        f = self._queue.wait_for_frame(2000)
        t0 = time.thread_time()
        for flt in self._filters:
            f = flt.process(f)
        dt = time.thread_time() - t0
        return np.asanyarray(f.get_data()).astype(np.float32) * np.float32(0.001), dt

    def close(self) -> None:
        self._sensor.stop()
        self._sensor.close()


def raw_median_point(det, depth_m: np.ndarray, intr: CameraIntrinsics) -> NodeMeasurement | None:
    """The paper's reading: median raw depth over the ball's disc, back-projected (no centre correction)."""
    u, v, r = det
    h, w = depth_m.shape
    u0, u1 = max(0, int(u - r)), min(w, int(np.ceil(u + r)) + 1)
    v0, v1 = max(0, int(v - r)), min(h, int(np.ceil(v + r)) + 1)
    vv, uu = np.mgrid[v0:v1, u0:u1]
    patch = depth_m[v0:v1, u0:u1]
    ok = (np.hypot(uu - u, vv - v) <= max(1.0, r)) & (patch > 0)
    if ok.sum() < 1:
        return None
    z = float(np.median(patch[ok]))
    return NodeMeasurement(u, v, back_project(np.array(u), np.array(v), np.array(z), intr), np.eye(3), int(ok.sum()))


@dataclass
class Method:
    """A way from a depth frame to ball centres; keeps its own temporal state per sequence."""

    name: str
    make: Callable[[CameraIntrinsics], Callable[[np.ndarray, list, float], tuple[list, float]]]


def _ranger_method(params: RangingParams) -> Callable:
    def make(intr: CameraIntrinsics):
        ranger = NodeRanger(params)

        def run(depth_mm, observed, stamp, anchors=None, motion=None):
            depth = depth_mm.astype(np.float32) * np.float32(0.001)
            t0 = time.perf_counter()
            ms = ranger.measure([o.det for o in observed], depth, intr, stamp, motion)
            dt = time.perf_counter() - t0
            if anchors is not None:
                idx = [i for i, o in enumerate(observed) if o.kind == "anchor" and ms[i] is not None]
                if idx:
                    ranger.update_offset([ms[i] for i in idx], np.array([anchors[observed[i].id] for i in idx]), stamp)
            return ms, dt

        run.ranger = ranger
        return run

    return make


def _paper_method(intr: CameraIntrinsics):
    def run(depth_mm, observed, stamp, anchors=None, motion=None):
        depth = depth_mm.astype(np.float32) * np.float32(0.001)
        t0 = time.perf_counter()
        ms = [raw_median_point(o.det, depth, intr) for o in observed]
        return ms, time.perf_counter() - t0

    return run


def _realsense_method(params: RangingParams) -> Callable:
    def make(intr: CameraIntrinsics):
        chain = RealSenseChain(intr, params.baseline)
        fb = intr.fx * params.baseline

        def run(depth_mm, observed, stamp, anchors=None, motion=None):
            depth, dt = chain.process(depth_mm)
            raw_ok = depth_mm > 0
            out = []
            for o in observed:
                u, v, r = o.det
                h, w = depth.shape
                u0, u1 = max(0, int(np.floor(u - r))), min(w, int(np.ceil(u + r)) + 1)
                v0, v1 = max(0, int(np.floor(v - r))), min(h, int(np.ceil(v + r)) + 1)
                disp = depth_to_disparity(depth[v0:v1, u0:u1], fb)
                out.append(measure_window(u, v, r, disp, u0, v0, intr, params, usable=raw_ok[v0:v1, u0:u1]))
            return out, dt

        run.close = chain.close
        return run

    return make


def default_methods(base: RangingParams | None = None) -> list[Method]:
    default = RangingParams() if base is None else base
    base = replace(default, denoise_mode="per_node")  # the paper's chain, and its ablations
    nooff = replace(base, estimate_offset=False)
    dn = base.denoise
    return [
        Method("raw median, no centre correction (paper)", _paper_method),
        Method("raw + centre", _ranger_method(replace(nooff, denoise_mode="raw"))),
        Method("librealsense chain + centre", _realsense_method(nooff)),
        Method("full-frame chain + centre", _ranger_method(replace(nooff, denoise_mode="full_frame"))),
        Method("per-node + centre", _ranger_method(replace(nooff, denoise_mode="per_node"))),
        Method("per-node + centre + offset", _ranger_method(base)),
        Method(f"{default.denoise_mode} + centre + offset (default)", _ranger_method(default)),
        Method("  ablation: no spatial", _ranger_method(replace(base, denoise=replace(dn, spatial=False)))),
        Method("  ablation: no fill", _ranger_method(replace(base, denoise=replace(dn, fill=False)))),
        Method("  ablation: no temporal", _ranger_method(replace(base, denoise=replace(dn, temporal=False)))),
        Method("  ablation: no denoising (raw + centre + offset)", _ranger_method(replace(base, denoise_mode="raw"))),
    ]


@dataclass
class Errors:
    cam: list  # (distance, error, variance)
    tgt: list
    nees3: list
    times: list


def evaluate(methods: list[Method], seqs) -> dict[str, Errors]:
    out = {m.name: Errors([], [], [], []) for m in methods}
    for _scene, frames, intr, amap in seqs:
        anchors = {a: amap.position(a) for a in amap.ids}
        runs = {m.name: m.make(intr) for m in methods}
        last = None
        for f, observed in frames:
            motion = None
            if last is not None and 0 < f.stamp - last.stamp < 0.5:
                motion = f.camera_in_map.inverse() @ last.camera_in_map
            last = f
            for name, run in runs.items():
                ms, dt = run(f.depth_mm, observed, f.stamp, anchors, motion)
                _score(out[name], observed, ms)
                out[name].times.append(dt)
        for run in runs.values():
            if hasattr(run, "close"):
                run.close()
    return out


def _score(err: Errors, observed: list[Observed], ms: list) -> None:
    idx = [i for i, m in enumerate(ms) if m is not None]
    for i in idx:
        o, m = observed[i], ms[i]
        true = float(np.linalg.norm(o.truth_cam))
        e3 = m.position - o.truth_cam
        if o.kind == "anchor":
            rng = point_range(m.position, m.covariance)
            err.cam.append((true, rng.range - true, rng.variance))
        try:
            err.nees3.append((true, float(e3 @ np.linalg.solve(m.covariance, e3))))
        except np.linalg.LinAlgError:
            pass
    for i in idx:
        if observed[i].kind != "target":
            continue
        for j in idx:
            if observed[j].kind != "anchor":
                continue
            a, b = ms[i], ms[j]
            true = float(np.linalg.norm(observed[i].truth_cam - observed[j].truth_cam))
            rng = point_range(a.position, a.covariance, b.position, b.covariance)
            far = max(np.linalg.norm(observed[i].truth_cam), np.linalg.norm(observed[j].truth_cam))
            err.tgt.append((float(far), rng.range - true, rng.variance))


def summarise(errors: dict[str, Errors]) -> dict[str, dict[str, float]]:
    rows = {}
    for name, e in errors.items():
        row: dict[str, float] = {}
        for key, data in (("cam", e.cam), ("tgt", e.tgt)):
            a = np.array(data, float).reshape(-1, 3)
            for lo, hi in BINS:
                sel = a[(a[:, 0] >= lo) & (a[:, 0] < hi)]
                tag = f"{key}_rmse_{lo:g}-{hi:g}m"
                row[tag] = float(np.sqrt(np.mean(sel[:, 1] ** 2))) if len(sel) else float("nan")
                row[f"{key}_n_{lo:g}-{hi:g}m"] = int(len(sel))
            if len(a) and not name.startswith("raw median"):
                row[f"{key}_nees"] = float(np.mean(a[:, 1] ** 2 / a[:, 2]))
                for lo, hi in BINS:
                    sel = a[(a[:, 0] >= lo) & (a[:, 0] < hi)]
                    if len(sel):
                        row[f"{key}_nees_{lo:g}-{hi:g}m"] = float(np.mean(sel[:, 1] ** 2 / sel[:, 2]))
        n3 = np.array(e.nees3, float).reshape(-1, 2)
        if len(n3) and not name.startswith("raw median"):
            row["point_nees_per_dof"] = float(np.mean(n3[:, 1]) / 3.0)
        row["median_ms_per_frame"] = float(np.median(e.times) * 1e3)
        rows[name] = row
    return rows


def run(scenes=SCENES, segments: int = 3, length: int = 20) -> dict[str, dict[str, float]]:
    return summarise(evaluate(default_methods(), sequences(scenes, segments, length)))


def main() -> None:
    import json
    import sys

    scenes = sys.argv[1].split(",") if len(sys.argv) > 1 else SCENES
    res = run(scenes, segments=int(sys.argv[2]) if len(sys.argv) > 2 else 3)
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()


def timing(scene: str = "tunnel", frames: int = 30, nodes: int = 12) -> dict[str, dict[str, float]]:
    """CPU milliseconds per 848x480 frame: full-frame chain vs librealsense's, per-node path for `nodes` balls.

    CPU time of the calling thread (librealsense filters in it too), not wall time: the machines
    here are shared, and the wall clock counts other processes' turns.

    The per-node windows sit on the frame's detected balls, topped up with windows on random
    valid pixels to make `nodes`; "per-node ranging" adds the centre estimates to the filters.
    """
    from minebl_ros.core.denoise import DenoiseChain, NodeDenoiser

    sim, _ = load_scene(scene)
    intr = sim.intrinsics
    params = RangingParams()
    fb = intr.fx * params.baseline
    chain, nd, rs_chain = DenoiseChain(fb, params.denoise), NodeDenoiser(fb, params.denoise), RealSenseChain(intr)
    ranger = NodeRanger(params)
    rng = np.random.default_rng(0)
    t_full, t_rs, t_node, t_rang = [], [], [], []
    dets: list[tuple[float, float, float]] = []
    for k in range(frames):
        f = sim.frame(20 + k)
        depth = f.depth_mm.astype(np.float32) * np.float32(0.001)
        if k == 0:
            dets = [o.det for o in matched_detections(f)][:nodes]
            while len(dets) < nodes:
                dets.append((float(rng.uniform(20, intr.width - 20)), float(rng.uniform(20, intr.height - 20)), 3.0))
        t0 = time.thread_time()
        chain.process(depth)
        t1 = time.thread_time()
        nd.process(dets, depth)
        t2 = time.thread_time()
        ranger.measure(dets, depth, intr, f.stamp)
        t3 = time.thread_time()
        _, dt_rs = rs_chain.process(f.depth_mm)
        t_full.append(t1 - t0)
        t_node.append(t2 - t1)
        t_rang.append(t3 - t2)
        t_rs.append(dt_rs)
    rs_chain.close()
    rs_med = float(np.median(t_rs))

    def row(t: list[float]) -> dict[str, float]:
        a = np.array(t[3:])
        return {
            "median_ms": float(np.median(a) * 1e3),
            "p99_ms": float(np.percentile(a, 99) * 1e3),
            "ratio_vs_librealsense": float(np.median(a) / rs_med),
        }

    return {
        "librealsense chain (disparity, spatial, temporal, hole fill, depth)": row(t_rs),
        "full-frame chain (ours, bilateral spatial)": row(t_full),
        f"per-node filters, {nodes} nodes": row(t_node),
        f"per-node ranging (filters + centres), {nodes} nodes": row(t_rang),
    }


def bench() -> dict[str, dict]:
    """What `make bench` records: range errors per method and bin, and the filters' cost per frame."""
    return {"ranges": run(), "timing": timing()}


def _fmt(x: float, scale: float = 1.0) -> str:
    return "" if x != x else f"{x * scale:.3g}"


def markdown(res: dict) -> list[str]:
    """BENCHMARKS.md section for :func:`bench`'s figures."""
    rows, tm = res["ranges"], res["timing"]
    bins = [f"{lo:g}-{hi:g}m" for lo, hi in BINS]
    out = [
        "## Ranging at ball centres: raw depth, our denoising, librealsense's filters",
        "",
        "Same frames for every method: 3 runs of 20 consecutive 30 Hz frames in each of the six scenarios,",
        "the classical detector's detections matched to wholly visible balls. RMSE (cm) of the camera to",
        "anchor range and of the target to anchor range, by the true distance of the farther node;",
        "NEES: mean squared error over the reported variance (calibrated: 0.5 to 2). Targets: at most",
        "3 cm within 5 m, 10 cm within 10 m (the paper: below 10 and 25 cm).",
        "",
        "| method | "
        + " | ".join(f"camera {b}" for b in bins)
        + " | "
        + " | ".join(f"target {b}" for b in bins)
        + " | range NEES | target NEES | point NEES/dof | ms/frame |",
        "|---|" + "---|" * (2 * len(bins) + 4),
    ]
    for name, r in rows.items():
        cells = [_fmt(r.get(f"cam_rmse_{b}", float("nan")), 100) for b in bins]
        cells += [_fmt(r.get(f"tgt_rmse_{b}", float("nan")), 100) for b in bins]
        cells += [_fmt(r.get(k, float("nan"))) for k in ("cam_nees", "tgt_nees", "point_nees_per_dof")]
        cells.append(_fmt(r["median_ms_per_frame"]))
        out.append(f"| {name.strip()} | " + " | ".join(cells) + " |")
    any_row = next(iter(rows.values()))
    out += [
        "",
        "Samples per bin (camera ranges): "
        + ", ".join(f"{b}: {any_row.get(f'cam_n_{b}', 0)}" for b in bins)
        + "; (target ranges): "
        + ", ".join(f"{b}: {any_row.get(f'tgt_n_{b}', 0)}" for b in bins)
        + ".",
        "",
        "### Denoising cost per 848x480 frame (CPU ms of one thread; peer: librealsense's chain in pyrealsense2)",
        "",
        "| stage | median ms | p99 ms | ratio vs librealsense |",
        "|---|---|---|---|",
    ]
    for name, r in tm.items():
        out.append(f"| {name} | {r['median_ms']:.3g} | {r['p99_ms']:.3g} | {r['ratio_vs_librealsense']:.3g} |")
    out.append("")
    return out
