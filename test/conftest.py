"""Shared fixtures: an rclpy Context per test (in-process node tests) and bounded spinning."""

from __future__ import annotations

import os
import time
from typing import Callable, Iterator

import pytest

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", "42")

# `make test` sets this: there a missing rclpy or minebl_msgs is a failure, not a skip.
REQUIRE_ROS = os.environ.get("MINEBL_REQUIRE_ROS") == "1"


def ros_import(name: str):
    """Import a ROS module, skipping the test module when ROS is absent (unless required)."""
    if REQUIRE_ROS:
        import importlib

        return importlib.import_module(name)
    return pytest.importorskip(name)


@pytest.fixture
def ros() -> Iterator[RosHarness]:
    rclpy = ros_import("rclpy")
    ros_import("minebl_msgs.msg")
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    ctx = Context()
    rclpy.init(context=ctx)
    harness = RosHarness(ctx, SingleThreadedExecutor(context=ctx))
    try:
        yield harness
    finally:
        for n in harness.nodes:
            harness.executor.remove_node(n)
            n.destroy_node()
        harness.executor.shutdown()
        rclpy.try_shutdown(context=ctx)


class RosHarness:
    """Nodes of one test on one executor; spin_until spins until a condition holds or a timeout."""

    def __init__(self, context, executor) -> None:
        self.context = context
        self.executor = executor
        self.nodes: list = []

    def add(self, node):
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def spin_until(self, cond: Callable[[], bool], timeout: float = 5.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if cond():
                return True
            self.executor.spin_once(timeout_sec=0.05)
        return cond()
