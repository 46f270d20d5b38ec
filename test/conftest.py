"""Shared fixtures: an rclpy Context per test (in-process node tests) and bounded spinning."""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator

import pytest

from minebl_ros.pipeline import apply_local_dds_defaults

apply_local_dds_defaults(os.environ)
os.environ.setdefault("ROS_DOMAIN_ID", "42")

# `make test` sets this: there a missing rclpy or minebl_msgs is a failure, not a skip.
REQUIRE_ROS = os.environ.get("MINEBL_REQUIRE_ROS") == "1"


ROS_TESTS = ["test_ros_*.py", "test_nodes_*.py", "test_e2e_*.py"]


def _ros_available() -> bool:
    try:
        import rclpy  # noqa: F401

        import minebl_msgs.msg  # noqa: F401
    except ImportError:
        return False
    return True


# Without a ROS environment the pure-algorithm tests still run with plain pytest.
collect_ignore_glob = [] if REQUIRE_ROS or _ros_available() else ROS_TESTS


@pytest.fixture
def ros() -> Iterator[RosHarness]:
    import rclpy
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
