"""Reading rosbag2 bags (MCAP, and sqlite3 where rosbags reads it) without rclpy.

- :func:`read_bag` yields ``(topic, msgtype, timestamp_ns, message)`` in log-time order, messages
  deserialised with the Jazzy + minebl_msgs typestore (or raw CDR bytes with ``raw=True``). The
  recorded definitions of the topics read are checked against ours first
  (:func:`minebl_ros.bag.types.check_connection`).
- :func:`bag_info` summarises a bag from its metadata: topics, types, counts, QoS, duration.
- :func:`iter_frames` pairs colour, aligned depth, camera_info (and infrared, ground truth) by
  header stamp into :class:`~minebl_ros.sources.base.CameraFrame` objects with core numpy types,
  for offline evaluation; :func:`read_anchor_map` returns the bag's anchor map.

Every problem with a bag (missing path, unknown format, corrupt or truncated file, undecodable
message, mismatching definition) raises :class:`BagError` (or its subclass from types.py for
definitions) with a one-line message naming the bag.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

from rosbags.interfaces import Connection, ConnectionExtRosbag2, Qos
from rosbags.rosbag2 import Reader
from rosbags.typesys.store import Typestore

from minebl_ros.bag import topics as T
from minebl_ros.bag.convert import (
    GroundTruthNode,
    TargetPosition,
    anchor_map_from_msg,
    camera_info_to_intrinsics,
    detections_from_msg,
    image_to_depth_mm,
    image_to_mono,
    image_to_rgb,
    pose_to_transform,
    stamp_ns,
    targets_from_msg,
)
from minebl_ros.bag.types import (
    BagError,
    BagTypeError,
    MessageDefinitionError,
    check_connection,
    register_missing,
    typestore,
)
from minebl_ros.core.anchors import AnchorMap
from minebl_ros.core.transforms import Transform
from minebl_ros.sources.base import CameraFrame


class BagMessage(NamedTuple):
    topic: str
    msgtype: str
    timestamp_ns: int  # log time (rosbag2 "recv" time; header stamp in simulated bags)
    msg: Any  # deserialised rosbags message, or bytes (CDR) with raw=True


@dataclass(frozen=True)
class TopicSummary:
    name: str
    msgtype: str
    count: int
    qos: tuple[Qos, ...] = ()


@dataclass(frozen=True)
class BagSummary:
    """What :func:`bag_info` reports; ``duration_ns`` is last minus first log time (0 for <= 1 message)."""

    path: Path
    storage: str
    files: tuple[Path, ...]
    size_bytes: int
    message_count: int
    start_ns: int
    end_ns: int
    topics: dict[str, TopicSummary]
    compression: str = ""
    custom_data: dict[str, str] = field(default_factory=dict)

    @property
    def duration_ns(self) -> int:
        return max(0, self.end_ns - self.start_ns) if self.message_count else 0

    @property
    def duration_s(self) -> float:
        return self.duration_ns * 1e-9

    @property
    def msgtypes(self) -> dict[str, str]:
        """topic -> message type."""
        return {t.name: t.msgtype for t in self.topics.values()}

    def count(self, topic: str) -> int:
        return self.topics[topic].count if topic in self.topics else 0

    def to_dict(self) -> dict[str, Any]:
        return {
            "path": str(self.path),
            "storage": self.storage,
            "size_bytes": self.size_bytes,
            "message_count": self.message_count,
            "start_ns": self.start_ns,
            "end_ns": self.end_ns,
            "duration_s": self.duration_s,
            "compression": self.compression,
            "topics": {
                t.name: {
                    "type": t.msgtype,
                    "count": t.count,
                    "qos": [
                        {"reliability": q.reliability.name.lower(), "durability": q.durability.name.lower()}
                        for q in t.qos
                    ],
                }
                for t in self.topics.values()
            },
            "custom_data": dict(self.custom_data),
        }

    def __str__(self) -> str:
        lines = [
            f"bag:       {self.path}",
            f"storage:   {self.storage}{f' ({self.compression})' if self.compression else ''},"
            f" {self.size_bytes / 1e6:.2f} MB",
            f"duration:  {self.duration_s:.3f} s, {self.message_count} messages",
            "topics:",
        ]
        width = max((len(n) for n in self.topics), default=0)
        for t in sorted(self.topics.values(), key=lambda x: x.name):
            qos = ", ".join(f"{q.reliability.name.lower()}/{q.durability.name.lower()}" for q in t.qos)
            lines.append(f"  {t.name:<{width}}  {t.count:6d}  {t.msgtype}{f'  [{qos}]' if qos else ''}")
        return "\n".join(lines)


# ---------------------------------------------------------------------------------------------


@contextmanager
def open_reader(path: Path | str) -> Iterator[Reader]:
    """An open rosbags Reader of a bag directory, .mcap or .db3 file; errors become BagError."""
    p = Path(path)
    if not p.exists():
        raise BagError(f"bag '{p}' does not exist")
    try:
        reader = Reader(p)
        reader.open()
    except Exception as exc:  # rosbags ReaderError, struct/zstd/sqlite errors on corrupt files
        raise BagError(f"cannot open bag '{p}': {_one_line(exc)}") from exc
    try:
        yield reader
    finally:
        try:
            reader.close()
        except Exception:  # noqa: BLE001 - closing a broken file must not hide the real error
            pass


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= 300 else text[:297] + "..."


def _select(reader: Reader, topics: Iterable[str] | None) -> list[Connection]:
    conns = list(reader.connections)
    if topics is None:
        return conns
    wanted = list(dict.fromkeys(topics))
    have = {c.topic for c in conns}
    missing = [t for t in wanted if t not in have]
    if missing:
        raise BagError(
            f"bag '{reader.path}' has no topic(s) {', '.join(missing)} (it has: {', '.join(sorted(have)) or 'none'})"
        )
    return [c for c in conns if c.topic in wanted]


def prepare_store(connections: list[Connection], store: Typestore | None = None, check: bool = True) -> Typestore:
    """Our typestore, checked against the connections' recorded definitions, plus their unknown types."""
    store = store if store is not None else typestore()
    if check:
        for conn in connections:
            check_connection(conn, store)
    register_missing(store, connections)
    unknown = sorted({c.msgtype for c in connections if c.msgtype not in store.fielddefs})
    if unknown:
        raise BagTypeError(
            f"message type(s) {', '.join(unknown)} are neither ROS 2 Jazzy nor minebl_msgs"
            " and the bag does not define them"
        )
    return store


def read_bag(
    path: Path | str,
    topics: Iterable[str] | None = None,
    *,
    start_ns: int | None = None,
    stop_ns: int | None = None,
    store: Typestore | None = None,
    check: bool = True,
    raw: bool = False,
) -> Iterator[BagMessage]:
    """Messages of ``topics`` (default all) with log time in [start_ns, stop_ns), in log-time order.

    Raises BagError when the bag cannot be read or lacks a requested topic, and
    MessageDefinitionError (checked before the first message) when a recorded definition differs.
    """
    with open_reader(path) as reader:
        conns = _select(reader, topics)
        if not conns:
            return
        st = prepare_store(conns, store, check)
        it = reader.messages(connections=conns, start=start_ns, stop=stop_ns)
        while True:
            try:
                conn, ts, data = next(it)
            except StopIteration:
                return
            except Exception as exc:
                raise BagError(f"bag '{path}' is corrupt or truncated: {_one_line(exc)}") from exc
            if raw:
                yield BagMessage(conn.topic, conn.msgtype, ts, bytes(data))
                continue
            try:
                msg = st.deserialize_cdr(data, conn.msgtype)
            except Exception as exc:
                raise BagError(
                    f"bag '{path}': cannot deserialise a {conn.msgtype} on {conn.topic} at t={ts} ns: {_one_line(exc)}"
                ) from exc
            yield BagMessage(conn.topic, conn.msgtype, ts, msg)


def bag_info(path: Path | str) -> BagSummary:
    """Topics, types, counts, QoS, duration and size of a bag, from its metadata and index."""
    p = Path(path)
    with open_reader(p) as reader:
        by_topic: dict[str, TopicSummary] = {}
        for conn in reader.connections:
            qos = tuple(conn.ext.offered_qos_profiles) if isinstance(conn.ext, ConnectionExtRosbag2) else ()
            prev = by_topic.get(conn.topic)
            if prev is None:
                by_topic[conn.topic] = TopicSummary(conn.topic, conn.msgtype, int(conn.msgcount), qos)
            else:
                by_topic[conn.topic] = TopicSummary(
                    conn.topic, prev.msgtype, prev.count + int(conn.msgcount), prev.qos or qos
                )
        count = int(reader.message_count)
        start = int(reader.start_time) if count else 0
        end = int(reader.end_time) - 1 if count else 0  # rosbags reports end as last + 1
        storage_obj = reader.storage
        files: list[Path]
        if p.is_dir():
            files = sorted(x for x in p.iterdir() if x.suffix in (".mcap", ".db3", ".zstd") or x.name.endswith(".zstd"))
            storage = _storage_id(p)
        else:
            files = [p]
            storage = {".mcap": "mcap", ".db3": "sqlite3"}.get(p.suffix, p.suffix.lstrip("."))
        meta = getattr(storage_obj, "metadata", None)
        custom = dict(getattr(meta, "custom", None) or {})
        compression = _compression(p, reader)
    size = sum(f.stat().st_size for f in files if f.is_file())
    return BagSummary(p, storage, tuple(files), size, count, start, end, by_topic, compression, custom)


def _storage_id(directory: Path) -> str:
    meta = directory / "metadata.yaml"
    try:
        import yaml

        info = yaml.safe_load(meta.read_text())["rosbag2_bagfile_information"]
        return str(info.get("storage_identifier", ""))
    except Exception:  # noqa: BLE001 - rosbags already parsed it; this is only for the label
        return ""


def _compression(path: Path, reader: Reader) -> str:
    mode, fmt = reader.compression_mode, reader.compression_format
    if mode and fmt:
        return f"{fmt} per {mode}"
    mcaps = [path] if path.suffix == ".mcap" else sorted(path.glob("*.mcap")) if path.is_dir() else []
    if mcaps:
        try:
            from mcap.reader import make_reader

            with mcaps[0].open("rb") as f:
                summary = make_reader(f).get_summary()
            kinds = sorted({c.compression for c in (summary.chunk_indexes if summary else [])} - {""})
            if kinds:
                return f"{'/'.join(kinds)} mcap chunks"
        except Exception:  # noqa: BLE001 - the label is informative only
            return ""
    return ""


# ---------------------------------------------------------------------------------------------
# Frames for offline evaluation


@dataclass(frozen=True, eq=False)
class BagTruth:
    """Ground truth recorded with a frame (None/empty where the bag has none at that stamp)."""

    base_in_map: Transform | None
    targets: tuple[TargetPosition, ...] = ()
    visible: tuple[GroundTruthNode, ...] = ()


@dataclass
class _Pending:
    stamp: int
    color: Any = None
    depth: Any = None
    infra: Any = None
    color_info: Any = None
    depth_info: Any = None
    pose: Any = None
    targets: Any = None
    detections: Any = None


_FRAME_SLOTS = {
    T.COLOR_IMAGE: "color",
    T.DEPTH_IMAGE: "depth",
    T.INFRA_IMAGE: "infra",
    T.COLOR_INFO: "color_info",
    T.DEPTH_INFO: "depth_info",
    T.GT_POSE: "pose",
    T.GT_TARGETS: "targets",
    T.GT_DETECTIONS: "detections",
}


def iter_frames(
    path: Path | str,
    *,
    slop_ns: int = 5_000_000,
    window_ns: int = 500_000_000,
    store: Typestore | None = None,
    remap: dict[str, str] | None = None,
) -> Iterator[CameraFrame]:
    """Colour + aligned depth frames of a bag as CameraFrame (stamp_ns = colour header stamp).

    Messages whose header stamps lie within ``slop_ns`` of a colour image's are grouped with it
    (aligned depth, infrared, camera_info, ground truth); a group is emitted once a header stamp
    ``window_ns`` past it has been read (header stamps only, never log time: a bag re-recorded
    later has log times far from its stamps). A colour image without depth is dropped. camera_info falls back
    to the latest seen. ``truth`` is a :class:`BagTruth` when the bag has ground truth at that
    stamp, else None. ``remap`` maps bag topics onto the names above (``--camera-ns``, ``--remap``).
    Raises BagError when the bag lacks the colour or depth topic.
    """
    remap = remap or {}
    with open_reader(path) as reader:
        have = {remap.get(c.topic, c.topic): c.topic for c in reader.connections}
    for needed in (T.COLOR_IMAGE, T.DEPTH_IMAGE):
        if needed not in have:
            raise BagError(f"bag '{path}' has no {needed} topic, so it holds no camera frames")
    wanted = [have[t] for t in _FRAME_SLOTS if t in have]
    as_slot = {have[t]: t for t in _FRAME_SLOTS if t in have}
    newest = None
    pending: dict[int, _Pending] = {}
    last_info: dict[str, Any] = {}
    last_emitted = -1

    def slot_for(stamp: int) -> _Pending:
        best = min(pending, key=lambda k: abs(k - stamp), default=None)
        if best is not None and abs(best - stamp) <= slop_ns:
            return pending[best]
        pending[stamp] = _Pending(stamp)
        return pending[stamp]

    def flush(before: int | None) -> Iterator[CameraFrame]:
        nonlocal last_emitted
        for key in sorted(pending):
            if before is not None and key >= before:
                break
            p = pending.pop(key)
            frame = _make_frame(p, last_info)
            if frame is not None and frame.stamp_ns > last_emitted:
                last_emitted = frame.stamp_ns
                yield frame

    for m in read_bag(path, wanted, store=store):
        stamp = stamp_ns(m.msg.header)
        slot = slot_for(stamp)
        name = _FRAME_SLOTS[as_slot[m.topic]]
        setattr(slot, name, m.msg)
        if name.endswith("_info"):
            last_info[name] = m.msg
        newest = stamp if newest is None else max(newest, stamp)
        yield from flush(newest - window_ns)
    yield from flush(None)


def _make_frame(p: _Pending, last_info: dict[str, Any]) -> CameraFrame | None:
    if p.color is None or p.depth is None:
        return None
    info = p.color_info or p.depth_info or last_info.get("color_info") or last_info.get("depth_info")
    if info is None:
        return None
    color = image_to_rgb(p.color)
    depth = image_to_depth_mm(p.depth)
    if depth.shape != color.shape[:2]:
        raise BagError(
            f"aligned depth {depth.shape[1]}x{depth.shape[0]} does not match colour"
            f" {color.shape[1]}x{color.shape[0]} at stamp {p.stamp} ns"
        )
    truth = None
    if p.pose is not None or p.targets is not None or p.detections is not None:
        truth = BagTruth(
            pose_to_transform(p.pose) if p.pose is not None else None,
            targets_from_msg(p.targets) if p.targets is not None else (),
            detections_from_msg(p.detections) if p.detections is not None else (),
        )
    return CameraFrame(
        stamp_ns=stamp_ns(p.color.header),
        color=color,
        depth_mm=depth,
        intrinsics=camera_info_to_intrinsics(info),
        infra=image_to_mono(p.infra) if p.infra is not None else None,
        truth=truth,
    )


def read_anchor_map(path: Path | str) -> AnchorMap | None:
    """The last anchor map on /minebl/anchors, or None when the bag has none (raises on an invalid map)."""
    with open_reader(path) as reader:
        if T.ANCHORS not in {c.topic for c in reader.connections}:
            return None
    last = None
    for m in read_bag(path, [T.ANCHORS]):
        last = m.msg
    return anchor_map_from_msg(last) if last is not None else None


__all__ = [
    "BagError",
    "BagMessage",
    "BagSummary",
    "BagTruth",
    "MessageDefinitionError",
    "TopicSummary",
    "bag_info",
    "iter_frames",
    "open_reader",
    "prepare_store",
    "read_anchor_map",
    "read_bag",
]
