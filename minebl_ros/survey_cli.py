"""`minebl survey BAG [BAG ...] --params FILE --out new_map.yaml`: extend the anchor map from drives.

Runs the in-process pipeline of ``minebl eval --offline`` (the bag's frames through the classical
detector, :class:`~minebl_ros.offline.OfflinePipeline`'s ranging, identification and pose)
to collect each frame's camera pose and measured ball centres, hands them to
:func:`minebl_ros.core.survey.survey`, and writes a parameter file that ``--params`` accepts: the
old anchors unchanged, the well-determined new balls as ``S001``..., the distractors as
``distractor_positions`` (the ranging node's parameter), and the per-ball report as comments.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from minebl_ros.core.anchors import AnchorMap
from minebl_ros.core.arrays import skew
from minebl_ros.core.camera_model import CameraIntrinsics
from minebl_ros.core.errors import MineblError
from minebl_ros.core.survey import BallObservation, SurveyConfig, SurveyError, SurveyFrame, SurveyResult, survey
from minebl_ros.core.transforms import Transform


def frame_observations(pipe, dets: Sequence, depth_m: np.ndarray, intr: CameraIntrinsics, stamp: float, drive: int = 0):
    """One frame through ``pipe`` (an OfflinePipeline): its StepResult and SurveyFrame (None without a pose).

    ``dets``: the detector's detections (u, v, radius, ...). Each measured centre keeps the
    apparent radius of its detection (image radius times range over the focal length).
    """
    uvr = np.array([(d.u, d.v, d.radius) for d in dets], dtype=float).reshape(-1, 3)
    measured = pipe.measure(uvr, depth_m, intr, stamp)
    step = pipe.process(stamp, measured)
    if step.pose is None or not step.identification.ok or step.pose.camera_covariance is None:
        return step, None
    radius_at = {(round(float(u), 4), round(float(v), 4)): float(r) for u, v, r in uvr}
    balls = []
    for m, label in zip(measured, step.identification.labels, strict=True):
        r_px = radius_at.get((round(float(m.u), 4), round(float(m.v), 4)), float("nan"))
        radius_m = r_px * float(np.linalg.norm(m.position)) / intr.fx if math.isfinite(r_px) else float("nan")
        balls.append(BallObservation(np.asarray(m.position), np.asarray(m.covariance), label, radius_m))
    frame = SurveyFrame(stamp, step.pose.camera_in_map, np.asarray(step.pose.camera_covariance), tuple(balls), drive)
    return step, frame


def bag_frames(bag: Path, setup, drive: int = 0, config=None) -> list[SurveyFrame]:
    """The SurveyFrames of one bag (``setup``: an evaluate.OfflineSetup, as ``minebl eval --offline`` builds)."""
    from minebl_ros import offline
    from minebl_ros.bag.reader import iter_frames
    from minebl_ros.core.detection.classical import detect_nodes

    cfg = config if config is not None else offline.OfflineConfig()
    pipe = None
    out = []
    for f in iter_frames(bag):
        dets = [d for d in detect_nodes(f.color, cfg.detector) if d.score >= setup.min_score]
        dets = sorted(dets, key=lambda d: -d.score)[: setup.max_detections]
        if pipe is None:
            pipe = offline.OfflinePipeline(setup.anchors, setup.camera_in_base, setup.initial_pose, cfg, f.intrinsics)
        _, frame = frame_observations(
            pipe, dets, offline.depth_mm_to_m(f.depth_mm), f.intrinsics, f.stamp_ns * 1e-9, drive
        )
        if frame is not None:
            out.append(frame)
    return out


def camera_from_base(
    base_in_map: Transform, cov_base: np.ndarray, camera_in_base: Transform
) -> tuple[Transform, np.ndarray]:
    """Camera optical frame in map and its 6x6 covariance from /minebl/pose's base_link (inverse of
    :func:`~minebl_ros.core.pose.compose_base_pose`: d t_cam = d t_base - [l]_x d theta)."""
    cam = base_in_map @ camera_in_base
    G = np.eye(6)
    G[:3, 3:] = -skew(cam.translation - base_in_map.translation)
    P = G @ np.asarray(cov_base, dtype=float) @ G.T
    return cam, 0.5 * (P + P.T)


def live_frames(duration: float, anchors: AnchorMap, camera_in_base: Transform) -> list[SurveyFrame]:
    """SurveyFrames from the running pipeline's topics for ``duration`` s: /minebl/ranges (anchors and
    confirmed targets, camera frame) paired by stamp with /minebl/pose and /minebl/detections (radii).

    Only balls the ranging node publishes count, so a lamp that never becomes a target is not mapped.
    """
    from geometry_msgs.msg import PoseWithCovarianceStamped

    from minebl_msgs.msg import NodeDetectionArray, RangeArray
    from minebl_ros.launch.live import close_context, ros_context, spin_until
    from minebl_ros.ros import qos
    from minebl_ros.ros.convert import pose_to_transform, stamp_to_ns

    ctx, executor = ros_context()
    node = None
    ranges: dict[int, object] = {}
    poses: dict[int, object] = {}
    dets: dict[int, object] = {}
    fx = {"fx": 0.0}
    try:
        from rclpy.node import Node
        from sensor_msgs.msg import CameraInfo

        node = Node("minebl_survey", context=ctx)
        node.create_subscription(
            RangeArray, "/minebl/ranges", lambda m: ranges.update({stamp_to_ns(m.header.stamp): m}), qos.RELIABLE
        )
        node.create_subscription(
            PoseWithCovarianceStamped,
            "/minebl/pose",
            lambda m: poses.update({stamp_to_ns(m.header.stamp): m}),
            qos.RELIABLE,
        )
        node.create_subscription(
            NodeDetectionArray,
            "/minebl/detections",
            lambda m: dets.update({stamp_to_ns(m.header.stamp): m}),
            qos.RELIABLE,
        )
        node.create_subscription(
            CameraInfo, "/camera/camera/color/camera_info", lambda m: fx.update(fx=float(m.k[0])), qos.SENSOR
        )
        executor.add_node(node)
        print(
            f"survey: listening to /minebl/ranges, /minebl/pose and /minebl/detections for {duration:g} s", flush=True
        )
        try:
            spin_until(executor, lambda: False, duration)
        except KeyboardInterrupt:
            pass
    finally:
        close_context(ctx, executor, [node])
    ids = set(anchors.ids)
    out = []
    for stamp in sorted(set(ranges) & set(poses)):
        msg, pose = ranges[stamp], poses[stamp]
        try:
            base = pose_to_transform(pose.pose.pose)
        except ValueError:
            continue
        cam, P = camera_from_base(
            base, np.reshape(np.asarray(pose.pose.covariance, dtype=float), (6, 6)), camera_in_base
        )
        det = dets.get(stamp)
        radius_at = {} if det is None else {(round(d.u, 3), round(d.v, 3)): d.radius for d in det.detections}
        balls = []
        for n in msg.nodes:
            p = np.array([n.position.x, n.position.y, n.position.z])
            r_px = radius_at.get((round(n.u, 3), round(n.v, 3)), float("nan"))
            label = n.id if n.id in ids else None
            radius_m = r_px * float(np.linalg.norm(p)) / fx["fx"] if fx["fx"] > 0 else float("nan")
            balls.append(BallObservation(p, np.reshape(np.asarray(n.covariance, dtype=float), (3, 3)), label, radius_m))
        out.append(SurveyFrame(stamp * 1e-9, cam, P, tuple(balls)))
    return out


def report_lines(result: SurveyResult) -> list[str]:
    """The per-ball report (and the distractors), one line each."""
    lines = [
        f"{len(result.balls)} new balls ({sum(b.well_determined for b in result.balls)} well determined), "
        f"{len(result.distractors)} distractors, {len(result.moving)} moving tracks excluded, "
        f"from {result.frames} frames (error correlation factor {result.correlation:.2f})"
    ]
    for b in result.balls:
        x, y, z = b.position
        lines.append(
            f"{b.id}: ({x:.3f}, {y:.3f}, {z:.3f}) m  sigma {100 * b.sigma:.1f} cm  frames {b.frames}  "
            f"baseline {b.baseline_m:.1f} m  view angle {b.view_angle_deg:.1f} deg  "
            f"{'well determined' if b.well_determined else 'NOT well determined (not written)'}"
        )
    for i, d in enumerate(result.distractors):
        x, y, z = d.position
        lines.append(f"distractor {i + 1}: ({x:.3f}, {y:.3f}, {z:.3f}) m  frames {d.frames}  {d.reason}")
    for m in result.moving:
        lines.append(f"moving: {m.frames} frames at {m.speed:.2f} m/s (excluded)")
    return lines


def map_yaml(anchors: AnchorMap, result: SurveyResult, command: str = "") -> str:
    """A ROS parameter file (``/**``) with the extended map and the distractor positions."""
    ext = result.extended_map(anchors)
    ids = ", ".join(f'"{i}"' for i in ext.ids)
    pos = "\n".join(
        f"        {p[0]:.4f}, {p[1]:.4f}, {p[2]:.4f},  # {i}" for i, p in zip(ext.ids, ext.positions, strict=True)
    )
    dist = "\n".join(
        f"        {d.position[0]:.4f}, {d.position[1]:.4f}, {d.position[2]:.4f},  # distractor {k + 1}"
        for k, d in enumerate(result.distractors)
    )
    head = [f"# Written by minebl survey{(': ' + command) if command else ''}"]
    head += [f"# {line}" for line in report_lines(result)]
    body = [
        "/**:",
        "  ros__parameters:",
        f"    anchor_ids: [{ids}]",
        "    anchor_positions: [  # x, y, z per anchor",
        pos,
        "    ]",
        f"    anchor_radius: {anchors.radius}",
    ]
    if result.distractors:
        body += ["    distractor_positions: [  # x, y, z per distractor", dist, "    ]"]
    return "\n".join(head + body) + "\n"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="minebl survey", description=__doc__.split("\n\n")[0])
    p.add_argument("bags", nargs="*", help="bag directories of drives (each with some surveyed anchors in view)")
    p.add_argument("--live", action="store_true", help="survey from the running pipeline's topics instead of bags")
    p.add_argument("--duration", type=float, default=60.0, help="seconds to listen with --live")
    p.add_argument("--params", action="append", required=True, help="parameter file(s) with the anchor map to extend")
    p.add_argument("--out", required=True, help="map file to write (ROS parameter YAML)")
    p.add_argument("--max-sigma", type=float, default=0.02, help="well determined below this sigma (m)")
    p.add_argument("--scenario", default=None, help="scenario for the dock pose (default: the bag's)")
    return p


def run(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from minebl_ros.evaluate import offline_setup, replay_inputs
    from minebl_ros.replay import anchors_from_params, require_bag
    from minebl_ros.resources import node_params

    files = [Path(p) for p in args.params]
    for f in files:
        if not f.is_file():
            raise SurveyError(f"parameter file '{f}' does not exist")
    anchors = anchors_from_params(files)
    if anchors is None:
        raise SurveyError(f"no anchor_ids/anchor_positions in {', '.join(map(str, files))}: nothing to extend")
    out = Path(args.out)
    if out.exists() and out.is_dir():
        raise SurveyError(f"--out '{out}' is a directory; give a file name")
    cfg = SurveyConfig(max_sigma=args.max_sigma)
    frames: list[SurveyFrame] = []
    if args.live == bool(args.bags):
        raise SurveyError("give bags or --live (not both)")
    if args.live:
        if not (math.isfinite(args.duration) and args.duration > 0):
            raise SurveyError(f"--duration must be positive, got {args.duration}")
        from minebl_ros.launch.pipeline import default_param_files
        from minebl_ros.ros.params import DEFAULT_CAMERA_IN_BASE

        cib = node_params([default_param_files()[1], *files], "ranging_node").get(
            "camera_in_base", DEFAULT_CAMERA_IN_BASE
        )
        frames = live_frames(args.duration, anchors, Transform.from_xyzquat([float(x) for x in cib]))
        print(f"live: {len(frames)} frames with a pose")
    for drive, bag in enumerate(Path(b) for b in args.bags):
        inputs = replay_inputs(require_bag(bag), params=files)
        print(f"survey: {inputs.source.note()}", flush=True)
        setup = offline_setup(inputs, files, args.scenario)
        got = bag_frames(bag, replace(setup, anchors=anchors), drive)
        print(f"{bag}: {len(got)} frames with a pose")
        frames += got
    result = survey(frames, anchors, cfg)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(map_yaml(anchors, result, " ".join(["minebl survey", *sys.argv[2:]])))
    except OSError as exc:
        raise SurveyError(f"cannot write '{out}': {exc}") from exc
    print("\n".join(report_lines(result)))
    print(f"wrote {out}")
    return 0


def main(argv: Iterable[str] | None = None) -> int:
    args = build_parser().parse_args(list(argv) if argv is not None else None)
    try:
        return run(args)
    except MineblError as exc:  # one line, exit 1, as minebl's own subcommands (cli.EXIT_ERROR)
        print(f"minebl survey: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
