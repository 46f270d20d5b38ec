"""Record live topics to a rosbag2 MCAP bag without rosbag2: raw CDR subscriptions, rosbags' Writer.

Each connection is written with its message definition from our typestore (Jazzy types plus
minebl_msgs from the package's own .msg files), so ``ros2 bag info``, rosbags and Foxglove can
open the bag. Topics are found by graph discovery: named topics are subscribed as soon as they
appear; with no topics given, every topic that appears is recorded.

Crash-safe: the pending chunk is written out and the file flushed every ``flush_period`` seconds,
so a recorder killed mid-way (SIGKILL, power) loses at most that much; MCAP's index and
metadata.yaml are written only at a clean close, and :func:`reindex` (``minebl bag reindex BAG``)
rebuilds both from what the file holds, like ``ros2 bag reindex``.
"""

from __future__ import annotations

import shutil
import struct
import tempfile
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer

from minebl_ros.bag.types import typestore
from minebl_ros.core.errors import MineblError
from minebl_ros.ros import qos
from minebl_ros.ros.player import header_stamp_ns, message_class, topic_qos

SKIP_ALWAYS = ("/rosout", "/parameter_events")
"""Not recorded unless asked for by name."""


class RecorderError(MineblError, ValueError):
    """The output cannot be written (exists, or a type this install does not know)."""


def _bag_qos(profile: QoSProfile) -> Qos:
    return Qos(
        history=QosHistory.KEEP_LAST,
        depth=int(profile.depth),
        reliability=QosReliability.RELIABLE
        if profile.reliability == ReliabilityPolicy.RELIABLE
        else QosReliability.BEST_EFFORT,
        durability=QosDurability.TRANSIENT_LOCAL
        if profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
        else QosDurability.VOLATILE,
        deadline=QosTime(0, 0),
        lifespan=QosTime(0, 0),
        liveliness=QosLiveliness.SYSTEM_DEFAULT,
        liveliness_lease_duration=QosTime(0, 0),
        avoid_ros_namespace_conventions=False,
    )


class BagRecorder(Node):
    """Subscribes (raw) to topics as they appear and writes what arrives to ``out`` (MCAP).

    ``counts`` holds messages written per topic, ``receive_times`` the monotonic arrival time and
    header stamp (ns, None without a header) of each, for latency. Call :meth:`close` (or destroy_node)
    to finish the bag.
    """

    def __init__(
        self,
        out: Path,
        topics: Iterable[str] | None = None,
        discover_period: float = 0.2,
        flush_period: float = 1.0,
        **kwargs: Any,
    ) -> None:
        out = Path(out)
        if out.exists():
            raise RecorderError(f"output '{out}' exists; rosbag2 bags are written to a new directory")
        if not out.parent.exists():
            raise RecorderError(f"directory '{out.parent}' does not exist")
        super().__init__("minebl_recorder", **kwargs)
        self.out = out
        self.wanted = list(topics) if topics else None
        self._store = typestore()
        self._writer = Writer(self.out, version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        self._lock = threading.Lock()
        self._conns: dict[str, Any] = {}
        self._subs: dict[str, Any] = {}
        self.counts: dict[str, int] = {}
        self.receive_times: dict[str, list[tuple[float, int | None]]] = {}
        self.last_message = time.monotonic()
        self.skipped: dict[str, str] = {}
        self._closed = False
        self.discover()
        self._timer = self.create_timer(discover_period, self.discover)
        self.flushes = 0
        self._flush_timer = self.create_timer(flush_period, self.flush) if flush_period > 0 else None

    def discover(self) -> None:
        """Subscribe to wanted topics that have appeared in the graph since the last call."""
        for name, types in self.get_topic_names_and_types():
            if name in self._subs or name in self.skipped:
                continue
            if self.wanted is not None and name not in self.wanted:
                continue
            if self.wanted is None and name in SKIP_ALWAYS:
                continue
            msgtype = types[0]
            if msgtype not in self._store.fielddefs:
                self.skipped[name] = f"type {msgtype} is not in the typestore"
                self.get_logger().warning(f"not recording {name}: {self.skipped[name]}")
                continue
            try:
                cls = message_class(msgtype)
            except ValueError as exc:
                self.skipped[name] = str(exc)
                continue
            profile = self._offered_qos(name)
            with self._lock:
                self._conns[name] = self._writer.add_connection(
                    name, msgtype, typestore=self._store, offered_qos_profiles=[_bag_qos(profile)]
                )
            self.counts[name] = 0
            self.receive_times[name] = []
            self._subs[name] = self.create_subscription(
                cls, name, lambda data, topic=name: self._on_message(topic, data), profile, raw=True
            )

    def _offered_qos(self, topic: str) -> QoSProfile:
        """Best effort if any publisher offers only that (a reliable reader would not match it), latched
        when every publisher is transient local; else our default for the topic."""
        infos = self.get_publishers_info_by_topic(topic)
        base = topic_qos(topic)
        if not infos:
            return base
        reliable = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
        latched = all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
        if latched and reliable:
            return qos.LATCHED
        if not reliable:
            return qos.SENSOR
        return QoSProfile(depth=max(base.depth, 10), reliability=ReliabilityPolicy.RELIABLE)

    def _on_message(self, topic: str, data: bytes) -> None:
        now = self.get_clock().now().nanoseconds
        with self._lock:
            if self._closed:
                return
            self._writer.write(self._conns[topic], now, bytes(data))
            self.counts[topic] += 1
            self.receive_times[topic].append((time.monotonic(), header_stamp_ns(data)))
        self.last_message = time.monotonic()

    def flush(self) -> None:
        """Write the pending MCAP chunk to the file now (what a kill after this leaves readable)."""
        with self._lock:
            if self._closed:
                return
            storage = getattr(self._writer, "storage", None)
            chunk = getattr(storage, "chunk", None)
            if chunk is None or not hasattr(storage, "close_chunk"):  # another rosbags storage layout
                return
            if chunk.bio.tell() > 0:
                storage.close_chunk()
            storage.bio.flush()
            self.flushes += 1

    def matched(self, topics: Iterable[str]) -> bool:
        """True once every one of these topics is subscribed and matched to a publisher."""
        return all(t in self._subs and self._subs[t].get_publisher_count() > 0 for t in topics)

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._writer.close()

    def destroy_node(self) -> None:
        self.close()
        super().destroy_node()


@dataclass(frozen=True)
class ReindexResult:
    """What :func:`reindex` found: messages per topic, whether the file was cut short, and if it rebuilt."""

    counts: dict[str, int]
    truncated: bool
    rebuilt: bool

    @property
    def total(self) -> int:
        return sum(self.counts.values())


def _bag_opens(bag: Path) -> bool:
    from rosbags.rosbag2 import Reader

    try:
        with Reader(bag):
            return True
    except Exception:  # noqa: BLE001 - any reason it does not open means: rebuild
        return False


def reindex(bag: Path, force: bool = False) -> ReindexResult:
    """Rebuild a recorded MCAP bag's index and metadata.yaml from its records (a killed ``minebl record``).

    Reads the file record by record up to where it was cut off (an MCAP chunk half written when the
    recorder died is dropped whole), writes a complete bag with the same topics, types, QoS and
    messages into a temporary directory beside it and moves that into place. A bag that opens
    already is left alone unless ``force``. Raises RecorderError naming what is wrong.
    """
    from mcap.exceptions import McapError
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader
    from rosbags.rosbag2.metadata import parse_qos

    bag = Path(bag)
    if not bag.is_dir():
        raise RecorderError(f"'{bag}' is not a bag directory")
    files = sorted(bag.glob("*.mcap"))
    if len(files) != 1:
        raise RecorderError(f"'{bag}' holds {len(files)} .mcap files; reindex needs exactly one")
    if not force and (bag / "metadata.yaml").exists() and _bag_opens(bag):
        return ReindexResult(_counts(bag), truncated=False, rebuilt=False)
    store = typestore()
    tmp = Path(tempfile.mkdtemp(prefix=f".{bag.name}.reindex-", dir=bag.parent))
    out = tmp / bag.name
    schemas: dict[int, Schema] = {}
    chans: dict[int, Channel] = {}
    conns: dict[int, Any] = {}
    counts: dict[str, int] = {}
    truncated = False
    try:
        writer = Writer(out, version=9, storage_plugin=StoragePlugin.MCAP)
        writer.open()
        with files[0].open("rb") as f:
            try:
                for rec in StreamReader(f, validate_crcs=True).records:
                    if isinstance(rec, Schema):
                        schemas[rec.id] = rec
                    elif isinstance(rec, Channel):
                        chans[rec.id] = rec
                    elif isinstance(rec, Message):
                        conn = conns.get(rec.channel_id)
                        if conn is None:
                            conn = conns[rec.channel_id] = _connection(writer, store, chans, schemas, rec, parse_qos)
                        writer.write(conn, rec.log_time, rec.data)
                        counts[conn.topic] = counts.get(conn.topic, 0) + 1
            except (McapError, EOFError, struct.error, ValueError, KeyError) as exc:
                truncated = not isinstance(exc, KeyError)
                if isinstance(exc, KeyError):
                    raise RecorderError(f"'{files[0]}' has a message on channel {exc} that was never defined") from None
        writer.close()
        old = tmp / f"{bag.name}.old"
        bag.rename(old)
        out.rename(bag)
        shutil.rmtree(tmp, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return ReindexResult(counts, truncated=truncated, rebuilt=True)


def _connection(writer: Writer, store: Any, chans: dict, schemas: dict, msg: Any, parse_qos: Any) -> Any:
    """The new bag's connection for a message's channel (its type's definition from the recorded schema)."""
    ch = chans[msg.channel_id]
    schema = schemas.get(ch.schema_id)
    if schema is None:
        raise RecorderError(f"channel {ch.topic} refers to schema {ch.schema_id}, which the file does not hold")
    qos_text = ch.metadata.get("offered_qos_profiles", "")
    profiles = parse_qos(qos_text) if qos_text.strip() else []
    if schema.name in store.fielddefs:
        return writer.add_connection(ch.topic, schema.name, typestore=store, offered_qos_profiles=profiles)
    from rosbags.interfaces import MessageDefinitionFormat

    from minebl_ros.bag.types import parse_definition

    fmt = MessageDefinitionFormat.MSG if schema.encoding == "ros2msg" else MessageDefinitionFormat.IDL
    try:
        store.register(parse_definition(schema.name, schema.data.decode(), fmt))
    except Exception as exc:  # noqa: BLE001 - whatever the parser says, name the type
        raise RecorderError(f"{ch.topic}: type {schema.name} cannot be read from the file: {exc}") from None
    return writer.add_connection(ch.topic, schema.name, typestore=store, offered_qos_profiles=profiles)


def _counts(bag: Path) -> dict[str, int]:
    from rosbags.rosbag2 import Reader

    with Reader(bag) as r:
        return {c.topic: c.msgcount for c in r.connections}
