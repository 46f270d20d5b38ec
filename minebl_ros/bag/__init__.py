"""rosbag2 bags without rosbag2: a Jazzy + minebl_msgs typestore (rosbags), simulated bags, reading.

- :mod:`~minebl_ros.bag.types`: ``typestore()``, ``check_definition()`` / ``check_connection()``
  (a bag's recorded minebl_msgs definitions against ours), the error classes.
- :mod:`~minebl_ros.bag.topics`: topic names, types, frame ids and QoS of camera_node's topics.
- :mod:`~minebl_ros.bag.simbag`: ``write_sim_bag()`` (``minebl sim-bag``), also
  ``python -m minebl_ros.bag.simbag``.
- :mod:`~minebl_ros.bag.reader`: ``read_bag()``, ``bag_info()``, ``iter_frames()``, ``read_anchor_map()``.
- :mod:`~minebl_ros.bag.convert`: rosbags messages to and from the core's numpy types.
"""

from __future__ import annotations

from minebl_ros.bag.reader import (
    BagMessage,
    BagSummary,
    BagTruth,
    TopicSummary,
    bag_info,
    iter_frames,
    read_anchor_map,
    read_bag,
)
from minebl_ros.bag.types import BagError, BagTypeError, MessageDefinitionError, check_definition, typestore


def __getattr__(name: str):
    # Lazy, so `python -m minebl_ros.bag.simbag` does not import simbag twice.
    if name in ("write_sim_bag", "DEFAULT_START_NS", "load_anchor_map"):
        from minebl_ros.bag import simbag

        return getattr(simbag, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "DEFAULT_START_NS",
    "BagError",
    "BagMessage",
    "BagSummary",
    "BagTruth",
    "BagTypeError",
    "MessageDefinitionError",
    "TopicSummary",
    "bag_info",
    "load_anchor_map",
    "check_definition",
    "iter_frames",
    "read_anchor_map",
    "read_bag",
    "typestore",
    "write_sim_bag",
]
