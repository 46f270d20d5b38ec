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

import importlib
from typing import TYPE_CHECKING

if TYPE_CHECKING:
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
    from minebl_ros.bag.simbag import DEFAULT_START_NS, load_anchor_map, write_sim_bag
    from minebl_ros.bag.types import BagError, BagTypeError, MessageDefinitionError, check_definition, typestore

# Every name is imported on first use (PEP 562): the nodes import minebl_ros.bag.convert (image
# decoding) and must not pay for rosbags and the bag reader (about 0.3 s a start) they never use;
# and `python -m minebl_ros.bag.simbag` does not import simbag twice.
_READER = ("BagMessage", "BagSummary", "BagTruth", "TopicSummary")
_READER += ("bag_info", "iter_frames", "read_anchor_map", "read_bag")
_TYPES = ("BagError", "BagTypeError", "MessageDefinitionError", "check_definition", "typestore")
_SIMBAG = ("write_sim_bag", "DEFAULT_START_NS", "load_anchor_map")
_LAZY = {**dict.fromkeys(_READER, "reader"), **dict.fromkeys(_TYPES, "types"), **dict.fromkeys(_SIMBAG, "simbag")}


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))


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
