"""What replaying a bag the pipeline never wrote needs (ROS-free): where the anchor map comes from,
which bag topics stand for the pipeline's camera inputs, and where the ground truth comes from.

- Anchor map: ``--anchors FILE`` (a ROS parameter YAML with anchor_ids / anchor_positions, or a
  CSV survey export ``id,x,y,z[,sigma]`` with a header), else the ``--params`` files, else the
  bag's /minebl/anchors; :class:`AnchorSource` says which.
- Topics: ``--camera-ns /d455`` maps the bag's ``/d455/<stream>/...`` onto realsense-ros's
  ``/camera/camera/<stream>/...``; ``--remap FROM:=TO`` maps one topic. Both apply to the player
  (what it publishes on) and to the offline reader (what it reads as colour and depth).
- Ground truth: ``--truth-topic`` (PoseStamped, PoseWithCovarianceStamped, Odometry, or a TF child
  frame with ``--truth-frame``) or ``--truth-file`` (CSV ``stamp_ns,x,y,z[,qx,qy,qz,qw]``).
"""

from __future__ import annotations

import csv
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from minebl_ros.bag import topics as T
from minebl_ros.core.anchors import AnchorMap
from minebl_ros.core.errors import MineblError

REALSENSE_NS = "/camera/camera"
"""The camera namespace the nodes subscribe under (realsense-ros 4.x: namespace camera, name camera)."""


class ReplayInputError(MineblError, ValueError):
    """An anchor file, remap, truth topic or truth file that cannot be used: the message names the fault."""


# ---------------------------------------------------------------------------------------------
# Anchor map


@dataclass(frozen=True)
class AnchorSource:
    anchors: AnchorMap
    origin: str  # "FILE (csv)", "--params FILE", "the bag's /minebl/anchors"

    def note(self) -> str:
        return f"anchor map: {len(self.anchors)} anchors from {self.origin}"


def anchors_from_params(files: Sequence[Path]) -> AnchorMap | None:
    """The anchor map a pose_solver_node would get from these parameter files (later files win)."""
    from minebl_ros.resources import ParamFileError, node_params

    try:
        params = node_params(files, "pose_solver_node")
    except ParamFileError as exc:
        raise ReplayInputError(str(exc)) from None
    ids, flat = params.get("anchor_ids"), params.get("anchor_positions")
    if ids is None and flat is None:
        return None
    where = f"parameter files {', '.join(str(f) for f in files)}"
    return _map(ids or [], flat or [], params.get("anchor_radius"), where)


def _map(ids: Sequence[Any], flat: Sequence[Any], radius: Any, where: str) -> AnchorMap:
    from minebl_ros.core.anchors import DEFAULT_RADIUS, AnchorMapError

    try:
        return AnchorMap.from_flat([str(i) for i in ids], flat, radius=float(radius or DEFAULT_RADIUS))
    except (AnchorMapError, TypeError, ValueError) as exc:
        raise ReplayInputError(f"anchor map in {where} is invalid: {exc}") from None


def load_anchor_file(path: Path) -> AnchorMap:
    """An anchor map from a parameter YAML (anchor_ids, anchor_positions[, anchor_radius]) or a CSV
    survey export: a header row naming id, x, y, z (sigma optional and not used), one anchor a row."""
    path = Path(path)
    if not path.is_file():
        raise ReplayInputError(f"anchor file '{path}' does not exist")
    if path.suffix.lower() in (".yaml", ".yml"):
        amap = anchors_from_params([path])
        if amap is None:
            raise ReplayInputError(f"anchor file '{path}' sets no anchor_ids / anchor_positions")
        return amap
    rows = list(csv.reader(line for line in path.read_text().splitlines() if line.strip()))
    if not rows:
        raise ReplayInputError(f"anchor file '{path}' is empty")
    header = [h.strip().lower() for h in rows[0]]
    missing = [k for k in ("id", "x", "y", "z") if k not in header]
    if missing:
        raise ReplayInputError(
            f"anchor file '{path}': the header must name id,x,y,z[,sigma] (missing {', '.join(missing)})"
        )
    col = {k: header.index(k) for k in ("id", "x", "y", "z")}
    ids, flat = [], []
    for n, row in enumerate(rows[1:], start=2):
        try:
            ids.append(row[col["id"]].strip())
            flat += [float(row[col[k]]) for k in ("x", "y", "z")]
        except (IndexError, ValueError):
            raise ReplayInputError(f"anchor file '{path}' line {n}: expected id,x,y,z numbers, got {row}") from None
    return _map(ids, flat, None, f"'{path}'")


def require_bag(bag: Path) -> Path:
    """The bag path, checked to exist before anything reads it."""
    if not Path(bag).exists():
        raise ReplayInputError(f"bag '{bag}' does not exist")
    return Path(bag)


def anchor_map_yaml(amap: AnchorMap) -> str:
    """A parameter file that sets this anchor map for every node."""
    params = {
        "anchor_ids": list(amap.ids),
        "anchor_positions": [float(x) for x in amap.positions.reshape(-1)],
        "anchor_radius": float(amap.radius),
    }
    return yaml.safe_dump({"/**": {"ros__parameters": params}})


def choose_anchors(anchor_file: Path | None, params: Sequence[Path] | None, bag_map: Any) -> AnchorSource:
    """--anchors FILE, else the --params files' map, else the bag's map (a callable, read only if needed)."""
    if anchor_file is not None:
        return AnchorSource(load_anchor_file(anchor_file), f"'{anchor_file}'")
    if params:
        amap = anchors_from_params(params)
        if amap is not None:
            return AnchorSource(amap, f"--params {', '.join(str(p) for p in params)}")
    amap = bag_map()
    if amap is None:
        raise ReplayInputError(
            "no anchor map: pass --anchors FILE (YAML or CSV id,x,y,z) or --params with anchor_ids and"
            " anchor_positions (the bag has no /minebl/anchors either)"
        )
    return AnchorSource(amap, "the bag's /minebl/anchors (no --anchors or --params map given)")


# ---------------------------------------------------------------------------------------------
# Topic remapping


def parse_remaps(items: Iterable[str] | None) -> dict[str, str]:
    """['/a:=/b', ...] -> {'/a': '/b'} (bag topic -> the topic the pipeline reads)."""
    out: dict[str, str] = {}
    for item in items or ():
        src, sep, dst = item.partition(":=")
        if not sep or not src.startswith("/") or not dst.startswith("/"):
            raise ReplayInputError(f"remap '{item}' is not FROM:=TO with absolute topic names")
        out[src] = dst
    return out


def camera_remaps(bag_topics: Iterable[str], camera_ns: str | None) -> dict[str, str]:
    """Bag topics under camera_ns moved under /camera/camera ('/d455/color/image_raw' ->
    '/camera/camera/color/image_raw'); empty when camera_ns is None or already realsense-ros's."""
    if not camera_ns:
        return {}
    ns = "/" + camera_ns.strip("/")
    if ns == REALSENSE_NS:
        return {}
    return {t: REALSENSE_NS + t[len(ns) :] for t in bag_topics if t.startswith(ns + "/")}


def topic_map(bag_topics: Iterable[str], camera_ns: str | None, remaps: Iterable[str] | None) -> dict[str, str]:
    """Every remap for a bag: camera namespace first, explicit --remap entries over it."""
    topics = list(bag_topics)
    mapping = {**camera_remaps(topics, camera_ns), **parse_remaps(remaps)}
    unknown = [s for s in parse_remaps(remaps) if s not in topics]
    if unknown:
        raise ReplayInputError(f"remap source(s) {', '.join(unknown)} are not topics of the bag")
    return mapping


def bag_topic_for(mapping: dict[str, str], pipeline_topic: str) -> str:
    """The bag topic that plays as pipeline_topic (itself when nothing is remapped onto it)."""
    for src, dst in mapping.items():
        if dst == pipeline_topic:
            return src
    return pipeline_topic


def require_camera(bag: Path, bag_topics: Iterable[str], mapping: dict[str, str]) -> None:
    """Raise naming what is missing when the bag (after remapping) has no colour or aligned depth."""
    have = {mapping.get(t, t) for t in bag_topics}
    missing = [t for t in (T.COLOR_IMAGE, T.DEPTH_IMAGE) if t not in have]
    if missing:
        hint = sorted(t for t in bag_topics if t.endswith("/image_raw") or t.endswith("image_rect_raw"))
        raise ReplayInputError(
            f"bag '{bag}' has no {' and no '.join(missing)}: nothing to replay"
            f" (its image topics: {', '.join(hint) or 'none'}; use --camera-ns NS or --remap FROM:=TO)"
        )


# ---------------------------------------------------------------------------------------------
# Ground truth


POSE_TYPES = (
    "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/PoseWithCovarianceStamped",
    "nav_msgs/msg/Odometry",
)
TF_TYPE = "tf2_msgs/msg/TFMessage"


@dataclass(frozen=True)
class TruthSample:
    stamp_ns: int
    xyzquat: tuple[float, ...]  # x y z qx qy qz qw (base in map)


def truth_from_topic(
    bag: Path, topic: str, child_frame: str | None = None, map_frame: str = T.MAP_FRAME
) -> list[TruthSample]:
    """Ground-truth poses from a bag topic, stamped by header (PoseStamped, PoseWithCovarianceStamped,
    Odometry's pose, or TFMessage's transforms from map_frame to child_frame)."""
    from minebl_ros.bag.reader import bag_info, read_bag

    info = bag_info(bag)
    if topic not in info.topics:
        raise ReplayInputError(f"bag '{bag}' has no truth topic {topic} (it has: {', '.join(sorted(info.topics))})")
    msgtype = info.topics[topic].msgtype
    out: list[TruthSample] = []
    if msgtype in POSE_TYPES:
        for m in read_bag(bag, [topic], check=False):
            pose = m.msg.pose
            pose = getattr(pose, "pose", pose)
            out.append(TruthSample(_stamp(m.msg.header), _xyzquat(pose.position, pose.orientation)))
    elif msgtype == TF_TYPE:
        if not child_frame:
            raise ReplayInputError(f"truth topic {topic} is TF: name the robot's frame with --truth-frame")
        parents = set()
        for m in read_bag(bag, [topic], check=False):
            for tf in m.msg.transforms:
                if tf.child_frame_id.lstrip("/") != child_frame.lstrip("/"):
                    continue
                parents.add(tf.header.frame_id)
                if tf.header.frame_id.lstrip("/") == map_frame:
                    t = tf.transform
                    out.append(TruthSample(_stamp(tf.header), _xyzquat(t.translation, t.rotation)))
        if not out:
            got = f" (its parent there: {', '.join(sorted(parents))})" if parents else ""
            raise ReplayInputError(f"truth topic {topic} has no transform {map_frame} -> {child_frame}{got}")
    else:
        raise ReplayInputError(
            f"truth topic {topic} is {msgtype}; expected one of {', '.join(POSE_TYPES)} or {TF_TYPE}"
        )
    if not out:
        raise ReplayInputError(f"truth topic {topic} holds no messages")
    return sorted(out, key=lambda s: s.stamp_ns)


def truth_from_csv(path: Path) -> list[TruthSample]:
    """Ground truth from a CSV with a header: stamp_ns,x,y,z[,qx,qy,qz,qw] (identity rotation if absent)."""
    path = Path(path)
    if not path.is_file():
        raise ReplayInputError(f"truth file '{path}' does not exist")
    rows = list(csv.reader(line for line in path.read_text().splitlines() if line.strip()))
    header = [h.strip().lower() for h in rows[0]] if rows else []
    if header[:4] != ["stamp_ns", "x", "y", "z"]:
        raise ReplayInputError(f"truth file '{path}': the header must be stamp_ns,x,y,z[,qx,qy,qz,qw], got {header}")
    with_q = header[4:8] == ["qx", "qy", "qz", "qw"]
    out = []
    for n, row in enumerate(rows[1:], start=2):
        try:
            stamp = int(row[0])
            vals = [float(v) for v in row[1 : 8 if with_q else 4]]
        except (IndexError, ValueError):
            raise ReplayInputError(f"truth file '{path}' line {n}: expected {','.join(header)}, got {row}") from None
        if len(vals) != (7 if with_q else 3) or not np.all(np.isfinite(vals)):
            raise ReplayInputError(f"truth file '{path}' line {n}: values missing or not finite: {row}")
        out.append(TruthSample(stamp, tuple(vals) if with_q else (*vals, 0.0, 0.0, 0.0, 1.0)))
    if not out:
        raise ReplayInputError(f"truth file '{path}' has no rows")
    return sorted(out, key=lambda s: s.stamp_ns)


def _stamp(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _xyzquat(p: Any, q: Any) -> tuple[float, ...]:
    return (float(p.x), float(p.y), float(p.z), float(q.x), float(q.y), float(q.z), float(q.w))
