"""Publish a rosbag2 bag's messages on live topics, paced by their recorded times (no rosbag2 wheel).

Messages go out as the recorded CDR bytes (rclpy publishes serialized data), so no conversion
happens on the way; each topic's message class comes from its recorded type name.
"""

from __future__ import annotations

import importlib
import threading
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from rclpy.node import Node
from rclpy.qos import QoSProfile
from rosbags.highlevel import AnyReader

from minebl_ros.bag.types import MessageDefinitionError, check_connection
from minebl_ros.ros import qos

CAMERA_PREFIX = "/camera/"
LATCHED_TOPICS = ("/minebl/anchors",)
PIPELINE_INPUTS = ("/camera/camera/color/image_raw", "/camera/camera/aligned_depth_to_color/image_raw")


class PlayerError(ValueError):
    """A bag that cannot be played: missing, unreadable, or with types this install does not have."""


def message_class(msgtype: str) -> type:
    """'sensor_msgs/msg/Image' -> the rclpy message class."""
    try:
        pkg, kind, name = msgtype.split("/")
        return getattr(importlib.import_module(f"{pkg}.{kind}"), name)
    except (ValueError, ImportError, AttributeError) as exc:
        raise PlayerError(f"message type '{msgtype}' is not available in this ROS install: {exc}") from exc


def topic_qos(topic: str) -> QoSProfile:
    if topic in LATCHED_TOPICS:
        return qos.LATCHED
    return qos.SENSOR if topic.startswith(CAMERA_PREFIX) else qos.RELIABLE


class BagPlayer(Node):
    """Plays one bag on a thread of its own; ``done`` is set when it finished (or was stopped)."""

    def __init__(
        self,
        bag: Path,
        rate: float = 1.0,
        loop: bool = False,
        topics: Iterable[str] | None = None,
        exclude: Iterable[str] = (),
        **kwargs: Any,
    ) -> None:
        super().__init__("minebl_player", **kwargs)
        if rate <= 0:
            raise PlayerError(f"rate must be positive, got {rate}")
        self.bag = Path(bag)
        if not self.bag.exists():
            raise PlayerError(f"bag '{self.bag}' does not exist")
        self.rate, self.loop = rate, loop
        self._reader = AnyReader([self.bag])
        try:
            self._reader.open()
        except Exception as exc:  # noqa: BLE001 - rosbags raises several types for unreadable bags
            raise PlayerError(f"cannot read bag '{self.bag}': {exc}") from exc
        wanted = set(topics) if topics else None
        skip = set(exclude)
        self._connections = [
            c for c in self._reader.connections if (wanted is None or c.topic in wanted) and c.topic not in skip
        ]
        if not self._connections:
            raise PlayerError(f"bag '{self.bag}' has none of the requested topics")
        for c in self._connections:
            try:
                check_connection(c)
            except MessageDefinitionError as exc:
                raise PlayerError(str(exc)) from exc
        self._pubs = {
            c.topic: self.create_publisher(message_class(c.msgtype), c.topic, topic_qos(c.topic))
            for c in self._connections
        }
        self.published = 0
        self.done = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def subscribed(self) -> bool:
        """True once every camera topic being played has a subscriber (the pipeline is up)."""
        cams = [p for t, p in self._pubs.items() if t in PIPELINE_INPUTS]
        return all(p.get_subscription_count() > 0 for p in cams)

    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                self._play_once()
                if not self.loop:
                    break
        finally:
            self.done.set()

    def _play_once(self) -> None:
        t_bag0 = None
        t_wall0 = time.monotonic()
        for conn, t_ns, raw in self._reader.messages(connections=self._connections):
            if self._stop.is_set() or not self.context.ok():
                return
            if t_bag0 is None:
                t_bag0 = t_ns
            due = t_wall0 + (t_ns - t_bag0) * 1e-9 / self.rate
            delay = due - time.monotonic()
            if delay > 0 and self._stop.wait(delay):
                return
            try:
                self._pubs[conn.topic].publish(bytes(raw))
            except Exception:  # noqa: BLE001 - publishers fail once SIGINT has shut the context
                if not self.context.ok():
                    return
                raise
            self.published += 1

    def destroy_node(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)
        self._reader.close()
        super().destroy_node()
