"""Publish a rosbag2 bag's messages on live topics, paced by their recorded times (no rosbag2 wheel).

Messages go out as the recorded CDR bytes (rclpy publishes serialized data), so no conversion
happens on the way; each topic's message class comes from its recorded type name and its QoS from
what the bag recorded the publisher offering (our defaults where the bag has none). With
``clock=True`` the bag's time goes out on /clock for nodes running with use_sim_time.

A topic whose type this install has no message class for (tf2_msgs has no wheel here; vendors'
types such as realsense2_camera_msgs) is skipped and named in ``skipped``, never refusing the bag:
rclpy needs generated type support to publish, which a recorded definition does not give.
``remap`` publishes bag topics under other names (``--camera-ns``, ``--remap``). /minebl/anchors
is played only when asked (``with_anchors`` or named in ``topics``): the running pose solver's map
is the one in force, and a second latched map would contradict it.

``wait_for="/minebl/ranges"`` (what ``minebl eval`` and ``demo --bag`` use) never lets the player
run ahead of the pipeline: before the next colour frame it waits (up to ``wait_s``) for the
ranging node's output stamped with the previous one, with /clock held still meanwhile, so on the
bag's clock a replay at any rate, on any load, gives every frame the same treatment as at 1x.
"""

from __future__ import annotations

import importlib
import sys
import threading
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosbags.highlevel import AnyReader

from minebl_ros.bag.types import MessageDefinitionError, check_connection
from minebl_ros.core.errors import MineblError
from minebl_ros.ros import qos

CAMERA_PREFIX = "/camera/"
LATCHED_TOPICS = ("/minebl/anchors",)
"""Latched topics played only when asked (--with-anchors or --topics): the pose solver owns the map."""
STATIC_TOPICS = ("/tf_static",)
"""Latched topics always played, whatever the window: a robot's mount is recorded once, at the start."""
PIPELINE_INPUTS = (
    "/camera/camera/color/image_raw",
    "/camera/camera/aligned_depth_to_color/image_raw",
    "/camera/camera/aligned_depth_to_color/camera_info",
)
COLOR_TOPIC = PIPELINE_INPUTS[0]
CLOCK_PERIOD_S = 0.01
"""/clock is published at least this often (wall time) while waiting for the next message."""


class PlayerError(MineblError, ValueError):
    """A bag that cannot be played: missing, unreadable, or with types this install does not have."""


def message_class(msgtype: str) -> type:
    """'sensor_msgs/msg/Image' -> the rclpy message class."""
    try:
        pkg, kind, name = msgtype.split("/")
        return getattr(importlib.import_module(f"{pkg}.{kind}"), name)
    except (ValueError, ImportError, AttributeError) as exc:
        raise PlayerError(f"message type '{msgtype}' is not available in this ROS install: {exc}") from exc


def topic_qos(topic: str) -> QoSProfile:
    if topic in LATCHED_TOPICS or topic in STATIC_TOPICS:
        return qos.LATCHED
    return qos.SENSOR if topic.startswith(CAMERA_PREFIX) else qos.RELIABLE


def recorded_qos(qos_list) -> QoSProfile | None:
    """The rclpy profile of the first QoS a bag recorded for a topic (rosbags Qos), None when there is none."""
    if not qos_list:
        return None
    q = qos_list[0]
    depth = int(getattr(q, "depth", 0) or 0)
    reliable = getattr(q.reliability, "name", "") != "BEST_EFFORT"
    latched = getattr(q.durability, "name", "") == "TRANSIENT_LOCAL"
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=max(depth, 1 if latched else 5),
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


def header_stamp_ns(raw: bytes) -> int | None:
    """Header stamp of a CDR message that starts with std_msgs/Header (None when too short)."""
    if len(raw) < 12:
        return None
    order = "little" if raw[1] == 1 else "big"
    return int.from_bytes(raw[4:8], order, signed=True) * 1_000_000_000 + int.from_bytes(raw[8:12], order)


class BagPlayer(Node):
    """Plays one bag on a thread of its own; ``done`` is set when it finished (or was stopped)."""

    def __init__(
        self,
        bag: Path,
        rate: float = 1.0,
        loop: bool = False,
        topics: Iterable[str] | None = None,
        exclude: Iterable[str] = (),
        clock: bool = False,
        start: float = 0.0,
        duration: float | None = None,
        progress: bool = False,
        remap: dict[str, str] | None = None,
        with_anchors: bool = False,
        wait_for: str | None = None,
        wait_s: float = 2.0,
        **kwargs: Any,
    ) -> None:
        if rate <= 0:
            raise PlayerError(f"rate must be positive, got {rate}")
        if start < 0:
            raise PlayerError(f"start must not be negative, got {start}")
        if duration is not None and duration <= 0:
            raise PlayerError(f"duration must be positive, got {duration}")
        super().__init__("minebl_player", **kwargs)
        self.bag = Path(bag)
        if not self.bag.exists():
            raise PlayerError(f"bag '{self.bag}' does not exist")
        self.rate, self.loop = rate, loop
        self.start_s, self.duration_s, self.progress = start, duration, progress
        self._reader = AnyReader([self.bag])
        try:
            self._reader.open()
        except Exception as exc:  # noqa: BLE001 - rosbags raises several types for unreadable bags
            raise PlayerError(f"cannot read bag '{self.bag}': {exc}") from exc
        wanted = set(topics) if topics else None
        skip = set(exclude)
        if wanted is None and not with_anchors:
            skip |= set(LATCHED_TOPICS)
        self.remap = dict(remap or {})
        self._connections = [
            c for c in self._reader.connections if (wanted is None or c.topic in wanted) and c.topic not in skip
        ]
        if not self._connections:
            raise PlayerError(f"bag '{self.bag}' has none of the requested topics")
        self.skipped: dict[str, str] = {}
        """Bag topic -> message type, for the topics left out because this install lacks the type."""
        classes = {}
        for c in self._connections:
            try:
                check_connection(c)
            except MessageDefinitionError as exc:
                raise PlayerError(str(exc)) from exc
            try:
                classes[c.topic] = message_class(c.msgtype)
            except PlayerError:
                self.skipped[c.topic] = c.msgtype
        self._connections = [c for c in self._connections if c.topic not in self.skipped]
        if not self._connections:
            raise PlayerError(f"bag '{self.bag}': no topic to play ({self.skipped_note()})")
        self._out = {c.topic: self.remap.get(c.topic, c.topic) for c in self._connections}
        from minebl_ros.bag.reader import BagError, bag_info

        try:
            recorded = {t.name: recorded_qos(t.qos) for t in bag_info(self.bag).topics.values()}
        except BagError:
            recorded = {}
        self.qos = {c.topic: recorded.get(c.topic) or topic_qos(self._out[c.topic]) for c in self._connections}
        self._pubs = {
            c.topic: self.create_publisher(classes[c.topic], self._out[c.topic], self.qos[c.topic])
            for c in self._connections
        }
        self._clock_pub = None
        if clock:
            from rosgraph_msgs.msg import Clock

            self._clock_pub = self.create_publisher(Clock, "/clock", QoSProfile(depth=10))
            self._clock_cls = Clock
        t0 = self._reader.start_time
        self._window = (
            t0 + int(start * 1e9),
            None if duration is None else t0 + int((start + duration) * 1e9),
        )
        self.total = sum(c.msgcount for c in self._connections)
        span = self._reader.end_time - t0
        if (start > 0 or duration is not None) and span > 0:
            # Progress of a window: its share of the bag's messages, assuming an even rate.
            covered = (min(start + (duration or span * 1e-9), span * 1e-9) - min(start, span * 1e-9)) / (span * 1e-9)
            self.total = max(1, round(self.total * covered))
        self.published = 0
        self.published_by_topic: dict[str, int] = {c.topic: 0 for c in self._connections}
        self.frame_times: dict[int, float] = {}
        """Header stamp (ns) of each colour image played -> monotonic time it was published."""
        self.bag_time_ns: int | None = None
        self.waited_out = 0
        """Frames whose output did not come within wait_s (wait_for only)."""
        self._wait_s = wait_s
        self._answered = threading.Condition()
        self._answered_ns = -(2**62)
        if wait_for is not None:
            from minebl_msgs.msg import RangeArray

            self.create_subscription(RangeArray, wait_for, self._on_answer, qos.RELIABLE, raw=True)
        self._waiting = wait_for is not None
        self.done = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def skipped_note(self) -> str:
        """One line naming the topics left out for want of their message type ('' when none)."""
        if not self.skipped:
            return ""
        names = ", ".join(f"{t} ({m})" for t, m in sorted(self.skipped.items()))
        return f"not played, this install has no message type for: {names}"

    def subscribed(self) -> bool:
        """True once every camera topic being played has a subscriber (the pipeline is up)."""
        cams = [p for t, p in self._pubs.items() if self._out[t] in PIPELINE_INPUTS]
        return all(p.get_subscription_count() > 0 for p in cams)

    def start(self) -> None:
        self._thread.start()

    def _on_answer(self, raw: bytes) -> None:
        stamp = header_stamp_ns(bytes(raw))
        if stamp is not None:
            with self._answered:
                self._answered_ns = max(self._answered_ns, stamp)
                self._answered.notify_all()

    def _wait_answer(self, stamp: int) -> float:
        """Wait until the pipeline's output for the frame stamped ``stamp`` arrived; the seconds waited."""
        t0 = time.monotonic()
        with self._answered:
            ok = self._answered.wait_for(
                lambda: self._answered_ns >= stamp or self._stop.is_set() or not self.context.ok(), self._wait_s
            )
        if not ok:
            self.waited_out += 1
        return time.monotonic() - t0

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                self._play_once()
                if not self.loop:
                    break
        finally:
            self.done.set()

    def _publish_clock(self, t_ns: int) -> None:
        self.bag_time_ns = t_ns
        if self._clock_pub is not None:
            msg = self._clock_cls()
            msg.clock.sec, msg.clock.nanosec = divmod(int(t_ns), 1_000_000_000)
            self._clock_pub.publish(msg)

    def _wait_until(self, due: float, t_bag0: int, t_wall0: float) -> bool:
        """Sleep until due (monotonic), ticking /clock; True when stopped meanwhile."""
        while True:
            delay = due - time.monotonic()
            if delay <= 0:
                return False
            if self._clock_pub is None:
                return self._stop.wait(delay)
            if self._stop.wait(min(delay, CLOCK_PERIOD_S)):
                return True
            self._publish_clock(t_bag0 + int((time.monotonic() - t_wall0) * self.rate * 1e9))

    def _play_once(self) -> None:
        t_bag0 = None
        t_wall0 = time.monotonic()
        lo, hi = self._window
        bar = _Progress(self.total, self.progress)
        last_frame = None
        try:
            for conn, t_ns, raw in self._reader.messages(connections=self._connections):
                if self._stop.is_set() or not self.context.ok():
                    return
                latched = self._out[conn.topic] in LATCHED_TOPICS or self._out[conn.topic] in STATIC_TOPICS
                if not latched and (t_ns < lo or (hi is not None and t_ns >= hi)):
                    if hi is not None and t_ns >= hi:
                        break
                    continue
                if t_bag0 is None:
                    t_bag0 = max(t_ns, lo)
                is_frame = self._out[conn.topic] == COLOR_TOPIC
                if self._waiting and is_frame and last_frame is not None:
                    # The clock stays at the previous message meanwhile; the schedule moves on by the wait.
                    t_wall0 += self._wait_answer(last_frame)
                due = t_wall0 + (max(t_ns, t_bag0) - t_bag0) * 1e-9 / self.rate
                if self._wait_until(due, t_bag0, t_wall0):
                    return
                data = bytes(raw)
                try:
                    self._publish_clock(max(t_ns, t_bag0))
                    self._pubs[conn.topic].publish(data)
                except Exception:  # noqa: BLE001 - publishers fail once SIGINT has shut the context
                    if not self.context.ok():
                        return
                    raise
                if is_frame:
                    stamp = header_stamp_ns(data)
                    if stamp is not None:
                        self.frame_times[stamp] = time.monotonic()
                        last_frame = stamp
                self.published += 1
                self.published_by_topic[conn.topic] += 1
                bar.update(self.published, (max(t_ns, t_bag0) - t_bag0) * 1e-9)
        finally:
            bar.close()

    def destroy_node(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)
        self._reader.close()
        super().destroy_node()


class _Progress:
    """tqdm on a terminal; otherwise a plain line every 10 % of the messages."""

    def __init__(self, total: int, enabled: bool) -> None:
        self.total, self.enabled = total, enabled
        self._bar = None
        self._next = 0.1
        if enabled and sys.stdout.isatty():
            from tqdm import tqdm

            self._bar = tqdm(total=total, unit="msg", desc="play", leave=True)

    def update(self, n: int, bag_s: float) -> None:
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.update(n - self._bar.n)
        elif self.total and n / self.total >= self._next:
            print(f"play: {n}/~{self.total} messages, {bag_s:.1f} s of bag time", flush=True)
            while n / self.total >= self._next:
                self._next += 0.1

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
